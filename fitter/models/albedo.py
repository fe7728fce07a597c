"""Directional albedo by quadrature, and the physical-plausibility report.

The directional albedo ``a(wi) = integral over the hemisphere of rho(wi, wo) cos(theta_o) d wo``
is integrated in half-vector coordinates: ``wo = reflect(wi, h)``, ``d wo = 4 (wi.h) d h``, with
``theta_h = (pi/2) u^2`` and Gauss-Legendre nodes in ``u`` (dense near the specular peak, which
every lobe here has at ``h = N``) and the trapezoid rule in ``phi_h``.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from .. import geometry
from ..runtime.x64 import x64


def _half_vector_rule(n_theta: int, n_phi: int, theta_max=None):
    """Nodes ``h`` and weights for integrals over the half-vector hemisphere ``d omega_h``.

    ``theta_h = theta_max(phi_h) u^2`` with Gauss-Legendre nodes in ``u``; ``theta_max`` defaults
    to pi/2 and may depend on ``phi_h`` (a callable), so that a cut-off is a node boundary.
    """
    u, wu = np.polynomial.legendre.leggauss(n_theta)
    u = 0.5 * (u + 1.0)
    wu = 0.5 * wu
    ph = (np.arange(n_phi) + 0.5) * (2 * np.pi / n_phi)
    tmax = np.full(n_phi, np.pi / 2) if theta_max is None else theta_max(ph)
    TH = tmax[None, :] * u[:, None] ** 2
    dTH = 2.0 * tmax[None, :] * u[:, None] * wu[:, None]
    PH = np.broadcast_to(ph[None, :], TH.shape)
    W = np.sin(TH) * dTH * (2 * np.pi / n_phi)
    h = geometry.spherical_to_vector(TH, PH).reshape(-1, 3)
    return h, W.reshape(-1)


@functools.lru_cache(maxsize=64)
def _albedo_rule(theta_i: float, n_theta: int, n_phi: int):
    """``(wi, wo, weight)`` with ``sum weight * f(wo) ~ integral over wo.z > 0 of f d omega_o``
    (cached and read-only: every plausibility check asks for the same rules).

    Integrates in half-vector coordinates (``d omega_o = 4 (wi.h) d omega_h``), where every lobe
    here peaks at ``h = N``; for each ``phi_h`` the horizon ``wo.z = 0`` lies at
    ``theta_h* = atan2(cos theta_i, -sin theta_i cos phi_h) / 2``, which is made the end of the
    ``theta_h`` range so the integrand is smooth on every line and Gauss-Legendre converges fast.
    """
    ci, si = np.cos(theta_i), np.sin(theta_i)
    h, w = _half_vector_rule(n_theta, n_phi, lambda ph: 0.5 * np.arctan2(ci, -si * np.cos(ph)))
    wi = np.broadcast_to(np.array([si, 0.0, ci]), h.shape)
    cos_d = geometry.dot(wi, h)
    wo = geometry.reflect(wi, h)
    ok = (cos_d > 0) & (wo[:, 2] > 0)
    out = wi[ok], wo[ok], (4.0 * cos_d * w)[ok]
    for a in out:
        a.setflags(write=False)
    return out


def _evaluate_sets(model, params, pairs) -> list[np.ndarray]:
    """``model`` at several ``(wi, wo)`` sets in one evaluation (one padded call, not a call and
    a compiled program per set size); one ``(N_k, C)`` array per set."""
    rho = np.asarray(model(params, np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])))
    return np.split(rho, np.cumsum([len(p[0]) for p in pairs])[:-1])


def _albedo_rules(theta_i, n_theta, n_phi):
    return [_albedo_rule(float(t), n_theta, n_phi) for t in np.atleast_1d(theta_i)]


def _integrate(rules, rhos) -> np.ndarray:
    return np.asarray([(rho * (w * wo[:, 2])[:, None]).sum(0) for (_, wo, w), rho in zip(rules, rhos, strict=True)])


@x64
def directional_albedo(model, params, theta_i, n_theta=96, n_phi=128):
    """Directional albedo per channel, shape ``(len(theta_i), C)``; theta_i in radians."""
    rules = _albedo_rules(theta_i, n_theta, n_phi)
    return _integrate(rules, _evaluate_sets(model, params, [(wi, wo) for wi, wo, _ in rules]))


def random_directions(rng, n):
    """Cosine-weighted random unit vectors in the upper hemisphere."""
    u1, u2 = rng.uniform(size=(2, n))
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.clip(1 - u1, 1e-12, 1))], -1)


@dataclass(frozen=True)
class Plausibility:
    non_negative: bool
    min_value: float
    reciprocal: bool
    reciprocity_error: float  # max |rho(wi,wo) - rho(wo,wi)| / max rho
    energy_conserving: bool
    max_albedo: float
    albedo_by_angle: dict = field(default_factory=dict)

    @property
    def plausible(self) -> bool:
        return self.non_negative and self.reciprocal and self.energy_conserving

    def to_json(self) -> dict:
        return {"plausible": self.plausible, "non_negative": self.non_negative,
                "min_value": self.min_value, "reciprocal": self.reciprocal,
                "reciprocity_error": self.reciprocity_error,
                "energy_conserving": self.energy_conserving, "max_albedo": self.max_albedo,
                "albedo_by_theta_i_deg": self.albedo_by_angle}

    def to_text(self) -> str:
        yes = lambda b: "yes" if b else "NO"  # noqa: E731
        return (f"non-negative: {yes(self.non_negative)} (min {self.min_value:.3g})\n"
                f"reciprocal:   {yes(self.reciprocal)} (max relative asymmetry {self.reciprocity_error:.2g})\n"
                f"energy:       {yes(self.energy_conserving)} (max directional albedo {self.max_albedo:.4f})")


@x64
def plausibility(model, params, n_pairs=4000, angles_deg=(0, 15, 30, 45, 60, 75, 85), seed=0,
                 tol=1e-9) -> Plausibility:
    """Check non-negativity, reciprocity (to a relative ``tol``) and energy conservation of ``model``."""
    rng = np.random.default_rng(seed)
    wi, wo = random_directions(rng, n_pairs), random_directions(rng, n_pairs)
    rules = _albedo_rules(np.radians(angles_deg), 96, 128)
    a, b, *rhos = _evaluate_sets(model, params, [(wi, wo), (wo, wi)] + [(r[0], r[1]) for r in rules])
    scale = max(np.abs(a).max(), 1e-300)
    rec_err = float(np.abs(a - b).max() / scale)
    alb = _integrate(rules, rhos)
    max_alb = float(alb.max())
    return Plausibility(bool(a.min() >= 0), float(a.min()), rec_err < tol, rec_err,
                        max_alb <= 1.0 + 1e-3, max_alb,
                        {str(d): [float(x) for x in row] for d, row in zip(angles_deg, alb, strict=False)})
