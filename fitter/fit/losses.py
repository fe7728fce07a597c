"""Losses and metrics.  One registry; each result records the definition it used.

A loss maps the model's and the data's BRDF values (1/sr) to residuals ``r`` whose sum of squares
is minimised.  ``x = rho cos(theta_i)`` is the reflected radiance per unit irradiance (the
quantity the seed's shaders output, up to pi), ``w`` a per-sample weight:

==========  =====================================================================================
ngan        ``sqrt(w sa) (x_m - x_d)``, ``sa`` the solid angle each sample stands for (Ngan et al.
            2005); metric ``sqrt(sum sa (x_m - x_d)^2 / sum sa)``
log         ``sqrt(w) (log(1 + x_m) - log(1 + x_d))`` (Low et al. 2012)
cuberoot    ``sqrt(w) ((x_m + e)^(1/3) - (x_d + e)^(1/3))``, ``e = 1e-8`` keeps the derivative
            finite at 0 (Fores et al. 2012)
relative    ``sqrt(w) (rho_m - rho_d) / (rho_d + 1e-4)``
l2          ``sqrt(w) (rho_m - rho_d)``
==========  =====================================================================================

The reported metrics are the root mean squares of these residuals with ``w = 1`` (solid-angle
weighted for ``ngan``), over all valid samples and channels, so they compare with published
numbers whatever loss was minimised.  With per-sample ``sigma``, residuals are divided by the
standard deviation propagated through the loss's transform (a chi-square in that space).
A robust option (``huber`` or ``cauchy`` with scale ``f``) replaces ``r`` by
``f sqrt(2 rho(r^2 / f^2))`` with ``rho`` as in scipy.optimize.least_squares.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..runtime import programs
from ..runtime.registry import Registry
from ..runtime.shapes import CHUNK, bucket, pad_rows

CUBE_EPS = 1e-8
REL_FLOOR = 1e-4


@dataclass(frozen=True)
class Loss:
    name: str
    definition: str
    transform: Callable  # (rho, cos_i) -> transformed value T
    derivative: Callable  # dT/drho at (rho, cos_i), for sigma propagation
    solid_angle: bool = False
    relative: bool = False

    def trace_key(self) -> tuple | None:
        """What traced code depends on (for :mod:`fitter.runtime.programs`); None when the transform or
        its derivative is code from outside fitter."""
        code = (programs.code_id(self.transform), programs.code_id(self.derivative))
        return None if None in code else (self.name, self.definition, self.solid_angle, self.relative, code)

    def residual(self, rho_m, rho_d, cos_i, sqrt_w, sigma=None):
        if self.relative:
            r = (rho_m - rho_d) / (rho_d + REL_FLOOR)
            scale = None if sigma is None else sigma / (rho_d + REL_FLOOR)
        else:
            r = self.transform(rho_m, cos_i) - self.transform(rho_d, cos_i)
            scale = None if sigma is None else jnp.abs(self.derivative(rho_d, cos_i)) * sigma
        if scale is not None:
            r = r / jnp.maximum(scale, 1e-300)
        return sqrt_w * r


def _cbrt(x):
    """``x^(1/3)`` for ``x > 0`` as ``exp(log(x) / 3)``: XLA's float64 ``cbrt`` is several times
    slower on the CPU, for values within 1.1e-15 relative of it (tested)."""
    return jnp.exp(jnp.log(x) * (1.0 / 3.0))


LOSSES: Registry[Loss] = Registry("loss")
_ident = lambda rho, c: rho  # noqa: E731
_one = lambda rho, c: jnp.ones_like(rho)  # noqa: E731
for _loss in (
    Loss("ngan", "sqrt(sa) (rho_m cos_i - rho_d cos_i), sa = solid angle per sample (Ngan et al. 2005)",
         lambda rho, c: rho * c, lambda rho, c: c, solid_angle=True),
    Loss("log", "log(1 + rho_m cos_i) - log(1 + rho_d cos_i) (Low et al. 2012)",
         lambda rho, c: jnp.log1p(jnp.maximum(rho * c, -0.999999)), lambda rho, c: c / (1 + rho * c)),
    Loss("cuberoot", f"(rho_m cos_i + {CUBE_EPS:g})^(1/3) - (rho_d cos_i + {CUBE_EPS:g})^(1/3) (Fores et al. 2012)",
         lambda rho, c: _cbrt(jnp.maximum(rho * c, 0.0) + CUBE_EPS),
         lambda rho, c: c / (3 * _cbrt(jnp.maximum(rho * c, 0) + CUBE_EPS) ** 2)),
    Loss("relative", f"(rho_m - rho_d) / (rho_d + {REL_FLOOR:g})", _ident, _one, relative=True),
    Loss("l2", "rho_m - rho_d", _ident, _one),
):
    LOSSES.register(_loss.name, _loss)

METRICS = ("ngan", "log", "cuberoot", "relative", "l2")


def robustify(r, kind: str | None, f_scale: float):
    if kind in (None, "none"):
        return r
    z = (r / f_scale) ** 2
    if kind == "huber":
        rho = jnp.where(z <= 1, z, 2 * jnp.sqrt(jnp.maximum(z, 1e-300)) - 1)
    elif kind == "cauchy":
        rho = jnp.log1p(z)
    else:
        from ..errors import UnknownNameError

        raise UnknownNameError("robust loss", kind, ("none", "huber", "cauchy"))
    # r * sqrt(rho(z) / z), with the limit 1 at z -> 0
    ratio = jnp.where(z > 1e-12, rho / jnp.maximum(z, 1e-300), 1.0)
    return r * jnp.sqrt(ratio)


def metrics(rho_m, rho_d, cos_i, solid_angle, mask) -> dict[str, float]:
    """All metrics (see module docstring), arrays (N, C), mask (N,); the rows are padded to a bucket
    length (masked out) so that one executable serves every table size."""
    n = len(mask)
    t = bucket(n)
    out = _metrics(*(pad_rows(np.asarray(a, float), t) for a in (rho_m, rho_d, cos_i, solid_angle)),
                   pad_rows(np.asarray(mask, bool), t, False))
    return {k: float(v) for k, v in out.items()}


@programs.jit
def _metrics(rho_m, rho_d, cos_i, solid_angle, mask):
    # in steps of one chunk (a bucket length is a whole number of them): every metric's sums in
    # one pass whose arrays stay in the CPU's cache, where whole-array operations stream the
    # table through memory once per metric
    K = min(CHUNK, rho_m.shape[0])

    def step(carry, k):
        rm, rd, ci, sa, mk = (jax.lax.dynamic_slice_in_dim(a, k * K, K) for a in (rho_m, rho_d, cos_i, solid_angle, mask))
        m = mk[:, None] * jnp.ones_like(rd)
        w = sa[:, None] * m
        weights = [w if LOSSES[name].solid_angle else m for name in METRICS]
        num = jnp.stack([(wt * LOSSES[name].residual(rm, rd, ci[:, None], 1.0) ** 2).sum()
                         for name, wt in zip(METRICS, weights, strict=True)])
        return (carry[0] + num, carry[1] + jnp.stack([wt.sum() for wt in weights])), None

    zeros = jnp.zeros(len(METRICS))
    (num, den), _ = jax.lax.scan(step, (zeros, zeros), jnp.arange(rho_m.shape[0] // K))
    rms = jnp.sqrt(num / jnp.maximum(den, 1e-300))
    return {name: rms[i] for i, name in enumerate(METRICS)}
