"""The measurement type: what every loader returns and every fit consumes.

A :class:`Measurement` holds tabulated BRDF samples in the z-up local frame (see
:mod:`fitter.geometry`):

``wi``, ``wo``
    ``(N, 3)`` float64 unit vectors, towards the light and towards the viewer.
``values``
    ``(N, C)`` float64, the BRDF ``rho(wi, wo)`` in 1/sr.  A source that stored ``BRDF x cos``
    has been divided on load; ``meta.stored_cosine`` says which cosine it was.
``channels``
    ``C`` names: ``("R", "G", "B")``, ``("Y",)`` for a single channel, or wavelengths such as
    ``("400nm", ...)`` for spectral data (``meta.wavelengths_nm`` then holds the numbers).
``mask``
    ``(N,)`` bool, True where the sample is data.  Masked samples are never fitted.
``sigma``, ``weight``
    Optional per-sample standard deviation ``(N, C)`` (1/sr) and weight ``(N,)``.
``solid_angle``
    Optional ``(N,)`` relative solid-angle measure each sample stands for (gridded sources); the
    ``ngan`` loss weights by it.  Scattered sources leave it ``None`` (uniform).

Gridded sources (MERL, EXR slices) keep only the bins that hold data and record in
``meta.grid`` the table's shape, axis coordinates and each sample's flat index, so the table can be
shown as it was measured with missing bins shown as missing.
"""
from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from . import geometry


@dataclass(frozen=True)
class Grid:
    """Layout of a gridded source: axis names, coordinates (radians) and each sample's index."""

    parameterisation: str
    axes: tuple[str, ...]
    shape: tuple[int, ...]
    coords: tuple[np.ndarray, ...]
    index: np.ndarray  # (N,) flat index of each stored sample in the full grid

    def to_json(self) -> dict:
        return {"parameterisation": self.parameterisation, "axes": list(self.axes),
                "shape": list(self.shape)}


@dataclass(frozen=True)
class Meta:
    source: str
    format: str
    colour_space: str | None = "linear-srgb"
    stored_cosine: str = "none"  # "none" | "cos_o" | "cos_i"
    grid: Grid | None = None
    wavelengths_nm: tuple[float, ...] | None = None
    notes: tuple[str, ...] = ()
    extra: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))


def _frozen(a, dtype=None):
    if a is None:
        return None
    a = np.ascontiguousarray(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Measurement:
    wi: np.ndarray
    wo: np.ndarray
    values: np.ndarray
    channels: tuple[str, ...]
    mask: np.ndarray
    meta: Meta
    sigma: np.ndarray | None = None
    weight: np.ndarray | None = None
    solid_angle: np.ndarray | None = None

    def __repr__(self) -> str:
        return (f"<Measurement {self.meta.source} ({self.meta.format}): {self.n_samples:,} samples, "
                f"{self.n_valid:,} valid, channels {', '.join(self.channels[:8])}"
                f"{', ...' if len(self.channels) > 8 else ''}>")

    def __post_init__(self):
        n = self.values.shape[0]
        for name in ("wi", "wo", "values", "sigma", "weight", "solid_angle"):
            object.__setattr__(self, name, _frozen(getattr(self, name), np.float64))
        object.__setattr__(self, "mask", _frozen(self.mask, bool))
        object.__setattr__(self, "channels", tuple(self.channels))
        if self.values.ndim != 2 or self.values.shape[1] != len(self.channels):
            raise ValueError(f"values shape {self.values.shape} does not match channels {self.channels}")
        for name, shape in (("wi", (n, 3)), ("wo", (n, 3)), ("mask", (n,)),
                            ("sigma", self.values.shape), ("weight", (n,)), ("solid_angle", (n,))):
            a = getattr(self, name)
            if a is not None and a.shape != shape:
                raise ValueError(f"{name} has shape {a.shape}, expected {shape}")

    # -- sizes -------------------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_valid(self) -> int:
        return int(self.mask.sum())

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    # -- derived views -----------------------------------------------------------------
    def valid(self) -> Measurement:
        """The same measurement with masked samples dropped (grid indices follow)."""
        if self.mask.all():
            return self
        return self.subset(np.flatnonzero(self.mask))

    def subset(self, index) -> Measurement:
        """The samples at ``index`` (grid indices follow)."""
        index = np.asarray(index)
        grid, meta = self.meta.grid, self.meta
        if grid is not None:
            meta = dataclasses.replace(meta, grid=dataclasses.replace(grid, index=grid.index[index]))
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return Measurement(self.wi[index], self.wo[index], self.values[index], self.channels,
                           self.mask[index], meta, pick(self.sigma), pick(self.weight),
                           pick(self.solid_angle))

    def subsample(self, n: int, seed: int = 0) -> Measurement:
        """At most ``n`` valid samples drawn uniformly at random (seeded), in their original order."""
        v = self.valid()
        return v if v.n_samples <= n else v.subset(self.subsample_index(n, seed))

    def subsample_index(self, n: int, seed: int = 0) -> np.ndarray:
        """Which of the valid samples :meth:`subsample` keeps (sorted indices), for arrays
        aligned with them (a fit's model values)."""
        total = self.valid().n_samples
        if total <= n:
            return np.arange(total)
        return np.sort(np.random.default_rng(seed).choice(total, n, replace=False))

    def angles(self) -> dict[str, np.ndarray]:
        """theta_i, theta_o and the Rusinkiewicz angles of every sample (radians)."""
        th, ph, td, pd = geometry.directions_to_rusinkiewicz(self.wi, self.wo)
        return {"theta_i": np.arccos(np.clip(self.wi[:, 2], -1, 1)),
                "theta_o": np.arccos(np.clip(self.wo[:, 2], -1, 1)),
                "theta_h": th, "theta_d": td, "phi_d": pd}

    def coverage_deg(self) -> dict[str, list[float]]:
        """``[min, max]`` of theta_i, theta_o, theta_h and theta_d over the valid samples (degrees),
        from ranges alone: theta = arccos(z) is monotonic, and a table on a Rusinkiewicz grid
        (MERL) has its angles in its bin centres, so no angle is computed per sample there."""
        m = self.mask
        if not m.any():
            return {}
        deg = lambda lo, hi: [float(np.degrees(lo)), float(np.degrees(hi))]  # noqa: E731
        out = {}
        for k, w in (("theta_i", self.wi), ("theta_o", self.wo)):
            z = np.clip(w[m, 2], -1, 1)
            out[k] = deg(np.arccos(z.max()), np.arccos(z.min()))
        g = self.meta.grid
        if g is not None and g.axes == ("theta_h", "theta_d", "phi_d"):
            idx = np.unravel_index(g.index[m], g.shape)
            for a, k in ((0, "theta_h"), (1, "theta_d")):
                out[k] = deg(g.coords[a][idx[a].min()], g.coords[a][idx[a].max()])
        else:
            th, _, td, _ = geometry.directions_to_rusinkiewicz(self.wi[m], self.wo[m])
            out.update(theta_h=deg(th.min(), th.max()), theta_d=deg(td.min(), td.max()))
        return out

    def to_jax(self):
        """``(wi, wo, values, mask)`` as JAX arrays (zero-copy on CPU where the buffers allow)."""
        import jax.numpy as jnp

        return tuple(jnp.asarray(a) for a in (self.wi, self.wo, self.values, self.mask))

    def sha256(self) -> str:
        """Content hash of the data (directions, values, mask), independent of the file path."""
        h = hashlib.sha256()
        for a in (self.wi, self.wo, self.values, self.mask):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(",".join(self.channels).encode())
        return h.hexdigest()

    def summary(self) -> dict[str, Any]:
        """The facts ``brdf-fit info`` prints (JSON-ready)."""
        m = self.mask
        coverage = self.coverage_deg()
        vals = self.values[m]
        value_range = {c: [float(vals[:, j].min()), float(vals[:, j].max())] if len(vals) else None
                       for j, c in enumerate(self.channels)}
        warnings = []
        if len(vals) and (vals < 0).any():
            warnings.append(f"{int((vals < 0).sum())} negative values among valid samples")
        return {
            "source": self.meta.source, "format": self.meta.format,
            "samples": self.n_samples, "valid": self.n_valid, "masked": self.n_samples - self.n_valid,
            "channels": list(self.channels) if len(self.channels) <= 8 else
            [self.channels[0], "...", self.channels[-1]],
            "n_channels": self.n_channels,
            "colour_space": self.meta.colour_space, "stored_cosine": self.meta.stored_cosine,
            "grid": self.meta.grid.to_json() if self.meta.grid else None,
            "coverage_deg": coverage, "value_range": value_range,
            "has_sigma": self.sigma is not None, "has_weight": self.weight is not None,
            "notes": list(self.meta.notes), "warnings": warnings,
        }
