"""The marginal-conditional 2D warp of Dupuy and Jakob 2018, vectorised in NumPy.

The RGL material format stores a material as bilinear 2D tables over ``[0, 1]^2`` that depend
on parameters (the incident direction's azimuth and elevation, and the wavelength), and the
reference readers (brdf-loader's ``powitacq.inl`` class ``Marginal2D``; Mitsuba 3's
``Marginal2D`` in ``distr_2d.h``, which its ``measured`` plugin uses) evaluate them so:

* a table is a bilinear interpolant on a regular grid of ``ny x nx`` nodes (x contiguous);
* a parameter is interpolated linearly between the two nodes around it (clamped at the ends),
  the table's value being the multilinear blend of the ``2^D`` neighbouring slices;
* a *distribution* table is normalised per slice to integrate to 1 and carries a marginal CDF over
  rows and a conditional CDF over columns (trapezoids of the bilinear density), so that
  :meth:`Warp2D.sample` maps a uniform point to the distribution and :meth:`Warp2D.invert` maps
  it back.

This module does that arithmetic in float64 on float32 tables (the readers do it in float32),
so its results agree with theirs to float32 rounding.
"""
from __future__ import annotations

import numpy as np

ONE_MINUS_EPSILON = 0.999999940395355225  # float32's largest value below 1, as the readers clamp


class Warp2D:
    """A bilinear ``(*params, ny, nx)`` table; ``distribution=True`` builds the CDFs and normalises
    each slice (the readers' ``normalize=True, build_cdf=True``), False keeps the raw values
    (``normalize=False, build_cdf=False``)."""

    def __init__(self, data, param_values=(), distribution: bool = True, channels: bool = False):
        """``channels``: the table's last axis is a vector of channels, looked up together (raw only)."""
        data = np.asarray(data, np.float64)
        if channels and distribution:
            raise ValueError("a distribution has one channel")
        full, data = data, (data[..., 0] if channels else data)
        self.param_values = [np.asarray(v, np.float64).ravel() for v in param_values]
        self.sizes = tuple(len(v) for v in self.param_values)
        if data.ndim != 2 + len(self.sizes) or data.shape[:-2] != self.sizes:
            raise ValueError(f"table of shape {data.shape} does not match parameters of sizes {self.sizes}")
        self.ny, self.nx = data.shape[-2:]
        if self.nx < 2 or self.ny < 2:
            raise ValueError(f"a bilinear table needs at least 2 x 2 nodes, got {self.ny} x {self.nx}")
        self.strides = tuple(int(np.prod(self.sizes[d + 1:])) for d in range(len(self.sizes)))
        flat = data.reshape(-1, self.ny, self.nx)
        self.distribution, self.channels = distribution, channels
        if distribution:
            cond = np.zeros_like(flat)
            cond[:, :, 1:] = np.cumsum(0.5 * (flat[:, :, :-1] + flat[:, :, 1:]), axis=2)
            marg = np.zeros((flat.shape[0], self.ny))
            marg[:, 1:] = np.cumsum(0.5 * (cond[:, :-1, -1] + cond[:, 1:, -1]), axis=1)
            total = marg[:, -1]
            if not (total > 0).all():
                raise ValueError("a slice of the distribution integrates to zero")
            norm = 1.0 / total
            self.cond, self.marg = cond * norm[:, None, None], marg * norm[:, None]
            self.data = flat * norm[:, None, None]
        else:
            self.data = full.reshape(-1, self.ny, self.nx, full.shape[-1]) if channels else flat
        self.scale = (self.nx - 1) * (self.ny - 1) if distribution else 1.0

    # -- parameters ----------------------------------------------------------------------
    def corners(self, params) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The slices around each point's parameters and their weights: ``2^D`` (index, weight)."""
        params = np.atleast_2d(np.asarray(params, np.float64)) if self.sizes else np.zeros((1, 0))
        n = params.shape[0]
        idx, w = [np.zeros(n, np.int64)], [np.ones(n)]
        for d, vals in enumerate(self.param_values):
            if len(vals) == 1:
                continue
            p = params[:, d]
            i = np.clip(np.searchsorted(vals, p, side="right") - 1, 0, len(vals) - 2)
            p0, p1 = vals[i], vals[i + 1]
            w1 = np.clip((p - p0) / (p1 - p0), 0.0, 1.0)
            s = self.strides[d]
            idx = [j + k * s for j in idx for k in (i, i + 1)]
            w = [v * u for v in w for u in (1.0 - w1, w1)]
        return idx, w

    @staticmethod
    def _blend(table, corners, *index) -> np.ndarray:
        """``table[slice, *index]`` blended over each point's slices (trailing axes kept)."""
        out = 0.0
        for j, v in zip(*corners, strict=True):
            part = table[(j, *index)]
            out = out + v.reshape(-1, *(1,) * (part.ndim - 1)) * part
        return np.asarray(out)

    # -- evaluation ----------------------------------------------------------------------
    def _patch(self, pos):
        pos = np.asarray(pos, np.float64) * [self.nx - 1, self.ny - 1]
        cell = np.minimum(pos.astype(np.int64), [self.nx - 2, self.ny - 2])
        return cell[:, 0], cell[:, 1], pos[:, 0] - cell[:, 0], pos[:, 1] - cell[:, 1]

    def eval(self, pos, params=None) -> np.ndarray:
        """The table at ``pos`` ``(N, 2)`` (x, y in [0, 1]): a density for a distribution."""
        c = self.corners(params if params is not None else np.zeros((len(pos), 0)))
        x, y, fx, fy = self._patch(pos)
        d = self.data
        if self.channels:
            fx, fy = fx[:, None], fy[:, None]
        v00, v10 = self._blend(d, c, y, x), self._blend(d, c, y, x + 1)
        v01, v11 = self._blend(d, c, y + 1, x), self._blend(d, c, y + 1, x + 1)
        return ((1 - fy) * ((1 - fx) * v00 + fx * v10) + fy * ((1 - fx) * v01 + fx * v11)) * self.scale

    def invert(self, pos, params=None) -> tuple[np.ndarray, np.ndarray]:
        """The uniform point that :meth:`sample` maps to ``pos``, and the density there."""
        c = self.corners(params)
        x, y, fx, fy = self._patch(pos)
        d, cond = self.data, self.cond
        v00, v10 = self._blend(d, c, y, x), self._blend(d, c, y, x + 1)
        v01, v11 = self._blend(d, c, y + 1, x), self._blend(d, c, y + 1, x + 1)
        c0, c1 = (1 - fy) * v00 + fy * v01, (1 - fy) * v10 + fy * v11
        pdf = (1 - fx) * c0 + fx * c1
        sx = fx * (c0 + 0.5 * fx * (c1 - c0))
        sx = sx + (1 - fy) * self._blend(cond, c, y, x) + fy * self._blend(cond, c, y + 1, x)
        r0, r1 = self._blend(cond, c, y, self.nx - 1), self._blend(cond, c, y + 1, self.nx - 1)
        sx = sx / ((1 - fy) * r0 + fy * r1)
        sy = fy * (r0 + 0.5 * fy * (r1 - r0)) + self._blend(self.marg[:, :, None], c, y, 0)
        return np.stack([sx, sy], -1), pdf * self.scale

    def sample(self, u, params=None, chunk: int = 1 << 14) -> tuple[np.ndarray, np.ndarray]:
        """Warp uniform points ``u`` ``(N, 2)`` to the distribution; also the density there (in chunks:
        each point blends a row of each CDF)."""
        u = np.asarray(u, np.float64)
        params = np.zeros((len(u), 0)) if params is None else np.asarray(params, np.float64)
        parts = [self._sample(u[a:a + chunk], params[a:a + chunk]) for a in range(0, len(u), chunk)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def _sample(self, u, params) -> tuple[np.ndarray, np.ndarray]:
        u = np.clip(np.asarray(u, np.float64), 1 - ONE_MINUS_EPSILON, ONE_MINUS_EPSILON)
        c = self.corners(params)
        n = len(u)
        at = np.arange(n)
        marg = self._blend(self.marg, c, slice(None))
        row = (marg[:, 1:self.ny - 1] < u[:, 1:2]).sum(axis=1)
        sy = u[:, 1] - marg[at, row]
        r0, r1 = self._blend(self.cond, c, row, self.nx - 1), self._blend(self.cond, c, row + 1, self.nx - 1)
        sy = _invert_linear(r0, r1, sy)
        sx = u[:, 0] * ((1 - sy) * r0 + sy * r1)
        rows = self._blend(self.cond, c, row, slice(None)), self._blend(self.cond, c, row + 1, slice(None))
        fetch = (1 - sy)[:, None] * rows[0] + sy[:, None] * rows[1]
        col = (fetch[:, 1:self.nx - 1] < sx[:, None]).sum(axis=1)
        sx = sx - fetch[at, col]
        d = self.data
        v00, v10 = self._blend(d, c, row, col), self._blend(d, c, row, col + 1)
        v01, v11 = self._blend(d, c, row + 1, col), self._blend(d, c, row + 1, col + 1)
        c0, c1 = (1 - sy) * v00 + sy * v01, (1 - sy) * v10 + sy * v11
        sx = _invert_linear(c0, c1, sx)
        pos = np.stack([(col + sx) / (self.nx - 1), (row + sy) / (self.ny - 1)], -1)
        return pos, ((1 - sx) * c0 + sx * c1) * self.scale


def _invert_linear(a, b, s):
    """The t in [0, 1] with ``integral_0^t (a (1 - x) + b x) dx = s`` (the readers' formula)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        const = np.abs(a - b) < 1e-4 * (a + b)
        lin = (a - np.sqrt(np.maximum(a * a - 2.0 * s * (a - b), 0.0))) / (a - b)
        return np.where(const, 2.0 * s / (a + b), lin)
