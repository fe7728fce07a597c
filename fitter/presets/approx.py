"""When a target cannot express the fitted model: fit the target's own model to the fitted one.

The fitted model is sampled at 6,000 direction pairs (cosine-weighted, half near the specular
peak; fixed seed) and the target model is fitted to ``rho cos(theta_i)`` there (the quantity a
shader outputs, up to pi).  The error written into the preset is the relative RMS difference of
``rho cos(theta_i)`` on a second, independent set of pairs.
"""
from __future__ import annotations

import numpy as np

from ..fit import fit
from ..fit.losses import LOSSES, Loss
from ..measurement import Measurement, Meta
from ..models.albedo import random_directions
from ._text import Fitted

RADIANCE = Loss("radiance-l2", "rho_m cos_i - rho_d cos_i (uniform over the sampled pairs)",
                LOSSES["ngan"].transform, LOSSES["ngan"].derivative)


def sample_pairs(n: int, seed: int):
    from .. import geometry

    rng = np.random.default_rng(seed)
    wi, wo = random_directions(rng, n), random_directions(rng, n)
    k = n // 2
    th = np.arccos(np.sqrt(1 - rng.uniform(0, 0.4, k)))
    h = geometry.spherical_to_vector(th, rng.uniform(0, 2 * np.pi, k))
    wo[:k] = geometry.reflect(wi[:k], h)
    keep = (wo[:, 2] > 0.02) & (wi[:, 2] > 0.02)
    return wi[keep], wo[keep]


def relative_error(model_a, values_a, model_b, values_b, seed=99) -> float:
    wi, wo = sample_pairs(6000, seed)
    a = np.asarray(model_a(values_a, wi, wo)) * wi[:, 2:3]
    b = np.asarray(model_b(values_b, wi, wo)) * wi[:, 2:3]
    return float(np.sqrt(((a - b) ** 2).sum() / max((b ** 2).sum(), 1e-300)))


_APPROX: dict = {}
_APPROX_MAX = 64


def _key(f: Fitted, target_spec: str, fix: dict | None):
    vals = tuple((n, np.asarray(v, float).tobytes()) for n, v in sorted(f.values.items()))
    fx = tuple((n, np.asarray(v, float).tobytes()) for n, v in sorted((fix or {}).items()))
    return (f.result.model, f.result.channels, vals, target_spec, fx)


def approximate(f: Fitted, target_spec: str, fix: dict | None = None):
    """``(target model, its values, error)`` for the best ``target_spec`` match to the fit.

    Each distinct approximation (fitted model and values, target, fixed values) is computed once
    per process and shared by every writer that needs it (the VEX, RSL and JSON presets all
    want the same Phong and Blinn-Phong fits)."""
    key = _key(f, target_spec, fix)
    if key not in _APPROX:
        if len(_APPROX) >= _APPROX_MAX:
            _APPROX.pop(next(iter(_APPROX)))
        _APPROX[key] = _approximate(f, target_spec, fix)
    return _APPROX[key]


def _approximate(f: Fitted, target_spec: str, fix: dict | None):
    wi, wo = sample_pairs(6000, 1)
    rho = np.asarray(f.model(f.values, wi, wo))
    m = Measurement(wi, wo, np.maximum(rho, 0), f.result.channels, np.ones(len(wi), bool),
                    Meta(source=f"fitted model of {f.name}", format="synthetic"))
    # a deterministic approximation, not a measurement: uniform weights (the stated error's own
    # weighting), no noise model, and one start (with the bound-release restarts): on these smooth,
    # noise-free targets four starts did not find a better optimum and cost more than one
    r = fit(m, target_spec, loss=RADIANCE, noise="none", fix=fix or {}, coarse_starts=1, command="preset approximation")

    g = r.fitted(f.name)
    return g.model, g.values, relative_error(g.model, g.values, f.model, f.values)
