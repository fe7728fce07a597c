"""Presets from an optical-constants reduction (``brdf-fit ior``): a smooth conductor or dielectric.

==========  =====================================================================================
format      file
==========  =====================================================================================
json        NAME.ior.json: the full :class:`fitter.ior.IorResult` (both methods, errors, gamut)
mitsuba     NAME.mitsuba.xml: ``conductor`` (eta, k per channel) or ``dielectric`` (int_ior)
mtlx        NAME.mtlx: ``conductor_bsdf`` (ior, extinction, roughness 0), validated
osl         NAME.osl: a shader with the index as parameters, ``conductor_bsdf`` closure
vex         NAME_seed.cmd: the index for the seed's ``fresnel_kr`` (opparm lines)
rsl         NAME.rib: the same as RIB ``Surface`` parameters
==========  =====================================================================================

Every file states the method, colour space, illuminant, observer, adaptation, and the gamut result.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from .._version import __version__
from ..fit.result import dumps_strict
from ..runtime.atomic import write_text
from ..runtime.naming import confined
from ..runtime.registry import Registry
from ._text import comment_safe, fmt, identifier

IOR_PRESETS: Registry = Registry("ior preset format")


def header(res, name: str, target: str) -> list[str]:
    d = res.to_json()
    lines = [f"fitter {__version__} {target} preset: material '{name}' from optical constants {res.source}",
             f"method: {res.method} (reflectance = eta, k fitted to the spectrally reduced Fresnel reflectance; "
             "spectral-nk = n and k spectra reduced directly; renderer-table = spectral-nk under illuminant E "
             "without adaptation, as Mitsuba 3 and Tungsten tables)",
             f"colour: {res.settings.describe()}",
             "formula: F(theta; eta + i k), exact unpolarised (seed fresnel_kr), per channel; smooth surface",
             f"eta = {' '.join(fmt(x, 6) for x in res.eta)}; k = {' '.join(fmt(x, 6) for x in res.k)}",
             f"F0 = {' '.join(fmt(x, 5) for x in d['f0'])}; reflectivity/edge tint (Gulbrandsen) = "
             f"{' '.join(fmt(x, 5) for x in d['gulbrandsen']['reflectivity'])} / "
             f"{' '.join(fmt(x, 5) for x in d['gulbrandsen']['edge_tint'])}",
             "errors vs the target curves: RMS relative " +
             " ".join(f"{100 * x:.3f}%" for x in d["errors"]["rms_relative_error"])]
    if not res.in_gamut:
        lines.append(f"OUT OF GAMUT in {res.settings.space}: reduced F0 {' '.join(fmt(x, 5) for x in d['reduced_f0'])}; "
                     f"remedy {res.remedy}; Delta E 2000 at normal incidence {res.gamut_delta_e:.2f}")
    lines += [f"note: {n}" for n in res.notes]
    return [comment_safe(x, 2000) for x in lines]


def _triple(a) -> str:
    return ", ".join(fmt(x) for x in np.asarray(a, float))


@IOR_PRESETS.register("json")
def json_file(res, name):
    return {f"{name}.ior.json": dumps_strict({**res.to_json(), "material": name, "header": header(res, name, "JSON")})}


@IOR_PRESETS.register("mitsuba")
def mitsuba_file(res, name):
    if res.dielectric:
        root = ET.Element("bsdf", type="dielectric", id=name)
        ET.SubElement(root, "float", name="int_ior", value=fmt(float(np.mean(res.eta))))
        extra = (f"Mitsuba's dielectric takes one real index: the channel mean of eta "
                 f"({_triple(res.eta)}) is used")
    else:
        root = ET.Element("bsdf", type="conductor", id=name)
        ET.SubElement(root, "rgb", name="eta", value=_triple(res.eta))
        ET.SubElement(root, "rgb", name="k", value=_triple(res.k))
        extra = "Mitsuba 3 conductor: eta and k per RGB channel, values as given"
    root.set("version", "3.0.0")
    for line in reversed(header(res, name, "Mitsuba 3") + [extra]):
        root.insert(0, ET.Comment(" " + comment_safe(line, 2000) + " "))
    ET.indent(root)
    return {f"{name}.mitsuba.xml": '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"}


@IOR_PRESETS.register("mtlx")
def mtlx_file(res, name):
    from .formats import materialx, validated_mtlx

    mx = materialx()

    doc = mx.createDocument()
    doc.addChildOfCategory("comment").setDocString(" | ".join(header(res, name, "MaterialX 1.39")))
    base = mx.createValidName(name)
    cond = doc.addNode("conductor_bsdf", base + "_conductor", "BSDF")
    cond.setInputValue("ior", mx.Color3(*(float(x) for x in res.eta)))
    cond.setInputValue("extinction", mx.Color3(*(float(x) for x in res.k)))
    cond.setInputValue("roughness", mx.Vector2(0.0, 0.0))
    surf = doc.addNode("surface", base + "_surface", "surfaceshader")
    surf.setConnectedNode("bsdf", cond)
    doc.addMaterialNode(base, surf)
    return {f"{name}.mtlx": validated_mtlx(doc)}


def _comment_block(lines, lead):
    return "\n".join(f"{lead} {x}" for x in lines) + "\n"


@IOR_PRESETS.register("osl")
def osl_file(res, name):
    body = (f"shader {name}(\n    color eta = color({_triple(res.eta)}),\n"
            f"    color k = color({_triple(res.k)}),\n    output closure color bsdf = 0)\n{{\n"
            "    // smooth conductor (roughness 0) with the complex index per channel\n"
            "    bsdf = conductor_bsdf(N, vector(0), 0.0, 0.0, eta, k, \"ggx\");\n}\n")
    return {f"{name}.osl": _comment_block(header(res, name, "OSL"), "//") + body}


@IOR_PRESETS.register("vex")
def vex_file(res, name):
    lines = [f"opparm {name} ior_eta ( {' '.join(fmt(x) for x in res.eta)} )",
             f"opparm {name} ior_k ( {' '.join(fmt(x) for x in res.k)} )"]
    return {f"{name}_seed.cmd": _comment_block(header(res, name, "VEX (seed fresnel_kr)"), "#") + "\n".join(lines) + "\n"}


@IOR_PRESETS.register("rsl")
def rsl_file(res, name):
    line = (f'Surface "{name}" "color ior_eta" [{" ".join(fmt(x) for x in res.eta)}] '
            f'"color ior_k" [{" ".join(fmt(x) for x in res.k)}]')
    return {f"{name}.rib": _comment_block(header(res, name, "RSL/RIB (seed fresnel_kr)"), "#") + line + "\n"}


def export_ior(res, formats, out_dir, name: str) -> list:
    from . import parse_formats

    ident = identifier(name, prefix="")
    written = []
    for f in parse_formats(formats, IOR_PRESETS):
        for filename, text in IOR_PRESETS[f](res, ident).items():
            target = confined(out_dir, filename)
            write_text(target, text)
            written.append(target)
    return written
