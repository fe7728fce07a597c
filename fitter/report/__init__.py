"""Reports: see the fit.  ``build_report(result, measurement, out_dir, name)`` writes

* ``NAME.polar.png``: in-plane slices at 15-75 degrees incidence, data points and fit lines, linear
  and log scale;
* ``NAME.halfdiff.png`` (gridded data): theta_h x theta_d maps of data, fit and log ratio;
* ``NAME.residuals.png`` (with data): log10(fit/data) against theta_h and theta_d, and the
  directional albedo of data and fit against incidence;
* ``NAME.sphere.png`` (data | fit, tone-mapped sRGB) and ``NAME.sphere-data.exr``,
  ``NAME.sphere-fit.exr`` (linear radiance, same camera and lights);
* ``NAME.corner.png`` when the fit has a posterior whose chain file is readable;
* ``NAME.report.html``: one self-contained page (images embedded) with the parameter table,
  metrics, conventions, warnings and links to the presets.

``batch_index(rows, path)`` writes a batch's index page, ``sweep_figure`` a sweep's overlay.
Geometry and units: :mod:`.figures`.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..fit.result import FitResult
from ..measurement import Measurement
from ..runtime.atomic import write_text
from ..runtime.naming import confined, safe_name
from ..runtime.x64 import x64
from . import figures
from .html import index_page, write_fit_page
from .lookup import DataLookup


@dataclass
class Report:
    html: Path
    images: dict = field(default_factory=dict)  # caption -> png
    exr: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    renders: list = field(default_factory=list)  # one line per Mitsuba preset rendered against the fit

    @property
    def thumbnail(self) -> Path | None:
        return next((p for cap, p in self.images.items() if cap.startswith("lit sphere")), None)


CAPTIONS = {"polar": "in-plane polar plots, linear (top) and log (bottom)",
            "halfdiff": "theta_h x theta_d: data | fit | log ratio",
            "residuals": "residuals: log10(fit / data) against theta_h and theta_d (0 = perfect), directional "
                         "albedo of data (points) and fit (lines) against incidence"}
SPHERE_CAPTION = "lit sphere: data (left) | fit (right), one directional light, shared exposure, sRGB-encoded"


def model_function(result: FitResult):
    """``fn(wi, wo) -> (N, C)`` evaluating the fitted model."""

    f = result.fitted()
    values = {k: np.asarray(v) for k, v in f.values.items()}

    def fn(wi, wo):
        out = np.asarray(f.model(values, np.asarray(wi, float), np.asarray(wo, float)))
        return np.broadcast_to(out, (len(wi), len(result.channels))) if out.shape[1] == 1 else out

    return fn


def matching_data(result: FitResult, measurement: Measurement) -> Measurement:
    """The measurement in the fit's channels (spectral data are reduced as the fit recorded)."""
    from ..spectral import is_spectral, reduce_measurement

    if is_spectral(measurement) and tuple(result.channels) != tuple(measurement.channels):
        c = (result.extra or {}).get("colour")
        if c is None:
            raise ValueError("spectral data for an RGB fit without recorded colour settings")
        from ..colour import ColourSettings

        measurement = reduce_measurement(measurement, ColourSettings(c["space"], c["illuminant"], c["observer"],
                                                                     c["adaptation"]))
    return measurement


def _corner(result, out_dir, stem, notes):
    post = (result.extra or {}).get("posterior")
    if not post:
        return None
    chain = post["diagnostics"].get("chain")
    if not chain or not Path(chain).exists():
        notes.append("the fit has a posterior, but its chain file is not here: no corner plot")
        return None
    from types import SimpleNamespace

    from ..uncertainty.plots import corner_plot
    from ..uncertainty.posterior import load_chain

    d = post["diagnostics"]
    saved = load_chain(chain).chain
    samples = saved[int(d["discard"])::max(int(d["thin"]), 1)].reshape(-1, saved.shape[-1])
    names = post["correlation"]["names"]
    optimum = []
    for lab in names:
        base, _, ch = lab.partition("[")
        p = result.parameters.get(base)
        if p is None:
            optimum.append(post["noise_scale_log_sigma"]["median"])
            continue
        v = np.atleast_1d(np.asarray(p.value, float))
        optimum.append(float(v[result.channels.index(ch[:-1])] if ch and len(v) > 1 else v[0]))
    return corner_plot(SimpleNamespace(samples=samples, names=names, optimum=np.asarray(optimum)),
                       confined(out_dir, stem + ".corner.png"))


def _with_data(result: FitResult, measurement: Measurement | None):
    """``(model function, the measurement in the fit's channels, its lookup)``; None for no data."""
    if measurement is None:
        return model_function(result), None, None
    measurement = matching_data(result, measurement)
    return model_function(result), measurement, DataLookup(measurement)


def _plots(fn, lookup, measurement, channels, path, title) -> dict:
    """The plots the report and :func:`plot` share, ``{key: path(key) or figure}``: polar,
    halfdiff (gridded data), residuals (any data)."""
    out = {"polar": figures.polar_plot(fn, lookup, channels, path("polar"), title=title)}
    if measurement is not None and measurement.meta.grid is not None:
        out["halfdiff"] = figures.halfdiff_map(fn, lookup, path("halfdiff"), title=title)
    if measurement is not None:
        out["residuals"] = figures.residual_views(fn, lookup, measurement, channels, path("residuals"), title=title)
    return out


@x64
def figures_of(result: FitResult, measurement: Measurement | None = None, title: str = "") -> dict:
    """The report's plots as matplotlib figures (for a notebook): the in-plane polar plots, and for
    gridded data the theta_h x theta_d map of data, fit and their ratio, and with data the residual
    views (against theta_h and theta_d, directional albedo against incidence)."""
    fn, measurement, lookup = _with_data(result, measurement)
    return _plots(fn, lookup, measurement, result.channels, lambda key: None, title)


def plot(result: FitResult, measurement: Measurement | None = None) -> dict:
    """``fitter.plot(result, measurement)``: the report's figures for a notebook (see
    :func:`figures_of`), titled with the model: ``"polar"``, and with data ``"residuals"`` and, for
    gridded data, ``"halfdiff"``."""
    return figures_of(result, measurement, result.model)


def build_report(result: FitResult, measurement: Measurement | None, out_dir, name: str,
                 presets=(), size: int = 256, lights="key") -> Report:
    """Write every picture and the HTML page for one fit (see the module doc)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = safe_name(name)
    fn, measurement, lookup = _with_data(result, measurement)
    notes = [] if measurement is not None else ["no measurement given: the pictures show the fit only"]
    plots = _plots(fn, lookup, measurement, result.channels, lambda key: confined(out_dir, f"{stem}.{key}.png"), name)
    images = {CAPTIONS[key]: png for key, png in plots.items()}
    fit_img = figures.lit_sphere(fn, size, lights)
    spheres = [fit_img]
    exr = [figures.write_sphere_exr(confined(out_dir, stem + ".sphere-fit.exr"), fit_img, lights, "fitted model")]
    if lookup is not None:
        data_img = figures.lit_sphere(lookup, size, lights)
        spheres.insert(0, data_img)
        exr.insert(0, figures.write_sphere_exr(confined(out_dir, stem + ".sphere-data.exr"), data_img, lights,
                                               "measured data (MERL bin lookup or nearest sample)"))
        if data_img.missing:
            share = data_img.missing / max(int(data_img.inside.sum()), 1)
            notes.append(f"lit sphere: {share:.0%} of the data sphere ({data_img.missing} pixels) has no measured "
                         "value nearby and is shown black: the measurement does not cover those directions")
    png, _ = figures.sphere_pngs(spheres, confined(out_dir, stem + ".sphere.png"))
    images[SPHERE_CAPTION if lookup is not None else "lit sphere: fit, one directional light, sRGB-encoded"] = png
    from .renders import compare

    png, renders = compare(result, presets, confined(out_dir, stem + ".renders.png"))
    if png is not None:
        images["Mitsuba 3 renders: the fitted model | " + " | ".join(c.preset for c in renders)] = png
    corner = _corner(result, out_dir, stem, notes)
    if corner is not None:
        images["posterior corner plot (red: optimum)"] = corner
    page = confined(out_dir, stem + ".report.html")
    lines = [c.line() for c in renders]
    if lines:
        result = replace(result, extra={**(result.extra or {}), "preset_renders": lines})
    write_fit_page(page, result, images, list(presets), out_dir, name, notes)
    return Report(page, images, exr, notes, lines)


@x64
def sweep_figure(fits: list, measurement: Measurement | None, path, title: str = "") -> Any:
    """One input's sweep in one picture (``NAME.sweep.png``): ``fits`` is ``[(label, FitResult)]``
    best first; every model's in-plane curve over the data (:func:`figures.sweep_overlay`)."""
    lookup = DataLookup(matching_data(fits[0][1], measurement)) if measurement is not None else None
    return figures.sweep_overlay([(label, model_function(r)) for label, r in fits], lookup, path, title=title)


def batch_index(rows: list[dict], path, title: str = "fitter batch", sweeps: dict | None = None) -> Path:
    """The batch's index page; ``sweeps``: ``{input file name: sweep png}`` shown below the table."""
    return write_text(path, index_page(rows, title, sweeps or {}))


__all__ = ["Report", "batch_index", "build_report", "figures_of", "model_function", "plot", "sweep_figure"]
