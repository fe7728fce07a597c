"""The one fit workflow, ``run(path, settings, out_dir)``: load, fit, the fit JSON, posterior,
presets, report, and the fit JSON again with what those stages add.  The fit is written before
anything else, so a disk that fills during the exports loses no fit; a batch task counts as done
only when its manifest record says so and its files validate (:mod:`fitter.batch.runner`).  ``brdf-fit fit`` and every
batch task call it; :mod:`fitter.settings` says what each setting means.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import FitterError
from .runtime.timing import current, stage
from .settings import FitSettings

if TYPE_CHECKING:
    from .fit.result import FitResult


@dataclass
class Outcome:
    """What one run produced."""

    result: FitResult
    measurement: Any  # the data the result describes (reduced to RGB for a reduce-first fit)
    fit_path: Path | None = None
    presets: list = field(default_factory=list)
    report: Any = None  # fitter.report.Report or None
    images: list = field(default_factory=list)  # other pictures (the corner plot)

    @property
    def files(self) -> list:
        """Every file written, the fit JSON first."""
        out = [self.fit_path] if self.fit_path else []
        out += list(self.images) + list(self.presets)
        if self.report is not None:
            out.append(self.report.html)
        return out


def load_input(path, s: FitSettings):
    """The measurement at ``path``, read as ``s`` says; first, a preset ``s`` asks for that cannot be
    written here (a missing optional module) fails in one line, before any work is done."""
    from .io import load

    if s.exports:
        from .presets import require

        require(s.exports)
    with stage("load") as st:
        m = load(path, s.format, dict(s.options))
        st["detail"] = f"{m.n_valid:,} valid samples, {m.n_channels} channels"
    return m


PLOTTING = ("matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.collections", "matplotlib.ticker",
            "PIL.Image", "PIL.PngImagePlugin")


def later_modules(s: FitSettings) -> list[str]:
    """The modules the stages after the fit will import, as ``s`` says (:mod:`fitter.runtime.prewarm`)."""
    names = []
    if s.uncertainty == "mcmc":
        names += ["emcee", "fitter.uncertainty", *PLOTTING]
    if s.exports:
        names += ["fitter.presets"]
        if "mtlx" in s.exports:
            names += ["MaterialX"]
    if s.report:
        names += [*PLOTTING, "OpenEXR", "fitter.report", "fitter.report.renders"]
        if {"mitsuba", "mitsuba-principled"} & set(s.exports):  # the report renders the Mitsuba presets
            names += ["mitsuba"]
    return list(dict.fromkeys(names))


def fit_measurement(m, s: FitSettings, command: str | None = None, model: str | None = None,
                    source_sha256: str | None = None):
    """``(result, the data it describes)`` for one model (``s.model`` unless ``model`` is given);
    spectral measurements are fitted as ``s.spectral`` says.  The modules the later stages need
    are imported on a thread meanwhile (:mod:`fitter.runtime.prewarm`)."""
    from .fit import fit
    from .runtime import prewarm
    from .spectral import fit_spectral_with_data, is_spectral

    prewarm.start(later_modules(s))

    kwargs: dict[str, Any] = dict(model=model or s.model, loss=s.loss, solver=s.solver, noise=s.noise, fix=dict(s.fix) or None,
                  init=dict(s.init) or None, untie=tuple(s.untie), robust=s.robust, f_scale=s.f_scale,
                  starts=s.starts, command=command)
    if is_spectral(m):
        return fit_spectral_with_data(m, s.spectral.method, s.spectral.colour(), **kwargs)
    return fit(m, source_sha256=source_sha256, **kwargs), m


def without_errors(result):
    """The result with its standard errors and correlations removed (``uncertainty: none``)."""
    return dataclasses.replace(result, correlation={"names": [], "matrix": []},
                               parameters={n: dataclasses.replace(p, stderr=None, stderr_model=None,
                                                                  stderr_robust=None)
                                           for n, p in result.parameters.items()})


def check_posterior_data(result, m) -> None:
    """A posterior needs the data the parameters were fitted to: not so after a per-band fit."""
    if tuple(m.channels) != tuple(result.channels):
        raise FitterError("uncertainty mcmc needs the data the parameters were fitted to; a per-band "
                          "spectral fit's RGB parameters are reduced, not fitted: use spectral method "
                          "reduce-first for a posterior")


def posterior(result, m, out_dir, stem: str, s: FitSettings, progress: bool = False):
    """``(result with the posterior attached, corner plot path)``; the chain is saved beside."""
    from .runtime.naming import confined
    from .uncertainty import attach, sample_posterior
    from .uncertainty.plots import corner_plot

    check_posterior_data(result, m)
    post = sample_posterior(m, result, walkers=s.mcmc.walkers, steps=s.mcmc.steps, seed=s.mcmc.seed,
                            chain_path=confined(out_dir, stem + ".chain.npz"), progress=progress)
    result = attach(result, post)
    try:
        png = corner_plot(post, confined(out_dir, stem + ".corner.png"))
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as e:  # a degenerate chain: no picture, the numbers stand
        why = f"corner plot not drawn: {str(e).splitlines()[0] if str(e) else type(e).__name__}"
        return dataclasses.replace(result, warnings=(*result.warnings, why)), None
    return result, png


def finish(result, m, s: FitSettings, out_dir, name: str, progress: bool = False,
           fit_path=None) -> Outcome:
    """The fit JSON, posterior, presets and report for a fitted ``result``: the fit JSON is written
    first (a posterior that cannot be sampled, or a full disk in the exports, keeps the fit), again
    with the posterior, and last with what the exports and the report add."""
    from .runtime import prewarm
    from .runtime.atomic import write_text
    from .runtime.naming import confined, safe_name

    prewarm.wait()  # the modules the stages below import, when a thread is still importing them
    out_dir = Path(out_dir)
    stem = safe_name(name)
    images = []
    target = Path(fit_path) if fit_path else confined(out_dir, stem + ".fit.json")
    if s.uncertainty == "none":
        result = without_errors(result)
    write_text(target, result.dumps())  # the fit first: whatever fails below, it stays
    if s.uncertainty == "mcmc":
        with stage("posterior"):
            result, png = posterior(result, m, out_dir, stem, s, progress)
        if png is not None:
            images.append(png)
        write_text(target, result.dumps())
    presets = []
    if s.exports:
        from .presets import export, fidelity

        with stage("export") as st:
            presets = export(result, s.exports, out_dir, name)
            st["detail"] = ", ".join(s.exports)
            # how faithful each preset is: in the fit JSON, the report and on the terminal
            lines = fidelity(result, s.exports, name)
            result = dataclasses.replace(result, extra={**(result.extra or {}), "preset_fidelity": lines})
    report = None
    if s.report:
        from .report import build_report

        with stage("report"):
            report = build_report(result, m, out_dir, stem, presets=presets)
        if report.renders:  # the Mitsuba presets rendered against the fit: in the JSON and on the terminal
            result = dataclasses.replace(result, extra={**(result.extra or {}), "preset_renders": report.renders})
    t = current()
    if t is not None:
        result = dataclasses.replace(result, timings=t.to_json())
    write_text(target, result.dumps())  # with the presets' fidelity, the renders and the timings
    return Outcome(result, m, target, presets, report, images)


def run(path, s: FitSettings, out_dir, name: str | None = None, command: str | None = None,
        progress: bool = False, fit_path=None) -> Outcome:
    """Load ``path``, fit it as ``s`` says and write everything into ``out_dir``."""
    from .runtime.atomic import file_sha256
    from .runtime.naming import stem_of

    m = load_input(path, s)
    result, data = fit_measurement(m, s, command, source_sha256=file_sha256(path))
    return finish(result, data, s, out_dir, name or stem_of(path), progress, fit_path)
