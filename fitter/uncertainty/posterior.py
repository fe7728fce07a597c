"""Posterior sampling with emcee around the optimum.

Model of the data: the fit's own likelihood.  The residuals, in the loss's space and divided by
the fit's noise model (the file's sigma columns, or ``sigma_i^2 = a^2 + (b rho_i)^2`` estimated by
the fit, evaluated at the optimum; unweighted for ``noise none``), are independent Gaussian with
one further unknown scale ``s`` (about 1 when the noise model holds), sampled as the nuisance
parameter ``log_sigma``: so the posterior widens where the residuals are larger than the noise
model says, as the Laplace errors do through the reduced chi-square.  Priors: uniform in the physical parameters inside their
bounds (not in the solver's transformed coordinates), uniform in ``log_sigma`` on [-30, 10].

Large tables are reduced before sampling: a stratified subsample over (theta_h, theta_d) cells
(MERL's bin spacing, 90 x 90 cells, proportional allocation, fixed seed) of at most ``reduce``
samples, whose log-likelihood is multiplied by ``N / n`` so that the posterior keeps the width of
the full table's (residuals assumed exchangeable).  A subsample's optimum scatters around the
full one by about ``sqrt(N / n)`` standard errors, so the reduced problem is re-optimised from the
full optimum, the shift is reported in those units (expected below ~2), and the samples are
recentred by it on the full optimum: the reduction provides the posterior's shape and width, the
full table its location.

Walkers start in a small ball (0.1 standard errors) around the reduced problem's optimum, inside
the bounds.  For chains of 2,000 steps or more, the first 500 use emcee's stretch move; the
covariance of their second half then shapes a Metropolis proposal ``N(0, 2.38^2 C / d)``, drawn
for each walker on its own, used for 4 of 5 steps of the rest of the chain (stretch moves for the
other 1), which halves the integrated autocorrelation time tau on the 13-parameter Fresnel fits.
(Until commit e1b0e9b (2026-12-18) it was emcee's ``GaussianMove``, which moves every walker by one shared draw:
the walkers moved together, and the effective sample size was 10x too large; the coverage figures
below are from that sampler.)  (Shorter chains keep the
stretch move throughout: with 700 steps, adapting after 350 left too short a chain and the 95%
intervals covered the truth in 178 of 200 checks; at 2,000 steps adaptation gives 188 of 200,
the stretch move 182.)  The adaptation steps are
discarded, so what is kept is a fixed, valid Markov chain; burn-in is a further twice and thinning
half of tau.  (Differential-evolution moves in the unbounded coordinates, tried first, failed the
95% calibration test; see benchmarks/README.md.)  Chains are saved to an
``.npz`` file of plain numeric arrays (never pickled objects; see :func:`load_chain`) after every
block of steps, with the random state and the identity of the fit, so a run resumes where it
stopped and the same seed gives the same chain.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FitterError
from ..fit import transforms
from ..fit.engine import prepare
from ..fit.problem import build_problem
from ..fit.result import FitResult
from ..fit.solvers import SolverOptions, cost_jit, lm_solve
from ..measurement import Measurement
from ..runtime import programs
from ..runtime.shapes import CHUNK, fine_bucket
from ..runtime.x64 import x64

LOG_SIGMA_RANGE = (-30.0, 10.0)
ADAPT, ADAPT_MIN_STEPS = 500, 2000  # covariance-adapted Metropolis steps for chains this long


def stratified_subsample(m: Measurement, n: int, seed: int = 0) -> Measurement:
    """At most ``n`` samples, proportionally allocated over 90 x 90 (theta_h, theta_d) cells."""
    v = m.valid()
    if v.n_samples <= n:
        return v
    from ..io import merl

    ang = v.angles()
    cell = merl.theta_h_index(ang["theta_h"]) * 90 + merl.theta_d_index(ang["theta_d"])
    rng = np.random.default_rng(seed)
    frac = n / v.n_samples
    order = rng.permutation(v.n_samples)  # random order within each cell
    srt = order[np.argsort(cell[order], kind="stable")]  # grouped by cell
    _, start, counts = np.unique(cell[srt], return_index=True, return_counts=True)
    k = np.floor(frac * counts + rng.uniform(size=counts.size)).astype(np.int64)
    rank_in_cell = np.arange(srt.size) - np.repeat(start, counts)
    idx = srt[rank_in_cell < np.repeat(k, counts)]
    if idx.size > n:  # the random rounding can overshoot by a few: keep exactly n (a whole bucket)
        idx = rng.choice(idx, n, replace=False)
    return v.subset(np.sort(idx))


@dataclass
class Posterior:
    names: list  # parameter element labels, then "log_sigma"
    samples: np.ndarray  # (n, ndim) after burn-in and thinning
    optimum: np.ndarray  # (ndim,) the fit's optimum (and the MLE log_sigma)
    acceptance: float
    tau: np.ndarray
    ess: float
    n_steps: int
    n_walkers: int
    discard: int
    thin: int
    reduced_to: int
    full_samples: int
    optimum_shift_sigma: float
    seconds: float
    warnings: list = field(default_factory=list)
    rhat: np.ndarray | None = None
    chain_path: str | None = None

    def summary(self) -> dict:
        s = self.samples
        q = np.percentile(s, [2.5, 16, 50, 84, 97.5], axis=0)
        corr = np.corrcoef(s.T) if s.shape[0] > 2 else np.eye(s.shape[1])
        return {"names": self.names, "median": q[2].tolist(), "p16": q[1].tolist(), "p84": q[3].tolist(),
                "p2.5": q[0].tolist(), "p97.5": q[4].tolist(), "std": s.std(0, ddof=1).tolist(),
                "correlation": np.round(corr, 6).tolist()}

    def diagnostics(self) -> dict:
        return {"walkers": self.n_walkers, "steps": self.n_steps, "discard": self.discard, "thin": self.thin,
                "acceptance_fraction": self.acceptance, "tau": self.tau.tolist(), "effective_samples": self.ess,
                "reduced_to": self.reduced_to, "full_samples": self.full_samples,
                "optimum_shift_in_stderr": self.optimum_shift_sigma, "seconds": self.seconds,
                "r_hat": None if self.rhat is None else self.rhat.tolist(), "warnings": self.warnings,
                "chain": self.chain_path,
                "meaning": "posterior of the parameters given the data, with one Gaussian noise scale "
                           "(log_sigma) fitted in the loss's residual space; uniform priors inside the bounds"}


REOPTIMISE = SolverOptions(max_iter=50, lam0=0.1)  # the reduced problem's solve, from the full optimum


@programs.jit
def _log_prob(problem, X, lo, hi, log, scale, M):
    """log posterior of every walker (rows of X: physical parameters, then log_sigma); the prior is
    uniform in the physical parameters inside their bounds."""

    def one(x):
        theta, log_sigma = x[:-1], x[-1]
        inside = jnp.all((theta > lo) & (theta < hi)) & (log_sigma > LOG_SIGMA_RANGE[0]) & \
            (log_sigma < LOG_SIGMA_RANGE[1])
        u = transforms.to_unbounded_jax(jnp.clip(theta, lo + 1e-12 * (hi - lo), hi - 1e-12 * (hi - lo)), lo, hi, log)
        cost = problem.cost(u)  # sum e^2 = 2 * sum_scale * cost
        ll = scale * (-M * log_sigma - problem.sum_scale * cost / jnp.exp(2 * log_sigma))
        return jnp.where(inside & jnp.isfinite(ll), ll, -jnp.inf)

    return jax.vmap(one)(X)


@x64
def check_samplable(v: Measurement, result: FitResult) -> None:
    """Refuse, before any sampling, a posterior that has nothing to sample: no degrees of freedom
    left (the noise scale is then unknown), or data the fit reproduces exactly (a width of zero:
    emcee's walkers cannot even be spread)."""
    n_par = sum(int(np.size(p.value)) for p in result.parameters.values() if p.vary)
    n_res = v.n_samples * v.n_channels
    if n_res <= n_par:
        raise FitterError(f"uncertainty mcmc: {n_res} residuals for {n_par} parameters leave no degrees of freedom, "
                          "so the noise, and with it the posterior's width, is unknown")
    chi = (result.statistics or {}).get("chisqr")
    err = [x for p in result.parameters.values() if p.vary and p.stderr is not None
           for x in np.ravel(np.asarray(p.stderr, float)) if np.isfinite(x)]
    if (chi is not None and np.isfinite(chi) and chi <= 1e-20) or (err and max(err) <= 1e-12 * max(
            1e-300, max(abs(x) for p in result.parameters.values() for x in np.ravel(np.asarray(p.value, float))))):
        raise FitterError("uncertainty mcmc: the model reproduces the data exactly (noise-free data), so the "
                          "posterior has no width to sample; the standard errors say the same")


@x64
def sample_posterior(measurement: Measurement, result: FitResult, walkers: int = 32, steps: int = 2000,
                     seed: int = 0, reduce: int = 16384, chain_path=None, progress: bool = True,
                     block: int = 100, adapt: int | None = None) -> Posterior:
    """Sample the posterior of ``result``'s varying parameters (and a noise scale) with emcee.

    The first ``adapt`` steps (default 500 for chains of 2,000 steps or more, else 0: the stretch
    move throughout) use emcee's stretch move; their second half gives the posterior covariance ``C``,
    and the rest of the chain mixes Metropolis steps with proposal ``N(0, 2.38^2 C / d)`` (4 in 5)
    with stretch moves.  The adaptation steps are discarded, so the sampled chain is a fixed,
    valid Markov chain."""
    import emcee

    t0 = time.perf_counter()
    r = _Reduced.of(measurement, result, seed, reduce)
    warnings_list = list(r.warnings)
    x_opt, log_prob, p0 = r.walkers_start(max(int(walkers), 2 * (r.theta_opt.size + 1) + 2), seed)
    walkers, ndim = p0.shape
    adapt = (ADAPT if steps >= ADAPT_MIN_STEPS else 0) if adapt is None else max(0, min(int(adapt), steps // 2))
    path = Path(chain_path) if chain_path else None
    chain, lp_all, note = _run_chain(emcee, log_prob, p0, steps, adapt, block, seed, path, fit_identity(result),
                                     progress)
    warnings_list += note
    accept = float(np.mean(np.isfinite(lp_all[1:]) &
                           np.any(np.diff(chain, axis=0) != 0, axis=-1))) if chain.shape[0] > 1 else 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tau = emcee.autocorr.integrated_time(chain[adapt:], tol=0)
    tau = np.where(np.isfinite(tau), tau, chain.shape[0] - adapt)
    discard = adapt + min(int(2 * tau.max()), (chain.shape[0] - adapt) // 2)
    thin = max(1, int(0.5 * tau.min()))
    samples = chain[discard::thin].reshape(-1, ndim).copy()
    if r.sub.n_samples < r.full_n:  # recentre the reduced posterior on the full table's optimum
        samples[:, :-1] = np.clip(samples[:, :-1] + (r.theta_opt - r.theta_sub), r.layout.lo, r.layout.hi)
    ess = float(walkers * (chain.shape[0] - discard) / tau.max())
    if not 0.2 <= accept <= 0.5:
        warnings_list.append(f"acceptance fraction {accept:.2f} is outside 0.2-0.5")
    if chain.shape[0] < 50 * tau.max():
        warnings_list.append(f"chain of {chain.shape[0]} steps is shorter than 50 tau ({50 * tau.max():.0f}): "
                             "run longer for reliable tails")
    names = list(r.layout.names) + ["log_sigma"]
    return Posterior(names, samples, x_opt, accept, tau, ess, chain.shape[0], walkers, discard, thin,
                     r.sub.n_samples, r.full_n, r.shift, time.perf_counter() - t0, warnings_list,
                     _rhat(chain[discard:]), str(path) if path else None)


@dataclass(frozen=True)
class _Reduced:
    """The problem the chain samples: the fit's likelihood on a stratified subsample, re-optimised
    there (``theta_sub``), beside the full table's optimum (``theta_opt``) and standard errors."""

    layout: Any
    problem: Any
    sub: Measurement
    full_n: int
    theta_opt: np.ndarray
    theta_sub: np.ndarray
    u_opt: np.ndarray
    u_sub: np.ndarray
    err: np.ndarray  # the fit's standard errors, a small spread where it has none
    shift: float  # how far the reduction moves the optimum, in its own standard errors
    warnings: tuple[str, ...]

    @classmethod
    def of(cls, measurement, result: FitResult, seed: int, reduce: int) -> _Reduced:
        fix = {n: p.value for n, p in result.parameters.items() if not p.vary}
        v, model, loss, layout, _ = prepare(measurement, result.model, result.loss, fix, None,
                                            result.fitted().model.untied, seed, guess=False)
        check_samplable(v, result)
        opt = {n: np.asarray(p.value, float) for n, p in result.parameters.items()}
        layout = type(layout)(**{**layout.__dict__, "values": {**layout.values, **opt}})
        theta_opt = np.concatenate([np.ravel(opt[n]) for n in layout.slices])
        u_opt = np.asarray(layout.pack(opt), float)
        notes = ["some parameters sit at a bound: the posterior is cut by the prior there"] \
            if np.any(transforms.at_bound(u_opt)) else []
        # sigma is a function of each sample alone: weighting the subsample gives the weighted
        # table's subsample, without evaluating the model on every sample of a full table
        sub = noise_weighted(stratified_subsample(v, reduce, seed), model, result, opt)
        # finely padded (one chunk at most): the chain evaluates this one size thousands of times
        problem = build_problem(sub, model, loss, layout, result.robust, fine=fine_bucket(sub.n_samples) <= CHUNK)
        # the reduction must not move the optimum: re-optimise the reduced problem from the optimum
        u_sub = np.asarray(lm_solve(problem, u_opt, REOPTIMISE).u)
        theta_sub = layout.physical(u_sub)  # NumPy: no jitted transform to trace
        err = np.concatenate([np.ravel(np.asarray(result.parameters[n].stderr, float)) if
                              result.parameters[n].stderr is not None else np.full(np.size(opt[n]), np.nan)
                              for n in layout.slices])
        known = np.isfinite(err) & (err > 0)  # a parameter at a bound has no standard error
        err = np.where(known, err, np.abs(theta_opt) * 1e-3 + 1e-9)
        # a subsample's optimum scatters around the full one by sqrt(N/n) standard errors: expected
        # O(1) in those units; samples are recentred on the full optimum.  Unreduced, there is no
        # shift to speak of (the re-optimisation only polishes the optimum), and a parameter at a
        # bound has no error to measure it in
        shift = 0.0
        if sub.n_samples < v.n_samples and known.any():
            shift = float(np.max(np.abs(theta_sub - theta_opt)[known] /
                                 (err[known] * math.sqrt(v.n_samples / sub.n_samples))))
        if shift > 3.0:
            notes.append(f"the reduced table moves the optimum by {shift:.2f} of its own standard errors: "
                         "increase the reduction size")
        return cls(layout, problem, sub, v.n_samples, theta_opt, theta_sub, u_opt, u_sub, err, shift, tuple(notes))

    def walkers_start(self, walkers: int, seed: int):
        """``(x_opt, log_prob, p0)``: the full optimum with its noise scale, the vectorised log
        posterior (one compiled call per half-ensemble, a stored program; walkers go in as NumPy),
        and ``walkers`` starting points around the reduced optimum."""
        M = self.sub.n_samples * self.sub.n_channels
        scale = self.full_n / self.sub.n_samples
        lay, problem = self.layout, self.problem

        def log_sigma(u) -> float:
            cost = float(cost_jit(problem, np.asarray(u, float)))
            return 0.5 * math.log(max(2 * problem.sum_scale * cost / M, 1e-300))

        x_opt = np.append(self.theta_opt, log_sigma(self.u_opt))
        fixed = (np.asarray(lay.lo, float), np.asarray(lay.hi, float), np.asarray(lay.log, bool),
                 np.asarray(scale, float), np.asarray(float(M)))
        # bound once: the chain calls it thousands of times on one problem, so the program is
        # looked up and the problem's arrays are put on the device once, not at every call
        call = _log_prob.bind(problem, None, *fixed, vary=1)
        log_prob = lambda X: np.asarray(call(np.asarray(X, float)))  # noqa: E731
        # the chain samples the reduced posterior, which is centred on the reduced optimum: start
        # there (the full optimum is O(sqrt(N/n)) widths away, and burn-in would dominate the chain)
        x_sub = np.append(self.theta_sub, log_sigma(self.u_sub))
        spread = np.append(0.1 * self.err, 0.1 / math.sqrt(max(M * scale, 1)))
        lo, hi = np.append(lay.lo, LOG_SIGMA_RANGE[0]), np.append(lay.hi, LOG_SIGMA_RANGE[1])
        rng = np.random.default_rng(seed)
        p0 = np.clip(x_sub + spread * rng.standard_normal((walkers, x_sub.size)),
                     lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
        return x_opt, log_prob, p0


def _run_chain(emcee, log_prob, p0, steps: int, adapt: int, block: int, seed: int, path, fid, progress: bool):
    """The chain, in blocks saved to ``path`` (resumed from it when it holds this fit's chain):
    ``(chain, log_prob, warnings)``.

    emcee's moves, driven as ``EnsembleSampler.sample`` drives them (one random choice of move per
    step from one ``RandomState``, then the move's proposal): the same chain, step for step, as the
    sampler gives for the same seed.  The sampler itself also copies the random state into every
    step's record and converts each walker's log-probability through a Python loop, which costs
    more than the log-probability of a small fit; here the random state is read at the end of a
    block, where it is saved, and the vectorised log-probability is taken as one array."""
    walkers, ndim = p0.shape
    rng = np.random.RandomState(seed)
    chains, lps, done, start, notes = [], [], 0, p0, []
    if path is not None and path.exists():
        saved = load_chain(path)
        if saved.chain.shape[1:] == (walkers, ndim) and saved.seed == seed and saved.fit_id == fid:
            chains, lps = [saved.chain], [saved.log_prob]
            done = saved.chain.shape[0]
            start = saved.chain[-1]
            rng.set_state(saved.random_state)
        else:
            notes.append(f"{path.name} holds a chain for other settings (fit, walkers or seed): "
                         "a new chain was started and replaces it")
    from rich.progress import Progress

    model = _Ensemble(log_prob, rng)
    state = model.start(start) if done < steps else None
    moves, adapted = ([emcee.moves.StretchMove()], [1.0]), False
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("sampling posterior", total=steps, completed=min(done, steps))
        while done < steps:
            if adapt and done >= adapt and not adapted:
                moves, adapted = _adapted(emcee, np.concatenate(chains)[adapt // 2:adapt], ndim), True
            n = min(block, steps - done, (adapt - done) if done < adapt else steps)
            chain, lp, state = model.steps(*moves, state, n)
            chains.append(chain)
            lps.append(lp)
            done += n
            bar.update(task, completed=done)
            if path is not None:
                save_chain(path, np.concatenate(chains), np.concatenate(lps), rng.get_state(), seed, fid)
    return np.concatenate(chains)[:steps], np.concatenate(lps)[:steps], notes


class _Ensemble:
    """The two fields of emcee's ``Model`` that its stretch and Metropolis moves read
    (``compute_log_prob_fn`` and ``random``), and the loop of :meth:`steps`."""

    def __init__(self, log_prob, rng: np.random.RandomState):
        self.log_prob, self.random = log_prob, rng

    def compute_log_prob_fn(self, coords):
        if not np.isfinite(coords).all():
            raise FitterError("uncertainty mcmc: a walker left the finite parameter space")
        lp = np.array(self.log_prob(coords), float)  # a copy: the moves write into it
        if np.isnan(lp).any():
            raise FitterError("uncertainty mcmc: the log-probability is NaN at a walker")
        return lp, None

    def start(self, coords):
        from emcee.ensemble import walkers_independent
        from emcee.state import State

        coords = np.array(coords, float)
        if not walkers_independent(coords):
            raise FitterError("uncertainty mcmc: the walkers' start is degenerate (not linearly independent)")
        return State(coords, log_prob=self.compute_log_prob_fn(coords)[0])

    def steps(self, moves, weights, state, n: int):
        """``n`` steps from ``state``: ``(chain (n, walkers, ndim), log_prob (n, walkers), state)``."""
        chain = np.empty((n, *state.coords.shape))
        lp = np.empty((n, state.coords.shape[0]))
        for i in range(n):
            move = self.random.choice(moves, p=weights)
            state, _ = move.propose(self, state)
            chain[i], lp[i] = state.coords, state.log_prob
        return chain, lp, state


def noise_weighted(v: Measurement, model, result: FitResult, values: dict) -> Measurement:
    """The measurement with the per-sample sigma the fit used: the same likelihood as the fit's.

    ``sigma`` columns are kept; an estimated noise model ``sigma_i^2 = a^2 + (b rho_i)^2`` is
    evaluated where the fit evaluated it: at its reference (``noise.reference``, the unweighted
    optimum's parameters), or at the optimum for a fit that records none; ``none`` (or a fit from
    before noise models) leaves the residuals unweighted, as the fit did."""
    import dataclasses

    from ..fit.noise import NoiseEstimate

    noise = result.noise or {"form": "none"}
    form = noise.get("form", "none")
    if form == "sigma":
        if v.sigma is None:
            raise FitterError(f"{v.meta.source}: the fit used the file's sigma columns, and this data has none")
        return v
    if form not in ("auto", "proportional", "additive"):
        return dataclasses.replace(v, sigma=None)
    try:
        a, b = np.asarray(noise["a"], float), np.asarray(noise["b"], float)
    except (KeyError, TypeError, ValueError):
        raise FitterError("the fit's noise estimate is unreadable (noise.a, noise.b)") from None
    if a.shape != (v.n_channels,) or b.shape != (v.n_channels,) or not (np.isfinite(a).all() and
                                                                         np.isfinite(b).all()):
        raise FitterError(f"the fit's noise estimate has {a.size} channels, the data {v.n_channels}")
    at = values if noise.get("reference") is None else {**values, **noise["reference"]}
    try:
        rho = np.asarray(model(at, v.wi, v.wo), float)  # NumPy in, NumPy out (no eager conversions)
    except (KeyError, TypeError, ValueError):
        raise FitterError("the fit's noise reference (noise.reference) does not fit its model") from None
    if rho.shape != v.values.shape or not np.isfinite(rho).all():
        raise FitterError("the fit's noise reference (noise.reference) gives no finite model values")
    return dataclasses.replace(v, sigma=NoiseEstimate(form, a, b).sigma(rho))


def _adapted(emcee, burn, ndim):
    """``(moves, weights)``: a Metropolis proposal with the covariance of the burn-in samples, drawn
    for each walker on its own, 4 steps in 5, and the stretch move.  (emcee's ``GaussianMove`` with
    a full covariance draws one step and moves every walker by it: the walkers then moved together,
    the 32 of them worth about 3, and the effective sample size computed as if they were
    independent was 10x too large.)"""
    cov = np.cov(burn.reshape(-1, ndim).T) * 2.38 ** 2 / ndim
    cov += np.eye(ndim) * 1e-12 * np.maximum(np.diag(cov).max(), 1e-300)
    chol = np.linalg.cholesky(cov)

    def propose(x0, rng):  # symmetric: no proposal ratio
        return x0 + rng.standard_normal(x0.shape) @ chol.T, np.zeros(len(x0))

    return [emcee.moves.MHMove(propose), emcee.moves.StretchMove()], [0.8, 0.2]


CHAIN_SCHEMA = "fitter.chain/1"


@dataclass(frozen=True)
class SavedChain:
    """A chain file's contents: plain arrays and numbers only (never pickled objects)."""

    chain: np.ndarray  # (steps, walkers, ndim)
    log_prob: np.ndarray  # (steps, walkers)
    seed: int
    fit_id: str
    random_state: tuple  # numpy RandomState.get_state(): ("MT19937", keys, pos, has_gauss, gauss)


def fit_identity(result: FitResult) -> str:
    """What a chain belongs to: the data, model, loss and optimum of the fit."""
    import hashlib
    import json

    blob = json.dumps({"data": result.data.get("sha256"), "model": result.model, "loss": result.loss,
                       "robust": result.robust,
                       "values": {n: p.value for n, p in result.parameters.items()}}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def save_chain(path: Path, chain, log_prob, random_state, seed: int, fit_id: str) -> None:
    """Write a chain atomically as an ``.npz`` of plain numeric arrays (no pickle)."""
    from ..runtime.atomic import atomic_path

    name, keys, pos, has_gauss, gauss = random_state
    if name != "MT19937":
        raise ValueError(f"unexpected bit generator {name}")
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, schema=np.asarray(CHAIN_SCHEMA), chain=np.asarray(chain, np.float64),
                     log_prob=np.asarray(log_prob, np.float64), seed=np.asarray(seed, np.int64),
                     fit_id=np.asarray(fit_id), rng_keys=np.asarray(keys, np.uint32),
                     rng_pos=np.asarray(pos, np.int64), rng_has_gauss=np.asarray(has_gauss, np.int64),
                     rng_gauss=np.asarray(gauss, np.float64))


def load_chain(path) -> SavedChain:
    """Read a chain written by :func:`save_chain`; anything else is refused with one line.

    The file is opened with ``allow_pickle=False``, so an object array (the way a crafted file
    would run code) cannot be loaded at all, and every entry's dtype and shape is checked."""
    import zipfile

    path = Path(path)
    bad = lambda why: FitterError(f"{path}: not a fitter chain file ({why}); delete it or choose "  # noqa: E731
                                  "another output name")
    expect = {"schema": ("U", 0), "chain": ("f", 3), "log_prob": ("f", 2), "seed": ("i", 0), "fit_id": ("U", 0),
              "rng_keys": ("u", 1), "rng_pos": ("i", 0), "rng_has_gauss": ("i", 0), "rng_gauss": ("f", 0)}
    try:
        with np.load(path, allow_pickle=False) as z:
            if set(z.files) != set(expect):
                raise bad(f"entries {sorted(z.files)}")
            arrays = {}
            for key, (kind, ndim) in expect.items():
                a = z[key]
                if a.dtype.kind != kind or a.ndim != ndim:
                    raise bad(f"entry '{key}' is {a.dtype} with {a.ndim} dimensions")
                arrays[key] = a
    except FitterError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise bad(str(e).splitlines()[0] if str(e) else type(e).__name__) from None
    if str(arrays["schema"]) != CHAIN_SCHEMA:
        raise bad(f"schema '{arrays['schema']}'")
    chain, lp = arrays["chain"], arrays["log_prob"]
    if lp.shape != chain.shape[:2] or arrays["rng_keys"].shape != (624,) or not np.isfinite(chain).all():
        raise bad("inconsistent shapes or non-finite samples")
    state = ("MT19937", arrays["rng_keys"].astype(np.uint32), int(arrays["rng_pos"]),
             int(arrays["rng_has_gauss"]), float(arrays["rng_gauss"]))
    return SavedChain(chain.astype(np.float64), lp.astype(np.float64), int(arrays["seed"]),
                      str(arrays["fit_id"]), state)


def _rhat(chain):
    """ArviZ's rank-normalised split R-hat per parameter, where ArviZ is installed."""
    try:
        import arviz as az  # pyright: ignore[reportMissingImports]
    except ImportError:
        return None
    try:
        return np.asarray([float(az.rhat(np.ascontiguousarray(chain[:, :, j].T))) for j in range(chain.shape[2])])
    except Exception:  # ArviZ's API moves between major versions; R-hat is optional
        return None


def attach(result: FitResult, post: Posterior) -> FitResult:
    """The fit result with each parameter's posterior summary and the diagnostics added."""
    import dataclasses

    s = post.summary()
    params = dict(result.parameters)
    flat = []
    for name, p in params.items():
        idx = [i for i, lab in enumerate(post.names) if lab == name or lab.startswith(name + "[")]
        if not idx:
            continue
        pick = lambda key, idx=idx, p=p: [s[key][i] for i in idx] if p.per_channel else s[key][idx[0]]  # noqa: E731
        spread = [flat_fraction(s["p2.5"][i], s["p97.5"][i], p.min, p.max) for i in idx]
        flat += [post.names[i] for i, f in zip(idx, spread, strict=False) if f > FLAT_FRACTION]
        undetermined = any(f > FLAT_FRACTION for f in spread)
        params[name] = dataclasses.replace(
            p, posterior={k: pick(k) for k in ("median", "p16", "p84", "p2.5", "p97.5", "std")},
            determined=p.determined and not undetermined)
    extra = dict(result.extra)
    extra["posterior"] = {"diagnostics": post.diagnostics(), "correlation": {"names": post.names,
                                                                            "matrix": s["correlation"]},
                          "noise_scale_log_sigma": {"median": s["median"][-1], "std": s["std"][-1]}}
    # a posterior sampled again (a longer chain, another seed) replaces the earlier one's warnings
    warns = tuple(w for w in result.warnings if not w.startswith("posterior: ")) + \
        tuple(f"posterior: {w}" for w in post.warnings)
    if flat:
        warns += (f"posterior: {', '.join(flat)} not determined: the 95% interval covers more than "
                  f"{100 * FLAT_FRACTION:.0f}% of the allowed range (the data hardly constrain it)",)
    return dataclasses.replace(result, parameters=params, extra=extra, warnings=warns)


FLAT_FRACTION = 0.5


def flat_fraction(lo, hi, lower, upper) -> float:
    """The share of a parameter's allowed range that its 95% interval covers (log scale where the
    range spans more than a decade and is positive): near 1 for a flat posterior."""
    lo, hi, lower, upper = (float(x) for x in (lo, hi, lower, upper))
    if lower > 0 and upper / lower > 10:
        lo, hi, lower, upper = (math.log(max(x, 1e-300)) for x in (lo, hi, lower, upper))
    return (hi - lo) / (upper - lower) if upper > lower else 0.0


def check_data(result: FitResult, measurement: Measurement):
    if result.data.get("sha256") and measurement.sha256() != result.data["sha256"]:
        raise FitterError(f"{measurement.meta.source}: this is not the data the fit was made on "
                          f"(sha256 differs from {result.data['sha256'][:16]}...)")
