"""Mitsuba 3 XML, MaterialX, JSON and MERL presets."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Any

import numpy as np

from ..errors import FitterError
from ..fit.result import dumps_strict
from ._text import Fitted, fmt, header_lines, identifier
from .closures import closure_form
from .seed import seed_presets
from .shading import shader_name


def _rgb3(a):
    return np.broadcast_to(np.asarray(a, float), (3,))


# -- Mitsuba 3 ------------------------------------------------------------------------------------
def mitsuba_bsdf_element(f: Fitted):
    """``(element, form)``: a Mitsuba 3 BSDF reproducing the fit (kd/pi + ks * roughconductor), in
    the form an artist can edit.

    A pure conductor is a plain ``roughconductor``, a Lambert fit a plain ``diffuse``.  With both, ``blendbsdf`` with weight
    ``w`` gives ``w diffuse(kd / w) + (1 - w) roughconductor(ks / (1 - w))``, which is exact for any
    ``w``; fitter takes ``w = max kd / (max kd + max ks)``, so both children's reflectances stay at
    or below 1 (plain, editable colours) whenever ``kd + ks <= 1``.  Only a fit brighter than that
    needs reflectances above 1: they are then ``srgb`` textures with ``unbounded`` set (Mitsuba
    refuses them otherwise), and the header says so.  Colours are linear RGB with sRGB primaries."""
    form = closure_form(f)

    def rgb(parent, name, value):
        ET.SubElement(parent, "rgb", name=name, value=", ".join(fmt(x) for x in _rgb3(value)))

    def reflectance(parent, name, value):
        if np.max(value) <= 1.0:
            rgb(parent, name, value)
            return
        t = ET.SubElement(parent, "texture", type="srgb", name=name)
        rgb(t, "color", value)
        ET.SubElement(t, "boolean", name="unbounded", value="true")

    def conductor(ks):
        c = ET.Element("bsdf", type="roughconductor")
        ET.SubElement(c, "string", name="distribution", value=form.distribution)
        if form.anisotropic:  # along the shape's dp/du: the header says how far the fit's tangent is turned
            ET.SubElement(c, "float", name="alpha_u", value=fmt(form.alpha))
            ET.SubElement(c, "float", name="alpha_v", value=fmt(form.alpha_v))
        else:
            ET.SubElement(c, "float", name="alpha", value=fmt(form.alpha))
        rgb(c, "eta", form.eta)
        rgb(c, "k", form.k)
        reflectance(c, "specular_reflectance", ks)
        return c

    ident = identifier(f.name, prefix="")
    ks = np.asarray(form.ks, float)
    kd = None if form.kd is None else np.asarray(form.kd, float)
    a, b = (0.0 if kd is None else float(np.max(kd))), float(np.max(ks))
    if a <= 0.0:
        root = conductor(ks)
    elif b <= 0.0:  # Lambert alone: a plain diffuse BSDF
        root = ET.Element("bsdf", type="diffuse")
        reflectance(root, "reflectance", kd)
    else:
        w = a / (a + b)
        root = ET.Element("bsdf", type="blendbsdf")
        ET.SubElement(root, "float", name="weight", value=fmt(1.0 - w))  # the second child's weight
        d = ET.SubElement(root, "bsdf", type="diffuse")
        assert kd is not None
        reflectance(d, "reflectance", kd / w)
        root.append(conductor(ks / (1.0 - w)))
    root.set("id", ident)
    return root, form


def mitsuba_files(f: Fitted) -> dict[str, str]:
    root, form = mitsuba_bsdf_element(f)
    root.set("version", "3.0.0")
    note = form.note
    if form.anisotropic:
        note += ("; roughconductor takes alpha_u along the shape's dp/du: give the shape texture coordinates whose u "
                 f"axis is turned by {np.degrees(form.rotation):.4f} deg about the normal from the measurement's "
                 "phi = 0 axis")
    head = header_lines(f, "Mitsuba 3 (BSDF.eval returns rho * cos(theta_o))", note, form.error)
    for line in reversed(head):
        root.insert(0, ET.Comment(" " + line + " "))
    ET.indent(root)
    xml = '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
    return {f"{shader_name(f)}.mitsuba.xml": xml}


# -- MaterialX ------------------------------------------------------------------------------------
def materialx() -> Any:
    """The MaterialX module, or a one-line error saying how to get it."""
    try:
        import MaterialX
    except ImportError:
        raise FitterError("the mtlx preset needs MaterialX (it builds and validates the document): "
                          "pip install 'brdf-fitter[validate]'") from None
    return MaterialX


def materialx_document(f: Fitted):
    """A MaterialX document (standard library nodes): oren_nayar_diffuse_bsdf (roughness 0, i.e.
    Lambert) + color3 x conductor_bsdf (GGX, ior/extinction per channel, roughness = alpha)."""
    mx = materialx()

    form = closure_form(f, distributions=("ggx",))
    doc = mx.createDocument()
    note = form.note
    alpha, alpha_v = form.alpha, form.alpha if form.alpha_v is None else form.alpha_v
    if max(alpha, alpha_v) > 1.0:  # MaterialX's closures clamp roughness to [eps, 1]: say so rather than let them
        note += (f"; GGX alpha {fmt(max(alpha, alpha_v), 4)} is beyond MaterialX's limit and is written clamped "
                 "to 1")
        alpha, alpha_v = min(alpha, 1.0), min(alpha_v, 1.0)
    head = header_lines(f, "MaterialX 1.39 (conductor_bsdf roughness is the GGX alpha)", note, form.error)
    doc.addChildOfCategory("comment").setDocString(" | ".join(head))
    base = mx.createValidName(identifier(f.name, prefix="fitter_"))
    c3 = lambda a: mx.Color3(*(float(x) for x in _rgb3(a)))  # noqa: E731
    cond = doc.addNode("conductor_bsdf", base + "_conductor", "BSDF")
    cond.setInputValue("ior", c3(form.eta))
    cond.setInputValue("extinction", c3(form.k))
    cond.setInputValue("roughness", mx.Vector2(alpha, alpha_v))
    cond.setInputValue("distribution", "ggx")
    if form.anisotropic:
        cond.setConnectedNode("tangent", turned_tangent(doc, base, float(np.degrees(form.rotation))))
    spec = doc.addNode("multiply", base + "_specular", "BSDF")
    spec.setConnectedNode("in1", cond)
    spec.setInputValue("in2", c3(form.ks))
    bsdf = spec
    if form.kd is not None:
        diff = doc.addNode("oren_nayar_diffuse_bsdf", base + "_diffuse", "BSDF")
        diff.setInputValue("color", c3(form.kd))
        diff.setInputValue("roughness", 0.0)
        bsdf = doc.addNode("add", base + "_bsdf", "BSDF")
        bsdf.setConnectedNode("in1", diff)
        bsdf.setConnectedNode("in2", spec)
    surf = doc.addNode("surface", base + "_surface", "surfaceshader")
    surf.setConnectedNode("bsdf", bsdf)
    doc.addMaterialNode(base, surf)
    return doc, form


def turned_tangent(doc, base: str, degrees: float):
    """A MaterialX node: the world-space surface tangent turned about the normal by ``degrees``
    (``rotate3d``, counter-clockwise seen from outside), the frame an anisotropic fit's lobe is in."""
    tangent = doc.addNode("tangent", base + "_tangent", "vector3")
    tangent.setInputValue("space", "world")
    normal = doc.addNode("normal", base + "_normal", "vector3")
    normal.setInputValue("space", "world")
    turned = doc.addNode("rotate3d", base + "_tangent_turned", "vector3")
    turned.setConnectedNode("in", tangent)
    turned.setInputValue("amount", float(fmt(degrees)))
    turned.setConnectedNode("axis", normal)
    return turned


def validated_mtlx(doc) -> str:
    """The document as XML, after it validates against the standard data libraries."""
    mx = materialx()

    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    check = mx.createDocument()
    check.importLibrary(lib)
    mx.readFromXmlString(check, mx.writeToXmlString(doc))
    ok, message = check.validate()
    if not ok:  # our own output: a bug, not user input
        raise RuntimeError(f"generated MaterialX does not validate: {message}")
    return mx.writeToXmlString(doc)


def materialx_files(f: Fitted) -> dict[str, str]:
    return {f"{shader_name(f)}.mtlx": validated_mtlx(materialx_document(f)[0])}


# -- JSON -----------------------------------------------------------------------------------------
def json_files(f: Fitted) -> dict[str, str]:
    form = closure_form(f)
    d = {"schema": "fitter.preset/1", "material": f.name,
         "header": header_lines(f, "JSON"),
         "fit": f.result.to_json(),
         "seed_shaders": [{"shader": s.shader, "parameters": s.params, "exact": s.exact, "error": s.error,
                           "note": s.note} for s in seed_presets(f)],
         "microfacet_form": {"exact": form.exact, "error": form.error, "note": form.note,
                             "distribution": form.distribution, "alpha": form.alpha,
                             **({"alpha_u": form.alpha, "alpha_v": form.alpha_v, "rotation_rad": form.rotation}
                                if form.anisotropic else {}),
                             "kd": None if form.kd is None else _rgb3(form.kd).tolist(),
                             "ks": _rgb3(form.ks).tolist(), "eta": _rgb3(form.eta).tolist(),
                             "k": _rgb3(form.k).tolist()}}
    return {f"{shader_name(f)}.preset.json": dumps_strict(d)}


# -- MERL -----------------------------------------------------------------------------------------
def merl_table(f: Fitted) -> np.ndarray:
    """The fitted model at every MERL bin centre, (3, 90, 90, 180), -1 below the horizon."""
    from ..io import merl

    wi, wo = merl.table_directions()
    ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    table = -np.ones((3, merl.N_BINS))
    vals = np.asarray(f.model(f.values, wi[ok], wo[ok]))
    table[:, ok] = np.broadcast_to(vals, (int(ok.sum()), 3)).T if vals.shape[1] == 1 else vals.T
    return table.reshape(3, *merl.SHAPE)


