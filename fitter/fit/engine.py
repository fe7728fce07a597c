"""The one fitting entry point, :func:`fit`, and its batched form :func:`fit_batch`."""
from __future__ import annotations

import dataclasses
import datetime
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from .._version import __version__
from ..errors import FitterError
from ..measurement import Measurement
from ..models.albedo import plausibility
from ..models.model import Model, parse_model
from . import transforms
from .init import initial_guess
from .layout import make_layout
from .losses import LOSSES, METRICS, metrics
from .problem import build_problem
from .result import FitResult, ParameterResult
from .solvers import SOLVERS, SolverOptions, cost_jit, normal_equations_jit
from .lm import levenberg_marquardt, STATUS

DEFAULT_MODEL = "lambert+ggx*fresnel"
DEFAULT_LOSS = "log"
DEFAULT_SOLVER = "lm"


def conventions(model: Model, colour_space) -> dict:
    return {
        "frame": "local shading frame, z-up (normal +z); wi towards the light, wo towards the viewer",
        "quantity": "rho(wi, wo), the BRDF in 1/sr (data stored as BRDF x cos were divided on load)",
        "radiance": "Lo = rho * E * cos(theta_i) for a directional light of radiance-equivalent intensity E",
        "light_units": "physical (no factor of pi); the seed's shaders use units of pi: "
                       "Kd*Cdiff = pi*rho_d = kd, Kph*Cph*g = pi*rho_spec*cos(theta_i)",
        "colour_space": colour_space or "n/a (spectral or single channel)",
        "colour_encoding": "linear (never gamma-encoded)",
        "roughness": "alpha is the GGX/Beckmann width directly (Mitsuba alpha; MaterialX conductor_bsdf "
                     "roughness); seed rough: exponent = 2.83/rough",
        "shadowing": "separable Smith G = G1(wi) G1(wo) (GGX exact; Beckmann Walter rational approx.)",
        "fresnel": "exact unpolarised for eta + i k at wi.H (seed fresnel_kr)",
        "reciprocal": model.reciprocal,
    }


def _parse_fix(model: Model, fix: dict | None) -> dict:
    out = {}
    for name, v in (fix or {}).items():
        model.param(name)
        out[name] = v
    return out


def _standard_errors(problem, u, n_resid, normal=None, free=None):
    """Laplace / Gauss-Newton covariance in physical space: s^2 (J^T J)^-1 mapped by d p / d u.

    Returns ``(cov, s2, cost)``; ``normal = (cost, J^T J)`` from the solver saves a pass."""
    if normal is None:
        cost, A, _ = normal_equations_jit(problem, jnp.asarray(u))
    else:
        cost, A = normal
    A = np.asarray(A)
    P = A.shape[0]
    keep = np.ones(P, bool) if free is None else np.asarray(free, bool)
    if not keep.all():  # parameters pinned at a bound are held fixed for the covariance
        full = np.zeros((P, P))
        sub, s2, _ = _standard_errors_from(A[np.ix_(keep, keep)], cost, n_resid, u[keep],
                                           *(a[keep] for a in (problem.layout.lo, problem.layout.hi,
                                                               problem.layout.log)))
        full[np.ix_(keep, keep)] = sub
        return full, s2, float(cost)
    lay = problem.layout
    cov, s2, _ = _standard_errors_from(A, cost, n_resid, u, lay.lo, lay.hi, lay.log)
    return cov, s2, float(cost)


def _standard_errors_from(A, cost, n_resid, u, lo, hi, log):
    P = A.shape[0]
    dof = max(n_resid - P, 1)
    s2 = 2.0 * float(cost) / dof
    try:
        cov_u = np.linalg.inv(A) * s2
        if not np.all(np.isfinite(cov_u)) or np.any(np.diag(cov_u) < 0):
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        cov_u = np.linalg.pinv(A) * s2
    D = np.asarray(transforms.dphysical_du(jnp.asarray(u), lo, hi, log))
    return cov_u * np.outer(D, D), s2, float(cost)


def _finish(measurement, model, loss, solver_name, layout, problem, out, init_values, robust,
            command, extra_warnings=()) -> FitResult:
    u = np.asarray(out.u)
    v = measurement.valid()
    p_flat = np.asarray(layout.physical(jnp.asarray(u)))
    n_resid = problem.n_residuals
    bounds = transforms.at_bound(u)
    cov, _, cost = _standard_errors(problem, u, n_resid, out.normal, free=bounds == 0)
    err = np.sqrt(np.clip(np.diag(cov), 0, None))
    err = np.where(bounds == 0, err, np.nan)  # at a bound: not determined
    warnings = list(extra_warnings)
    if n_resid <= len(u):
        err = np.full_like(err, np.nan)
        warnings.append(f"{n_resid} residuals for {len(u)} parameters: no degrees of freedom are left, so "
                        "the fit interpolates the data and has no error estimate")
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(np.outer(err > 0, err > 0), cov / np.outer(err, err), 0.0)
    params = {}
    for spec in model.params:
        if spec.name in layout.slices:
            a, b = layout.slices[spec.name]
            val = p_flat[a:b] if spec.per_channel else p_flat[a]
            se = err[a:b] if spec.per_channel else err[a]
            at = bounds[a:b]
            for j, flag in enumerate(at):
                if flag:
                    lab = layout.names[a + j]
                    edge = spec.lower if flag < 0 else spec.upper
                    warnings.append(f"parameter {lab} ended at its {'lower' if flag < 0 else 'upper'} "
                                    f"bound {edge:g}: the data push it beyond the model's range, "
                                    "so its value and error bar are not meaningful")
            params[spec.name] = ParameterResult(spec.name, np.asarray(val).tolist(), np.asarray(se).tolist(),
                                                spec.lower, spec.upper, True, spec.per_channel, spec.units,
                                                np.asarray(init_values[spec.name]).tolist(), at.tolist())
        else:
            params[spec.name] = ParameterResult(spec.name, np.asarray(layout.values[spec.name]).tolist(),
                                                None, spec.lower, spec.upper, False, spec.per_channel,
                                                spec.units)
    if not out.converged:
        warnings.append(f"solver did not converge: {out.message}")
    values = {n: jnp.asarray(p.value) for n, p in params.items()}
    rho_m = model(values, jnp.asarray(v.wi), jnp.asarray(v.wo))
    sa = jnp.asarray(v.solid_angle) if v.solid_angle is not None else jnp.ones(v.n_samples)
    met = metrics(rho_m, jnp.asarray(v.values), jnp.asarray(v.wi[:, 2]), sa,
                  jnp.ones(v.n_samples, bool))
    met = {k: float(met[k]) for k in METRICS}
    pl = plausibility(model, {n: np.asarray(x) for n, x in values.items()})
    if not pl.plausible:
        why = [w for w, ok in (("negative values", pl.non_negative), ("not reciprocal", pl.reciprocal),
                               (f"directional albedo up to {pl.max_albedo:.3f} > 1", pl.energy_conserving))
               if not ok]
        warnings.append("fitted model is not physically plausible: " + "; ".join(why))
    return FitResult(
        model=model.spec, formula=model.formula(), channels=v.channels, colour_space=v.meta.colour_space,
        parameters=params, loss=loss.name, loss_definition=loss.definition, robust=robust,
        objective=cost, metrics=met,
        solver={"name": solver_name, "converged": bool(out.converged), "iterations": int(out.iterations),
                "seconds": float(out.seconds), "compile_seconds": float(out.compile_seconds),
                "message": out.message},
        data={"path": v.meta.source, "format": v.meta.format, "samples": v.n_samples,
              "sha256": measurement.sha256()},
        provenance={"fitter_version": __version__, "jax_version": jax.__version__,
                    "command": command or " ".join(sys.argv),
                    "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")},
        correlation={"names": list(layout.names), "matrix": np.round(corr, 6).tolist()},
        warnings=tuple(warnings), plausibility=pl.to_json(),
        conventions=conventions(model, v.meta.colour_space))


def _prepare(measurement, model, loss, fix, init, untie, seed, guess=True):
    if not isinstance(measurement, Measurement):
        raise TypeError("fit() takes a fitter.Measurement (use fitter.load(path))")
    v = measurement.valid()
    if isinstance(model, str):
        model = parse_model(model, v.n_channels, tuple(untie))
    loss = LOSSES[loss] if isinstance(loss, str) else loss
    fixed = _parse_fix(model, fix)
    n_free = sum(int(np.prod(model.shape_of(p))) for p in model.params if p.name not in fixed)
    if v.n_samples * v.n_channels < n_free:
        raise FitterError(f"{v.meta.source}: {v.n_samples} valid samples cannot determine {n_free} "
                          f"parameters of '{model.spec}'")
    # shapes follow untie; without a data-driven guess (the caller sets the values) the defaults
    guess = model.check_values(initial_guess(model, v, loss, seed=seed) if guess else {})
    user = model.check_values(init or {})
    for name in (init or {}):
        guess[name] = user[name]
    fixed_values = model.check_values(fixed)
    for name in fixed:
        spec = model.param(name)
        if np.any(fixed_values[name] < spec.lower) or np.any(fixed_values[name] > spec.upper):
            raise FitterError(f"fixed value of '{name}' = {fixed[name]} is outside its bounds "
                              f"[{spec.lower:g}, {spec.upper:g}]")
        guess[name] = fixed_values[name]
    for spec in model.params:  # a guess at a bound starts just inside it
        guess[spec.name] = np.clip(guess[spec.name], spec.lower, spec.upper)
    layout = make_layout(model, guess, set(fixed), v.channels)
    return v, model, loss, layout, guess


def start_point(layout, guess) -> np.ndarray:
    """The guess in unbounded coordinates, kept off the bounds (|u| <= 6: within 0.25% of the
    range from an edge), where the logistic map is flat and a solver could not move it back."""
    return np.clip(layout.pack(guess), -U_START, U_START)


U_START = 6.0
COARSE_STARTS = 4
COARSE_SAMPLES = 20000


def _release_bounds(u):
    """Parameters pinned at a bound (|u| > U_EDGE) moved back inside (|u| = 3), or None."""
    u = np.asarray(u)
    at = np.abs(u) > transforms.U_EDGE
    return np.where(at, np.sign(u) * 3.0, u) if at.any() else None


def _cost(problem, out) -> float:
    """The objective at a solver's answer: from the solver where it has it (no extra pass)."""
    return out.normal[0] if out.normal is not None else float(cost_jit(problem, jnp.asarray(out.u)))


def solve_releasing_bounds(run, cost, u0, tries=2):
    """``run(u0)``; then, while parameters sit at a bound, restart with them released and keep
    the restart if it lowers the cost.  The logistic map is flat at its ends, so a solver that
    has pushed a parameter onto a bound cannot pull it back by itself: this tests whether the
    bound is a real optimum or a trap on the way (a diffuse albedo sent to 0 while eta, k and ks
    compensate is the usual one)."""
    out = run(u0)
    best = cost(out)
    for _ in range(tries):
        u1 = _release_bounds(out.u if hasattr(out, "u") else out[0])
        if u1 is None:
            break
        trial = run(u1)
        c = cost(trial)
        if not (np.isfinite(c) and c < best * (1 - 1e-9)):
            break
        out, best = trial, c
    return out


def coarse_start(v, model, loss, layout, u0, n_starts, seed, robust, f_scale, options):
    """Best of ``n_starts`` LM solves on a subsample (the guess and small perturbations of it, in
    one vmapped call), with pinned parameters released; returns unbounded coordinates."""
    from .solvers import _timed

    sub = build_problem(v.subsample(COARSE_SAMPLES, seed), model, loss, layout, robust, f_scale)
    rng = np.random.default_rng(seed + 1)
    starts = np.concatenate([u0[None], u0[None] + rng.normal(0.0, 0.5, (n_starts - 1, u0.size))])
    starts = np.clip(starts, -U_START, U_START)
    o = SolverOptions(max_iter=min(options.max_iter, 60), ftol=1e-8, xtol=1e-8, gtol=1e-8, lam0=0.1)

    def lm(prob, us):
        return jax.vmap(lambda u: levenberg_marquardt(prob.normal_equations, u, o.max_iter, o.ftol, o.xtol,
                                                      o.gtol, o.lam0))(us)

    def run(us):
        (u, c, _, _, _), _, _ = _timed(("coarse", o), lm, sub, jnp.asarray(us))
        c = np.where(np.isfinite(np.asarray(c)), np.asarray(c), np.inf)
        i = int(np.argmin(c))
        return np.asarray(u)[i], float(c[i])

    u, _ = run(starts)
    u, _ = solve_releasing_bounds(lambda x: run(np.broadcast_to(x, starts.shape)), lambda r: r[1], u)
    return u


def fit(measurement: Measurement, model: str | Model = DEFAULT_MODEL, loss: str = DEFAULT_LOSS,
        solver: str = DEFAULT_SOLVER, *, fix: dict | None = None, init: dict | None = None,
        untie=(), robust: str | None = None, f_scale: float = 1.0, starts: int = 1, seed: int = 0,
        coarse_starts: int = COARSE_STARTS, options: SolverOptions | None = None,
        command: str | None = None) -> FitResult:
    """Fit ``model`` to ``measurement`` by minimising ``loss`` with ``solver``.

    ``fix`` holds parameters at given values, ``init`` overrides the data-driven initial guess,
    ``untie`` makes shape parameters (exponent, rough, alpha) per channel, ``robust`` is
    ``huber`` or ``cauchy`` (scale ``f_scale``), ``starts > 1`` adds random restarts around the guess
    (the best result wins).  Before the full solve, ``coarse_starts`` starts (the data-driven
    guess and random perturbations of it) are solved on a subsample of at most 20,000 samples in
    one vmapped call, and the full solve begins from the best of them: a fit that would settle in
    a poor local minimum from the guess alone (e.g. a diffuse albedo driven to zero while eta and
    k compensate) usually finds the right basin there, at a small cost.
    Returns one immutable :class:`FitResult`.
    """
    solver_entry = SOLVERS[solver]
    options = options or SolverOptions()
    v, model, loss, layout, guess = _prepare(measurement, model, loss, fix, init, untie, seed)
    problem = build_problem(v, model, loss, layout, robust, f_scale)
    u0 = start_point(layout, guess)
    if coarse_starts > 0:
        u0 = coarse_start(v, model, loss, layout, u0, coarse_starts, seed, robust, f_scale, options)
    out = solve_releasing_bounds(lambda x: solver_entry.run(problem, x, options), lambda o: _cost(problem, o), u0)
    notes = []
    if starts > 1:
        rng = np.random.default_rng(seed)
        cost_fn = lambda u: cost_jit(problem, u)  # noqa: E731
        best_cost = float(cost_fn(jnp.asarray(out.u)))
        for _ in range(starts - 1):
            trial = solver_entry.run(problem, u0 + rng.normal(0, 1.0, u0.shape), options)
            c = float(cost_fn(jnp.asarray(trial.u)))
            if np.isfinite(c) and c < best_cost * (1 - 1e-9):
                out, best_cost = trial, c
        notes.append(f"best of {starts} starts")
    result = _finish(v, model, loss, solver, layout, problem, out, guess, robust, command)
    if notes:
        result = dataclasses.replace(result, solver={**result.solver, "starts": starts})
    return result


def fit_batch(measurements, model: str = DEFAULT_MODEL, loss: str = DEFAULT_LOSS, *, fix=None,
              untie=(), robust=None, f_scale=1.0, seed=0, options: SolverOptions | None = None,
              command=None) -> list[FitResult]:
    """Fit one model to many measurements in one vmapped solve (fitter's ``lm`` solver).

    The measurements must have the same channels; they are padded to a common length (padding has
    zero weight), so the solve compiles once and runs every fit in lock step.  Each measurement
    gets its data-driven guess and coarse multi-start first (as in :func:`fit`), so the lock-step
    solve needs only the few full passes the slowest fit takes.
    """
    options = options or SolverOptions()
    measurements = list(measurements)
    if not measurements:
        return []
    chans = {m.channels for m in measurements}
    if len(chans) > 1:
        raise FitterError("fit_batch needs measurements with the same channels")
    preps = [_prepare(m, model, loss, fix, None, untie, seed) for m in measurements]
    model_obj, loss_obj = preps[0][1], preps[0][2]
    problems = [build_problem(v, model_obj, loss_obj, lay, robust, f_scale) for v, _, _, lay, _ in preps]
    n_max = max(p.td.shape[1] for p in problems)

    def padded(p):
        k = n_max - p.td.shape[1]
        f = p.feats
        pad = lambda a, val: jnp.pad(a, [(0, 0)] * (a.ndim - 1) + [(0, k)], constant_values=val)  # noqa
        return (type(f)(*(pad(a, 1.0) for a in (f.cos_i, f.cos_o, f.cos_h, f.cos_d, f.cos_r))),
                pad(p.td, 0.0), pad(p.rw, 0.0))

    stacked = [padded(p) for p in problems]
    feats = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[s[0] for s in stacked])
    td = jnp.stack([s[1] for s in stacked])
    rw = jnp.stack([s[2] for s in stacked])
    u0 = jnp.stack([jnp.asarray(coarse_start(v, model_obj, loss_obj, lay, start_point(lay, g), COARSE_STARTS,
                                             seed, robust, f_scale, options))
                    for v, _, _, lay, g in preps])
    base = problems[0]

    def one(f, t, r, u):
        prob = dataclasses.replace(base, feats=f, td=t, rw=r)
        return levenberg_marquardt(prob.normal_equations, u, options.max_iter, options.ftol, options.xtol,
                                   options.gtol, options.lam0)

    t0 = time.perf_counter()
    compiled = jax.jit(jax.vmap(one)).lower(feats, td, rw, u0).compile()
    t1 = time.perf_counter()
    u, cost, A, it, status = jax.block_until_ready(compiled(feats, td, rw, u0))
    t2 = time.perf_counter()
    from .solvers import SolverOutput

    results = []
    for i, (v, mdl, ls, lay, guess) in enumerate(preps):
        st = int(status[i])
        out = SolverOutput(np.asarray(u[i]), int(it[i]), st in (1, 2, 3, 5), STATUS[st],
                           (t2 - t1) / len(preps), (t1 - t0) / len(preps), (float(cost[i]), np.asarray(A[i])))
        prob = dataclasses.replace(problems[i], layout=lay)
        r = _finish(v, model_obj, loss_obj, "lm", lay, prob, out, guess, robust, command)
        results.append(dataclasses.replace(r, solver={**r.solver, "batched": len(preps),
                                                      "batch_seconds": t2 - t1}))
    return results
