"""Microfacet distributions and Smith masking-shadowing (Walter et al. 2007).

Conventions: ``alpha`` is the distribution's width parameter directly (Mitsuba 3 ``alpha``,
MaterialX ``conductor_bsdf`` ``roughness``), isotropic.  Shadowing-masking is the *separable*
Smith form ``G = G1(wi, h) G1(wo, h)``, as in Mitsuba 3; ``G1`` is zero where ``v . h`` and
``v . n`` differ in sign.

* GGX: ``D = alpha^2 / (pi cos^4 th (alpha^2 + tan^2 th)^2)``;
  ``G1 = 2 / (1 + sqrt(1 + alpha^2 tan^2 theta_v))`` (exact).
* Beckmann: ``D = exp(-tan^2 th / alpha^2) / (pi alpha^2 cos^4 th)``;
  ``G1`` by Walter et al.'s rational approximation (< 0.35% from the exact erf form, the one
  Mitsuba 3 evaluates): with ``a = 1/(alpha tan theta_v)``,
  ``G1 = (3.535 a + 2.181 a^2)/(1 + 2.276 a + 2.577 a^2)`` for ``a < 1.6``, else 1.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax.numpy as jnp

_EPS = 1e-12


def _tan2(cos):
    c2 = jnp.clip(cos * cos, _EPS, 1.0)
    return (1.0 - c2) / c2


def d_ggx(cos_h, alpha):
    a2 = alpha * alpha
    c2 = jnp.clip(cos_h * cos_h, _EPS, 1.0)
    t = c2 * (a2 - 1.0) + 1.0
    return jnp.where(cos_h > 0, a2 / (jnp.pi * t * t), 0.0)


def d_beckmann(cos_h, alpha):
    a2 = alpha * alpha
    c2 = jnp.clip(cos_h * cos_h, _EPS, 1.0)
    return jnp.where(cos_h > 0, jnp.exp(-(1.0 - c2) / (c2 * a2)) / (jnp.pi * a2 * c2 * c2), 0.0)


def g1_ggx(cos_v, cos_vh, alpha):
    g = 2.0 / (1.0 + jnp.sqrt(1.0 + alpha * alpha * _tan2(cos_v)))
    return jnp.where(cos_vh * cos_v > 0, g, 0.0)


def g1_beckmann(cos_v, cos_vh, alpha):
    tan = jnp.sqrt(_tan2(cos_v))
    a = 1.0 / jnp.maximum(alpha * tan, _EPS)
    approx = (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)
    g = jnp.where(a >= 1.6, 1.0, approx)
    return jnp.where(cos_vh * cos_v > 0, g, 0.0)


@dataclass(frozen=True)
class Distribution:
    name: str
    D: Callable
    G1: Callable

    def G(self, cos_i, cos_o, cos_d, alpha):
        """Separable Smith shadowing-masking; ``cos_d = wi.h = wo.h``."""
        return self.G1(cos_i, cos_d, alpha) * self.G1(cos_o, cos_d, alpha)


GGX = Distribution("ggx", d_ggx, g1_ggx)
BECKMANN = Distribution("beckmann", d_beckmann, g1_beckmann)
DISTRIBUTIONS = {"ggx": GGX, "beckmann": BECKMANN}
