"""A validation corpus nobody tuned fitter to: BRDF values computed by Mitsuba 3 (a third party),
in the layouts measurements come in, with noise drawn from a model other than the fit's.

Truths are Mitsuba BSDF plugins evaluated at direction pairs (``scalar_rgb``, pair by pair: the
vectorised ``llvm_ad_rgb`` variant needs an LLVM this machine's does not match, and aborts); a
``lambert+`` truth adds Mitsuba's own ``diffuse`` plugin.  Mitsuba's ``eval`` includes the cosine
of the light direction, which is divided out here (fitter's quantity is the BRDF itself).

Layouts:

* ``merl-like``: ``n`` pairs spread as MERL's bins are (theta_h = (pi/2) u^2, theta_d uniform to
  88 deg, phi_d uniform), both cosines above 0.05;
* ``gonio``: a sparse gonioreflectometer scan near the plane of incidence (theta_i in 10-deg steps,
  theta_o in 2-deg steps, azimuths within 15 deg of the plane).

Noise: ``proportional`` p of the value plus an ``additive`` floor, Gaussian; ``lost`` drops that
fraction of the pairs.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from fitter import geometry
from fitter.measurement import Measurement, Meta


@dataclass(frozen=True)
class Truth:
    name: str
    family: str  # the fitter model that contains the truth
    bsdf: dict  # a Mitsuba plugin dictionary
    kd: tuple[float, float, float] | None = None  # a diffuse term added to it (albedo)
    values: dict = field(default_factory=dict)  # the truth in fitter's parameters, for recovery
    own: bool = True  # whether ``family`` contains the truth (else the fit should be flagged or close)


def _rgb(v):
    return {"type": "rgb", "value": list(map(float, v))}


def conductor(name, material_or_eta, k=None, alpha=0.2, dist="ggx", kd=None) -> Truth:
    """A ``roughconductor`` truth: a named material of Mitsuba's IOR table, or eta and k."""
    bsdf = {"type": "roughconductor", "distribution": dist, "alpha": alpha}
    values = {"alpha": alpha, "ks": np.ones(3)}
    if isinstance(material_or_eta, str):
        bsdf["material"] = material_or_eta
    else:
        bsdf.update(eta=_rgb(material_or_eta), k=_rgb(k))
        values.update(eta=np.asarray(material_or_eta, float), k=np.asarray(k, float))
    family = "ggx*fresnel" if dist == "ggx" else "beckmann*fresnel"
    if kd is not None:
        family = "lambert+" + family
        values["kd"] = np.asarray(kd, float)
    return Truth(name, family, bsdf, kd, values)


def blend(name, first: Truth, second: Truth, weight: float) -> Truth:
    """Mitsuba's ``blendbsdf`` of two conductor truths (``weight`` of the second): the two-lobe
    family ``ggx*fresnel+ggx*fresnel``, each lobe's ks its share."""
    bsdf = {"type": "blendbsdf", "weight": weight, "bsdf_0": first.bsdf, "bsdf_1": second.bsdf}
    values = {}
    for pre, t, w in (("spec1.", first, 1.0 - weight), ("spec2.", second, weight)):
        values.update({pre + k: v for k, v in t.values.items() if k != "ks"})
        values[pre + "ks"] = np.full(3, w)
    return Truth(name, "ggx*fresnel+ggx*fresnel", bsdf, None, values)


def plastic(name, diffuse, alpha=0.1, ior=1.5) -> Truth:
    """Mitsuba's ``roughplastic`` (GGX, linear): its diffuse part carries the Fresnel
    transmission at both ends and internal reflections, so ``lambert+ggx*dielectric`` is close to
    it but does not contain it."""
    bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": alpha, "int_ior": ior,
            "diffuse_reflectance": _rgb(diffuse)}
    return Truth(name, "lambert+ggx*dielectric", bsdf, None, {}, own=False)


def principled(name, base_color, roughness, metallic, family, specular=0.5) -> Truth:
    """Mitsuba's ``principled`` BSDF (Disney 2015: a diffuse with retro-reflection, a GGX lobe of
    alpha = roughness^2 and its own Schlick-style Fresnel blending to the base colour with
    ``metallic``), fitted with ``family``, which does not contain it."""
    bsdf = {"type": "principled", "base_color": _rgb(base_color), "roughness": roughness, "metallic": metallic,
            "specular": specular}
    return Truth(name, family, bsdf, None, {}, own=False)


def refamily(truth: Truth, family: str, name: str) -> Truth:
    """The same data fitted with another family (which does not contain the truth)."""
    return dataclasses.replace(truth, name=name, family=family, values={}, own=False)


_VARIANT = None


def _mi():
    global _VARIANT
    import mitsuba as mi

    if _VARIANT is None:
        mi.set_variant("scalar_rgb")
        _VARIANT = "scalar_rgb"
    return mi


def evaluate(truth: Truth, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """The truth's BRDF (1/sr, (N, 3)) at the pairs, from Mitsuba."""
    mi = _mi()

    def one(plugin):
        bsdf = mi.load_dict(plugin)
        ctx = mi.BSDFContext()
        si = mi.SurfaceInteraction3f()
        si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
        out = np.empty((len(wi), 3))
        for i in range(len(wi)):
            si.wi = mi.Vector3f(*wo[i])  # Mitsuba's wi is towards the viewer
            out[i] = np.asarray(bsdf.eval(ctx, si, mi.Vector3f(*wi[i])))
        return out / wi[:, 2:3]

    rho = one(truth.bsdf)
    if truth.kd is not None:
        rho = rho + one({"type": "diffuse", "reflectance": _rgb(truth.kd)})
    return rho


def merl_like(n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """``n`` pairs spread as MERL's bins are, both cosines above 0.05."""
    wi, wo = np.zeros((0, 3)), np.zeros((0, 3))
    while len(wi) < n:
        m = 2 * n
        th = np.pi / 2 * rng.uniform(0, 1, m) ** 2
        td = np.radians(88) * rng.uniform(0, 1, m)
        pd = rng.uniform(0, np.pi, m)
        a, b = geometry.rusinkiewicz_to_directions(th, td, pd, rng.uniform(0, 2 * np.pi, m))
        ok = (a[:, 2] > 0.05) & (b[:, 2] > 0.05)
        wi, wo = np.concatenate([wi, a[ok]]), np.concatenate([wo, b[ok]])
    return wi[:n], wo[:n]


def gonio(rng) -> tuple[np.ndarray, np.ndarray]:
    """A sparse in-plane scan: theta_i 10-70 deg by 10, theta_o -80..80 deg by 2, azimuth jitter."""
    ti = np.radians(np.arange(10, 71, 10))
    to = np.radians(np.arange(-80, 81, 2))
    T_i, T_o = (x.ravel() for x in np.meshgrid(ti, to))
    jitter = np.radians(rng.uniform(-15, 15, T_i.size))
    wi = geometry.spherical_to_vector(T_i, np.zeros_like(T_i))
    wo = geometry.spherical_to_vector(np.abs(T_o), np.where(T_o < 0, 0.0, np.pi) + jitter)
    ok = (wo[:, 2] > 0.05) & (np.abs(T_o) > 1e-9)
    return wi[ok], wo[ok]


def measurement(truth: Truth, layout: str, *, n: int = 3000, proportional: float = 0.03,
                additive: float = 0.002, lost: float = 0.0, seed: int = 0) -> tuple[Measurement, np.ndarray]:
    """``(measurement without sigma, the truth's values)`` for one replicate."""
    rng = np.random.default_rng(seed)
    wi, wo = merl_like(n, rng) if layout == "merl-like" else gonio(rng)
    if lost:
        keep = rng.uniform(size=len(wi)) >= lost
        wi, wo = wi[keep], wo[keep]
    rho = evaluate(truth, wi, wo)
    noisy = rho + rng.normal(size=rho.shape) * np.sqrt((proportional * rho) ** 2 + additive ** 2)
    meta = Meta(source=f"corpus:{truth.name}:{layout}:{seed}", format="corpus")
    return Measurement(wi, wo, noisy, ("R", "G", "B"), np.ones(len(wi), bool), meta), rho


def chi2_true(m: Measurement, rho_model: np.ndarray, proportional: float, additive: float, rho_true) -> float:
    """The chi-square of a model's values under the true noise (the truth's own sigma)."""
    var = (proportional * rho_true) ** 2 + additive ** 2
    return float(np.sum((m.values - rho_model) ** 2 / var))


def with_values(m: Measurement, values) -> Measurement:
    return dataclasses.replace(m, values=np.asarray(values, float))
