"""Loaders and writers, one module per format, one registry (:data:`FORMATS`).

``load(path)`` picks the format by content signature, then by suffix; ``format=`` forces one.
Every loader returns a :class:`fitter.Measurement` (BRDF in 1/sr, z-up frame), except the optical
constants reader, which returns :class:`OpticalConstants`.
"""
from __future__ import annotations

from ..errors import FitterError
from ..measurement import Measurement
from . import alta, exr, merl, optical, reflectance, rgl, tabular, utia  # noqa: F401  (registers the formats)
from ._registry import FORMATS, Format, detect
from ._registry import read as _read
from .optical import OpticalConstants


def load(path, format: str | None = None, options: dict | None = None) -> Measurement:
    """Load a BRDF measurement from ``path``."""
    fmt = FORMATS[format] if format else detect(path)
    if fmt.kind != "measurement":
        raise FitterError(f"{path}: is {fmt.description}, not BRDF samples; use load_optical_constants"
                          " or `brdf-fit ior`")
    return _read(path, fmt.name, options)


def load_any(path, format: str | None = None, options: dict | None = None):
    """Load whatever ``path`` holds: a Measurement or OpticalConstants."""
    return _read(path, format, options)


def load_optical_constants(path) -> OpticalConstants:
    return _read(path, "refractiveindex")


def save(measurement: Measurement, path, format: str) -> None:
    fmt = FORMATS[format]
    if fmt.write is None:
        writable = [n for n, f in FORMATS.items() if f.write is not None]
        raise FitterError(f"format '{format}' cannot be written (writable: {', '.join(writable)})")
    _writable_values(measurement)
    fmt.write(measurement, path)


def _writable_values(m: Measurement) -> None:
    """Refuse to write a table fitter's own readers would refuse (a fit edited to kd = 1e15, a lobe
    whose peak is beyond any BRDF): values that are not finite, or beyond ``MAX_BRDF``."""
    import numpy as np

    from ._registry import MAX_BRDF

    v = m.values[m.mask]
    bad = ~np.isfinite(v) | (np.abs(v) > MAX_BRDF)
    if bad.any():
        i, c = (int(x) for x in np.argwhere(bad)[0])
        raise FitterError(f"the table to write holds {v[i, c]:g} 1/sr (channel {m.channels[c]}): not a finite BRDF "
                          f"value within {MAX_BRDF:g}, which no reader (fitter's included) accepts")


__all__ = ["FORMATS", "Format", "OpticalConstants", "detect", "load", "load_any",
           "load_optical_constants", "save"]
