"""The measurement-noise model: what the standard errors, the posterior and the verdict assume.

Without per-sample sigma in the file, each channel's samples are taken as independent with

    sigma_i^2 = a^2 + (b rho_i)^2

an additive floor ``a`` (1/sr: detector and stray-light noise) and a proportional part ``b`` (a
fraction of the value: source and gain fluctuations), evaluated at the *model* value ``rho_i``
(never at the noisy datum, which would weight samples by their own noise and bias the fit).
``a`` and ``b`` are estimated per channel by maximum likelihood from the residuals of a
preliminary fit, then the model is refitted with weights ``1 / sigma_i^2`` propagated into the
loss's residual space (iteratively reweighted least squares: the weights come from the previous
fit, so the estimating equations stay unbiased).  The forms:

=============  =================================================================================
auto           a and b both estimated (the default without sigma columns)
proportional   b only (a fixed at 1e-6 of the median value, to keep zero-valued samples finite)
additive       a only (b = 0): homoscedastic in rho
sigma          the file's own sigma columns (the default when it has them)
none           no weighting: residuals taken as homoscedastic in the loss's own space
=============  =================================================================================

The result records the form, the estimates and how they were obtained (``FitResult.noise``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from ..settings import NOISE

NOISE_MODELS = NOISE  # the one list of noise forms (fitter.settings)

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


def estimate(residuals, model_values, form: str = "auto", seed: int = 0) -> NoiseEstimate:
    """Maximum-likelihood ``a``, ``b`` per channel from residuals ``d - rho`` and model values
    ``rho`` (both (N, C), 1/sr)."""
    e = np.asarray(residuals, float)
    m = np.abs(np.asarray(model_values, float))
    n = e.shape[0]
    if n > MAX_SAMPLES:
        idx = np.random.default_rng(seed).choice(n, MAX_SAMPLES, replace=False)
        e, m = e[idx], m[idx]
    C = e.shape[1]
    a, b = np.zeros(C), np.zeros(C)
    for c in range(C):
        scale = max(float(np.median(m[:, c])), float(np.mean(m[:, c])) * 1e-3, 1e-300)
        a_floor = A_FLOOR * scale
        e2, m2 = e[:, c] ** 2, m[:, c] ** 2
        rms = float(np.sqrt(np.mean(e2)))
        if form == "additive":
            a[c], b[c] = max(rms, a_floor), 0.0
            continue
        rel = float(np.sqrt(np.mean(e2 / np.maximum(m2, scale ** 2 * 1e-4))))
        start = np.log([max(0.3 * rms, a_floor), max(rel, B_MIN)])
        lo_a, hi_a = np.log(a_floor), np.log(max(100 * rms, 10 * a_floor))
        bounds = [(lo_a, hi_a), (np.log(B_MIN), np.log(B_MAX))]
        start = np.clip(start, [bd[0] for bd in bounds], [bd[1] for bd in bounds])
        if form == "proportional":
            def prop(t, lo_a=lo_a, e2=e2, m2=m2):
                f, g = _neg_log_lik([lo_a, t[0]], e2, m2, form)
                return f, g[1:]

            res = minimize(prop, start[1:], jac=True, method="L-BFGS-B", bounds=bounds[1:])
            a[c], b[c] = a_floor, float(np.exp(res.x[0]))
        else:
            res = minimize(_neg_log_lik, start, args=(e2, m2, form), jac=True, method="L-BFGS-B", bounds=bounds)
            a[c], b[c] = float(np.exp(res.x[0])), float(np.exp(res.x[1]))
            a[c] = max(a[c], a_floor)
    return NoiseEstimate(form, a, b, int(e.shape[0]))


def negligible(residuals, values, tol: float = 1e-9) -> bool:
    """Residuals at rounding level (exact synthetic data): there is no noise to estimate, and
    weights from a zero noise estimate would only amplify round-off."""
    e = np.asarray(residuals, float)
    scale = np.maximum(np.median(np.abs(np.asarray(values, float)), axis=0), 1e-300)
    return bool(np.all(np.sqrt(np.mean(e * e, axis=0)) <= tol * scale))


def provisional(values) -> NoiseEstimate:
    """Weights for the first (basin-finding) solve, before any residual exists: 5% of the value
    with a floor at 1% of each channel's median, i.e. close to a relative loss."""
    d = np.abs(np.asarray(values, float))
    med = np.maximum(np.median(d, axis=0), 1e-300)
    return NoiseEstimate("provisional", 0.05 * 0.01 * med, np.full(d.shape[1], 0.05), d.shape[0],
                         ("provisional weights for the first solve",))


def changed(old: NoiseEstimate, new: NoiseEstimate, rho, tol: float = 0.1) -> bool:
    """Whether the sigma the two estimates give at ``rho`` differ by more than ``tol`` anywhere.

    In each channel the ratio ``sqrt((a1^2 + b1^2 x) / (a0^2 + b0^2 x))`` is monotone in
    ``x = rho^2``, so its extremes over the samples are at the smallest and the largest ``|rho|``:
    two values per channel decide it, not a sigma for each of the samples."""
    r = np.abs(np.asarray(rho, float))
    ends = np.stack([r.min(axis=0), r.max(axis=0)])
    s0, s1 = old.sigma(ends), new.sigma(ends)
    return bool(np.max(np.abs(s1 / np.maximum(s0, 1e-300) - 1.0)) > tol)
