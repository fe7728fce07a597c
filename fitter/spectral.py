"""Spectral measurements -> RGB fits, both ways, with the choice recorded.

``reduce-first`` (default)
    The measurement's values are reduced to the working space (:mod:`fitter.colour`; BRDF values
    are linear in reflectance, so this is exact) and fitted in RGB.  Standard errors of the
    samples, where given, are propagated as independent.
``per-band``
    The model is fitted with one channel per wavelength band (kd(lambda), ks(lambda), eta(lambda),
    k(lambda) ...), then the parameters are reduced:

    * amplitudes (``kd``, ``ks``) and Schlick's ``r0``, in which rho is linear: by the same weights
      (exact), standard errors propagated as independent;
    * ``eta``, ``k``: the specular colour ``ks(lambda) F(theta; eta(lambda), k(lambda))`` is reduced
      per angle and the RGB ``eta_c, k_c`` are fitted to it as :mod:`fitter.ior` does (``F0``
      exact, least relative error over angles; gamut-mapped and flagged if out of gamut), with
      ``ks_c`` the reduced ``ks``;
    * shape parameters shared by all bands (alpha, exponent) are kept; untied ones are averaged
      with luminance weights, with a warning.

Both record ``extra["spectral"]`` (method, bands) and ``extra["colour"]`` (the settings).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .colour import ColourSettings, Reducer, reducer
from .errors import FitterError, UnknownNameError
from .fit.result import FitResult
from .measurement import Measurement

METHODS = ("reduce-first", "per-band")
SPACE_IDS = {"sRGB": "linear-srgb", "ACEScg": "acescg", "Display P3": "linear-display-p3"}
_LINEAR = ("kd", "ks", "r0")


def is_spectral(m: Measurement) -> bool:
    return m.meta.wavelengths_nm is not None and len(m.channels) == len(m.meta.wavelengths_nm)


def _reduce_first_extra(m: Measurement, settings: ColourSettings) -> dict:
    assert m.meta.wavelengths_nm is not None  # a spectral measurement
    return {"colour": settings.to_dict(),
            "spectral": {"method": "reduce-first", "bands": len(m.channels),
                         "range_nm": [m.meta.wavelengths_nm[0], m.meta.wavelengths_nm[-1]]}}


def reduce_measurement(m: Measurement, settings: ColourSettings | None = None) -> Measurement:
    """The same samples with values (and sigma) in the working space's linear RGB."""
    settings = settings or ColourSettings()
    if not is_spectral(m):
        raise FitterError(f"{m.meta.source}: not a spectral measurement (channels {', '.join(m.channels[:4])})")
    red = reducer(m.meta.wavelengths_nm, settings)
    values = red.rgb(m.values)
    sigma = None if m.sigma is None else np.sqrt((m.sigma ** 2) @ (red.rgb_weights ** 2).T)
    extra = {**m.meta.extra, **_reduce_first_extra(m, settings)}
    meta = dataclasses.replace(
        m.meta, colour_space=SPACE_IDS[settings.space], wavelengths_nm=None,
        notes=m.meta.notes + tuple(red.notes) + ((f"reduced from {len(m.channels)} bands to RGB: "
                                                 f"{settings.describe()}"),),
        extra=type(m.meta.extra)(extra))
    return Measurement(m.wi, m.wo, values, ("R", "G", "B"), m.mask, meta, sigma, m.weight, m.solid_angle)


def _lin(red: Reducer, v, se):
    val = red.rgb(np.asarray(v, float))
    err = None if se is None else np.sqrt((np.asarray(se, float) ** 2) @ (red.rgb_weights ** 2).T)
    return val, err


def reduce_result(result: FitResult, wavelengths_nm, settings: ColourSettings | None = None,
                  gamut: str = "clip") -> FitResult:
    """A per-band fit (one channel per wavelength) -> the equivalent RGB fit (see module doc)."""
    from .ior import THETA_DEG, fit_channel, fresnel_np, gamut_map
    from .models.model import parse_model

    settings = settings or ColourSettings()
    wl = np.asarray(wavelengths_nm, float)
    if len(result.channels) != len(wl):
        raise FitterError(f"the fit has {len(result.channels)} channels, not the {len(wl)} bands given")
    red = reducer(wl, settings)
    model = parse_model(result.model, len(wl))
    params = dict(result.parameters)
    warnings = list(result.warnings)
    notes = list(red.notes)
    lum = red.xyz_weights[1] / red.xyz_weights[1].sum()
    for term in model.terms:
        pre = term.prefix
        fres = term.fresnel.name if term.fresnel is not None else None
        if fres in ("fresnel", "dielectric"):
            ks = np.asarray(params[pre + "ks"].value, float)
            eta = np.asarray(params[pre + "eta"].value, float)
            k = np.asarray(params[pre + "k"].value, float) if fres == "fresnel" else np.zeros_like(eta)
            cos = np.cos(np.radians(THETA_DEG))
            spec = red.rgb(ks[None, :] * fresnel_np(cos[:, None], eta[None, :], k[None, :]))  # (T, 3)
            ks_rgb, ks_err = _lin(red, ks, params[pre + "ks"].stderr)
            if np.any(ks_rgb <= 0):
                raise FitterError("the reduced specular amplitude is not positive; fit in a wider space")
            curves, remedy = gamut_map(spec / ks_rgb, settings, gamut)
            if remedy:
                warnings.append(f"{pre}Fresnel colour out of gamut in {settings.space}: {remedy}")
            nk = [fit_channel(curves[:, c], cos, fres == "dielectric") for c in range(3)]
            params[pre + "ks"] = dataclasses.replace(params[pre + "ks"], value=ks_rgb.tolist(),
                                                     stderr=None if ks_err is None else ks_err.tolist(), init=None)
            params[pre + "eta"] = dataclasses.replace(params[pre + "eta"], value=[e for e, _ in nk],
                                                      stderr=None, init=None)
            if fres == "fresnel":
                params[pre + "k"] = dataclasses.replace(params[pre + "k"], value=[kk for _, kk in nk],
                                                        stderr=None, init=None)
            notes.append(f"{pre}eta, {pre}k: fitted to the reduced Fresnel colour over 0-89 deg; their "
                         "standard errors are not propagated")
    for name, p in params.items():
        base = name.split(".")[-1]
        if not p.per_channel or np.asarray(p.value).size != len(wl):  # shared, or reduced above
            continue
        if base in _LINEAR:
            v, e = _lin(red, p.value, p.stderr)
            params[name] = dataclasses.replace(p, value=v.tolist(), stderr=None if e is None else e.tolist(),
                                               init=None)
        else:
            v = float(np.asarray(p.value, float) @ lum)
            params[name] = dataclasses.replace(p, value=[v] * 3, stderr=None, init=None)
            warnings.append(f"{name} was fitted per band; its luminance-weighted mean is used for all channels")
    extra = dict(result.extra)
    extra.update(colour=settings.to_dict(), spectral={"method": "per-band", "bands": len(wl),
                                                      "range_nm": [float(wl[0]), float(wl[-1])],
                                                      "notes": notes})
    return dataclasses.replace(result, channels=("R", "G", "B"), colour_space=SPACE_IDS[settings.space],
                               parameters=params, warnings=tuple(warnings), extra=extra,
                               correlation={"names": [], "matrix": []},
                               conventions={**result.conventions, "colour_space": SPACE_IDS[settings.space]})


def fit_spectral_with_data(measurement: Measurement, method: str = "reduce-first",
                           settings: ColourSettings | None = None, gamut: str = "clip",
                           **fit_kwargs) -> tuple[FitResult, Measurement]:
    """``(result, the data it was fitted to)``: the reduced measurement for ``reduce-first`` (what a
    posterior or a report then uses, reduced once), the spectral one for ``per-band``."""
    from .fit import fit

    if method not in METHODS:
        raise UnknownNameError("spectral method", method, METHODS)
    settings = settings or ColourSettings()
    if method == "reduce-first":
        data = reduce_measurement(measurement, settings)
        r = fit(data, **fit_kwargs)
        return dataclasses.replace(r, extra={**r.extra, **_reduce_first_extra(measurement, settings)}), data
    r = fit(measurement, **fit_kwargs)
    return reduce_result(r, measurement.meta.wavelengths_nm, settings, gamut), measurement


def fit_spectral(measurement: Measurement, method: str = "reduce-first", settings: ColourSettings | None = None,
                 gamut: str = "clip", **fit_kwargs) -> FitResult:
    """Fit a spectral measurement in RGB by ``method`` (see the module doc)."""
    return fit_spectral_with_data(measurement, method, settings, gamut, **fit_kwargs)[0]
