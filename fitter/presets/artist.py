"""Preset files for the uber-shaders (:mod:`.uber` fits their parameters).

- ``openpbr``: ``NAME.openpbr.mtlx``, an ``open_pbr_surface`` material, validated against the
  MaterialX data libraries;
- ``stdsurface``: ``NAME.stdsurface.mtlx``, a ``standard_surface`` material, validated;
- ``usd``: ``NAME.usda``, a unit sphere bound to a Material whose ``outputs:surface`` is a
  ``UsdPreviewSurface`` and whose ``outputs:mtlx:surface`` is the OpenPBR node beside it (USD's
  own encoding of a MaterialX material, the render context ``mtlx``);
- ``mitsuba-principled``: ``NAME.principled.xml``, a Mitsuba 3 ``principled`` BSDF;
- ``gltf``: ``NAME.gltf``, a UV sphere (32 x 16, positions and normals in a data URI) with a
  metallic-roughness material, ``KHR_materials_ior`` and ``KHR_materials_specular`` where they
  lower the error.

Every file states the conventions (its comment, ``doc`` or ``extras``) and the approximation error:
relative RMS of ``pi rho cos(theta_i)`` over the hemisphere between the target's BRDF at these
values and the fitted model.  Values within 1e-12 of zero are written as 0; a parameter that ended
at a bound of the range fitted is named in the file and on the terminal.
"""
from __future__ import annotations

import base64
import json

import numpy as np

from .._version import __version__
from ._text import Fitted, comment_safe, fmt, header_lines, identifier
from .formats import materialx, turned_tangent, validated_mtlx
from .shading import shader_name
from .uber import TARGETS, UberFit, fit_target, rgb


def summary(u: UberFit) -> str:
    """One line: the variant, the error, any clamps."""
    s = u.target.title + (f", {u.variant.label}" if u.variant.label else "") + f": relative RMS error {u.error:.3g}"
    if u.clamped:
        s += f"; at the bound of the range fitted: {', '.join(u.clamped)}"
    return s


def _header(f: Fitted, u: UberFit) -> list[str]:
    note = u.target.note + (f"; {u.variant.label}" if u.variant.label else "")
    if u.clamped:
        note += f"; at the bound of the range fitted (clamped): {', '.join(u.clamped)}"
    return header_lines(f, u.target.title, note, u.error)


def _number(v) -> float:
    return float(fmt(v))


# -- MaterialX ------------------------------------------------------------------------------------
_MTLX_FIXED = {"openpbr": ("open_pbr_surface", {"base_weight": 1.0, "specular_weight": 1.0,
                                                "base_diffuse_roughness": 0.0}),
               "stdsurface": ("standard_surface", {"base": 1.0, "specular": 1.0, "diffuse_roughness": 0.0})}


_ANISOTROPY_INPUT = {"openpbr": "specular_roughness_anisotropy", "stdsurface": "specular_anisotropy"}


def target_inputs(u: UberFit) -> tuple[dict, float | None]:
    """The target's own input values, and the angle (degrees) its tangent must be turned about the
    normal where the target has no input for it (OpenPBR: its ``geometry_tangent``); an
    anisotropic variant's ``anisotropy`` and ``tangent_rotation`` become the target's inputs."""
    values = dict(u.values)
    turn = None
    if "tangent_rotation" in values:
        rotation = float(values.pop("tangent_rotation")) % np.pi  # a lobe repeats every pi
        values[_ANISOTROPY_INPUT[u.target.name]] = values.pop("anisotropy")
        if u.target.name == "stdsurface":
            values["specular_rotation"] = rotation / (2 * np.pi)  # its tangent turns by 360 deg x this
        else:
            turn = float(np.degrees(rotation))
    return values, turn


def _mtlx_document(f: Fitted, u: UberFit):
    mx = materialx()
    category, fixed = _MTLX_FIXED[u.target.name]
    doc = mx.createDocument()
    doc.addChildOfCategory("comment").setDocString(" | ".join(_header(f, u)))
    base = mx.createValidName(identifier(f.name, prefix="fitter_"))
    shader = doc.addNode(category, base + "_shader", "surfaceshader")
    values, turn = target_inputs(u)
    for name, v in {**fixed, **values}.items():
        q = next((q for q in u.variant.params if q.name == name), None)
        if q is not None and q.colour:
            shader.setInputValue(name, mx.Color3(*(_number(x) for x in rgb(v))))
        else:
            shader.setInputValue(name, _number(v))
    if turn is not None:  # OpenPBR stretches along geometry_tangent: the surface tangent turned about N
        shader.setConnectedNode("geometry_tangent", turned_tangent(doc, base, turn))
    doc.addMaterialNode(base, shader)
    return doc


def _mtlx_files(target: str):
    def files(f: Fitted) -> dict[str, str]:
        u = fit_target(f, target)
        return {f"{shader_name(f)}.{target}.mtlx": validated_mtlx(_mtlx_document(f, u))}

    return files


openpbr_files = _mtlx_files("openpbr")
stdsurface_files = _mtlx_files("stdsurface")


# -- USD ------------------------------------------------------------------------------------------
def _usd_string(s: str) -> str:
    return json.dumps(comment_safe(s, 4000))  # printable ASCII, quotes and backslashes escaped


def _usd_value(v, colour: bool) -> str:
    if colour:
        return "(" + ", ".join(fmt(x) for x in rgb(v)) + ")"
    return fmt(v)


def usd_files(f: Fitted) -> dict[str, str]:
    u = fit_target(f, "usd")
    pbr = fit_target(f, "openpbr")
    name = identifier(f.name, prefix="fitter_")
    spec = u.variant.label == "specular workflow"
    preview = [("int", "useSpecularWorkflow", "1" if spec else "0")]
    for q in u.variant.params:
        preview.append(("color3f" if q.colour else "float", q.name, _usd_value(u.values[q.name], q.colour)))
    mtlx = [("float", k, fmt(v)) for k, v in _MTLX_FIXED["openpbr"][1].items()]
    pbr_values, turn = target_inputs(pbr)
    colours = {q.name for q in pbr.variant.params if q.colour}
    for k, v in pbr_values.items():
        mtlx.append(("color3f" if k in colours else "float", k, _usd_value(v, k in colours)))
    looks = f"/{name}/Looks/{name}"

    def inputs(rows):
        return "\n".join(f"                {t} inputs:{n} = {v}" for t, n, v in rows)

    doc = " | ".join(_header(f, u) + [f"the mtlx render context: {summary(pbr)}"]
                     + ([f"OpenPBR stretches its highlight along geometry_tangent: turn the surface tangent by "
                         f"{turn:.4f} deg about the normal"] if turn is not None else []))
    text = f"""#usda 1.0
(
    defaultPrim = "{name}"
    doc = {_usd_string(doc)}
    metersPerUnit = 1
    upAxis = "Y"
)

def Xform "{name}" (
    kind = "component"
)
{{
    def Sphere "sphere" (
        prepend apiSchemas = ["MaterialBindingAPI"]
    )
    {{
        float3[] extent = [(-1, -1, -1), (1, 1, 1)]
        rel material:binding = <{looks}>
        double radius = 1
    }}

    def Scope "Looks"
    {{
        def Material "{name}"
        {{
            token outputs:mtlx:surface.connect = <{looks}/OpenPBR.outputs:out>
            token outputs:surface.connect = <{looks}/PreviewSurface.outputs:surface>

            def Shader "PreviewSurface"
            {{
                uniform token info:id = "UsdPreviewSurface"
{inputs(preview)}
                token outputs:surface
            }}

            def Shader "OpenPBR"
            {{
                uniform token info:id = "ND_open_pbr_surface_surfaceshader"
{inputs(mtlx)}
                token outputs:out
            }}
        }}
    }}
}}
"""
    return {f"{shader_name(f)}.usda": text}


# -- glTF -----------------------------------------------------------------------------------------
def uv_sphere(segments: int = 32, rings: int = 16):
    """A unit UV sphere: positions (V, 3) float32 (= the normals), triangle indices (T*3,) uint16,
    counter-clockwise seen from outside (glTF's front face)."""
    th = np.linspace(0, np.pi, rings + 1)
    ph = np.linspace(0, 2 * np.pi, segments + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    pos = np.stack([np.sin(t) * np.cos(p), np.cos(t), -np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    idx = []
    w = segments + 1
    for i in range(rings):
        for j in range(segments):
            a, b, c, d = i * w + j, (i + 1) * w + j, (i + 1) * w + j + 1, i * w + j + 1
            if i > 0:
                idx += [a, b, d]
            if i < rings - 1:
                idx += [d, b, c]
    return pos.astype(np.float32), np.asarray(idx, np.uint16)


def gltf_document(f: Fitted, u: UberFit) -> dict:
    pos, idx = uv_sphere()
    v = u.values
    n = len(pos)
    # an anisotropic material reads the mesh's tangents: the sphere's, along its longitude
    tangents = sphere_tangents(pos) if "tangent_rotation" in v else None
    pad = b"\0" * (-idx.nbytes % 4)  # a float accessor starts on a multiple of 4
    blob = pos.tobytes() + pos.tobytes() + idx.tobytes() + (b"" if tangents is None else pad + tangents.tobytes())
    material: dict = {
        "name": comment_safe(f.name, 200),
        "pbrMetallicRoughness": {"baseColorFactor": [_number(x) for x in rgb(v["baseColor"])] + [1.0],
                                 "metallicFactor": _number(v["metallic"]),
                                 "roughnessFactor": _number(v["roughness"])},
        "extras": {"fitter": _header(f, u), "approximation_error": u.error,
                   "clamped": list(u.clamped)},
    }
    extensions: dict = {}
    if "ior" in v:
        extensions["KHR_materials_ior"] = {"ior": _number(v["ior"])}
        extensions["KHR_materials_specular"] = {"specularFactor": _number(v["specular"]),
                                                "specularColorFactor": [_number(x) for x in rgb(v["specularColor"])]}
    if "tangent_rotation" in v:  # counter-clockwise from the mesh's tangent, which is the measurement's phi = 0 axis
        extensions["KHR_materials_anisotropy"] = {"anisotropyStrength": _number(v["anisotropy"]),
                                                  "anisotropyRotation": _number(float(v["tangent_rotation"]) % np.pi)}
    if extensions:
        material["extensions"] = extensions
    used = list(extensions)
    doc = {
        "asset": {"version": "2.0", "generator": f"fitter {__version__}",
                  "extras": {"conventions": "linear colour factors; roughness = sqrt(GGX alpha); "
                                            "the BRDF of the glTF 2.0 specification, appendix B"}},
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "sphere"}],
        "meshes": [{"name": "sphere", "primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1}, "indices": 2,
                                                       "material": 0, "mode": 4}]}],
        "materials": [material],
        "buffers": [{"byteLength": len(blob),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": n * 12, "target": 34962},
                        {"buffer": 0, "byteOffset": n * 12, "byteLength": n * 12, "target": 34962},
                        {"buffer": 0, "byteOffset": n * 24, "byteLength": idx.nbytes, "target": 34963}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": n, "type": "VEC3",
                       "min": [float(x) for x in pos.min(0)], "max": [float(x) for x in pos.max(0)]},
                      {"bufferView": 1, "componentType": 5126, "count": n, "type": "VEC3"},
                      {"bufferView": 2, "componentType": 5123, "count": len(idx), "type": "SCALAR"}],
    }
    if used:
        doc["extensionsUsed"] = used
    if tangents is not None:
        doc["bufferViews"].append({"buffer": 0, "byteOffset": n * 24 + idx.nbytes + len(pad), "byteLength": tangents.nbytes,
                                   "target": 34962})
        doc["accessors"].append({"bufferView": 3, "componentType": 5126, "count": n, "type": "VEC4"})
        doc["meshes"][0]["primitives"][0]["attributes"]["TANGENT"] = 3
    return doc


def sphere_tangents(pos) -> np.ndarray:
    """The uv sphere's tangents (V, 4) float32: the unit direction of growing longitude (its phi), w = 1."""
    p = np.arctan2(-pos[:, 2], pos[:, 0])
    return np.column_stack([-np.sin(p), np.zeros(len(p)), -np.cos(p), np.ones(len(p))]).astype(np.float32)


def gltf_files(f: Fitted) -> dict[str, str]:
    return {f"{shader_name(f)}.gltf": json.dumps(gltf_document(f, fit_target(f, "gltf")), indent=1)}


# -- Mitsuba 3 principled -------------------------------------------------------------------------
def principled_files(f: Fitted) -> dict[str, str]:
    import xml.etree.ElementTree as ET

    u = fit_target(f, "mitsuba-principled")
    root = ET.Element("bsdf", type="principled", id=identifier(f.name, prefix=""), version="3.0.0")
    for line in _header(f, u):
        root.append(ET.Comment(" " + line + " "))
    v = u.values
    ET.SubElement(root, "rgb", name="base_color", value=", ".join(fmt(x) for x in rgb(v["base_color"])))
    for name in ("metallic", "roughness", "specular"):
        ET.SubElement(root, "float", name=name, value=fmt(v[name]))
    ET.indent(root)
    xml = '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
    return {f"{shader_name(f)}.principled.xml": xml}


def fidelity_line(f: Fitted, target: str) -> str:
    u = fit_target(f, target)
    line = "approximate, " + summary(u)
    if target == "usd":
        line += f" (its mtlx context: OpenPBR, error {fit_target(f, 'openpbr').error:.3g})"
    return line


__all__ = ["TARGETS", "fidelity_line", "gltf_document", "gltf_files", "openpbr_files", "principled_files",
           "stdsurface_files", "summary", "usd_files", "uv_sphere"]
