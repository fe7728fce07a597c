"""Presets for renderers, one registry: ``export(result, formats, out_dir)``.

==========  ==========================================================================  ==========
format      files                                                                        consumer
==========  ==========================================================================  ==========
vex         NAME.vfl (self-contained surface shader), NAME_seed.cmd (opparm lines for    Houdini
            the seed's VEX_Diffuse / VEX_Phong / VEX_BlinnPhong, Fresnel ior)
rsl         NAME.sl (self-contained shader), NAME.rib (its Surface line and the seed's   RenderMan
            RSL_* shaders' Surface lines)
osl         NAME.osl (fitter_rho() exact; closure output: diffuse + conductor_bsdf)     OSL
mtlx        NAME.mtlx (oren_nayar_diffuse_bsdf + color3 x conductor_bsdf), validated     MaterialX
mitsuba     NAME.mitsuba.xml (roughconductor, or blendbsdf of diffuse and it)           Mitsuba 3
json        NAME.preset.json (every parameter with uncertainty, formula, conventions)    any
merl        NAME.binary (the fitted model tabulated in MERL layout)                      MERL tools
openpbr     NAME.openpbr.mtlx (open_pbr_surface, its own parameters fitted), validated   MaterialX
stdsurface  NAME.stdsurface.mtlx (standard_surface, its own parameters fitted)           MaterialX
usd         NAME.usda (sphere + Material: UsdPreviewSurface and the OpenPBR node)        USD
gltf        NAME.gltf (sphere + metallic-roughness material, KHR ior/specular if useful) glTF 2.0
==========  ==========================================================================  ==========

``mitsuba-principled`` writes NAME.principled.xml, Mitsuba 3's ``principled`` BSDF.  These last five
are uber-shaders: their own parameters are fitted to the fitted model
(:mod:`.uber`), and the error is stated in each file and on the terminal.

Every file's header states the conventions docs/conventions.md lists; where a target cannot express the
fitted model, the target's own model is fitted to it over the hemisphere and the error is stated.
Names from users and files are made into safe identifiers, comments are made inert and XML is
escaped by the XML writers.
"""
from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FitterError
from ..fit.result import FitResult
from ..runtime.atomic import write_bytes, write_text
from ..runtime.naming import confined
from ..runtime.registry import Registry
from ..runtime.x64 import x64
from ._text import Fitted, identifier
from .artist import TARGETS, fidelity_line, gltf_files, openpbr_files, principled_files, stdsurface_files, usd_files
from .formats import json_files, materialx_files, merl_table, mitsuba_files
from .shaders import osl_files, rsl_files, vex_files


@dataclass(frozen=True)
class PresetFormat:
    name: str
    description: str
    files: Callable  # Fitted -> {filename: text}
    exact: str = ""  # what it expresses exactly (brdf-fit formats --presets)
    needs: str = ""  # an optional module its writer imports (checked before any fit starts)


def _merl_files(f):
    from .shading import shader_name

    return {f"{shader_name(f)}.binary": ("merl", merl_table(f))}


PRESETS: Registry[PresetFormat] = Registry("preset format")
_CLOSURE = "Lambert + GGX or Beckmann x complex Fresnel (eta, k per channel); others fitted, error stated"
_SHADER = "every fitted model (the shader evaluates its formula); the classic shaders their own models"
for _p in (PresetFormat("vex", "Houdini VEX shader + seed VEX_* presets", vex_files, _SHADER),
           PresetFormat("rsl", "RenderMan RSL shader + RIB Surface lines", rsl_files, _SHADER),
           PresetFormat("osl", "OSL shader (exact function, closure form)", osl_files,
                        "every fitted model (fitter_rho); closure: " + _CLOSURE),
           PresetFormat("mtlx", "MaterialX document (validated)", materialx_files, _CLOSURE, "MaterialX"),
           PresetFormat("mitsuba", "Mitsuba 3 BSDF XML", mitsuba_files, _CLOSURE),
           PresetFormat("json", "JSON: parameters, uncertainties, conventions", json_files,
                        "every fitted model (its parameters and formula)"),
           PresetFormat("merl", "MERL .binary table of the fitted model", _merl_files,
                        "every fitted model (tabulated at the MERL bins)"),
           *(PresetFormat(t.name, t.title, files, t.exact, needs) for t, files, needs in (
               (TARGETS["openpbr"], openpbr_files, "MaterialX"), (TARGETS["stdsurface"], stdsurface_files, "MaterialX"),
               (TARGETS["usd"], usd_files, ""), (TARGETS["gltf"], gltf_files, ""),
               (TARGETS["mitsuba-principled"], principled_files, "")))):
    PRESETS.register(_p.name, _p)


def parse_formats(spec, registry: Registry | None = None) -> list[str]:
    """``"a,b"`` or ``["a", "b"]`` -> the names, each checked against ``registry`` (default PRESETS)."""
    registry = PRESETS if registry is None else registry
    names = [s.strip() for part in ([spec] if isinstance(spec, str) else spec) for s in str(part).split(",")]
    names = [n for n in names if n]
    if not names:
        raise FitterError(f"no {registry.kind} given (known: {', '.join(registry.names())})")
    for n in names:
        registry[n]
    return list(dict.fromkeys(names))


def require(formats) -> None:
    """A one-line error, before any work, when a format's writer needs a module that is not
    installed (MaterialX for mtlx, openpbr, stdsurface: the ``validate`` extra)."""
    import importlib.util

    for n in parse_formats(formats):
        needs = PRESETS[n].needs
        if needs and importlib.util.find_spec(needs) is None:
            raise FitterError(f"the {n} preset needs {needs} (it builds and validates the document): "
                              "pip install 'brdf-fitter[validate]'")


@x64
def export(result: FitResult, formats, out_dir, name: str | None = None) -> list[Path]:
    """Write the presets for ``formats`` (names or a comma-separated string) into ``out_dir``."""
    from ..io.merl import write_merl_table

    require(formats)
    f = result.fitted(name)
    written = []
    for fmt_name in parse_formats(formats):
        for filename, content in PRESETS[fmt_name].files(f).items():
            target = confined(out_dir, filename)
            if isinstance(content, tuple):
                write_merl_table(target, content[1])
            elif isinstance(content, bytes):
                write_bytes(target, content)
            else:
                write_text(target, content)
            written.append(target)
    return written


@x64
def fidelity(result: FitResult, formats, name: str | None = None) -> list[str]:
    """One line per format saying whether its preset reproduces the fit exactly, and where it does
    not, the relative RMS error of ``pi rho cos(theta_i)`` of what it approximates (the same numbers
    the files' headers and the JSON state; the approximations are computed once and shared)."""
    from .closures import closure_form
    from .seed import seed_presets

    f = result.fitted(name)

    def closure() -> str:
        form = closure_form(f)
        text = "exact" if form.exact else f"approximate, relative RMS error {form.error:.3g} ({form.note})"
        specular = np.any(np.asarray(form.ks) > 0)
        if specular and not np.any(np.asarray(form.k) > 1e-6):  # a dielectric written as a conductor with k = 0
            text += "; a dielectric: mitsuba-principled, openpbr or gltf give parameters an artist can edit"
        return text

    def seed() -> str:
        return "; ".join(s.shader + (" exact" if s.exact else f" approximate, error {s.error:.3g}")
                         for s in seed_presets(f))

    lines = []
    for fmt in parse_formats(formats):
        text = {"mitsuba": closure, "mtlx": closure, "osl": lambda: "fitter_rho() exact; closure " + closure(),
                "vex": lambda: "the fitted shader exact; the classic shaders: " + seed(),
                "rsl": lambda: "the fitted shader exact; the classic shaders: " + seed(),
                "json": lambda: "the fitted parameters exact; the classic-shader mappings: " + seed(),
                "merl": lambda: "exact (the fitted model tabulated)"}.get(fmt, functools.partial(fidelity_line, f, fmt))()
        lines.append(f"{fmt}: {text}")
    return lines


__all__ = ["PRESETS", "Fitted", "export", "fidelity", "identifier", "parse_formats", "require"]
