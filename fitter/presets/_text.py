"""What every preset shares: names made safe, the conventions header, the fitted values."""
from __future__ import annotations

import numpy as np

from .._version import __version__
from ..fit.result import Fitted as Fitted  # re-exported: every preset writer takes one
from ..runtime.naming import identifier as identifier  # re-exported: the presets name files by it


def comment_safe(text: str, max_len: int = 300) -> str:
    """A one-line string that is inert inside a comment of every language fitter writes.

    Printable ASCII only (anything else, newlines included, becomes ``?``); no ``*/`` (C-style
    comments); no ``--`` anywhere (XML forbids it inside comments, whatever follows) and no ``-`` at
    either end (``--->`` would close an XML comment early).  The result is at most ``max_len`` long
    and these rules hold after the cut too."""
    s = "".join(ch if 32 <= ord(ch) < 127 else "?" for ch in str(text))[:max_len]
    s = s.replace("*/", "* /")
    while "--" in s:
        s = s.replace("--", "- -")
    if s.startswith("-"):
        s = "_" + s[1:]
    if s.endswith("-"):
        s = s[:-1] + "_"
    return s


def fmt(v, digits=9) -> str:
    """A number as a preset writes it: 9 significant digits, and magnitudes below 1e-12 (an
    extinction of 2.6e-210 left by a dielectric fit) written as 0, which is what they mean."""
    x = float(v)
    return "0" if abs(x) < 1e-12 else f"{x:.{digits}g}"


def _colour_text(c: dict) -> str:
    return (f"{c['space_description']}, illuminant {c['illuminant']}, CIE {c['observer']} degree observer, "
            f"{c['adaptation']} adaptation")


def header_lines(f: Fitted, target: str, mapping_note: str = "", error: float | None = None) -> list[str]:
    """The statements docs/conventions.md requires in every preset, one per line (comment-safe)."""
    r = f.result
    c = r.conventions or {}
    out = [
        f"fitter {__version__} preset for {target}: material '{f.name}'",
        f"source measurement: {r.data.get('path')} ({r.data.get('format')}, {r.data.get('samples')} samples, "
        f"sha256 {str(r.data.get('sha256'))[:16]})",
        f"fitted model: {r.model}",
        f"formula: {r.formula}",
        "quantity: rho(wi, wo) is the BRDF in 1/sr (not BRDF x cos); shaders here output "
        "Cl * pi * rho * max(N.L, 0)",
        "light units: multiples of pi, as the seed's shaders (white Lambert under a unit light shades to 1): "
        "Kd*Cdiff = pi*rho_d = kd",
        f"colour space: {r.colour_space or 'n/a'}, linear (not gamma-encoded)" +
        (f"; reduced from spectra ({r.extra['spectral']['method']}): {_colour_text(r.extra['colour'])}"
         if "colour" in (r.extra or {}) else ""),
        f"roughness: {c.get('roughness', 'alpha is the microfacet width itself')}",
        f"loss: {r.loss} ({r.loss_definition}); metrics (RMS residuals; relative is ruled by the darkest "
        "samples) " + ", ".join(f"{k} {v:.4g}" for k, v in r.metrics.items()),
    ]
    typical = r.typical_error_text()
    if typical is not None:
        out.append(f"typical error of the fit: {typical}")
    for name, p in r.parameters.items():
        val = np.atleast_1d(np.asarray(p.value, float))
        err = None if p.stderr is None else np.atleast_1d(np.asarray(p.stderr, float))
        txt = " ".join(fmt(x, 6) for x in val)
        if err is not None:
            txt += " +/- " + " ".join(fmt(x, 3) for x in err)
        elif not p.vary:
            txt += " (fixed)"
        out.append(f"parameter {name} = {txt}")
    if mapping_note:
        out.append(f"mapping: {mapping_note}")
    if error is not None:
        out.append(f"approximation error: relative RMS of pi*rho*cos(theta_i) over the hemisphere = {error:.4g}")
    return [comment_safe(x, 2000) for x in out]
