"""Parameters for the seed's own shaders (VEX_Diffuse, VEX_Phong, VEX_BlinnPhong and the RSL ones).

The seed's shaders shade ``Cf = K * C * sum Cl * g(L, V)`` with ``g`` including ``N.L`` and light
units of pi, so a preset must satisfy ``K C g = pi rho cos(theta_i)`` (docs/conventions.md):

* ``*_Diffuse``: ``g = max(N.L, 0)`` -> ``Kd = 1``, ``Cdiff = kd`` (exact for ``lambert``);
* ``*_Phong``: ``g = max(V.R, 0)^shine`` -> ``Kph Cph = pi ks``, ``shine = exponent`` (exact for the
  original ``phong`` lobe, ``ks (V.R)^m / cos theta_i``);
* ``*_BlinnPhong``: ``g = max(N.H, 0)^(2.83 / rough)`` -> ``Kph Cph = pi ks``, ``rough = rough`` (exact
  for the seed's ``blinn-phong`` lobe).

``Kph`` is the largest channel of ``pi ks`` and ``Cph`` the colour divided by it.  Any other fitted
specular (normalised lobes, microfacet lobes, Fresnel factors) is not a shape these shaders have:
the shader's own model is fitted to the fitted model over the hemisphere (with the diffuse part
held) and the resulting error is stated.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..models.fresnel import nk_to_gulbrandsen
from ..models.lobes import LOBES
from ._text import Fitted
from .approx import approximate

# (shader, lobe, the lobe's width, the shader's parameter for it) of the seed's specular shaders,
# from the lobes that say they are one (Lobe.seed_shader)
SEED_SHADERS = tuple((lb.seed_shader[0], lb.name, lb.shape, lb.seed_shader[1])
                     for lb in (make() for make in LOBES.values()) if lb.seed_shader is not None)


@dataclass(frozen=True)
class SeedPreset:
    shader: str  # "Diffuse", "Phong", "BlinnPhong", "Fresnel"
    params: dict  # name -> float or (r, g, b)
    exact: bool
    error: float  # relative RMS of pi rho cos(theta_i) of Diffuse + this shader vs the fit
    note: str


def _terms(f: Fitted):
    diffuse = [t for t in f.model.terms if not t.lobe.specular]
    spec = [t for t in f.model.terms if t.lobe.specular]
    return diffuse, spec


def _colour_split(amplitude):
    a = np.atleast_1d(np.asarray(amplitude, float))
    k = float(a.max()) if a.max() > 0 else 1.0
    return k, tuple(float(x) for x in a / k)


def _rgb(f: Fitted, v):
    a = np.broadcast_to(np.asarray(v, float), (f.n_channels,))
    return tuple(float(x) for x in a)


def seed_presets(f: Fitted) -> list[SeedPreset]:
    diffuse, spec = _terms(f)
    kd = f.values["kd"] if diffuse else np.zeros(f.n_channels)
    out = [SeedPreset("Diffuse", {"Kd": 1.0 if diffuse else 0.0, "Cdiff": _rgb(f, kd if diffuse else 1.0)},
                      True, 0.0, "Kd*Cdiff = pi*rho_d = kd: exact for the lambert term (add a specular shader "
                                 "below for the rest)" if diffuse else "the fitted model has no diffuse term: Kd = 0")]
    if not spec:
        return out
    fix = {"kd": kd} if diffuse else None
    for shader, lobe, width, seed_name in SEED_SHADERS:
        exact = len(spec) == 1 and spec[0].lobe.name == lobe and spec[0].fresnel is None
        if exact:
            p = f.values
            err = 0.0
            note = f"exact: the fitted lobe is the seed's {lobe}; Kph*Cph = pi*ks"
        else:
            target = ("lambert+" if diffuse else "") + lobe
            model, p, err = approximate(f, target, fix)
            note = (f"approximate: the fitted {'+'.join(t.label for t in spec)} is not the seed's {lobe} lobe; "
                    f"{lobe} was fitted to it over the hemisphere")
        prefix = spec[0].prefix if exact else ""
        K, C = _colour_split(np.pi * np.asarray(p[prefix + "ks"]))
        w = float(np.asarray(p[prefix + width]).ravel()[0])
        out.append(SeedPreset(shader, {"Kph": K, "Cph": C, seed_name: w}, exact, err, note))
    for t in spec:
        if t.fresnel is not None and t.fresnel.index:
            eta = _rgb(f, f.values[t.prefix + "eta"])
            k = _rgb(f, f.values[t.prefix + "k"]) if t.fresnel.extinction else (0.0,) * f.n_channels
            r, g = nk_to_gulbrandsen(np.asarray(eta), np.asarray(k))
            out.append(SeedPreset("Fresnel", {"ior_eta": eta, "ior_k": k,
                                              "reflectivity": _rgb(f, r), "edge_tint": _rgb(f, g)}, True, 0.0,
                                  "complex ior (eta + i k) per channel for the seed's fresnel_kr(cosalpha, ior) "
                                  "at cosalpha = wi.H; reflectivity/edge tint are Gulbrandsen's artist colours "
                                  "for the same index (the seed's Fresnel test shader's parameter list is cut off "
                                  "in the seed, so only the index is given)"))
    return out
