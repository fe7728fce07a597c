"""Microfacet distributions and Smith masking-shadowing (Walter et al. 2007).

Conventions: ``alpha`` is the distribution's width parameter directly (Mitsuba 3 ``alpha``,
MaterialX ``conductor_bsdf`` ``roughness``); the anisotropic forms take ``alpha_u`` along the
tangent and ``alpha_v`` along the bitangent (Mitsuba 3's ``alpha_u``, ``alpha_v``).  Shadowing-masking is the *separable*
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


# -- anisotropic forms (Walter et al. 2007, eqs. with alpha_x, alpha_y; Heitz 2014): from the
# tangent-frame components of the unit half vector h and of a direction v, the frame turned so
# that alpha_u lies along x.  With alpha_u = alpha_v they are the isotropic forms above.
def d_ggx_aniso(hx, hy, hz, au, av):
    t = (hx / au) ** 2 + (hy / av) ** 2 + hz * hz
    return jnp.where(hz > 0, 1.0 / (jnp.pi * au * av * jnp.maximum(t * t, _EPS)), 0.0)


def d_beckmann_aniso(hx, hy, hz, au, av):
    z2 = jnp.clip(hz * hz, _EPS, 1.0)
    e = ((hx / au) ** 2 + (hy / av) ** 2) / z2
    return jnp.where(hz > 0, jnp.exp(-e) / (jnp.pi * au * av * z2 * z2), 0.0)


def _alpha2_tan2(vx, vy, vz, au, av):
    """alpha(phi_v)^2 tan^2 theta_v, the projected roughness along v's azimuth times its slope."""
    return ((vx * au) ** 2 + (vy * av) ** 2) / jnp.clip(vz * vz, _EPS, 1.0)


def g1_ggx_aniso(vx, vy, vz, cos_vh, au, av):
    g = 2.0 / (1.0 + jnp.sqrt(1.0 + _alpha2_tan2(vx, vy, vz, au, av)))
    return jnp.where(cos_vh * vz > 0, g, 0.0)


def g1_beckmann_aniso(vx, vy, vz, cos_vh, au, av):
    a = 1.0 / jnp.sqrt(jnp.maximum(_alpha2_tan2(vx, vy, vz, au, av), _EPS * _EPS))
    approx = (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)
    return jnp.where(cos_vh * vz > 0, jnp.where(a >= 1.6, 1.0, approx), 0.0)


@dataclass(frozen=True)
class Anisotropic:
    name: str
    D: Callable  # (hx, hy, hz, alpha_u, alpha_v)
    G1: Callable  # (vx, vy, vz, v.h, alpha_u, alpha_v)


GGX = Distribution("ggx", d_ggx, g1_ggx)
BECKMANN = Distribution("beckmann", d_beckmann, g1_beckmann)
DISTRIBUTIONS = {"ggx": GGX, "beckmann": BECKMANN}
ANISOTROPIC = {"ggx": Anisotropic("ggx", d_ggx_aniso, g1_ggx_aniso),
               "beckmann": Anisotropic("beckmann", d_beckmann_aniso, g1_beckmann_aniso)}
