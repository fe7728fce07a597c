"""Fresnel reflectance: the seed's exact formula for a complex index, Schlick, and Gulbrandsen.

All functions take ``cos_alpha = wi . H`` (the seed's ``cosalpha``) and broadcast over channels.
One implementation each, used by every model, preset and test.
"""
from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any

import jax.numpy as jnp
import numpy as np

from ..runtime.registry import Registry
from .params import ParamSpec

_TINY = 1e-12


def fresnel_complex(cos_alpha, eta, k):
    """Unpolarised Fresnel reflectance for the complex index ``eta + i k`` (seed ``fresnel_kr``).

    With ``c = cos_alpha``, ``g^2 = (eta + i k)^2 - 1 + c^2``, ``a = sqrt((|g^2| + Re g^2)/2)``,
    ``b^2 = (|g^2| - Re g^2)/2`` and ``s = (1 - c^2)/c``::

        F = 1/2 ((a - c)^2 + b^2)/((a + c)^2 + b^2) * (1 + ((a - s)^2 + b^2)/((a + s)^2 + b^2))

    and ``F = 1`` for ``c <= 0`` (as the seed).  At normal incidence
    ``F = ((eta - 1)^2 + k^2)/((eta + 1)^2 + k^2)``; ``k = 0`` gives the dielectric formula.
    """
    c = jnp.asarray(cos_alpha)
    pos = c > 0
    c = jnp.where(pos, jnp.clip(c, _TINY, 1.0), 1.0)
    c2 = c * c
    re = eta * eta - k * k - 1.0 + c2
    im = 2.0 * eta * k
    ag2 = jnp.sqrt(re * re + im * im + 1e-300)
    a = jnp.sqrt(jnp.maximum(0.5 * (ag2 + re), 1e-300))
    b2 = jnp.maximum(0.5 * (ag2 - re), 0.0)
    s = (1.0 - c2) / c
    rs = ((a - c) ** 2 + b2) / ((a + c) ** 2 + b2)
    rp_over_rs = ((a - s) ** 2 + b2) / ((a + s) ** 2 + b2)
    return jnp.where(pos, 0.5 * rs * (1.0 + rp_over_rs), 1.0)


def fresnel_dielectric(cos_alpha, eta):
    """The exact formula with ``k = 0`` (real index ``eta``)."""
    return fresnel_complex(cos_alpha, eta, 0.0 * eta)


def schlick(cos_alpha, r0):
    """Schlick's approximation ``R0 + (1 - R0)(1 - cos)^5``."""
    c = jnp.clip(jnp.asarray(cos_alpha), 0.0, 1.0)
    return r0 + (1.0 - r0) * (1.0 - c) ** 5


def r0_from_eta(eta, k=0.0):
    """Normal-incidence reflectance ``((eta-1)^2 + k^2)/((eta+1)^2 + k^2)``."""
    return ((eta - 1.0) ** 2 + k * k) / ((eta + 1.0) ** 2 + k * k)


def eta_from_r0(r0):
    """The seed's inversion for a dielectric: ``eta = (1 + sqrt R0)/(1 - sqrt R0)``."""
    s = jnp.sqrt(r0)
    return (1.0 + s) / (1.0 - s)


# -- Gulbrandsen 2014, "Artist friendly metallic Fresnel" (JCGT 3(4)) -------------------------
def gulbrandsen_to_nk(r, g):
    """Reflectivity ``r`` (normal-incidence colour) and edge tint ``g`` -> ``(eta, k)`` per channel.

    ``n = g (1-r)/(1+r) + (1-g) (1+sqrt r)/(1-sqrt r)``,
    ``k = sqrt((r (n+1)^2 - (n-1)^2) / (1 - r))``.
    """
    xp = _xp(r, g)
    r = xp.clip(xp.asarray(r, float), 0.0, 0.99999)
    sr = xp.sqrt(r)
    n_min = (1.0 - r) / (1.0 + r)
    n_max = (1.0 + sr) / (1.0 - sr)
    n = g * n_min + (1.0 - g) * n_max
    k2 = (r * (n + 1.0) ** 2 - (n - 1.0) ** 2) / (1.0 - r)
    return n, xp.sqrt(xp.maximum(k2, 0.0))


def _xp(*args):
    """NumPy for host values (numbers, NumPy arrays), JAX otherwise: the same formula for a model
    under trace and for a table of constants, which would cost a compiled program per operation."""
    return np if all(isinstance(a, (int, float, np.ndarray, np.generic)) for a in args) else jnp


def nk_to_gulbrandsen(eta, k):
    """``(eta, k)`` -> reflectivity ``r`` and edge tint ``g`` (the inverse of the map above)."""
    xp = _xp(eta, k)
    eta = xp.asarray(eta, float)
    r = r0_from_eta(eta, k)
    sr = xp.sqrt(r)
    n_min = (1.0 - r) / (1.0 + r)
    n_max = (1.0 + sr) / (1.0 - sr)
    g = (n_max - eta) / (n_max - n_min)
    return r, g


# -- Fresnel terms that multiply a lobe (the "*fresnel" of a model spec) -------------------------
class FresnelTerm(abc.ABC):
    name: str
    formula: str
    convention: str  # what the term computes, for the result's conventions and every preset's header
    helper: str  # the shader helper function its expression calls (presets.shading)
    # the exact Fresnel of an index (eta, and k where :attr:`extinction`): what renderers'
    # conductor closures take (Mitsuba's roughconductor, OSL's and MaterialX's conductor_bsdf)
    index: bool = False
    extinction: bool = False  # it has a k (a conductor: the eta-k valley, the mirror corner)

    @abc.abstractmethod
    def params(self) -> tuple[ParamSpec, ...]:
        """The term's parameters (unprefixed)."""

    @abc.abstractmethod
    def shader(self, P: Callable[[str], str]) -> str:
        """The term's value for one channel, one scalar expression in the presets' shading
        language (``cd`` is wi.H) calling :attr:`helper`; ``P(name)`` is that channel's value of a
        parameter."""

    @abc.abstractmethod
    def __call__(self, p: dict, cos_d) -> Any:
        """Reflectance at ``cos_d = wi . H``, shape broadcasting with the channels."""


class ComplexFresnel(FresnelTerm):
    name, index, extinction = "fresnel", True, True
    formula = "F(wi.H; eta + i k), exact unpolarised (seed fresnel_kr)"
    convention = "exact unpolarised for eta + i k at wi.H (seed fresnel_kr)"
    helper = "fresnel"

    def shader(self, P):
        return f"fitter_fresnel(cd, {P('eta')}, {P('k')})"

    def params(self):
        return (ParamSpec("eta", True, 1.5, 0.02, 20.0, "log", "", "real part of the complex index"),
                ParamSpec("k", True, 1.0, 0.0, 20.0, "linear", "", "extinction coefficient (k >= 0)"))

    def __call__(self, p, cos_d):
        return fresnel_complex(cos_d, p["eta"], p["k"])


class DielectricFresnel(FresnelTerm):
    name, index = "dielectric", True
    formula = "F(wi.H; eta), exact unpolarised, k = 0"
    convention = "exact unpolarised for a real index eta (k = 0) at wi.H"
    helper = "fresnel"

    def shader(self, P):
        return f"fitter_fresnel(cd, {P('eta')}, 0.0)"

    def params(self):
        return (ParamSpec("eta", True, 1.5, 1.0 + 1e-6, 5.0, "log", "", "refractive index"),)

    def __call__(self, p, cos_d):
        return fresnel_dielectric(cos_d, p["eta"])


class SchlickFresnel(FresnelTerm):
    name = "schlick"
    formula = "R0 + (1 - R0)(1 - wi.H)^5 (Schlick 1994)"
    convention = "Schlick's approximation R0 + (1 - R0)(1 - wi.H)^5"
    helper = "schlick"

    def shader(self, P):
        return f"fitter_schlick(cd, {P('r0')})"

    def params(self):
        return (ParamSpec("r0", True, 0.04, 0.0, 1.0, "linear", "", "reflectance at normal incidence"),)

    def __call__(self, p, cos_d):
        return schlick(cos_d, p["r0"])


FRESNEL: Registry[type[FresnelTerm]] = Registry("Fresnel term")
for _t in (ComplexFresnel, DielectricFresnel, SchlickFresnel):
    FRESNEL.register(_t.name, _t)
