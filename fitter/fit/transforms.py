"""Bounds by reparameterisation: the one place where a bounded parameter becomes unbounded.

``linear`` scale: ``p = lo + (hi - lo) * sigmoid(u)``.
``log`` scale:    ``p = exp(log lo + (log hi - log lo) * sigmoid(u))`` (positive, scale-free).
Solvers work on ``u``; the physical value never leaves its bounds.  The one solver that takes
bounds natively (``jaxopt-lbfgsb``) gets the same bounds in physical space from here too.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

U_EDGE = 14.0  # |u| beyond this is "at the bound" (sigmoid within 1e-6 of 0 or 1)
U_SNAP = 10.0  # an LM step into the tail beyond this (within 4.5e-5 of the range from a bound) pins the element
U_PIN = 40.0  # where a solver pins an element at a bound: within 4e-18 of it, and so is its slope


@jax.jit
def to_physical(u, lo, hi, log):
    """u (unbounded) -> physical value in [lo, hi]; arrays broadcast; ``log`` is a bool array."""
    a = jnp.where(log, jnp.log(jnp.maximum(lo, 1e-300)), lo)
    b = jnp.where(log, jnp.log(jnp.maximum(hi, 1e-300)), hi)
    t = a + (b - a) * jax.nn.sigmoid(u)
    return jnp.where(log, jnp.exp(t), t)


def sigmoid_host(u):
    e = np.exp(-np.abs(u))  # never overflows, on either side
    return np.where(u >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


def _ends(lo, hi, log):
    lo, hi, log = np.asarray(lo, float), np.asarray(hi, float), np.asarray(log, bool)
    return np.where(log, np.log(np.maximum(lo, 1e-300)), lo), np.where(log, np.log(np.maximum(hi, 1e-300)), hi), log


def to_physical_host(u, lo, hi, log) -> np.ndarray:
    """:func:`to_physical` in NumPy, for concrete ``u`` on the host (a result's values, a
    covariance's map): the jitted one is a compiled program per process for thirteen numbers."""
    a, b, log = _ends(lo, hi, log)
    t = a + (b - a) * sigmoid_host(np.asarray(u, float))
    return np.where(log, np.exp(t), t)


def dphysical_du_host(u, lo, hi, log) -> np.ndarray:
    """The derivative of :func:`to_physical` (elementwise: the map is diagonal): ``(b - a) s (1 - s)``, times ``p`` on a log scale."""
    a, b, log = _ends(lo, hi, log)
    s = sigmoid_host(np.asarray(u, float))
    dt = (b - a) * s * (1.0 - s)
    return np.where(log, np.exp(a + (b - a) * s) * dt, dt)


def to_unbounded_jax(p, lo, hi, log):
    """The inverse of :func:`to_physical` in JAX (finite strictly inside the bounds)."""
    a = jnp.where(log, jnp.log(jnp.maximum(lo, 1e-300)), lo)
    b = jnp.where(log, jnp.log(jnp.maximum(hi, 1e-300)), hi)
    t = jnp.where(log, jnp.log(jnp.maximum(p, 1e-300)), p)
    s = (t - a) / (b - a)
    return jnp.log(s) - jnp.log1p(-s)


def to_unbounded(p, lo, hi, log):
    """physical value -> u; values at or beyond a bound are pulled inside by 1e-9 of the range."""
    p, lo, hi, log = (np.asarray(x, float) for x in (p, lo, hi, log))
    log = log.astype(bool)
    a = np.where(log, np.log(np.maximum(lo, 1e-300)), lo)
    b = np.where(log, np.log(np.maximum(hi, 1e-300)), hi)
    t = np.where(log, np.log(np.maximum(p, 1e-300)), p)
    s = np.clip((t - a) / (b - a), 1e-9, 1 - 1e-9)
    return np.log(s) - np.log1p(-s)


def at_bound(u) -> np.ndarray:
    """-1 at the lower bound, +1 at the upper, 0 inside."""
    u = np.asarray(u)
    return np.where(u <= -U_EDGE, -1, np.where(u >= U_EDGE, 1, 0))
