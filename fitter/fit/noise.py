"""The measurement-noise model: what the standard errors, the posterior and the verdict assume.

Without per-sample sigma in the file, each channel's samples are taken as independent with

    sigma_i^2 = a^2 + (b rho_i)^2

an additive floor ``a`` (1/sr: detector and stray-light noise) and a proportional part ``b`` (a
fraction of the value: source and gain fluctuations).  ``rho_i`` is a *reference* value of the
sample, the model value at the unweighted optimum, fixed for the whole fit: never the noisy
datum (which would weight samples by their own noise and bias the fit), and never the model
value of the candidate being judged, which would let a larger model value lower its own weight
(a misfit that overshoots a specular peak then pays at most ``1 / b^2`` per sample there, and
``b`` grows to excuse it: on a copper table fitted with Blinn-Phong, to 48%).

With the reference fixed, the fit is one maximum-likelihood problem in the BRDF parameters and
``(a, b)`` together, the Gaussian ``-log L = sum(log sigma_i^2 + e_i^2 / sigma_i^2) / 2``, and it is
solved by alternating its two blocks: ``(a, b)`` per channel at their maximum for the current
residuals, then the BRDF parameters by the weighted least squares that is the same likelihood
for those ``(a, b)``.  Each step lowers the one criterion, so the alternation ends at its
optimum, and every comparison of candidates (starts, basins) uses it (:func:`profiled_nll`).
The estimate after the first round is held within what the unweighted optimum's residuals imply
(``cap``): a fit cannot excuse a misfit by a noise larger than the plain fit needs.  The forms:

=============  =================================================================================
auto           a and b both estimated (the default without sigma columns)
proportional   b only (a fixed at 1e-6 of the median value, to keep zero-valued samples finite)
additive       a only (b = 0): homoscedastic in rho
sigma          the file's own sigma columns (the default when it has them)
none           no weighting: residuals taken as homoscedastic in the loss's own space
=============  =================================================================================

The result records the form, the estimates, the reference and how they were obtained
(``FitResult.noise``).
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np

from ..runtime.shapes import by_column
from .defaults import NOISE

NOISE_MODELS = NOISE  # the one list of noise forms (fitter.fit.defaults)

A_FLOOR = 1e-6  # additive floor, relative to a channel's median |value|, for "proportional"
B_MIN, B_MAX = 1e-7, 20.0
MAX_SAMPLES = 50_000  # residuals used for the estimate (a seeded subsample beyond this: b to about 0.3%)


@dataclass(frozen=True)
class NoiseEstimate:
    """Per-channel noise parameters: ``sigma_i^2 = a_c^2 + (b_c rho_i)^2``."""

    form: str
    a: np.ndarray  # (C,) 1/sr
    b: np.ndarray  # (C,) fraction of the value
    n_used: int = 0
    notes: tuple[str, ...] = field(default_factory=tuple)

    def sigma(self, rho) -> np.ndarray:
        """``(N, C)`` standard deviations at model values ``rho`` (N, C)."""
        rho = np.abs(np.asarray(rho, float))
        return np.sqrt(self.a[None, :] ** 2 + (self.b[None, :] * rho) ** 2)

    @property
    def n_params(self) -> int:
        return {"auto": 2, "proportional": 1, "additive": 1}.get(self.form, 0) * len(self.a)

    def to_json(self) -> dict:
        return {"form": self.form, "formula": "sigma_i^2 = a^2 + (b rho_i)^2 (rho_i the model value)",
                "a": [float(x) for x in self.a], "b": [float(x) for x in self.b],
                "estimated_from": self.n_used, "notes": list(self.notes)}


def _neg_log_lik(theta, e2, m2, form):
    """``(-log L, its gradient)`` in ``(log a, log b)``: ``var = a^2 + b^2 m^2``, and
    ``d(-log L)/d var_i = (1 / var_i - e_i^2 / var_i^2) / 2`` (an analytic gradient: L-BFGS-B
    then needs one evaluation per step, not three)."""
    la, lb = theta
    A = np.exp(2 * la) if form != "proportional" else 0.0
    B = np.exp(2 * lb) if form != "additive" else 0.0
    var = np.maximum(A + B * m2, 1e-300)
    inv = np.reciprocal(var)
    q = e2 * inv
    f = 0.5 * (np.sum(np.log(var)) + np.sum(q))
    w = inv * (1.0 - q)  # twice d(-log L)/d var_i
    return f, np.array([A * np.sum(w), B * np.sum(w * m2)])  # not np.dot: BLAS threads fight XLA's


def _hessian(theta, e2, m2, form):
    """The Hessian of :func:`_neg_log_lik` in ``(log a, log b)``: with ``w = 1/v - e^2/v^2`` and
    ``q = dw/dv = -1/v^2 + 2 e^2/v^3``, ``dv/d log a = 2A`` and ``dv/d log b = 2B m^2``."""
    la, lb = theta
    A = np.exp(2 * la) if form != "proportional" else 0.0
    B = np.exp(2 * lb) if form != "additive" else 0.0
    inv = np.reciprocal(np.maximum(A + B * m2, 1e-300))
    w = inv * (1.0 - e2 * inv)
    q = inv * inv * (2.0 * e2 * inv - 1.0)
    qm = q * m2
    h_aa = 2 * A * A * np.sum(q) + 2 * A * np.sum(w)
    h_ab = 2 * A * B * np.sum(qm)
    h_bb = 2 * B * B * np.sum(qm * m2) + 2 * B * np.sum(w * m2)
    return np.array([[h_aa, h_ab], [h_ab, h_bb]])


def minimise_likelihood(e2, m2, form, start, lo, hi, free, max_iter=200):
    """``(log a, log b)`` minimising :func:`_neg_log_lik` in the box ``[lo, hi]`` over the ``free``
    coordinates (the others stay at ``start``): Newton steps on the free coordinates not held at
    a bound, damped Levenberg-Marquardt fashion until they lower the likelihood, projected into
    the box.  Two parameters need no general optimiser (and SciPy's would cost a fit its import)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    x = np.clip(np.asarray(start, float), lo, hi)
    free = np.asarray(free, bool)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # extreme trials are rejected below
        return _newton_in_box(e2, m2, form, x, lo, hi, free, max_iter)


def _newton_in_box(e2, m2, form, x, lo, hi, free, max_iter):
    f, g = _neg_log_lik(x, e2, m2, form)
    lam = 1e-3
    for _ in range(max_iter):
        g = np.where(free, g, 0.0)
        held = ((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0))
        act = free & ~held
        if not act.any():
            break
        H = _hessian(x, e2, m2, form)[np.ix_(act, act)]
        scale = np.maximum(np.abs(np.diag(H)), 1e-300)
        moved = converged = False
        while lam < 1e12:
            M = H + lam * np.diag(scale)
            try:
                step = -np.linalg.solve(M, g[act])
                if not np.all(np.isfinite(step)) or step @ g[act] >= 0:
                    raise np.linalg.LinAlgError
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            x_new = x.copy()
            x_new[act] = np.clip(x[act] + step, lo[act], hi[act])
            f_new, g_new = _neg_log_lik(x_new, e2, m2, form)
            if np.isfinite(f_new) and f_new <= f:
                moved = bool(np.any(x_new != x))
                converged = f - f_new <= 1e-13 * max(abs(f), 1.0) or np.max(np.abs(x_new - x)) < 1e-10
                x, f, g = x_new, f_new, g_new
                lam = max(lam / 10.0, 1e-12)
                break
            lam *= 10.0
        if not moved or converged:
            break
    return x


def _drawn(seed: int, *arrays):
    """The rows an estimate uses of each array: a seeded subsample of :data:`MAX_SAMPLES` rows
    (the same rows for arrays of one length), or all of them."""
    n = arrays[0].shape[0]
    if n <= MAX_SAMPLES:
        return arrays
    idx = np.random.default_rng(seed).choice(n, MAX_SAMPLES, replace=False)
    return tuple(a[idx] for a in arrays)


def _samples(seed, values, model_values, reference):
    """``(data, model values, reference)`` on the estimate's rows; the reference is the model
    values where none is given."""
    if reference is None:
        d, m = _drawn(seed, np.asarray(values, float), np.asarray(model_values, float))
        return d, m, m
    return _drawn(seed, np.asarray(values, float), np.asarray(model_values, float), np.asarray(reference, float))


def estimate_at(values, model_values, form: str = "auto", seed: int = 0, reference=None,
                cap: NoiseEstimate | None = None) -> NoiseEstimate:
    """:func:`estimate` from the data and the model values (sigma at ``reference``, the model
    values where it is None): the same samples, drawn before the residuals are formed (no
    data-sized temporaries for the 50,000 rows it reads)."""
    d, m, r = _samples(seed, values, model_values, reference)
    return estimate(d - m, r, form, seed, cap)


def estimate(residuals, model_values, form: str = "auto", seed: int = 0,
             cap: NoiseEstimate | None = None) -> NoiseEstimate:
    """Maximum-likelihood ``a``, ``b`` per channel from residuals ``d - rho`` and the values
    ``rho`` sigma is evaluated at (both (N, C), 1/sr); with ``cap``, ``a`` and ``b`` at most
    that estimate's (the maximum within that box)."""
    e, m = _drawn(seed, np.asarray(residuals, float), np.asarray(model_values, float))
    m = np.abs(m)
    C = e.shape[1]
    a, b = np.zeros(C), np.zeros(C)
    for c in range(C):
        scale = max(float(np.median(m[:, c])), float(np.mean(m[:, c])) * 1e-3, 1e-300)
        a_floor = A_FLOOR * scale
        e2, m2 = e[:, c] ** 2, m[:, c] ** 2
        rms = float(np.sqrt(np.mean(e2)))
        if form == "additive":
            a[c], b[c] = max(rms, a_floor), 0.0
            if cap is not None:
                a[c] = max(min(a[c], float(cap.a[c])), a_floor)
            continue
        rel = float(np.sqrt(np.mean(e2 / np.maximum(m2, scale ** 2 * 1e-4))))
        start = np.log([max(0.3 * rms, a_floor), max(rel, B_MIN)])
        lo_a, hi_a = np.log(a_floor), np.log(max(100 * rms, 10 * a_floor))
        lo_b, hi_b = np.log(B_MIN), np.log(B_MAX)
        if cap is not None:
            hi_a = max(min(hi_a, np.log(max(float(cap.a[c]), 1e-300))), lo_a)
            hi_b = max(min(hi_b, np.log(max(float(cap.b[c]), 1e-300))), lo_b)
        bounds = [(lo_a, hi_a), (lo_b, hi_b)]
        start = np.clip(start, [bd[0] for bd in bounds], [bd[1] for bd in bounds])
        proportional = form == "proportional"
        if proportional:
            start[0] = lo_a
        x = minimise_likelihood(e2, m2, form, start, [bd[0] for bd in bounds], [bd[1] for bd in bounds],
                                [not proportional, True])
        a[c], b[c] = (a_floor if proportional else max(float(np.exp(x[0])), a_floor)), float(np.exp(x[1]))
    return NoiseEstimate(form, a, b, int(e.shape[0]))


_MEDIANS: dict[int, tuple] = {}


def median_abs(values) -> np.ndarray:
    """Each channel's median ``|value|``, remembered for the read-only array it was computed for
    (a measurement's: a fit asks for it of the same values several times)."""
    key = id(values)
    hit = _MEDIANS.get(key)
    if hit is not None and hit[0]() is values:
        return hit[1]
    med = by_column(np.median, np.abs(np.asarray(values, float)))
    if isinstance(values, np.ndarray) and not values.flags.writeable:
        if len(_MEDIANS) >= 8:
            _MEDIANS.clear()
        _MEDIANS[key] = (weakref.ref(values), med)
    return med


EXACT_RMS = 1e-4  # relative residual RMS below which data are exact: a tenth of the best gonioreflectometer's


def negligible(residuals, values, tol: float = EXACT_RMS) -> bool:
    """Residuals at the data's rounding level (exact synthetic data, a renderer's single-precision
    output with its 7 digits, a model tabulated to the table's precision): there is no noise to
    estimate, and weights from such an estimate would only amplify round-off and discretisation.

    Each residual is taken relative to its sample's value, or to the channel's median value for a
    sample below it, and the RMS of those must be below ``tol``: a table spans six orders of
    magnitude, and a float32 rounding of its specular peak (1e-7 of 500 /sr) is far above a tenth
    of a gonioreflectometer's precision at its median value, though it is no noise.  Proportional
    noise shows as its own size, additive noise as its size over the median."""
    e = np.asarray(residuals, float)
    floor = np.maximum(median_abs(values), 1e-300)
    rel = e / np.maximum(np.abs(np.asarray(values, float)), floor)
    return bool(np.all(np.sqrt(by_column(lambda x: np.einsum("i,i->", x, x), rel) / len(rel)) <= tol))


def profiled_nll(values, model_values, form: str = "auto", seed: int = 0, reference=None) -> float:
    """The Gaussian negative log-likelihood of the data at the model values with the noise
    parameters at their maximum-likelihood estimate for those residuals (``sum(log var + e^2 /
    var) / 2`` over the estimate's samples, constants dropped), sigma evaluated at ``reference``
    (the model values where it is None).  One number for comparing candidate optima of one data
    set under one noise form and one reference: unlike each candidate's own weighted cost, it
    cannot be lowered by a misfit that inflates its own noise estimate (a channel's proportional
    part grown to excuse the samples it misses pays for it in ``log var``), and with a common
    reference no candidate's sigma depends on its own values."""
    return profiled(values, model_values, form, seed, reference)[0]


def profiled(values, model_values, form: str = "auto", seed: int = 0, reference=None) -> tuple[float, NoiseEstimate]:
    """:func:`profiled_nll` and the noise estimate it is at."""
    d, m, r = _samples(seed, values, model_values, reference)
    est = estimate(d - m, r, form, seed)
    return _nll(d, m, r, est), est


def nll_given(est: NoiseEstimate, values, model_values, seed: int = 0, reference=None) -> float:
    """:func:`profiled_nll` with the noise parameters held at ``est`` instead of estimated: at
    least the profiled value at the same model values (which minimises over them), and equal to
    it where ``est`` is their estimate; no estimate is made, so it costs a pass over the rows."""
    d, m, r = _samples(seed, values, model_values, reference)
    return _nll(d, m, r, est)


def _nll(d, m, r, est: NoiseEstimate) -> float:
    var = np.maximum(est.sigma(r) ** 2, 1e-300)
    return float(0.5 * np.sum(np.log(var) + (d - m) ** 2 / var))


def changed(old: NoiseEstimate, new: NoiseEstimate, rho, tol: float = 0.1) -> bool:
    """Whether the sigma the two estimates give at ``rho`` differ by more than ``tol`` anywhere.

    In each channel the ratio ``sqrt((a1^2 + b1^2 x) / (a0^2 + b0^2 x))`` is monotone in
    ``x = rho^2``, so its extremes over the samples are at the smallest and the largest ``|rho|``:
    two values per channel decide it, not a sigma for each of the samples."""
    r = np.abs(np.asarray(rho, float))
    ends = np.stack([by_column(np.min, r), by_column(np.max, r)])
    s0, s1 = old.sigma(ends), new.sigma(ends)
    return bool(np.max(np.abs(s1 / np.maximum(s0, 1e-300) - 1.0)) > tol)
