"""Measured values at arbitrary direction pairs, for plots and lit spheres.

* MERL tables: the reference bin lookup (``merl.theta_h_index`` ...), exactly what MERL's own code
  returns; a bin that holds no data gives NaN.
* Anything else: the nearest measured pair of an isotropic BRDF, found in a KD-tree on
  ``(sin theta_i, cos theta_i, wo rotated by -phi_i)`` (each pair turned so that ``phi_i = 0``);
  a query farther than ``max_distance`` from every sample gives NaN, so sparse data show as gaps
  rather than as invented values.
"""
from __future__ import annotations

import numpy as np

from ..measurement import Measurement


def _features(wi, wo):
    wi = np.asarray(wi, float)
    wo = np.asarray(wo, float)
    phi = np.arctan2(wi[:, 1], wi[:, 0])
    c, s = np.cos(-phi), np.sin(-phi)
    wo_r = np.stack([c * wo[:, 0] - s * wo[:, 1], s * wo[:, 0] + c * wo[:, 1], wo[:, 2]], -1)
    st = np.hypot(wi[:, 0], wi[:, 1])
    return np.column_stack([st, wi[:, 2], wo_r])


class DataLookup:
    def __init__(self, measurement: Measurement, max_distance: float = 0.06):
        self.m = measurement.valid()
        grid = self.m.meta.grid
        self.max_distance = max_distance
        self._merl = grid is not None and grid.parameterisation.startswith("merl")
        if self._merl and grid is not None:
            from ..io import merl

            self._table = merl.dense_table(self.m)
        else:
            from scipy.spatial import KDTree  # the compiled tree (scipy >= 1.6)

            self._tree = KDTree(_features(self.m.wi, self.m.wo))

    def __call__(self, wi, wo) -> np.ndarray:
        """``(N, C)`` measured rho at the pairs (NaN where there is no data)."""
        wi = np.asarray(wi, float).reshape(-1, 3)
        wo = np.asarray(wo, float).reshape(-1, 3)
        if self._merl:
            from ..io import merl

            return merl.lookup(self._table, wi, wo)
        out = np.full((len(wi), self.m.n_channels), np.nan)
        up = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        if not up.any():
            return out
        # the bound prunes the search: a query with no sample near (most of the hemisphere for a
        # slice) no longer walks the whole tree; it comes back as distance inf and index n
        d, i = self._tree.query(_features(wi[up], wo[up]), distance_upper_bound=np.nextafter(self.max_distance, np.inf))
        d, i = np.asarray(d, float), np.asarray(i, np.intp)
        near = np.isfinite(d) & (d <= self.max_distance)
        vals = np.full((i.size, self.m.n_channels), np.nan)
        vals[near] = self.m.values[i[near]]
        out[up] = vals
        return out
