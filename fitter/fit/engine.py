"""The one fitting entry point, :func:`fit`."""
from __future__ import annotations

import dataclasses
import datetime
import math
import sys
import threading
from typing import Any

import jax
import numpy as np

from .._version import __version__
from ..errors import FitterError
from ..measurement import Measurement
from ..models.albedo import plausibility
from ..models.model import Model, parse_model
from ..runtime import prewarm
from ..runtime.timing import stage
from ..runtime.x64 import x64
from . import basins as basins_mod
from . import noise as noise_model
from . import transforms
from .adequacy import assess, conditional_on_a_bound, identifiability, measure, other_basin
from .defaults import DEFAULT_LOSS, DEFAULT_MODEL, DEFAULT_NOISE, DEFAULT_SOLVER
from .init import initial_guess
from .layout import make_layout
from .lm import RESULTS, outcome_at
from .losses import LOSSES, Loss, metrics
from .problem import build_problem, eval_padded, padded_features
from .profile import Limits, at_fraction, beside_a_bound, inward, needs_profile, profile, reaching
from .result import FitResult, ParameterResult
from .solvers import (
    SOLVERS,
    STARTS,
    SolverOptions,
    channel_costs_jit,
    compile_ahead,
    compiled_call,
    cost_jit,
    lm_output,
    lm_solve,
    lm_solves,
    sandwich_jit,
    starts_args,
    starts_program,
)


def conventions(model: Model, colour_space) -> dict:
    return {
        "frame": "local shading frame, z-up (normal +z); wi towards the light, wo towards the viewer",
        "quantity": "rho(wi, wo), the BRDF in 1/sr (data stored as BRDF x cos were divided on load)",
        "radiance": "Lo = rho * E * cos(theta_i) for a directional light of radiance-equivalent intensity E",
        "light_units": "physical (no factor of pi); the seed's shaders use units of pi: "
                       "Kd*Cdiff = pi*rho_d = kd, Kph*Cph*g = pi*rho_spec*cos(theta_i)",
        "colour_space": colour_space or "n/a (spectral or single channel)",
        "colour_encoding": "linear (never gamma-encoded)",
        "reciprocal": model.reciprocal,
        **_term_conventions(model),
    }


def _term_conventions(model: Model) -> dict:
    """Statements that hold for this model's own terms only (no GGX shadowing in a Phong fit):
    each lobe's own (:attr:`Lobe.conventions`) and each Fresnel term's."""
    out: dict[str, str] = {}
    for t in sorted(model.terms, key=lambda t: t.lobe.name):
        for key, text in t.lobe.conventions.items():
            if text not in out.get(key, ""):
                out[key] = f"{out[key]}; {text}" if key in out else text
    fres = {t.fresnel.name: t.fresnel.convention for t in model.terms if t.fresnel is not None}
    if fres:
        out["fresnel"] = "; ".join(fres[name] for name in sorted(fres))
    return out


def _parse_fix(model: Model, fix: dict | None) -> dict:
    out = {}
    for name, v in (fix or {}).items():
        model.param(name)
        out[name] = v
    return out


def _map_cov(cov_u, u, lo, hi, log):
    D = transforms.dphysical_du_host(u, lo, hi, log)
    return cov_u * np.outer(D, D)


def _inverse(A):
    try:
        inv = np.linalg.inv(A)
        if not np.all(np.isfinite(inv)) or np.any(np.diag(inv) < 0):
            raise np.linalg.LinAlgError
        return inv
    except np.linalg.LinAlgError:
        return np.linalg.pinv(A)


@dataclasses.dataclass(frozen=True)
class Covariances:
    """The free elements' covariances: model-based and sandwich in physical units, the
    model-based one also in the unbounded coordinates the solver works in (``model_u``), the
    cost and the residuals' scale ``s2 = 2 cost / dof``."""

    model: np.ndarray
    sandwich: np.ndarray
    model_u: np.ndarray
    cost: float
    s2: float


def covariances(problem, u, n_resid, free=None) -> Covariances:
    """The covariances of the free elements (:class:`Covariances`).

    Model-based (Laplace / Gauss-Newton): ``s^2 A^-1``, ``A = J^T J``, ``s^2 = chisqr / nfree``
    (lmfit's scaling).  Sandwich (robust, HC1): ``A^-1 B A^-1 n / (n - p)`` with
    ``B = sum_i r_i^2 J_i J_i^T``; it holds for independent residuals of any variance, so when the
    two disagree the assumed noise model does not describe the residuals.  Elements pinned at a
    bound (``free`` False) are held fixed (rows and columns of zeros)."""
    cost, A, B = (np.asarray(x) for x in sandwich_jit(problem, np.asarray(u, float)))
    P = A.shape[0]
    keep = np.ones(P, bool) if free is None else np.asarray(free, bool)
    lay = problem.layout
    dof = max(n_resid - int(keep.sum()), 1)
    A_inv = _inverse(A[np.ix_(keep, keep)])
    s2 = 2.0 * float(cost) / dof
    meat = B[np.ix_(keep, keep)] * (n_resid / dof)
    out = []
    for cov_k in (A_inv * s2, A_inv @ meat @ A_inv):
        full = np.zeros((P, P))
        full[np.ix_(keep, keep)] = _map_cov(cov_k, u[keep], lay.lo[keep], lay.hi[keep], lay.log[keep])
        out.append(full)
    model_u = np.zeros((P, P))
    model_u[np.ix_(keep, keep)] = A_inv * s2
    return Covariances(out[0], out[1], model_u, float(cost), s2)


def statistics(problem, cost: float, n_resid: int, nvarys: int, sigma, noise_params: int) -> dict:
    """lmfit's goodness-of-fit numbers and the information criteria.

    ``chisqr`` is the sum of the squared (weighted) residuals; with a noise model or sigma
    columns it is a chi-square.  ``aic``/``bic`` come from the Gaussian log-likelihood profiled
    over one global scale, ``-2 ln L = n ln(2 pi chisqr / n) + n + sum ln sigma_i^2`` (``sigma_i``
    the noise model's, 1 without one), with ``k = nvarys + noise parameters``: comparable across
    models fitted to one file with one loss, whatever each model's own noise estimate."""
    chisqr = 2.0 * cost * problem.sum_scale
    nfree = n_resid - nvarys
    k = nvarys + noise_params
    log_sigma = 0.0 if sigma is None else float(np.sum(np.log(np.maximum(np.asarray(sigma) ** 2, 1e-300))))
    neg2ll = (n_resid * math.log(2 * math.pi * max(chisqr, 1e-300) / n_resid) + n_resid + log_sigma
              if n_resid > 0 else float("nan"))
    return {"ndata": n_resid, "nvarys": nvarys, "nfree": nfree, "chisqr": chisqr,
            "redchi": chisqr / nfree if nfree > 0 else float("nan"), "neg2_log_likelihood": neg2ll,
            "aic": neg2ll + 2 * k, "bic": neg2ll + k * math.log(max(n_resid, 1)), "k": k}


ONE_SIDED_95 = 1.6448536269514722 ** 2  # delta chi-square of a one-sided 95% limit


def bound_checks(problem, layout, u, cost: float, nfree: int) -> dict[int, dict]:
    """For each element of ``u`` at a bound: whether the data favour the bound (the cost rises
    as the element moves inward by 1e-3 of its range: a constrained optimum, an answer) and, if
    so, the one-sided 95% limit inward: where the cost has risen by ``1.645^2 / 2`` times the
    reduced chi-square, with the other parameters held at their values (a conditional limit,
    narrower than a profile's, which :func:`_profile_bound_limits` puts in its place on a file
    small enough to profile; found to 1% of that rise by :func:`_crossing_search`).  An element
    the cost falls away from is a trap.  Elements of different channels (a conductor's three kd)
    move their own channels' costs only, so one pass over the data evaluates them all together
    (:func:`_rises`)."""
    u = np.asarray(u, float)
    at = [int(j) for j in np.flatnonzero(transforms.at_bound(u))]
    if not at:
        return {}
    scale = 2.0 * cost / max(nfree, 1)  # the reduced chi-square: 1 where the weights are the noise
    target = 0.5 * ONE_SIDED_95 * scale
    rises = _rises(problem, layout, u)
    first = rises({j: 1e-3 for j in at})
    out: dict[int, dict] = {}
    for j in at:
        edge = layout.lo[j] if u[j] < 0 else layout.hi[j]
        out[j] = {"bound": float(edge), "favoured": bool(first[j] >= -1e-12 * max(abs(cost), 1.0))}
    favoured = [j for j in at if out[j]["favoured"]]
    whole = rises({j: 1.0 for j in favoured}) if favoured else {}
    searches = {}
    for j in favoured:
        if whole[j] < target:
            out[j]["limit"] = _inward(layout, u, j, 1.0)
        else:
            searches[j] = _crossing_search(target, 1e-3, first[j], whole[j])
    asked = {j: next(g) for j, g in searches.items()}
    while asked:
        got = rises(asked)
        for j in list(asked):
            try:
                asked[j] = searches[j].send(got[j])
            except StopIteration as done:
                out[j]["limit"] = _inward(layout, u, j, done.value)
                del asked[j]
    return out


def profile_options(cv: Covariances) -> SolverOptions:
    """The options of a profile's held solves at an optimum whose cost and scale ``cv`` states:
    :data:`PROFILE_OPTIONS`, their ftol measured against the rise above the optimum's cost plus
    :data:`PROFILE_FLOOR` ``s^2`` (an option array: no new compile)."""
    return dataclasses.replace(PROFILE_OPTIONS, floor=cv.cost - PROFILE_FLOOR * cv.s2)


def _held_solves(problem, cv: Covariances):
    """A profile's ``solve(requests)``: fitter's LM at :func:`profile_options` from each
    ``(start, keep)``, four to a compiled call on a small problem."""
    o = profile_options(cv)
    return lambda requests: lm_solves(problem, requests, o)


def _profile_bound_limits(problem, layout, u, cv: Covariances, checked: dict, partners: dict) -> dict:
    """``checked`` with each favoured bound's one-sided 95% limit the profile likelihood's: the
    others free (:func:`fitter.fit.profile.inward`) instead of held.  Held, a channel's k at its
    bound 20 beside an eta on a ridge had "at least 19.5" where the profile's limit is 5.6 and the
    truth 6.3."""
    favoured = [j for j, c in checked.items() if c["favoured"]]
    if not favoured:
        return checked
    ts = inward(_held_solves(problem, cv), np.asarray(u, float), cv.cost, cv.s2, favoured, math.sqrt(ONE_SIDED_95),
                partners)
    return {**checked, **{j: {**checked[j], "limit": _inward(layout, u, j, t), "profile": True} for j, t in ts.items()}}


def _inward(layout, u, j: int, t: float) -> float:
    """The physical value of element ``j`` moved ``t`` of its range (of its logarithm's, on a log
    scale) inward from the bound it sits at."""
    lo, hi, log = float(layout.lo[j]), float(layout.hi[j]), bool(layout.log[j])
    edge, other = (lo, hi) if u[j] < 0 else (hi, lo)
    a, b = (np.log(edge), np.log(other)) if log else (edge, other)
    x = a + t * (b - a)
    return float(np.exp(x)) if log else float(x)


def _rises(problem, layout, u):
    """``rises({j: t})``: for each element ``j``, the cost's rise when it alone moves ``t`` of its
    range inward from its bound, as ``{j: rise}``.  Elements of distinct channels share a pass
    (each read from its channel's cost); an element every channel reads has a pass of its own."""
    channel = np.full(u.size, -1)
    for c, row in enumerate(np.asarray(layout.local_index)):
        for j in np.unique(row):
            channel[j] = c if channel[j] == -1 else -2  # -2: read by several channels
    base = channel_costs_jit(problem, u)

    def rises(asked: dict[int, float]) -> dict[int, float]:
        batches: list[dict[int, float]] = []
        for j, t in asked.items():
            shares = [b for b in batches if channel[j] >= 0 and all(0 <= channel[i] != channel[j] for i in b)]
            if not shares:
                batches.append({})
                shares = batches[-1:]
            shares[0][j] = t
        out = {}
        for b in batches:
            w = u.copy()
            for j, t in b.items():
                w[j] = at_fraction(u, j, t)
            costs = channel_costs_jit(problem, w)
            for j in b:
                out[j] = float(costs[channel[j]] - base[channel[j]]) if channel[j] >= 0 else float(costs.sum() - base.sum())
        return out

    return rises


def _crossing_search(target: float, t1: float, f1: float, f_one: float, rel: float = 0.01, tries: int = 10):
    """A generator: it yields each ``t`` to evaluate, is sent ``f(t)``, and returns ``t`` in (0, 1]
    where ``f(t) = target`` to ``rel`` of it, for ``f(0) = 0``, ``f(t1) = f1`` and ``f(1) = f_one >=
    target``.  The first guess is the quadratic through those three points, exact where the
    residuals are linear in the parameter (an albedo, a lobe's weight); then secants of log f
    against log t (a rise grows as a power of t near the bound, so they converge in a step or
    two), kept inside the bracket, with the chord from the origin while the bracket has no lower
    end.  Where ``tries`` evaluations do not settle it, the bracket's outer end (a limit at least
    as wide as the true one)."""
    lo, f_lo, hi, f_hi = (t1, f1, 1.0, f_one) if f1 < target else (0.0, 0.0, t1, f1)
    c = (f1 - f_one * t1) / (t1 * t1 - t1)  # f = b t + c t^2 through the three points
    b = f_one - c
    roots = np.roots([c, b, -target]) if c != 0 else np.array([target / b]) if b != 0 else np.array([])
    inside = [float(r.real) for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and lo < r.real < hi]
    t = inside[0] if inside else hi * target / f_hi
    for _ in range(tries):
        ft = yield t
        if abs(ft - target) <= rel * target:
            return t
        if ft < target:
            lo, f_lo = t, ft
        else:
            hi, f_hi = t, ft
        if lo > 0 and f_lo > 0:  # the power law through the bracket's ends
            t = float(np.exp(np.log(lo) + np.log(target / f_lo) * np.log(hi / lo) / np.log(f_hi / f_lo)))
        else:  # the chord from the origin: below the crossing where f is convex, so a lower end
            t = hi * target / f_hi
        if not lo < t < hi:
            t = np.sqrt(lo * hi) if lo > 0 else 0.5 * hi
    return hi


@dataclasses.dataclass(frozen=True)
class Solved:
    """What the solves left for the result: the data as last weighted, their problem, the solver's
    output and the noise estimate (None unweighted); ``basin``: the runner-up of other starts and
    the winner's margin, where there were some."""

    data: Measurement
    problem: Any
    out: Any
    noise_est: Any = None
    basin: tuple | None = None


def _finish(run: _Run, solved: Solved, init_values: dict, command, source=None, data_sha256=None,
            polished: bool = False) -> FitResult:
    """The result of a solve: standard errors, identifiability, bounds, metrics, the verdict.

    Where a profile point reaches a lower cost than the solve's (it stopped short of the
    optimum), the solve goes on from that point once (past its iteration limit as the fit's own
    solves do: :func:`gone_on`) and the result is made from there; that first profile stops at
    the point, since the rest of its limits would be the wrong point's.  A second such point is a
    warning."""
    measurement, problem, out, noise_est, basin = solved.data, solved.problem, solved.out, solved.noise_est, solved.basin
    model, loss, layout, robust, noise_form, exact = run.model, run.loss, run.layout, run.robust, run.form, run.exact
    u = np.asarray(out.u)
    v = measurement.valid()
    n_resid = problem.n_residuals
    bounds = transforms.at_bound(u)
    # an element at a bound is reported as the bound itself (a pinned kd's 4e-18 is the map's, not the data's)
    p_flat = np.where(bounds < 0, layout.lo, np.where(bounds > 0, layout.hi, layout.physical(u)))
    free = bounds == 0
    values = layout.unpack(u)  # every parameter in physical units (NumPy)
    rho_m = eval_padded(model, values, problem.feats, v.n_samples)
    # the verdict's passes over the samples (NumPy, which releases the lock) on a thread, beside the
    # standard errors' and the metrics' (XLA's threads), instead of waiting in line after them;
    # samples are compared where the datum stands clear of the noise floor, an estimate's additive
    # part (with the whole sigma, a large proportional part selected the samples the fit misses)
    floor = noise_est.a if noise_est is not None else None
    measured = _in_background(lambda: measure(v, rho_m, problem.feats, floor))
    weighted = noise_form != "none"
    errors = _errors(problem, layout, model, u, free, weighted, p_flat, basin, exact, profiles=True,
                     stop_lower=not polished)
    if errors.lower is not None and not polished:
        def go(x):
            return lm_solve(problem, x, run.options)

        on = gone_on_from(go, out, errors.lower[1])
        return _finish(run, dataclasses.replace(solved, out=on), init_values, command, source, data_sha256, True)
    warnings = list(errors.warnings)
    if errors.lower is not None:
        warnings.append(f"profiling the likelihood found a cost below the fit's (by {errors.lower[0]:.3g} in "
                        "-2 log L) after the solve had gone on from an earlier such point: the values and their "
                        "error bars are not the optimum's")
    params, constrained, bound_warnings = _parameters(model, layout, p_flat, bounds, errors, init_values)
    warnings += bound_warnings
    if not out.converged:
        warnings.append(f"solver did not converge: {out.message}")
    sa = v.solid_angle if v.solid_angle is not None else np.ones(v.n_samples)
    met = metrics(rho_m, v.values, v.wi[:, 2], sa, np.ones(v.n_samples, bool))
    pl = plausibility(model, values)
    if not pl.plausible:
        why = [w for w, ok in (("negative values", pl.non_negative), ("not reciprocal", pl.reciprocal),
                               (f"directional albedo up to {pl.max_albedo:.3f} > 1", pl.energy_conserving))
               if not ok]
        warnings.append("fitted model is not physically plausible: " + "; ".join(why))
    n_noise = noise_est.n_params if noise_est is not None else 0
    stats = statistics(problem, errors.cost, n_resid, int(free.sum()), v.sigma if weighted else None, n_noise)
    trapped = any(not c["favoured"] for c in errors.checked.values())
    verdict = assess(v, rho_m, model, noise_form, noise_est, stats, met, out.converged,
                     trapped, not errors.ident.determined.all(), measured=measured(),
                     profiled=bool(np.isfinite(errors.err[~errors.ident.determined]).any()))
    if verdict["grade"] != "good":
        warnings.append(verdict["summary"])
    data = {"path": v.meta.source, "format": v.meta.format, "samples": v.n_samples,
            "sha256": data_sha256() if data_sha256 is not None else measurement.sha256()}
    if source is not None:
        data["file_sha256"] = source
    return FitResult(
        model=model.spec, formula=model.formula(), channels=v.channels, colour_space=v.meta.colour_space,
        parameters=params, loss=loss.name, loss_definition=loss.definition, robust=robust,
        objective=errors.cost, metrics=met,
        solver={"name": run.solver.name, "converged": bool(out.converged), "iterations": int(out.iterations),
                "seconds": float(out.seconds), "compile_seconds": float(out.compile_seconds),
                "message": out.message},
        data=data,
        provenance={"fitter_version": __version__, "jax_version": jax.__version__,
                    "command": command or " ".join(sys.argv),
                    "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")},
        correlation={"names": list(layout.names), "matrix": np.round(errors.corr, 6).tolist()},
        warnings=tuple(warnings), plausibility=pl.to_json(),
        conventions=conventions(model, v.meta.colour_space), statistics=stats,
        noise=_noise_json(noise_form, noise_est, v, exact),
        verdict=verdict, extra={"constrained": constrained} if constrained else {})


@dataclasses.dataclass(frozen=True)
class _Errors:
    """What the fit can say of each free element: its reported error (NaN where none holds), both
    estimates, the correlations, which elements are determined, and each bound's check."""

    cost: float
    err: np.ndarray
    se_model: np.ndarray
    se_robust: np.ndarray
    corr: np.ndarray
    ident: Any
    checked: dict
    warnings: tuple[str, ...]
    limits: dict[int, Limits] = dataclasses.field(default_factory=dict)
    lower: tuple | None = None  # (gain in -2 log L, point) where a profile found a lower cost


PROFILE_SAMPLES = 16384  # profile limits where the valid samples are at most this many
# a profile point's solve: at most 50 passes, stopped once a step, or the most the next could gain
# (the Gauss-Newton decrement), lowers the cost by 5e-6 of its rise above the optimum plus
# PROFILE_FLOOR s^2 (profile_options): 1e-5 s^2 near the optimum, where a solve creeping along a
# flat ridge still has z to gain, 0.08 s^2 at z = 179, where a solve creeping into a bound's flat
# tail has nothing left to gain that a limit could notice.  An ftol of the cost itself is the same
# at every z: 1e-8 of about dof / 2 s^2 had those tail solves run to the pass limit
PROFILE_OPTIONS = SolverOptions(max_iter=50, ftol=5e-6, xtol=1e-8, gtol=1e-8)
PROFILE_FLOOR = 2.0


def _errors(problem, layout, model, u, free, weighted, p_flat, basin, exact, profiles=False,
            stop_lower=False) -> _Errors:
    """Standard errors (model-based where a noise model weights the residuals, efficient when it
    holds; the sandwich where none is assumed, valid for any variances), then what hides them:
    ridges, another basin the data cannot reject, a Fresnel channel conditional on a bound; then,
    where the curvature's error does not describe the likelihood, profile-likelihood limits
    (:mod:`.profile`) and the half-width of their 1-SE interval as the error.

    With ``profiles``, limits are profiled under a noise model (the likelihood they profile is its
    Gaussian; not under a robust loss, which is not one), on at most :data:`PROFILE_SAMPLES`
    samples: a profile's solves grow with the data, and a large table's likelihood is the nearer
    to quadratic on the scale of its (smaller) errors.  With ``stop_lower`` the profiles end at
    the first point below the fit's cost (``lower``: the caller solves on from it and starts
    again), and no limits are computed."""
    n_resid = problem.n_residuals
    cv = covariances(problem, u, n_resid, free)
    cov_model, cov_sand, cost = cv.model, cv.sandwich, cv.cost
    cov = cov_model if weighted else cov_sand
    se_model = np.where(free, np.sqrt(np.clip(np.diag(cov_model), 0, None)), np.nan)  # at a bound: none
    se_robust = np.where(free, np.sqrt(np.clip(np.diag(cov_sand), 0, None)), np.nan)
    warnings = []
    if n_resid <= len(u):
        se_model = se_robust = np.full_like(se_model, np.nan)
        warnings.append(f"{n_resid} residuals for {len(u)} parameters: no degrees of freedom are left, so "
                        "the fit interpolates the data and has no error estimate")
    err = se_model if weighted else se_robust
    err_other = se_robust if weighted else se_model
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(np.outer(err > 0, err > 0), cov / np.outer(err, err), 0.0)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    names = list(layout.names)
    profiled = profiles and weighted and not exact and problem.robust is None and problem.n <= PROFILE_SAMPLES
    ident = identifiability(corr, names, free & np.isfinite(err) & (err > 0), profiled)
    if basin is not None:  # (the runner-up's u, its margin): a basin the data cannot reject
        ident = other_basin(ident, names, p_flat, layout.physical(np.asarray(basin[0], float)),
                            np.where(ident.determined, err, np.nan), basin[1], profiled)
    checked = bound_checks(problem, layout, u, cost, n_resid - int(free.sum()))
    ident = conditional_on_a_bound(ident, names, basins_mod.fresnel_channels(model, layout),
                                   {j for j, c in checked.items() if c["favoured"]}, profiled)
    warnings += ident.messages
    curvature = err
    err = np.where(ident.determined, err, np.nan)
    ratio = _sandwich_ratio(err, err_other, free & ident.determined)
    if ratio is not None and not 1 / 1.5 <= ratio[0] <= 1.5 and not exact:  # rounding's variance says nothing
        label = layout.names[ratio[1]]
        if weighted:
            warnings.append(f"standard errors: the robust (sandwich) estimate differs from the reported one by "
                            f"{ratio[0]:.2f}x for {label}: the residuals do not behave as the noise model "
                            "assumes (misfit, outliers or another noise), so the error bars are uncertain by "
                            "about that factor")
        else:
            warnings.append(f"standard errors: the residuals' variance is not uniform (the homoscedastic estimate "
                            f"differs from the reported robust one by {ratio[0]:.2f}x for {label}); --noise auto "
                            "would weight the samples by their noise")
    limits: dict[int, Limits] = {}
    lower = None
    if profiled:
        err, limits, lower, checked = _profile_limits(problem, layout, model, u, cv, err, curvature, ident, basin,
                                                      checked, stop_lower)
    return _Errors(cost, err, se_model, se_robust, corr, ident, checked, tuple(warnings), limits, lower)


def _profile_limits(problem, layout, model, u, cv: Covariances, err, curvature, ident, basin, checked,
                    stop_lower=False):
    """``(errors, limits, lower, checked)``: the elements the data determine are profiled where their
    curvature error fails the check; those they do not (a ridge, a channel beside a bound, another
    basin) always are, each with its conductor channel free to leave a bound, so that they get the
    profile likelihood's interval instead of none.  Withholding it biases the error bars that are
    given: on a sparse in-plane scan the fits that end far along the valley are the ones called
    undetermined, so the bars left cover the truth more often than they say (benchmarks/README.md
    has the coverage either way).  An undetermined element whose profile stays below the 1-SE
    level up to both bounds gets no bar: nothing is excluded.  Where another basin
    fits about as well, its value is within each level its likelihood reaches
    (:func:`fitter.fit.profile.reaching`).  A bound the data favour gets the profile's one-sided
    limit (:func:`_profile_bound_limits`)."""
    with_bar = np.isfinite(curvature) & (curvature > 0)
    undetermined = np.flatnonzero(with_bar & ~ident.determined)
    partners = {j: tuple(g) for g in basins_mod.fresnel_channels(model, layout) for j in g}
    limits, lower = _profiled(problem, layout, u, cv, np.flatnonzero(with_bar & ident.determined), undetermined,
                              partners, stop_lower)
    if stop_lower and lower is not None:
        return err, {}, lower, checked
    checked = _profile_bound_limits(problem, layout, u, cv, checked, partners)
    other = [int(j) for j in undetermined if "another basin" in ident.partners[j]]
    if other and basin is not None:
        u_other = np.asarray(basin[0], float)
        rise = 2.0 * (float(channel_costs_jit(problem, u_other).sum()) - cv.cost) / cv.s2
        limits = reaching(limits, other, layout.physical(np.asarray(u, float)), layout.physical(u_other), rise,
                          curvature, layout.lo, layout.hi)
    err = err.copy()
    err[undetermined] = curvature[undetermined]  # where the profile confirms the quadratic at +-2 SE
    for j, lim in list(limits.items()):
        if j in undetermined and lim.to_bound[0] and lim.to_bound[2]:
            err[j] = np.nan
            del limits[j]
        else:
            err[j] = lim.stderr
    return err, limits, lower, checked


def _profiled(problem, layout, u, cv: Covariances, elements, always=(), partners=None, stop_lower=False,
              ) -> tuple[dict[int, Limits], tuple | None]:
    """The profile-likelihood limits of the elements of ``elements`` whose curvature error fails
    the check (:func:`fitter.fit.profile.needs_profile`) or whose ``partners`` (their conductor
    channel's elements) include one at a bound, and of every element of ``always``; where a
    profile point reached a cost below the fit's, ``(its gain in -2 log L, the point)``."""
    costs: dict[bytes, float] = {}  # the line's points at +-2 SE: costed by the line's check, then by the profile's

    def cost_at(points):
        for x in points:
            key = np.asarray(x, float).tobytes()
            if key not in costs:
                costs[key] = float(channel_costs_jit(problem, x).sum())
        return [costs[np.asarray(x, float).tobytes()] for x in points]

    u = np.asarray(u, float)
    partners = partners or {}
    beside = [j for j in elements if beside_a_bound(u, j, partners)]
    need = needs_profile(cost_at, u, cv.cost, cv.model_u, cv.s2, elements)
    need += [int(j) for j in (*always, *beside) if j not in need and cv.model_u[j, j] > 0]
    if not need:
        return {}, None
    with stage("profiles") as st:
        found = profile(_held_solves(problem, cv), layout, u, cv.cost, cv.model_u, cv.s2, need, partners, stop_lower,
                        cost_at)
        st["detail"] = f"{len(need)} elements"
    lower = None if found.lower is None else (2.0 * (cv.cost - found.lower[0]) / cv.s2, found.lower[1])
    return found.limits, lower


def _parameters(model, layout, p_flat, bounds, errors: _Errors, init_values):
    """``({name: ParameterResult}, constrained optima, warnings)``: an element at a bound the data
    favour is a constrained optimum with its one-sided limit; one the cost falls away from, a trap."""
    constrained: list[dict] = []
    warnings: list[str] = []
    params = {}
    for spec in model.params:
        if spec.name not in layout.slices:
            params[spec.name] = ParameterResult(spec.name, np.asarray(layout.values[spec.name]).tolist(),
                                                None, spec.lower, spec.upper, False, spec.per_channel,
                                                spec.units)
            continue
        a, b = layout.slices[spec.name]
        pick = (lambda x, a=a, b=b: x[a:b]) if spec.per_channel else (lambda x, a=a: x[a])  # noqa: E731
        at = bounds[a:b]
        for j in np.flatnonzero(at):
            lab, low = layout.names[a + j], at[j] < 0
            edge = spec.lower if low else spec.upper
            check = errors.checked.get(a + j, {"favoured": False})
            if check["favoured"]:
                constrained.append({"name": lab, "bound": float(edge), "one_sided_95": check["limit"],
                                    "text": f"{lab} is at its {'lower' if low else 'upper'} bound {edge:g}, which "
                                            f"the data favour; {'at most' if low else 'at least'} "
                                            f"{check['limit']:.4g} at 95% (one-sided, "
                                            + ("profile likelihood)" if check.get("profile") else "the others held)"),
                                    **({"profile": True} if check.get("profile") else {})})
            else:
                warnings.append(f"parameter {lab} ended at its {'lower' if low else 'upper'} bound {edge:g} "
                                "although the cost falls inside it (a trap, not an optimum): its value and "
                                "error bar are not meaningful")
        trade = tuple(dict.fromkeys(t for j in range(a, b) for t in errors.ident.partners[j]))
        params[spec.name] = ParameterResult(spec.name, np.asarray(pick(p_flat)).tolist(),
                                            np.asarray(pick(errors.err)).tolist(),
                                            spec.lower, spec.upper, True, spec.per_channel, spec.units,
                                            np.asarray(init_values[spec.name]).tolist(), at.tolist(),
                                            determined=bool(errors.ident.determined[a:b].all()), tradeoff=trade,
                                            stderr_model=np.asarray(pick(errors.se_model)).tolist(),
                                            stderr_robust=np.asarray(pick(errors.se_robust)).tolist(),
                                            profile=_profile_json([errors.limits.get(j) for j in range(a, b)],
                                                                  spec.per_channel))
    return params, constrained, warnings


def _profile_json(limits: list[Limits | None], per_channel: bool) -> dict | None:
    """A parameter's profile-likelihood limits (:class:`~fitter.fit.result.ParameterResult`'s
    ``profile``), None where no element of it was profiled."""
    if not any(limits):
        return None
    out = {}
    for i, level in enumerate(("1se", "2se")):
        for side in ("lower", "upper"):
            row = [None if lim is None else getattr(lim, side)[i] for lim in limits]
            out[f"{side}_{level}"] = row if per_channel else row[0]
    return out


def _compile_ahead(data, model, loss, layout, robust, f_scale, feats, options, u0, solve: bool) -> None:
    """The full problem's sandwich and, with ``solve``, its LM solve
    (:func:`~fitter.fit.solvers.compile_ahead`), for arguments shaped as the later calls' will be
    (the noise model changes the weights' values, not their shapes): XLA compiles without the
    interpreter lock, so a cold fit compiles them beside the coarse solve instead of after it; a
    warm one loads them."""
    from .solvers import sandwich_call, solve_programs

    prob = build_problem(data, model, loss, layout, robust, f_scale, feats=feats, shapes_only=True)
    u = np.asarray(u0, float)
    solves = solve_programs(prob, u, options) if solve else []  # the programs lm_solve will run
    compile_ahead([*solves, sandwich_call(prob, u)])


def _in_background(fn):
    """``fn()`` started on a daemon thread; the returned callable waits for its value (or raises
    its error).  For work that releases the interpreter lock (hashlib on large buffers, NumPy loops)."""
    out: dict = {}

    def target():
        try:
            out["value"] = fn()
        except BaseException as e:  # noqa: BLE001  (raised again where the value is asked for)
            out["error"] = e

    thread = threading.Thread(target=target, name="fitter background", daemon=True)
    thread.start()

    def result():
        thread.join()
        if "error" in out:
            raise out["error"]
        return out["value"]

    return result


def _sandwich_ratio(err, other, ok):
    """``(ratio, label)`` of the largest disagreement between the two standard errors, or None."""
    ok = ok & np.isfinite(err) & np.isfinite(other) & (err > 0) & (other > 0)
    if not ok.any():
        return None
    r = np.where(ok, other / np.where(ok, err, 1.0), 1.0)
    j = int(np.argmax(np.abs(np.log(r))))
    return float(r[j]), j


def _noise_json(form, est, v, exact=False) -> dict:
    if form == "sigma":
        return {"form": "sigma", "formula": "the measurement's own per-sample sigma",
                "notes": ["standard errors scaled by the reduced chi-square (lmfit's scale_covar)"]}
    if form == "none" or est is None:
        return {"form": "none", "formula": "no weighting: residuals homoscedastic in the loss's space",
                "notes": ["the reported standard errors are the robust (sandwich) ones"]
                + ([f"the residuals are at the data's rounding level (RMS below {noise_model.EXACT_RMS:g} of the "
                    "values, or of the median for samples below it): no noise to estimate, the data are exact "
                    "to the precision they were stored with"] if exact else [])}
    d = est.to_json()
    med = noise_model.median_abs(v.values)
    d["a_relative_to_median"] = [float(a / m) if m > 0 else None for a, m in zip(est.a, med, strict=False)]
    return d


def _noise_form(noise: str, v: Measurement) -> str:
    if noise not in noise_model.NOISE_MODELS:
        from ..errors import UnknownNameError

        raise UnknownNameError("noise model", noise, noise_model.NOISE_MODELS)
    if noise == "auto" and v.sigma is not None:
        return "sigma"
    if noise == "sigma" and v.sigma is None:
        raise FitterError(f"{v.meta.source}: --noise sigma needs sigma columns in the data, and it has none "
                          "(use --noise auto to estimate the noise from the residuals)")
    return noise


def _with_sigma(v: Measurement, sigma) -> Measurement:
    return dataclasses.replace(v, sigma=np.asarray(sigma, float))


MAX_CHANNELS = 64  # channels fitted together: spectra are reduced or fitted band by band
MAX_FREE = 256  # free parameters (the fit JSON's schema holds no more)
SIGMA_RANGE = (1e-30, 1e10)  # 1/sr: below, the weights' squares overflow; above, beyond any BRDF


def check_measurement(v: Measurement) -> None:
    """Refuse, naming the field, what no fit can use: a hand-built measurement holds whatever its
    caller put there, and a loader's checks never saw it (the loaders refuse the same in files).
    ``v`` holds the valid samples only."""
    where = v.meta.source
    for name in ("wi", "wo", "values"):
        a = getattr(v, name)
        if not np.isfinite(np.sum(a)):  # one pass, no mask; the sample is looked for only on failure
            raise FitterError(f"{where}: {name} holds a value that is not a finite number (sample "
                              f"{int(np.argwhere(~np.isfinite(a))[0][0])}); mask the samples that are not data")
    for name in ("wi", "wo"):
        off = np.abs(np.einsum("ij,ij->i", getattr(v, name), getattr(v, name)) - 1.0)  # |w|^2 - 1
        if v.n_samples and not off.max() < 2e-6:
            i = int(np.argmax(off))
            raise FitterError(f"{where}: {name} must hold unit vectors (sample {i} has length "
                              f"{np.sqrt(off[i] + 1.0):.6g})")
    if v.sigma is not None:
        bad = ~np.isfinite(v.sigma) | (v.sigma < SIGMA_RANGE[0]) | (v.sigma > SIGMA_RANGE[1])
        if bad.any():
            i, c = (int(x) for x in np.argwhere(bad)[0])
            raise FitterError(f"{where}: sigma {v.sigma[i, c]:.6g} (sample {i}, channel {v.channels[c]}) must be "
                              f"a finite number in [{SIGMA_RANGE[0]:g}, {SIGMA_RANGE[1]:g}] 1/sr: no measurement is "
                              "that precise (the weights 1/sigma would overflow), or that uncertain")
    if v.weight is not None:
        w = v.weight
        if not np.all(np.isfinite(w)) or (w < 0).any():
            raise FitterError(f"{where}: weight must be finite and >= 0 (sample {int(np.argmax(~np.isfinite(w) | (w < 0)))})")
        if not (w > 0).any():
            raise FitterError(f"{where}: every weight is 0: no sample would count in the fit")


def check_choices(model: Model, fixed: dict, init: dict | None, untie) -> None:
    """Refuse contradictory or empty choices before any work starts (a compile started on a thread
    and abandoned by an error here would outlive the call)."""
    untie = tuple(untie)
    for name in dict.fromkeys(untie):
        if untie.count(name) > 1:
            raise FitterError(f"--untie names '{name}' twice")
        for what, given in (("--fix", fixed), ("--init", init or {})):
            if name in given:
                raise FitterError(f"'{name}' is given both to --untie and to {what}: fix or start its "
                                  "per-channel values without untying, or untie it alone")
    values = model.check_values(fixed)
    for name in fixed:
        spec = model.param(name)
        if not np.all(np.isfinite(values[name])):
            raise FitterError(f"fixed value of '{name}' = {fixed[name]} is not a finite number")
        if np.any(values[name] < spec.lower) or np.any(values[name] > spec.upper):
            raise FitterError(f"fixed value of '{name}' = {fixed[name]} is outside its bounds "
                              f"[{spec.lower:g}, {spec.upper:g}]")
    if init:
        start = model.check_values(init)
        for name in init:
            if name in fixed:
                raise FitterError(f"'{name}' is given both to --init and to --fix: a fixed parameter has no start")
            spec = model.param(name)
            if not np.all(np.isfinite(start[name])) or np.any(start[name] < spec.lower) or \
                    np.any(start[name] > spec.upper):
                raise FitterError(f"initial value of '{name}' = {init[name]} is outside its bounds "
                                  f"[{spec.lower:g}, {spec.upper:g}]")
    if all(p.name in fixed for p in model.params):
        raise FitterError(f"every parameter of '{model.spec}' is fixed: there is nothing to fit")


def check_f_scale(f_scale) -> float:
    """The robust loss's residual scale as a float, refused outside [1e-10, 1e10] (near zero every
    residual is an outlier and the normal equations overflow)."""
    try:
        x = float(f_scale)
    except (TypeError, ValueError):
        raise FitterError(f"f_scale must be a number, not {f_scale!r}") from None
    if not (np.isfinite(x) and 1e-10 <= x <= 1e10):
        raise FitterError(f"f_scale {x:g} is outside [1e-10, 1e10]")
    return x


def _parsed(measurement, model, loss, fix, untie, init=None) -> tuple[Measurement, Model, Loss, dict]:
    """``(valid measurement, Model, Loss, fixed values)``, with the checks that need no guess."""
    if not isinstance(measurement, Measurement):
        raise TypeError("fit() takes a fitter.Measurement (use fitter.load(path))")
    v = measurement.valid()
    check_measurement(v)
    if isinstance(model, str):
        model = parse_model(model, v.n_channels, tuple(untie))
    loss = LOSSES[loss] if isinstance(loss, str) else loss
    fixed = _parse_fix(model, fix)
    check_choices(model, fixed, init, untie)
    if v.n_channels > MAX_CHANNELS:
        raise FitterError(f"{v.meta.source}: {v.n_channels} channels in one fit; fitter fits at most {MAX_CHANNELS} "
                          "channels together (spectra with wavelengths are reduced to RGB or fitted band by band: "
                          "--spectral)")
    n_free = sum(int(np.prod(model.shape_of(p))) for p in model.params if p.name not in fixed)
    if n_free > MAX_FREE:
        raise FitterError(f"'{model.spec}' has {n_free} free parameters for {v.n_channels} channels; fitter fits at "
                          f"most {MAX_FREE} (the solve's memory and time grow with their square)")
    if v.n_samples * v.n_channels < n_free:
        n, values = v.n_samples, v.n_samples * v.n_channels
        # a spectrophotometer's one reading per file is the common case: it fixes an albedo only
        hint = (f"; 'lambert' (one diffuse albedo per channel, --model lambert) has {v.n_channels}"
                if values >= v.n_channels and model.spec != "lambert" else "")
        raise FitterError(f"{v.meta.source}: {n} valid sample{'' if n == 1 else 's'} ({values} values) cannot "
                          f"determine {n_free} parameters of '{model.spec}'{hint}")
    return v, model, loss, fixed


def prepare(measurement, model, loss, fix, init, untie, seed, guess=True,
            alternatives: list | None = None) -> tuple[Measurement, Model, Loss, Any, dict]:
    """``(valid measurement, Model, Loss, Layout, guess)``: everything a fit needs before solving;
    with ``alternatives`` (a list) the data-driven guess's alternative is appended to it
    (:func:`fitter.fit.init.initial_guess`), with the same values set and held."""
    v, model, loss, fixed = _parsed(measurement, model, loss, fix, untie, init)
    # shapes follow untie; without a data-driven guess (the caller sets the values) the defaults
    others: list = []
    guess = model.check_values(initial_guess(model, v, loss, seed=seed, alternatives=others) if guess else {})
    user = model.check_values(init or {})
    fixed_values = model.check_values(fixed)

    def settled(g: dict) -> dict:
        for name in (init or {}):
            g[name] = user[name]
        for name in fixed:
            g[name] = fixed_values[name]
        for spec in model.params:  # a guess at a bound starts just inside it
            g[spec.name] = np.clip(g[spec.name], spec.lower, spec.upper)
        return g

    guess = settled(guess)
    if alternatives is not None:
        alternatives += [settled(model.check_values(g)) for g in others]
    layout = make_layout(model, guess, set(fixed), v.channels)
    return v, model, loss, layout, guess


def model_rho(v: Measurement, model, layout, u, feats=None) -> np.ndarray:
    """``(N, C)`` model values at every valid sample for unbounded parameters ``u``, from the
    samples' :func:`padded_features` (computed here when not given)."""
    feats = padded_features(v, tangent=model.anisotropic) if feats is None else feats
    return eval_padded(model, layout.unpack(np.asarray(u, float)), feats, v.valid().n_samples)


def weight_by_noise(v, model, layout, u, form, seed=0, feats=None, reference=None, cap=None):
    """``(measurement with sigma from the noise model, the estimate)``: the estimate from the
    residuals at ``u``, sigma evaluated at ``reference`` (model values; those at ``u`` when None)
    and within ``cap`` (:func:`fitter.fit.noise.estimate`)."""
    rho = model_rho(v, model, layout, u, feats)
    at = rho if reference is None else reference
    est = noise_model.estimate_at(v.values, rho, form, seed, at, cap)
    return _with_sigma(v, est.sigma(at)), est


def start_point(layout, guess) -> np.ndarray:
    """The guess in unbounded coordinates, kept off the bounds (|u| <= 6: within 0.25% of the
    range from an edge), where the logistic map is flat and a solver could not move it back."""
    return np.clip(layout.pack(guess), -U_START, U_START)


U_START = 6.0
CONTINUATIONS = 2  # further solves of a full solve that stopped at max_iter
COARSE_STARTS = STARTS  # one multi-start program serves the coarse solve and the single solves
COARSE_SAMPLES = 16384  # one whole chunk (fitter.runtime.shapes): a subsample of 20,000 would pad to 32,768
# the unweighted reference solve's relative cost reduction at which it stops, where weighted solves
# follow it: the reference only says where sigma is evaluated and caps the noise estimate, and a
# cost within 1e-7 of its optimum puts the model values within about 3e-4 of an RMS residual of
# the optimum's (sqrt(2 * 1e-7)).  At the fit's 1e-10 a full table's diffuse albedo crept down the
# logistic map's tail for five or six more passes over the data, each lowering the cost by 1e-6 to
# 1e-9 of itself.  1e-6 saves one pass more and moves data/gold-ggx's fitted values by up to 0.06
# of an error bar (1e-7: 0.004).  Where the reference proves the data exact, the solve goes on
# from there with the fit's own tolerances (it is then the fit).
REFERENCE_FTOL = 1e-7


def gone_on(solve, o):
    """``o``, the outcome of a solve, continued by ``solve(u)`` from where it stopped while it
    stopped at its iteration limit, at most :data:`CONTINUATIONS` times: a solve along a ridge
    (a conductor channel's ks-eta-k) can use up its passes still descending."""
    for _ in range(CONTINUATIONS):
        if o.message != RESULTS[RESULTS.max_iter]:
            break
        o = _joined(o, solve(o.u))
    return o


def _joined(earlier, more):
    """``more``, a solve that went on from where ``earlier`` stopped, with ``earlier``'s
    iterations and seconds counted in."""
    return dataclasses.replace(more, iterations=earlier.iterations + more.iterations,
                               seconds=earlier.seconds + more.seconds)


def gone_on_from(solve, earlier, u):
    """``solve(u)``, continued as :func:`gone_on` does, counted as going on from ``earlier``."""
    return _joined(earlier, gone_on(solve, solve(u)))


def _release_bounds(u):
    """Parameters pinned at a bound (|u| > U_EDGE) moved back inside (|u| = 3), or None."""
    u = np.asarray(u)
    at = np.abs(u) > transforms.U_EDGE
    return np.where(at, np.sign(u) * 3.0, u) if at.any() else None


def _cost(problem, out) -> float:
    """The objective at a solver's answer: from the solver where it has it (no extra pass)."""
    return out.normal[0] if out.normal is not None else float(cost_jit(problem, np.asarray(out.u, float)))


def solve_releasing_bounds(run, cost, u0, tries=2, first=None, worth=None, tested=None):
    """``run(u0)`` (or ``first``, its output when the caller has it); then, while parameters sit
    at a bound, restart with them released and keep the restart if it lowers the cost.  The
    logistic map is flat at its ends, so a solver that has pushed a parameter onto a bound cannot
    pull it back by itself: this tests whether the bound is a real optimum or a trap on the way
    (a diffuse albedo sent to 0 while eta, k and ks compensate is the usual one).  ``worth(u,
    u1)``, when given, screens each restart first (:func:`release_screen`): False skips it.
    A restart that ends with the same elements at the same bounds ends the tries (kept if it is
    cheaper): released, they went back, so those bounds are the optimum's, and releasing them again
    would only repeat the solve (a two-lobe blend's metal lobes ran a third coarse solve for a
    gain of 1e-9 of the cost).  An element that went to its other bound is released again: a
    silver-like scan's k, released from 20, went to 0, and released from there it reached the
    truth.  ``tested``, a list, receives the bound pattern
    (:func:`fitter.fit.transforms.at_bound`) of the answer where a release (or the screen) has
    tested it: :meth:`_Run.solve` need not screen that pattern again on the same data."""
    def u_of(o):
        return np.asarray(o.u if hasattr(o, "u") else o[0].u, float)

    def settle(u):
        if tested is not None:
            tested.append(transforms.at_bound(u))

    out = run(u0) if first is None else first
    best = cost(out)
    for _ in range(tries):
        u = u_of(out)
        u1 = _release_bounds(u)
        if u1 is None or (worth is not None and not worth(u, u1)):
            settle(u)
            break
        trial = run(u1)
        c = cost(trial)
        if not (np.isfinite(c) and c < best * (1 - 1e-9)):
            settle(u)
            break
        out, best = trial, c
        if np.array_equal(transforms.at_bound(u_of(trial)), transforms.at_bound(u)):
            settle(u_of(trial))
            break
    return out


# the coarse solve's scans only place its starts in a basin (its own cost then decides between
# them), by relative least squares over a 12 x 9 grid; on a full table 16,384 samples made the two
# scans take 0.27 s, twice a call of the multi-start program, and 4,096 take 0.035 s
SCANNED_SAMPLES = 4096


def coarse_problem(v, model, loss, layout, seed, robust, f_scale):
    """The coarse solve's problem: a seeded subsample of at most ``COARSE_SAMPLES`` samples."""
    return build_problem(v.subsample(COARSE_SAMPLES, seed), model, loss, layout, robust, f_scale)


def coarse_options(options: SolverOptions, n_samples: int) -> SolverOptions:
    """The coarse solve's options for ``n_samples`` valid samples: the fit's own where the
    subsample is all the data, else looser ones (a basin, not an optimum, is what it is for)."""
    return options if n_samples <= COARSE_SAMPLES else SolverOptions(max_iter=min(options.max_iter, 60), ftol=1e-8, xtol=1e-8,
                                               gtol=1e-8, lam0=0.1)


def _perturbations(seed: int, n: int, size: int) -> np.ndarray:
    """The coarse solve's ``n`` seeded perturbations (standard deviation 0.5 in unbounded coordinates)."""
    return np.random.default_rng(seed + 1).normal(0.0, 0.5, (n, size))


def release_screen(d, model, loss, layout, seed, robust, f_scale, options, n_starts):
    """``worth(u, u1)`` for :func:`solve_releasing_bounds` on the full data ``d`` (weighted as the
    solve is): whether a restart from ``u1`` (pinned parameters released) reaches a lower cost than
    continuing from ``u`` on the coarse subsample, in one call of the multi-start program (starts: ``u``,
    ``u1`` and perturbations of ``u1``).  A full-data restart costs 10-50 times more, and a bound
    that is a real optimum (a second lobe switched off, a Fresnel pinned by a misfit) sent every
    fit of such a model through one or two restarts that changed nothing, each a whole solve of the
    full data.  The subsample problem is made at the first screen, not before."""
    o = coarse_options(options, d.valid().n_samples)
    made: dict = {}

    def worth(u, u1) -> bool:
        if "sub" not in made:
            made["sub"] = coarse_problem(d, model, loss, layout, seed, robust, f_scale)
        us = np.concatenate([u[None], u1[None], np.clip(u1[None] + _perturbations(seed, n_starts - 2, u.size),
                                                         -U_START, U_START)])
        (_, c, *_), _, _ = compiled_call(*starts_program(), *starts_args(made["sub"], us, o))
        c = np.where(np.isfinite(np.asarray(c)), np.asarray(c), np.inf)
        # worth it where releasing the pinned elements lowers the chi-square significantly on the
        # residuals' own scale (s^2 = 2 c / dof): a likelihood-ratio test at 95% with one degree of
        # freedom per released element.  A trap's release gains orders of magnitude more; a bound
        # the data favour gains rounding, or a few units where the residuals are a model's misfit
        s2 = 2.0 * c[0] / max(made["sub"].n_residuals - u.size, 1)
        return bool(2.0 * (c[0] - c[1:].min()) > _chi2_95(int(np.count_nonzero(u1 != u))) * s2)

    return worth


def _chi2_95(k: int) -> float:
    """The chi-square distribution's 95% point for ``k`` degrees of freedom: exact for 1 and 2,
    Wilson-Hilferty's (within 0.5%) beyond, without importing SciPy into every fit."""
    if k <= 2:
        return (3.841458820694124, 5.991464547107979)[max(k, 1) - 1]
    return k * (1.0 - 2.0 / (9 * k) + 1.6448536269514722 * np.sqrt(2.0 / (9 * k))) ** 3


def coarse_start(v, model, loss, layout, u0, n_starts, seed, robust, f_scale, options, sub=None, others=(),
                 tested=None):
    """Best of ``n_starts`` LM solves on a subsample (the guess, the ``others`` (the guess's
    alternatives, in unbounded coordinates) and small perturbations of the guess, in one compiled
    call), with pinned parameters released and, where a conductor channel ends cornered, its
    scanned basins tried (:func:`_scanned_starts`); ``sub``: that subsample's problem
    (:func:`coarse_problem`), when the caller has made it already.

    Returns ``(u, output)``: unbounded coordinates, and when the data fit in the subsample (at most
    ``COARSE_SAMPLES`` samples: the coarse solve *is* the full solve, run with the full
    tolerances) the solver output of the best start, so the fit need not solve again from its own
    optimum (which would only stall); otherwise ``output`` is None.  ``tested``: as
    :func:`solve_releasing_bounds`'s, for the releases of the best start's solve."""
    whole = v.valid().n_samples <= COARSE_SAMPLES
    if sub is None:
        sub = coarse_problem(v, model, loss, layout, seed, robust, f_scale)
    perturb = _perturbations(seed, n_starts - 1, u0.size)

    def around(u):  # u and small perturbations of it (a restart from released bounds is one too)
        return np.concatenate([u[None], np.clip(u[None] + perturb, -U_START, U_START)])

    o = coarse_options(options, v.valid().n_samples)

    def run(us):
        (u, c, A, it, res, _), tc, tr = compiled_call(*starts_program(), *starts_args(sub, us, o, race=True))
        c = np.where(np.isfinite(np.asarray(c)), np.asarray(c), np.inf)
        i = int(np.argmin(c))
        out = lm_output(np.asarray(u)[i], c[i], np.asarray(A)[i], np.asarray(it)[i], outcome_at(res, i), tr, tc)
        return out, float(c[i])

    def released(first):  # the best start's solve, final unless a parameter sits at a bound
        # a release is solved from perturbations of the released point too: on an anisotropic table
        # one of them, not the point itself, left the scaled dielectric's basin (ks 2.4, k 0)
        return solve_releasing_bounds(lambda x: run(around(x)), lambda r: r[1], None, first=first, tested=tested)

    def led(u, extra):  # u, the extra starts, then u's perturbations: n_starts in all
        return np.concatenate([u[None], np.reshape(extra, (-1, u.size)), around(u)[1:]])[:n_starts]

    best = run(led(u0, others))
    u = np.asarray(best[0].u, float)
    scans = _scanned_starts(v, model, layout, u, seed)
    if scans is None:
        best = released(best)
    else:
        # a cornered channel: its scanned basins and the release in one call, the released point
        # first (it leads the race) and the scans after it, then perturbations of it
        u1 = _release_bounds(u)
        near = around(u if u1 is None else u1)
        second = run(np.concatenate([near[:int(u1 is not None)], scans, near[1:]])[:n_starts])
        if second[1] < best[1] * (1 - 1e-9):
            best = released(second)
    return best[0].u, (best[0] if whole else None)


def _scanned_starts(v, model, layout, u, seed: int):
    """Where the coarse solve ended with a conductor channel cornered: starts from the per-channel
    Fresnel scan and its metal basin (fitter.fit.basins), at the coarse optimum's lobe shape
    (the guess's width is a grid point, and a scan at a width 15% off chose the scaled
    dielectric), as ``(k, n)`` unbounded starts; else None.  They are solved beside the coarse
    optimum's release in one more call of the multi-start program and compared by its cost, so the
    unweighted reference is the best of those basins: on exact data that is the truth, which
    the fit's later basin search (whole solves under the likelihood, each with its own noise
    estimate) would otherwise reach only after the reference had been taken in the corner.  The
    scan's choice is its relative least squares' best (no likelihood shortlist): the multi-start
    program's cost, not a noise estimate per grid point, decides here."""
    corner = basins_mod.cornered(model, layout, u)
    if not corner:
        return None
    scans = [x for x in (basins_mod.scan_start(v.valid(), model, layout, u, corner, seed, ks_max, shortlist=1,
                                               samples=SCANNED_SAMPLES)
                         for ks_max in (None, basins_mod.KS_METAL)) if x is not None]
    return np.asarray(scans) if scans else None


@x64
def fit(measurement: Measurement, model: str | Model = DEFAULT_MODEL, loss: str | Loss = DEFAULT_LOSS,
        solver: str = DEFAULT_SOLVER, *, noise: str = DEFAULT_NOISE, fix: dict | None = None,
        init: dict | None = None, untie=(), robust: str | None = None, f_scale: float = 1.0, starts: int = 1,
        seed: int = 0, coarse_starts: int = COARSE_STARTS, options: SolverOptions | None = None,
        command: str | None = None, source_sha256: str | None = None) -> FitResult:
    """Fit ``model`` to ``measurement`` by minimising ``loss`` with ``solver``.

    ``noise`` says what the residuals' variances are (:mod:`.noise`): ``auto`` (default) estimates
    ``sigma_i^2 = a^2 + (b rho_i)^2`` per channel from the residuals of a first solve and refits with
    those weights (or uses the file's sigma columns when it has them), ``proportional``,
    ``additive``, ``sigma`` or ``none`` (unweighted; robust standard errors).
    ``fix`` holds parameters at given values, ``init`` overrides the data-driven initial guess,
    ``untie`` makes shape parameters (exponent, rough, alpha) per channel, ``robust`` is
    ``huber`` or ``cauchy`` (scale ``f_scale``), ``starts > 1`` adds random restarts around the guess
    (the best result wins).  Before the full solve, ``coarse_starts`` starts (the data-driven
    guess and random perturbations of it) are solved on a subsample of at most 16,384 samples in
    one compiled call, and the full solve begins from the best of them: a fit that would settle in
    a poor local minimum from the guess alone (e.g. a diffuse albedo driven to zero while eta and
    k compensate) usually finds the right basin there, at a small cost.
    Returns one immutable :class:`FitResult` with values, standard errors (model-based and
    robust), goodness of fit (``statistics``), the noise estimate and a model-adequacy verdict.
    """
    options = options or SolverOptions()
    run, sub, guess = _Run.prepared(measurement, model, loss, solver, noise, fix, init, untie, robust, f_scale,
                                    seed, coarse_starts, options)
    v = run.v
    digest = _in_background(v.sha256)  # hashlib releases the lock: the hash runs beside the solves
    u0 = start_point(run.layout, guess)
    # the errors' pass, and the full solve where it will certainly run (more samples than the coarse
    # subsample), compile on another thread meanwhile (after the guess: beside it, with the coarse
    # solve's compile, three threads shared two cores); a small fit's solve may be the coarse one
    # (when the noise proves negligible), and a compile nobody waits for would only run on
    _compile_ahead(run.data, run.model, run.loss, run.layout, robust, run.f_scale, run.feats, options, u0,
                   solve=solver == "lm" and (v.n_samples > COARSE_SAMPLES or coarse_starts <= 0))
    solved = None
    if coarse_starts > 0:
        with stage("coarse solve") as st:
            tested: list = []
            u0, solved = coarse_start(run.data, run.model, run.loss, run.layout, u0, coarse_starts, seed, robust,
                                      run.f_scale, options, sub, others=run.others, tested=tested)
            run.tested = tested[-1] if tested else None
            st["detail"] = f"{coarse_starts} starts on {min(v.n_samples, COARSE_SAMPLES):,} samples"
    state, u_reference = run.weighted_solve(u0, solved)
    basins = runner_up = None
    if run.estimated:
        state, basins, runner_up = run.other_basins(state)
    data, est, problem, out, iterations = state
    if starts > 1:
        out = run.restarts(problem, out, u0, starts)
    out = dataclasses.replace(out, iterations=iterations)
    prewarm.go()  # where the coarse solve was the fit's: beside the errors' pass
    rival = None if runner_up is None or basins is None else (runner_up, basins["margin"])
    with stage("errors"):
        result = _finish(run, Solved(data, problem, out, est, rival), guess, command, source=source_sha256, data_sha256=digest)
    solver_json = {**result.solver, **({"starts": starts} if starts > 1 else {}),
                   **({"basins": basins} if basins is not None else {})}
    noise_json = {**(result.noise or {}), **_reference_json(run.layout, u_reference)} if run.estimated \
        else result.noise
    return dataclasses.replace(result, solver=solver_json, noise=noise_json)


@dataclasses.dataclass
class _Run:
    """One fit's fixed parts, and the solves they share: the measurement, model, loss and layout,
    the direction features every full-data problem reuses, the noise form and, once solved, the
    unweighted reference at which sigma is evaluated (fitter.fit.noise)."""

    v: Measurement
    data: Measurement  # what the first solve fits: the file's sigma, or none
    model: Model
    loss: Loss
    layout: Any
    feats: Any
    solver: Any
    options: SolverOptions
    robust: str | None
    f_scale: float
    seed: int
    coarse_starts: int
    form: str
    estimated: bool
    screened: bool  # a bound-release restart of the full data is screened on the subsample first
    others: tuple = ()  # the coarse solve's other starts: the guess's alternative (fitter.fit.init)
    # the bound pattern whose release the coarse solve tested on its subsample of ``data``, the
    # release screen's own (transforms.at_bound; None where it tested none)
    tested: np.ndarray | None = None
    exact: bool = False
    reference: np.ndarray | None = None
    cap: Any = None

    @classmethod
    def prepared(cls, measurement, model, loss, solver, noise, fix, init, untie, robust, f_scale, seed,
                 coarse_starts, options):
        """The run, the coarse subsample's problem (its program compiling on a thread while the
        initial guess is computed) and the guess."""
        solver_entry = SOLVERS[solver]
        with stage("initial guess"):
            v, model, loss, fixed = _parsed(measurement, model, loss, fix, untie, init)
            f_scale = check_f_scale(f_scale)
            form = _noise_form(noise, v)
            feats = padded_features(v, tangent=model.anisotropic)  # shared by every full-data problem and evaluation
            data = dataclasses.replace(v, sigma=None) if form == "none" else v
            sub = None
            if coarse_starts > 0:
                # a layout from the defaults equals the guess's as a program's static data (the
                # guess sets the free values, and a problem reads only the fixed ones)
                sub = coarse_problem(data, model, loss,
                                     make_layout(model, model.check_values(fixed), set(fixed), v.channels),
                                     seed, robust, f_scale)
                compile_ahead([(*starts_program(), starts_args(sub, np.zeros((coarse_starts, sub.layout.size)),
                                                               coarse_options(options, v.n_samples)))])
            others: list = []
            v, model, loss, layout, guess = prepare(v, model, loss, fix, init, untie, seed, alternatives=others)
        # where the coarse solve has one: more samples than it, and room for u, u1 and a perturbation
        screened = coarse_starts >= 3 and v.n_samples > COARSE_SAMPLES
        run = cls(v, data, model, loss, layout, feats, solver_entry, options, robust, f_scale, seed, coarse_starts,
                  form, form in ("auto", "proportional", "additive"), screened,
                  others=tuple(start_point(layout, g) for g in others))
        return run, sub, guess

    def solve(self, d, u_start, name="solve", options=None):
        """The full-data problem of ``d`` (its weights) and its solve from ``u_start``, with pinned
        bounds released where that pays; ``options`` instead of the fit's."""
        prewarm.go()  # the later stages' imports, beside the compiled solve (fitter.runtime.prewarm)
        with stage(name) as st:
            prob = build_problem(d, self.model, self.loss, self.layout, self.robust, self.f_scale, feats=self.feats)
            worth = release_screen(d, self.model, self.loss, self.layout, self.seed, self.robust, self.f_scale,
                                   self.options, self.coarse_starts) if self.screened else None
            if worth is not None and d is self.data and self.tested is not None:
                # the screen of ``data``'s solve would release the bounds the coarse solve released
                # on the same subsample, from nearly the same point: where they are the same ones
                # its answer is known (no gain), and a full table's diffuse albedo paid a call for it
                screen, known = worth, self.tested
                worth = lambda u, u1: not np.array_equal(transforms.at_bound(u), known) and screen(u, u1)  # noqa: E731
            o = self.solved(prob, u_start, worth, options)
            # the cost where the solver has it; another full pass only to print it is not worth it
            st["detail"] = f"{o.iterations} iterations" + (f", cost {o.normal[0]:.4g}" if o.normal else "")
        return prob, o

    def solved(self, prob, u_start, worth=None, options=None):
        """The solve of ``prob`` from ``u_start`` with pinned bounds released where that pays (all
        of them where ``worth`` is None), with ``options`` or the fit's."""
        o = options or self.options
        out = solve_releasing_bounds(lambda x: self.solver.run(prob, x, o), lambda r: _cost(prob, r), u_start,
                                     worth=worth)
        return gone_on(lambda x: self.solver.run(prob, x, o), out)

    def rho(self, u) -> np.ndarray:
        return model_rho(self.v, self.model, self.layout, u, self.feats)

    def weighted_solve(self, u0, solved):
        """The first solve, unweighted (or weighted by the file's sigma): without a noise model the
        fit; with one its reference (where sigma is evaluated, the cap on the estimate and the
        weighted solve's start), then the weighted solves.  ``(state, u_reference)``."""
        v = self.v
        if self.estimated and noise_model.negligible(v.values - self.rho(u0), v.values):
            self.estimated, self.form, self.exact = False, "none", True  # exact data: nothing to estimate
        loose = None
        if solved is not None and self.solver.name == "lm":  # the coarse solve was the full one
            problem = build_problem(self.data, self.model, self.loss, self.layout, self.robust, self.f_scale,
                                    feats=self.feats)
            out = solved
        else:
            # fitter's LM takes its tolerances as arguments: a looser one needs no program of its own
            loose = dataclasses.replace(self.options, ftol=max(self.options.ftol, REFERENCE_FTOL)) \
                if self.estimated and self.solver.name == "lm" else None
            problem, out = self.solve(self.data, u0, "reference solve" if self.estimated else "solve", loose)
        u_reference = out.u
        if self.estimated:
            self.reference = self.rho(u_reference)
            if noise_model.negligible(v.values - self.reference, v.values):
                self.estimated, self.form, self.exact, self.reference = False, "none", True, None
                if loose is not None:  # the reference is the fit: solved on to the fit's tolerances
                    with stage("solve"):
                        out = gone_on_from(lambda x: self.solver.run(problem, x, self.options), out, out.u)
                    u_reference = out.u
        if not self.estimated:
            return (self.data, None, problem, out, out.iterations), u_reference
        with stage("noise model"):
            self.cap = noise_model.estimate_at(v.values, self.reference, self.form, self.seed)
        if v.n_samples > COARSE_SAMPLES:
            return self.staged(self.cap, u_reference), u_reference
        data = _with_sigma(v, self.cap.sigma(self.reference))
        problem, out = self.solve(data, u_reference)
        return self.reweighted(data, self.cap, problem, out, out.iterations), u_reference

    def on_subsample(self) -> _Run:
        """This run on the coarse solve's subsample (the same seeded samples) with its reference
        and cap, its bound releases solved rather than screened."""
        idx = self.v.subsample_index(COARSE_SAMPLES, self.seed)  # (the run's measurements are valid ones)
        part = self.v.subset(idx)
        return dataclasses.replace(self, v=part, data=self.data.subset(idx),
                                   feats=padded_features(part, tangent=self.model.anisotropic), screened=False,
                                   reference=None if self.reference is None else self.reference[idx])

    def staged(self, est, u):
        """A large table's likelihood rounds on the coarse subsample, then the table's solve.

        From the table's reference and cap, the rounds (``(a, b)`` at their maximum, the
        parameters for those weights) run on the subsample: the noise estimate reads 50,000
        residuals at most (fitter.fit.noise), so 16,384 give ``(a, b)`` per channel nearly as well,
        and each round on the table was a whole solve of it.  The table is then solved once under
        the subsample's final weights, from its optimum (a step or two away), and the rounds go
        on there while the table's own residuals move the estimate by more than 10%: the fixed
        point is the table's, as before."""
        part = self.on_subsample()
        sub = _with_sigma(part.v, est.sigma(part.reference))
        _, est, _, out, _ = part.reweighted(sub, est, *part.solve(sub, u), 0)
        data = _with_sigma(self.v, est.sigma(self.reference))
        problem, out = self.solve(data, out.u)
        return self.reweighted(data, est, problem, out, out.iterations)

    def weights(self, u):
        return weight_by_noise(self.v, self.model, self.layout, u, self.form, self.seed, self.feats,
                               self.reference, self.cap)

    def reweighted(self, data, est, problem, out, iterations):
        """The likelihood's two blocks in turn: (a, b) at their maximum for the residuals, then
        the parameters for those weights, while the weights move by > 10% (fitter.fit.noise)."""
        for _ in range(2):
            with stage("noise model"):
                new_data, new_est = self.weights(out.u)
            if not noise_model.changed(est, new_est, self.reference):
                return data, new_est, problem, out, iterations
            data, est = new_data, new_est
            problem, out = self.solve(data, out.u)
            iterations += out.iterations
        return data, est, problem, out, iterations

    def other_basins(self, state):
        """Where a conductor channel ends cornered, a start from a per-channel Fresnel scan and,
        where its solve ends cornered too, one from the scan's metal basin (ks at most 1), the
        winner chosen by the one likelihood (fitter.fit.basins): ``(state, basins, runner_up)``.
        On a large table the starts are first solved on a subsample (:meth:`screened_basins`)."""
        out = state[3]
        corner = basins_mod.cornered(self.model, self.layout, out.u)
        if not corner:  # (only conductor terms are cornered, and every one has a scan)
            return state, None, None
        with stage("other basins") as st:
            if self.v.n_samples > 2 * basins_mod.SCREEN_SAMPLES:
                state, basins, runner_up = self.screened_basins(state, corner)
            else:
                candidates = [("default start", state)]
                for name, u in self.basin_starts(out.u, corner, lambda: candidates[-1][1][3].u):
                    candidates.append((name, self.full_solve(u, state[4])))
                state, basins, runner_up = basins_mod.choose(candidates, self.v, self.rho, self.form, self.seed,
                                                             self.reference)
            st["detail"] = f"{len(basins['tried'])} starts; {basins['chosen']} won"
        return state, basins, runner_up

    def basin_starts(self, u, corner, last):
        """``(name, u)`` of the other starts: the scan's, then, where ``last()`` (the unbounded
        parameters the previous start's solve ended at) is still cornered, the metal basin's."""
        starts: list[np.ndarray] = []
        for name, ks_max in (("start from a per-channel Fresnel scan", None),
                             ("start from the scan's metal basin (ks at most 1)", basins_mod.KS_METAL)):
            if starts and not basins_mod.cornered(self.model, self.layout, last()):
                break  # the scan's start left the corners: its basin is not the scaled dielectric's
            scanned = basins_mod.scan_start(self.v, self.model, self.layout, u, corner, self.seed, ks_max)
            if scanned is None or any(np.array_equal(scanned, x) for x in starts):
                continue  # the scan's best is in the metal's basin already
            starts.append(scanned)
            yield name, scanned

    def full_solve(self, u, iterations):
        """A start's fit state under the same likelihood as the default start's."""
        d, est = self.weights(u)
        return self.reweighted(d, est, *self.solve(d, u), iterations)

    def screened_basins(self, state, corner):
        """The starts of :meth:`basin_starts` and the default start's optimum, each solved on one
        subsample of the table (under the default start's final weights) and scored there by the one likelihood; a
        full solve is spent only on the starts within :data:`~fitter.fit.basins.SCREEN_NLL` of
        the best there that end in another basin than the default's, and the full table's
        likelihood chooses among those and the default.  Where no other start comes close, the
        margin is the subsample's scaled to the table (said in the record)."""
        n = basins_mod.SCREEN_SAMPLES
        idx = self.v.subsample_index(n, self.seed)
        ref = None if self.reference is None else self.reference[idx]
        part = self.v.subset(idx)
        feats = padded_features(part, tangent=self.model.anisotropic)  # once, for every start's problem

        # every start under the default's final weights: a scanned start's own weights, from
        # residuals far from any optimum, let its one solve stop short of the basin it is in
        problem = build_problem(state[0].subset(idx), self.model, self.loss, self.layout, self.robust, self.f_scale,
                                feats=feats)

        def screen(u):
            o = self.solved(problem, u)  # as a full solve is, bounds released and ridges followed
            rho = model_rho(part, self.model, self.layout, o.u, feats)
            return np.asarray(o.u, float), noise_model.profiled_nll(part.values, rho, self.form, self.seed, ref)

        screened = [("default start", *screen(state[3].u))]
        for name, u in self.basin_starts(state[3].u, corner, lambda: screened[-1][1]):
            screened.append((name, *screen(u)))
        best = min(x[2] for x in screened)
        same = lambda a, b: np.allclose(self.layout.physical(a), self.layout.physical(b), rtol=1e-3, atol=1e-6)  # noqa: E731
        finalists = [("default start", state)]
        elsewhere = []  # in another basin than the default's, but too far behind for a full solve
        twins = []  # ended in the default's basin
        for name, u, score in screened[1:]:
            if same(u, screened[0][1]):
                twins.append((name, score))
            elif score <= best + basins_mod.SCREEN_NLL:
                finalists.append((name, self.full_solve(u, state[4])))
            else:
                elsewhere.append((name, u, score))
        basins, runner_up = {"chosen": "default start", "margin": math.inf, "why": basins_mod.WHY}, None
        if len(finalists) > 1:
            state, basins, runner_up = basins_mod.choose(finalists, self.v, self.rho, self.form, self.seed,
                                                         self.reference)
        won = next(x[2] for x in screened if x[0] == basins["chosen"])
        scale = self.v.n_samples / n
        # choose's margin is its runner-up's; where its other finalists were all twins, theirs
        margin = basins["margin"] if runner_up is not None else math.inf
        twin_gaps = [basins["margin"]] if runner_up is None and len(finalists) > 1 else []
        for name, u, score in elsewhere:  # the subsample's margin, scaled to the table
            if (score - won) * scale < margin:
                margin, runner_up, basins["runner_up"] = float((score - won) * scale), u, name
        if not math.isfinite(margin):  # every other start ended in the default's basin: its
            # subsample optimum is no rival to compare the parameters with (it scatters by the subsample)
            twin_gaps += [(x[1] - won) * scale for x in twins]
            margin = float(min(twin_gaps)) if twin_gaps else 0.0
        basins["margin"] = margin
        if twins:
            basins["same_optimum"] = [*basins.get("same_optimum", []), *(x[0] for x in twins)]
        nll_sub = [float(x[2]) for x in screened]
        basins.update(tried=[x[0] for x in screened], screened={
            "samples": n, "negative_log_likelihood": nll_sub,
            "note": "every start solved on this subsample first; only those within "
                    f"{basins_mod.SCREEN_NLL:g} of the best there and in another basin were solved on the full table"
                    + ("" if len(finalists) > 1 else "; the margin is the subsample's, scaled to the table")})
        return state, basins, runner_up

    def restarts(self, problem, out, u0, starts: int):
        """Random restarts around ``u0``; the lowest cost wins."""
        rng = np.random.default_rng(self.seed)
        best_cost = _cost(problem, out)
        with stage("restarts"):
            for _ in range(starts - 1):
                trial = self.solver.run(problem, u0 + rng.normal(0, 1.0, u0.shape), self.options)
                c = _cost(problem, trial)
                if np.isfinite(c) and c < best_cost * (1 - 1e-9):
                    out, best_cost = trial, c
        return out


def _reference_json(layout, u) -> dict:
    """Where the noise model's sigma is evaluated: the parameters of the unweighted optimum, from
    which a later stage (the posterior) computes the same sigma."""
    values = layout.unpack(np.asarray(u, float))
    return {"sigma_at": "the model values at the unweighted optimum (the reference)",
            "reference": {n: (np.asarray(x, float).tolist() if np.ndim(x) else float(x)) for n, x in values.items()}}
