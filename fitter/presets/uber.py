"""The uber-shaders artists use, each fitted in its own parameters.

A look-dev artist sets the parameters of an uber-shader, not a ``conductor_bsdf`` network.  For
each target here the target's BRDF is written from its reference, and its own parameters are
fitted to the fitted model over the hemisphere (on the pairs of :mod:`.approx`).  The error
stated is the relative RMS difference of ``rho cos(theta_i)`` integrated over all pairs of
directions by quadrature (:func:`hemisphere_error`): a number a second evaluation reproduces,
where a Monte Carlo estimate over a few thousand pairs moves by 20% from one set of pairs to the
next on a sharp highlight.

========================  ===================================================================
target                    BRDF (reflection only; coat, sheen, transmission, thin film at 0)
========================  ===================================================================
OpenPBR Surface           MaterialX 1.39 ``open_pbr_surface`` nodegraph: mix by base_metalness of
                          an F82-tint ``generalized_schlick_bsdf`` (color0 = base_color,
                          color82 = specular_color) and a ``dielectric_bsdf`` (specular_ior,
                          tint specular_color) layered over Lambert (base_color)
Standard Surface          MaterialX ``standard_surface``: mix by metalness of a
                          ``conductor_bsdf`` whose n, k come from ``artistic_ior`` (Gulbrandsen:
                          reflectivity base_color, edge specular_color) and a ``dielectric_bsdf``
                          (specular_IOR, tint specular_color) layered over Lambert
UsdPreviewSurface         MaterialX's ``ND_UsdPreviewSurface`` nodegraph, either workflow: metallic
                          (Schlick F0 from ior and metallic, artistic-ior conductor) or specular
                          (Schlick F0 = specularColor) over Lambert diffuseColor
glTF 2.0                  the specification's appendix B: mix(dielectric_brdf, metal_brdf,
                          metallic), Schlick Fresnel, GGX with separable Smith G;
                          ``KHR_materials_ior`` and ``KHR_materials_specular`` where they help
Mitsuba 3 principled      Mitsuba's principled.cpp: Burley diffuse + retro-reflection, GGX with
                          separable Smith G, (1 - metallic) dielectric + metallic Schlick Fresnel
========================  ===================================================================

Every microfacet lobe is GGX with alpha = roughness^2.  An anisotropic fit is matched by each
target's anisotropic form, with the tangent turned by a fitted ``tangent_rotation`` (the angle
from the measurement's phi = 0 axis, which the files write as OpenPBR's ``geometry_tangent``
turned about the normal, Standard Surface's ``specular_rotation`` and glTF's
``anisotropyRotation``): OpenPBR's ``specular_roughness_anisotropy`` (alpha_t = r^2 sqrt(2 / (1 +
(1 - a)^2)), alpha_b = (1 - a) alpha_t, its ``open_pbr_anisotropy`` node), Standard Surface's
``specular_anisotropy`` (MaterialX's ``mx_roughness_anisotropy``: aspect sqrt(1 - a), alpha_t =
r^2 / aspect, alpha_b = r^2 aspect) and ``KHR_materials_anisotropy`` (alpha_t = mix(r^2, 1,
strength^2), alpha_b = r^2); the MaterialX closures take D with both widths and G, the energy
compensation and the albedo at sqrt(alpha_t alpha_b), as their GLSL does.  The MaterialX closures are as
``pbrlib/genglsl`` evaluates them: height-correlated Smith G, the energy compensation
``1 + F (1 - E(mu_o)) / E(mu_o)`` and, for a layer, the base scaled by ``1 - E_top(mu_o)``
(directional albedo by MaterialX's analytic fit ``mx_ggx_dir_albedo_analytic``).  Diffuse
roughness is 0 (Oren-Nayar at 0 is Lambert); weights (base, specular) are 1.
"""
from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import astuple, dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..fit.lm import levenberg_marquardt
from ..fit.transforms import to_physical, to_unbounded
from ..models.fresnel import fresnel_complex, fresnel_dielectric
from ..models.lobes import Features, features, turned
from ..models.microfacet import d_ggx, d_ggx_aniso, g1_ggx, g1_ggx_aniso
from ..runtime import programs
from ..runtime.shapes import UP, pad_rows
from ..runtime.x64 import x64
from ._text import Fitted

_EPS = 1e-6


# -- microfacet pieces, as MaterialX's pbrlib/genglsl/lib/mx_microfacet_specular.glsl (GGX D and the
# separable G1 are fitter's own, models/microfacet.py) ----------------------------------------------
def smith_g2_correlated(cos_i, cos_o, alpha):
    """MaterialX's ``mx_ggx_smith_G2``: height-correlated masking-shadowing."""
    a2 = alpha * alpha
    li = jnp.sqrt(a2 + (1.0 - a2) * cos_i ** 2)
    lo = jnp.sqrt(a2 + (1.0 - a2) * cos_o ** 2)
    return 2.0 * cos_i * cos_o / (li * cos_o + lo * cos_i)


_ALBEDO_FIT = np.array([  # mx_ggx_dir_albedo_analytic: rows 1, x, y, xy, x2, y2, x2y, xy2, x2y2
    [0.1003, 0.9345, 1.0, 1.0], [-0.6303, -2.323, -1.765, 0.2281], [9.748, 2.229, 8.263, 15.94],
    [-2.038, -3.748, 11.53, -55.83], [29.34, 1.424, 28.96, 13.08], [-8.245, -0.7684, -7.507, 41.26],
    [-26.44, 1.436, -36.11, 54.9], [19.99, 0.2913, 15.86, 300.2], [-5.448, 0.6286, 33.37, -285.1]])


def dir_albedo(mu, alpha, f0, f90):
    """GGX directional albedo with Schlick Fresnel (F0, F90), MaterialX's rational fit; mu (N, 1)."""
    x, y = mu, alpha
    basis = jnp.stack([jnp.ones_like(x), x, y + 0 * x, x * y, x * x, y * y + 0 * x, x * x * y, x * y * y,
                       x * x * y * y], -1)
    r = basis @ jnp.asarray(_ALBEDO_FIT)
    a = jnp.clip(r[..., 0] / r[..., 2], 0.0, 1.0)
    b = jnp.clip(r[..., 1] / r[..., 3], 0.0, 1.0)
    return f0 * a + f90 * b


def energy_compensation(mu, alpha, F):
    e = dir_albedo(mu, alpha, 1.0, 1.0)
    return 1.0 + F * (1.0 - e) / e


def schlick(c, f0, f90, exponent=5.0):
    return f0 + (f90 - f0) * jnp.clip(1.0 - c, 0.0, 1.0) ** exponent


def fresnel_f82(c, f0, f82):
    """MaterialX's ``mx_fresnel_hoffman_schlick`` (F90 = 1, exponent 5): Schlick with the F82 tint."""
    mu_bar = 1.0 / 7.0
    a = schlick(mu_bar, f0, 1.0) * (1.0 - f82) / (mu_bar * (1.0 - mu_bar) ** 6)
    x = jnp.clip(c, 0.0, 1.0)
    return schlick(x, f0, 1.0) - a * x * (1.0 - x) ** 6


def artistic_ior(reflectivity, edge):
    """MaterialX's ``mx_artistic_ior`` (Gulbrandsen 2014): (n, k) from reflectivity and edge colour."""
    r = jnp.clip(reflectivity, 0.0, 0.99)
    n_min = (1.0 - r) / (1.0 + r)
    n_max = (1.0 + jnp.sqrt(r)) / (1.0 - jnp.sqrt(r))
    n = n_max + (n_min - n_max) * edge
    k2 = ((n + 1.0) ** 2 * r - (n - 1.0) ** 2) / (1.0 - r)
    return n, jnp.sqrt(jnp.maximum(k2, 1e-300))


@dataclass(frozen=True)
class _Geo:
    """Per-pair cosines as columns (N, 1), clamped the way the closures clamp them; with a tangent,
    H's components along it and the bitangent, and the closure's two widths (alpha_t, alpha_b)."""

    ci: jnp.ndarray
    co: jnp.ndarray
    ch: jnp.ndarray
    cd: jnp.ndarray
    on: jnp.ndarray
    h_tb: tuple | None = None
    widths: tuple | None = None


def _geo(f: Features, rotation=None, widths=None) -> _Geo:
    col = lambda x: jnp.clip(x, _EPS, 1.0)[:, None]  # noqa: E731
    h_tb = None if rotation is None else tuple(turned(f, rotation)[4:])
    return _Geo(col(f.cos_i), col(f.cos_o), f.cos_h[:, None], col(f.cos_d),
                ((f.cos_i > 0) & (f.cos_o > 0))[:, None], h_tb, widths)


def _ndf(g: _Geo, alpha):
    if g.widths is None or g.h_tb is None:
        return d_ggx(g.ch, alpha)
    (hx, hy), (wt, wb) = g.h_tb, g.widths
    return d_ggx_aniso(hx, hy, g.ch, wt, wb)


def _micro(g: _Geo, alpha, F, G):
    """F D G comp / (4 cos_i cos_o) and comp (D anisotropic where ``g`` has widths; alpha their mean)."""
    comp = energy_compensation(g.co, alpha, F)
    return F * _ndf(g, alpha) * G / (4.0 * g.ci * g.co) * comp, comp


def mx_dielectric(g: _Geo, alpha, ior, tint):
    """``dielectric_bsdf`` reflection: (rho, throughput)."""
    F = fresnel_dielectric(g.cd, ior)
    rho, comp = _micro(g, alpha, F, smith_g2_correlated(g.ci, g.co, alpha))
    f0 = ((ior - 1.0) / (ior + 1.0)) ** 2
    return rho * tint, 1.0 - dir_albedo(g.co, alpha, f0, 1.0) * comp


def mx_schlick(g: _Geo, alpha, color0, color90, color82=None):
    """``generalized_schlick_bsdf`` reflection: (rho, throughput, the channel mean as MaterialX does).
    With ``color82`` the Fresnel is the F82-tint form (F90 = 1 there)."""
    F = fresnel_f82(g.cd, color0, color82) if color82 is not None else schlick(g.cd, color0, color90)
    rho, comp = _micro(g, alpha, F, smith_g2_correlated(g.ci, g.co, alpha))
    e = jnp.mean(dir_albedo(g.co, alpha, color0, color90) * comp, axis=-1, keepdims=True)
    return rho, 1.0 - e


def mx_conductor(g: _Geo, alpha, n, k):
    F = fresnel_complex(g.cd, n, k)
    return _micro(g, alpha, F, smith_g2_correlated(g.ci, g.co, alpha))[0]


def _specular_geo(f: Features, r, p: dict, widths: Callable):
    """The geometry and the mean width of a target's specular lobe: isotropic alpha = r^2, or the
    target's two widths from ``widths(r^2, anisotropy)`` along its turned tangent."""
    if "tangent_rotation" not in p:
        return _geo(f), r * r
    wt, wb = widths(r * r, p["anisotropy"])
    return _geo(f, p["tangent_rotation"], (wt, wb)), jnp.sqrt(wt * wb)


def openpbr_widths(a2, aniso):
    """OpenPBR's ``open_pbr_anisotropy``: (alpha_t, alpha_b)."""
    wt = a2 * jnp.sqrt(2.0 / (1.0 + (1.0 - aniso) ** 2))
    return wt, (1.0 - aniso) * wt


def stdsurface_widths(a2, aniso):
    """MaterialX's ``mx_roughness_anisotropy`` (Standard Surface): (alpha_t, alpha_b)."""
    a2 = jnp.clip(a2, 1e-7, 1.0)
    aspect = jnp.sqrt(1.0 - jnp.clip(aniso, 0.0, 0.98))
    return jnp.minimum(a2 / aspect, 1.0), a2 * aspect


def gltf_widths(a2, strength):
    """``KHR_materials_anisotropy``: alpha_t = mix(alpha, 1, strength^2), alpha_b = alpha."""
    return a2 + (1.0 - a2) * strength * strength, a2


# -- the targets' BRDFs: p (parameter name -> array) and features -> rho (N, C) -----------------
def _over_lambert(spec, through, colour):
    """A specular layer over a Lambert base, as MaterialX's ``layer`` combines them."""
    return spec + through * colour / jnp.pi


def _metal_or_layered(g: _Geo, m, metal, spec, through, colour):
    """``mix(fg=metal, bg=layer(spec, Lambert(colour)), metalness m)``: the three MaterialX targets' base."""
    return jnp.where(g.on, m * metal + (1.0 - m) * _over_lambert(spec, through, colour), 0.0)


def openpbr_rho(p: dict, f: Features):
    g, a = _specular_geo(f, p["specular_roughness"], p, openpbr_widths)
    metal, _ = mx_schlick(g, a, p["base_color"], 1.0, p["specular_color"])
    spec, through = mx_dielectric(g, a, p["specular_ior"], p["specular_color"])
    return _metal_or_layered(g, p["base_metalness"], metal, spec, through, p["base_color"])


def stdsurface_rho(p: dict, f: Features):
    g, a = _specular_geo(f, p["specular_roughness"], p, stdsurface_widths)
    metal = mx_conductor(g, a, *artistic_ior(p["base_color"], p["specular_color"]))
    spec, through = mx_dielectric(g, a, p["specular_IOR"], p["specular_color"])
    return _metal_or_layered(g, p["metalness"], metal, spec, through, p["base_color"])


def usd_metallic_rho(p: dict, f: Features):
    g = _geo(f)
    a = p["roughness"] ** 2
    m, c = p["metallic"], p["diffuseColor"]
    r2 = ((1.0 - p["ior"]) / (1.0 + p["ior"])) ** 2
    scm = m * c + (1.0 - m)
    spec, through = mx_schlick(g, a, m * scm + (1.0 - m) * scm * r2, scm, None)
    metal = mx_conductor(g, a, *artistic_ior(c, c))
    return _metal_or_layered(g, m, metal, spec, through, c)


def usd_specular_rho(p: dict, f: Features):
    g = _geo(f)
    a = p["roughness"] ** 2
    spec, through = mx_schlick(g, a, p["specularColor"], 1.0, None)
    return jnp.where(g.on, _over_lambert(spec, through, p["diffuseColor"]), 0.0)


def gltf_rho(p: dict, f: Features):
    """glTF 2.0 appendix B (with KHR_materials_ior / _specular when ``ior``, ``specular`` are given)."""
    ci, co = f.cos_i[:, None], f.cos_o[:, None]
    on = (ci > 0) & (co > 0)
    ci, co = jnp.clip(ci, _EPS, 1.0), jnp.clip(co, _EPS, 1.0)
    a = p["roughness"] ** 2
    cd = f.cos_d[:, None]
    if "tangent_rotation" in p:  # KHR_materials_anisotropy, with fitter's separable Smith G
        wt, wb = gltf_widths(a, p["anisotropy"])
        ix, iy, ox, oy, hx, hy = turned(f, p["tangent_rotation"])
        s = (d_ggx_aniso(hx, hy, f.cos_h[:, None], wt, wb) * g1_ggx_aniso(ix, iy, ci, cd, wt, wb)
             * g1_ggx_aniso(ox, oy, co, cd, wt, wb) / (4.0 * ci * co))
    else:
        s = d_ggx(f.cos_h[:, None], a) * g1_ggx(ci, cd, a) * g1_ggx(co, cd, a) / (4.0 * ci * co)
    c, m = p["baseColor"], p["metallic"]
    vh = jnp.abs(f.cos_d)[:, None]
    ior = p.get("ior", 1.5)
    w = p.get("specular", 1.0)
    f0 = jnp.minimum(((ior - 1.0) / (ior + 1.0)) ** 2 * p.get("specularColor", 1.0), 1.0) * w
    fd = schlick(vh, f0, w)
    dielectric = (1.0 - fd) * c / jnp.pi + fd * s
    metal = schlick(vh, c, 1.0) * s
    return jnp.where(on, (1.0 - m) * dielectric + m * metal, 0.0)


def principled_rho(p: dict, f: Features):
    """Mitsuba 3's ``principled`` (its principled.cpp, reflection with spec_trans, sheen,
    clearcoat, spec_tint, anisotropic and flatness at 0): GGX with alpha = max(roughness^2, 0.001)
    and separable Smith G, Fresnel (1 - metallic) F_dielectric(eta) + metallic Schlick(base_color)
    with eta = 2 / (1 - sqrt(0.08 specular)) - 1, and Burley's diffuse with retro-reflection,
    weighted by 1 - metallic."""
    ci, co = f.cos_i[:, None], f.cos_o[:, None]
    on = (ci > 0) & (co > 0)
    ci, co = jnp.clip(ci, _EPS, 1.0), jnp.clip(co, _EPS, 1.0)
    cd = jnp.clip(f.cos_d, 0.0, 1.0)[:, None]
    r, m, c = p["roughness"], p["metallic"], p["base_color"]
    a = jnp.maximum(r * r, 1e-3)
    eta = 2.0 / (1.0 - jnp.sqrt(0.08 * p["specular"])) - 1.0
    F = (1.0 - m) * fresnel_dielectric(cd, eta) + m * schlick(cd, c, 1.0)
    spec = F * d_ggx(f.cos_h[:, None], a) * g1_ggx(ci, cd, a) * g1_ggx(co, cd, a) / (4.0 * ci * co)
    fi, fo = (1.0 - ci) ** 5, (1.0 - co) ** 5
    rr = 2.0 * r * cd * cd
    diffuse = (1.0 - m) * c / jnp.pi * ((1.0 - 0.5 * fi) * (1.0 - 0.5 * fo) + rr * (fo + fi + fo * fi * (rr - 1.0)))
    return jnp.where(on, spec + diffuse, 0.0)


# -- the fit --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Param:
    name: str
    colour: bool  # one value per channel
    lower: float
    upper: float
    start: float  # where a fit starts unless a variant's start says otherwise


@dataclass(frozen=True, eq=False)  # hashed by identity: the compiled solver is cached per variant
class Variant:
    """One parameterisation of a target: its BRDF, its free parameters and its starts."""

    label: str
    rho: Callable
    params: tuple[Param, ...]
    starts: tuple[dict, ...]
    # an anisotropic variant (fitted to anisotropic fits only): its widths' map (alpha, anisotropy)
    # -> (alpha_t, alpha_b), from which its start comes (the fit's own widths and tangent)
    widths: Callable | None = None

    @property
    def anisotropic(self) -> bool:
        return self.widths is not None

    def trace_key(self) -> tuple | None:
        """What the solve and evaluation programs depend on (for :mod:`fitter.runtime.programs`): the BRDF's
        code, which must be fitter's own (the source digest covers it), and the parameters and
        their ranges (the starts are arguments); None for a BRDF from outside fitter."""
        code = programs.code_id(self.rho)
        if code is None or (self.widths is not None and programs.code_id(self.widths) is None):
            return None
        widths = None if self.widths is None else programs.code_id(self.widths)
        return ("uber-variant", self.label, code, widths, tuple(map(astuple, self.params)))


@dataclass(frozen=True)
class Target:
    name: str  # the --export name
    title: str
    variants: tuple[Variant, ...]
    exact: str  # what it expresses exactly
    note: str  # its conventions, one line


@dataclass(frozen=True)
class UberFit:
    target: Target
    variant: Variant
    values: dict  # name -> float or (C,) array
    error: float  # relative RMS of pi rho cos(theta_i) over the hemisphere, independent pairs
    clamped: tuple[str, ...]  # parameters at a bound of what the target accepts

    def rho(self, wi, wo):
        return evaluate(self.variant, self.values, wi, wo)


def _starts(name: str, low: float = 0.02, high: float = 0.98, rough: str = "roughness") -> tuple:
    """Every target's four starts: ``name`` low and high (dielectric-like and metal-like), each
    smooth and rough."""
    return tuple({name: v, rough: r} for r in (0.3, 0.7) for v in (low, high))


_ROUGH = Param("specular_roughness", False, 0.02, 1.0, 0.5)
_ANISO = (Param("anisotropy", False, 0.0, 1.0, 0.5), Param("tangent_rotation", False, -np.pi, np.pi, 0.0))
_OPENPBR = (Param("base_color", True, 0.0, 1.0, 0.5), Param("base_metalness", False, 0.0, 1.0, 0.5),
            Param("specular_color", True, 0.0, 1.0, 0.9), _ROUGH, Param("specular_ior", False, 1.0001, 5.0, 1.5))
OPENPBR = Target("openpbr", "MaterialX OpenPBR Surface (open_pbr_surface)", (
    Variant("", openpbr_rho, _OPENPBR, _starts("base_metalness", rough="specular_roughness")),
    Variant("specular_roughness_anisotropy, geometry_tangent turned", openpbr_rho, _OPENPBR + _ANISO,
            _starts("base_metalness", rough="specular_roughness"), openpbr_widths)),
    "its own BRDF only (F82-tint metal; GGX dielectric layered over Lambert, as MaterialX layers it)",
    "specular_roughness = sqrt(GGX alpha); base_weight = specular_weight = 1, base_diffuse_roughness = 0")
_STDSURFACE = (Param("base_color", True, 0.0, 1.0, 0.5), Param("metalness", False, 0.0, 1.0, 0.5),
               Param("specular_color", True, 0.0, 1.0, 0.9), _ROUGH, Param("specular_IOR", False, 1.0001, 5.0, 1.5))
STDSURFACE = Target("stdsurface", "Autodesk Standard Surface (standard_surface)", (
    Variant("", stdsurface_rho, _STDSURFACE, _starts("metalness", rough="specular_roughness")),
    Variant("specular_anisotropy, specular_rotation", stdsurface_rho,
            _STDSURFACE[:3] + (_ROUGH, Param("specular_IOR", False, 1.0001, 5.0, 1.5),
                               Param("anisotropy", False, 0.0, 0.98, 0.5), _ANISO[1]),
            _starts("metalness", rough="specular_roughness"), stdsurface_widths)),
    "its own BRDF only (conductor with n, k from two colours, Gulbrandsen; GGX dielectric over Lambert)",
    "specular_roughness = sqrt(GGX alpha); base = specular = 1, diffuse_roughness = 0")
_USD_ROUGH = Param("roughness", False, 0.02, 1.0, 0.5)
USD = Target("usd", "USD UsdPreviewSurface", (
    Variant("metallic workflow", usd_metallic_rho,
            (Param("diffuseColor", True, 0.0, 1.0, 0.5), Param("metallic", False, 0.0, 1.0, 0.5), _USD_ROUGH,
             Param("ior", False, 1.0001, 5.0, 1.5)),
            _starts("metallic")),
    Variant("specular workflow", usd_specular_rho,
            (Param("diffuseColor", True, 0.0, 1.0, 0.5), Param("specularColor", True, 0.0, 1.0, 0.5), _USD_ROUGH),
            _starts("specularColor", 0.1, 0.8))),
    "its own BRDF only (Schlick GGX over Lambert; the specular workflow takes any F0 colour)",
    "roughness = sqrt(GGX alpha); the better of the metallic and specular workflows is written")
_GLTF_CORE = (Param("baseColor", True, 0.0, 1.0, 0.5), Param("metallic", False, 0.0, 1.0, 0.5),
              Param("roughness", False, 0.02, 1.0, 0.5))
_GLTF_STARTS = _starts("metallic")
_GLTF_EXT = (Param("ior", False, 1.0001, 5.0, 1.5), Param("specular", False, 0.0, 1.0, 0.9),
             Param("specularColor", True, 0.0, 5.0, 1.0))
GLTF = Target("gltf", "glTF 2.0 metallic-roughness", (
    Variant("core", gltf_rho, _GLTF_CORE, _GLTF_STARTS),
    Variant("KHR_materials_ior + KHR_materials_specular", gltf_rho, (*_GLTF_CORE, *_GLTF_EXT), _GLTF_STARTS),
    Variant("KHR_materials_anisotropy", gltf_rho, (*_GLTF_CORE, *_ANISO), _GLTF_STARTS, gltf_widths),
    Variant("KHR_materials_ior + KHR_materials_specular + KHR_materials_anisotropy", gltf_rho,
            (*_GLTF_CORE, *_GLTF_EXT, *_ANISO), _GLTF_STARTS, gltf_widths)),
    "its own BRDF only (Lambert x (1 - F) + Schlick GGX with fitter's separable Smith G)",
    "roughness = sqrt(GGX alpha); separable Smith G; the extensions only where they lower the error")

PRINCIPLED = Target("mitsuba-principled", "Mitsuba 3 principled", (Variant(
    "", principled_rho,
    (Param("base_color", True, 0.0, 1.0, 0.5), Param("metallic", False, 0.0, 1.0, 0.5),
     Param("roughness", False, 0.0317, 1.0, 0.5), Param("specular", False, 0.001, 1.0, 0.5)), _GLTF_STARTS),),
    "its own BRDF only (Burley diffuse with retro-reflection; GGX with dielectric-or-Schlick Fresnel)",
    "roughness = sqrt(GGX alpha); spec_tint, sheen, clearcoat, spec_trans, anisotropic, flatness = 0")
TARGETS = {t.name: t for t in (OPENPBR, STDSURFACE, USD, GLTF, PRINCIPLED)}
EXTENSION_GAIN = 0.8  # the extensions are written when they cut the error by at least 20%


@programs.jit(static_argnums=0)
def _rho(variant: Variant, p, wi, wo):
    """The variant's BRDF at parameters ``p`` (stored: a new process loads it, no trace)."""
    return variant.rho(p, features(wi, wo, variant.anisotropic))


def _layout(variant: Variant, C: int):
    sizes = [C if q.colour else 1 for q in variant.params]
    lo = np.concatenate([np.full(s, q.lower) for q, s in zip(variant.params, sizes, strict=True)])
    hi = np.concatenate([np.full(s, q.upper) for q, s in zip(variant.params, sizes, strict=True)])
    log = np.zeros(len(lo), bool)  # every parameter here is on a linear scale
    return sizes, lo, hi, log


def _unpack(variant: Variant, sizes, x):
    out, i = {}, 0
    for q, s in zip(variant.params, sizes, strict=True):
        out[q.name] = x[i:i + s] if q.colour else x[i]
        i += s
    return out


@programs.jit(static_argnums=0)
def _solve(variant: Variant, u0, feats, d, w):
    """Levenberg-Marquardt from ``u0`` (unbounded coordinates) of the weighted residuals
    ``(rho - d) w``, one start per call: a vmapped while-loop took longer to compile than to run.
    Stored (:mod:`fitter.runtime.programs`): a new process loads the program instead of tracing, lowering
    and compiling it (tracing the seven variants' solves was most of a warm export)."""
    sizes, lo, hi, log = _layout(variant, d.shape[1])

    def residual(u):
        p = _unpack(variant, sizes, to_physical(u, lo, hi, log))
        return ((variant.rho(p, feats) - d) * w).ravel()

    def normal_equations(u):
        r = residual(u)
        J = jax.jacfwd(residual)(u)
        return 0.5 * r @ r, J.T @ J, J.T @ r

    return levenberg_marquardt(normal_equations, u0, max_iter=300)


def _start(variant: Variant, sizes, lo, hi, log, start: dict) -> np.ndarray:
    x = [np.full(s, float(start.get(q.name, q.start))) for q, s in zip(variant.params, sizes, strict=True)]
    return to_unbounded(np.concatenate(x), lo, hi, log)


EVAL_ROWS = 8192  # evaluate() runs in blocks of this many pairs: one executable per variant


@x64
def evaluate(variant: Variant, values: dict, wi, wo) -> np.ndarray:
    """rho (N, C) of the variant's BRDF at ``values`` (jitted, in padded blocks of EVAL_ROWS)."""
    wi, wo = np.asarray(wi, float), np.asarray(wo, float)
    p = {k: np.asarray(v, float) for k, v in values.items()}
    out = []
    for i in range(0, len(wi), EVAL_ROWS):
        a, b = wi[i:i + EVAL_ROWS], wo[i:i + EVAL_ROWS]
        block = _rho(variant, p, pad_rows(a, EVAL_ROWS, UP), pad_rows(b, EVAL_ROWS, UP))
        out.append(np.asarray(block)[:len(a)])
    return np.concatenate(out) if out else np.zeros((0, 1))


@x64
def fit_variant(f: Fitted, variant: Variant) -> tuple[dict, float, tuple[str, ...]]:
    from .approx import sample_pairs

    C = f.n_channels
    wi, wo = sample_pairs(6000, 1)
    d = np.asarray(f.model(f.values, wi, wo))
    w = wi[:, 2:3] / max(float(np.sqrt(np.mean((d * wi[:, 2:3]) ** 2))), 1e-300)
    sizes, lo, hi, log = _layout(variant, C)
    starts = [dict(s, **_anisotropic_start(f, variant)) for s in variant.starts]
    u0 = np.stack([_start(variant, sizes, lo, hi, log, s) for s in starts])
    feats = features(wi, wo, variant.anisotropic)
    runs = [_solve(variant, s, feats, d, w) for s in u0]
    u, _, _, _, _ = min(runs, key=lambda r: float(r[1]) if np.isfinite(float(r[1])) else np.inf)
    x = np.asarray(to_physical(u, lo, hi, log))
    values = {k: np.asarray(v, float) for k, v in _unpack(variant, sizes, x).items()}
    span = hi - lo
    # a colour or weight at 0, or at 1 where 1 is its top, is an ordinary value; a roughness at its
    # floor, an ior at 1 or 5, a specularColor at 5 are where the range fitted cut the fit short
    cut = ((x - lo < 1e-4 * span) & (lo != 0.0)) | ((hi - x < 1e-4 * span) & (hi != 1.0))
    names = [q.name for q, s in zip(variant.params, sizes, strict=True) for _ in range(s)]

    def cost(x_):
        r = (evaluate(variant, _unpack(variant, sizes, x_), wi, wo) - d) * w
        return float((r * r).sum())

    def binding(i):  # the bound matters: stepping 10% of the range inwards costs 1% more
        x_ = x.copy()
        x_[i] += 0.1 * span[i] * (1 if x[i] - lo[i] < hi[i] - x[i] else -1)
        return cost(x_) > 1.01 * cost(x)

    clamped = tuple(dict.fromkeys(n for i, (n, c) in enumerate(zip(names, cut, strict=True)) if c and binding(i)))
    return values, hemisphere_error(functools.partial(evaluate, variant, values), f), clamped


def _anisotropic_start(f: Fitted, variant: Variant) -> dict:
    """An anisotropic variant's start from the fit's own anisotropic lobe: the tangent along its
    wider width (every target stretches along its tangent), the anisotropy that gives the fit's
    ratio of widths at the roughness that gives their mean (the targets map them so)."""
    lobes = [t for t in f.model.terms if t.lobe.anisotropic]
    if variant.widths is None or not lobes:
        return {}
    t, v = lobes[0], f.values
    au, av, rot = (float(np.mean(v[t.prefix + k])) for k in ("alpha_u", "alpha_v", "rotation"))
    wide, narrow = max(au, av), min(au, av)
    axis = rot if au >= av else rot + np.pi / 2
    r, a = np.meshgrid(np.linspace(0.03, 0.99, 97), np.linspace(0.0, 0.97, 98), indexing="ij")
    wt, wb = (np.asarray(x, float) for x in variant.widths(r * r, a))
    miss = np.log(np.maximum(wt, 1e-12) / wide) ** 2 + np.log(np.maximum(wb, 1e-12) / narrow) ** 2
    i, j = np.unravel_index(int(np.argmin(miss)), miss.shape)
    rough_name = next(q.name for q in variant.params if q.name.endswith("roughness"))
    return {"anisotropy": float(a[i, j]), "tangent_rotation": float((axis + np.pi / 2) % np.pi - np.pi / 2),
            rough_name: float(r[i, j])}


def quadrature(n_h: int = 96, n_d: int = 48, n_phi: int = 96, n_phi_h: int = 1):
    """Pairs of directions above the horizon and their weights, a midpoint rule on the
    Rusinkiewicz angles: theta_h = (pi/2) t^2 (dense at the specular peak), theta_d and phi_d
    uniform, with ``d wi d wo = 4 cos(theta_d) d omega_h d omega_d``; phi_h integrated out where
    ``n_phi_h`` is 1 (isotropy), else ``n_phi_h`` azimuths of the half vector (an anisotropic fit).
    The weights of 1 over all pairs sum to (2 pi)^2 to 1e-3 at these sizes."""
    from .. import geometry

    t = (np.arange(n_h) + 0.5) / n_h
    th, dth = 0.5 * np.pi * t * t, np.pi * t / n_h
    td = (np.arange(n_d) + 0.5) / n_d * (np.pi / 2)
    pd = (np.arange(n_phi) + 0.5) / n_phi * (2 * np.pi)
    ph = (np.arange(n_phi_h) + 0.5) / n_phi_h * (2 * np.pi) if n_phi_h > 1 else np.zeros(1)
    TH, TD, PD, PH = np.meshgrid(th, td, pd, ph, indexing="ij")
    w = 4 * np.cos(TD) * np.sin(TH) * np.sin(TD) * dth[:, None, None, None] * (np.pi / 2 / n_d) * (2 * np.pi / n_phi)
    wi, wo = (np.asarray(x) for x in geometry.rusinkiewicz_to_directions(TH.ravel(), TD.ravel(), PD.ravel(),
                                                                          PH.ravel()))
    keep = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    return wi[keep], wo[keep], (2 * np.pi / len(ph)) * w.ravel()[keep]


def hemisphere_error(rho: Callable, f: Fitted) -> float:
    """Relative RMS difference of ``rho cos(theta_i)`` from the fitted model's, integrated over all
    pairs of directions above the horizon (d wi d wo) by :func:`quadrature`."""
    wi, wo, w = _quadrature(f)
    a = np.asarray(rho(wi, wo)) * wi[:, 2:3]
    b = _fitted_on_quadrature(f)
    return float(np.sqrt((w[:, None] * (a - b) ** 2).sum() / max((w[:, None] * b * b).sum(), 1e-300)))


_ON_QUADRATURE: dict = {}


def _fitted_on_quadrature(f: Fitted) -> np.ndarray:
    """The fitted model's ``rho cos(theta_i)`` on the quadrature, once per fit (every variant of
    every target compares against the same values)."""
    from .approx import _key

    key = _key(f, "quadrature", None)
    if key not in _ON_QUADRATURE:
        if len(_ON_QUADRATURE) >= 4:
            _ON_QUADRATURE.pop(next(iter(_ON_QUADRATURE)))
        wi, wo, _ = _quadrature(f)
        _ON_QUADRATURE[key] = np.asarray(f.model(f.values, wi, wo)) * wi[:, 2:3]
    return _ON_QUADRATURE[key]


_QUADRATURES = functools.lru_cache(maxsize=2)(quadrature)
ANISOTROPIC_QUADRATURE = (48, 24, 48, 12)  # the half vector's azimuth too: 0.5 M pairs


def _quadrature(f: Fitted):
    return _QUADRATURES(*ANISOTROPIC_QUADRATURE) if f.model.anisotropic else _QUADRATURES()


def fit_target(f: Fitted, name: str) -> UberFit:
    """The target's best parameters for the fit (each variant fitted, the best one kept; glTF's
    extensions only where they lower the error by 20%: :data:`EXTENSION_GAIN`).  Computed once per fit and target."""
    from .approx import _key

    key = _key(f, "uber:" + name, None)
    if key not in _FITS:
        target = TARGETS[name]
        variants = [v for v in target.variants if v.anisotropic == f.model.anisotropic] or target.variants[:2]
        fits = [(v, *fit_variant(f, v)) for v in variants]
        if name == "gltf":
            core, ext = fits
            chosen = ext if ext[2] < EXTENSION_GAIN * core[2] else core
        else:
            chosen = min(fits, key=lambda t: t[2])
        variant, values, err, clamped = chosen
        if len(_FITS) >= 32:
            _FITS.pop(next(iter(_FITS)))
        _FITS[key] = UberFit(target, variant, values, err, clamped)
    return _FITS[key]


_FITS: dict = {}


def rgb(v) -> list[float]:
    """A parameter value as three channel values (one channel repeated)."""
    a = np.atleast_1d(np.asarray(v, float))
    return [float(x) for x in (np.repeat(a, 3) if a.size == 1 else a[:3])]
