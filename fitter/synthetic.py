"""Synthetic measurements from a known model: for tests, benchmarks and the shipped demo data.

Every synthetic file that fitter ships or a test builds comes from here, so "how it was made" is
one function call with a seed.  Noise is multiplicative, ``rho (1 + noise * N(0, 1))``, as
measurement noise is (roughly) in gonioreflectometers.
"""
from __future__ import annotations

import numpy as np

from .io import merl
from .measurement import Grid, Measurement, Meta
from .models.model import parse_model


def merl_layout(values_of, channels, source: str, notes=(), colour_space="linear-srgb") -> Measurement:
    """A measurement on the MERL grid (the bins above the horizon), with ``values_of(wi, wo)``."""
    wi, wo = merl.table_directions()
    ok = (wi[:, 2] > 1e-6) & (wo[:, 2] > 1e-6)
    flat = np.flatnonzero(ok)
    grid = Grid("merl_th_td_pd", ("theta_h", "theta_d", "phi_d"), merl.SHAPE, merl.bin_centres(),
                flat.astype(np.int32))
    meta = Meta(source=source, format="merl", grid=grid, colour_space=colour_space, notes=tuple(notes))
    return Measurement(wi[ok], wo[ok], np.maximum(values_of(wi[ok], wo[ok]), 0.0), tuple(channels),
                       np.ones(flat.size, bool), meta, solid_angle=merl.grid_solid_angles(flat))


def merl_measurement(spec: str, params: dict, noise: float = 0.0, seed: int = 0,
                     source: str = "synthetic") -> Measurement:
    """A full MERL-layout measurement of ``spec`` at ``params`` (bins above the horizon only)."""
    model = parse_model(spec, 3)

    def values_of(wi, wo):
        values = np.asarray(model(params, wi, wo))
        if noise:
            values = values * (1.0 + noise * np.random.default_rng(seed).standard_normal(values.shape))
        return values

    return merl_layout(values_of, ("R", "G", "B"), source,
                       (f"synthetic: {spec} at {params}, noise {noise}, seed {seed}",))


def scattered_measurement(spec: str, params: dict, n: int = 2000, noise: float = 0.0, seed: int = 0,
                          channels=("R", "G", "B"), source: str = "synthetic",
                          wavelengths_nm=None) -> Measurement:
    """Random direction pairs (half of them near the specular configuration) of ``spec``.

    With ``wavelengths_nm`` the channels are those bands (``"400nm"`` ...), a spectral measurement."""
    from . import geometry
    from .models.albedo import random_directions

    if wavelengths_nm is not None:
        channels = tuple(f"{w:g}nm" for w in wavelengths_nm)
    rng = np.random.default_rng(seed)
    wi = random_directions(rng, n)
    wo = random_directions(rng, n)
    k = n // 2
    th = np.arccos(np.sqrt(1 - rng.uniform(0, 0.3, k)))
    h = geometry.spherical_to_vector(th, rng.uniform(0, 2 * np.pi, k))
    wo[:k] = geometry.reflect(wi[:k], h)
    keep = wo[:, 2] > 0.02
    wi, wo = wi[keep], wo[keep]
    model = parse_model(spec, len(channels))
    values = np.asarray(model(params, wi, wo))
    sigma = None
    if noise:
        sigma = np.abs(values) * noise + 1e-12  # the known standard deviation, from the true values
        values = values * (1.0 + noise * rng.standard_normal(values.shape))
    meta = Meta(source=source, format="synthetic",
                colour_space="linear-srgb" if wavelengths_nm is None and len(channels) == 3 else None,
                wavelengths_nm=None if wavelengths_nm is None else tuple(float(w) for w in wavelengths_nm),
                notes=(f"synthetic: {spec} at {params}, noise {noise}, seed {seed}",))
    return Measurement(wi, wo, values, tuple(channels), np.ones(len(wi), bool), meta, sigma=sigma)


def tabulate(result, layout: str = "merl") -> Measurement:
    """A fitted model as a measurement: at the MERL bin centres above the horizon (``merl``), on
    a 90 x 90 theta_h x theta_d slice at phi_d = 90 degrees with MERL's theta_h spacing (``exr``),
    or at the UTIA database's 6 x 48 x 6 x 48 angles (``utia``, three channels)."""
    from types import MappingProxyType

    channels = tuple(result.channels)
    source = f"fitted {result.model} ({result.data.get('path')})"
    if layout == "merl":
        return merl_layout(result.eval, channels, source, colour_space=result.colour_space)
    if layout == "utia":
        from .io import utia

        wi, wo = utia.grid_directions()
        return Measurement(wi, wo, np.maximum(result.eval(wi, wo), 0.0), channels, np.ones(len(wi), bool),
                           Meta(source=source, format="utia", colour_space=result.colour_space))
    from .io.exr import slice_directions

    x_range, y_range, phi_d = (0.0, 1.0), (0.0, np.pi / 2), np.pi / 2
    wi, wo, valid, (x, y) = slice_directions("theta_h_theta_d", (90, 90), x_range, y_range, phi_d, "merl")
    flat = np.flatnonzero(valid)
    grid = Grid("theta_h_theta_d", ("y", "x"), (90, 90), (y, x), flat.astype(np.int32))
    meta = Meta(source=source, format="exr", grid=grid, colour_space=result.colour_space,
                extra=MappingProxyType({"parameterisation": "theta_h_theta_d", "x_range": x_range,
                                        "y_range": y_range, "phi_d": phi_d, "theta_h_mapping": "merl"}))
    return Measurement(wi[flat], wo[flat], np.maximum(result.eval(wi[flat], wo[flat]), 0.0), channels,
                       np.ones(flat.size, bool), meta)
