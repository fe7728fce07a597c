"""Which parameters vary, their flat order, and the per-channel view the fast solver uses.

The free vector ``u`` (transformed, see :mod:`.transforms`) lists each varying parameter's
elements in model order: a per-channel parameter contributes ``C`` elements, a shared one 1.
For channel ``c`` the *local* vector holds the elements that affect that channel only: its own
element of every varying per-channel parameter and every varying shared parameter; ``local_index[c]``
maps them into ``u``.
"""
from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from ..errors import FitterError
from ..models.model import Model
from . import transforms


@dataclass(frozen=True, eq=False)
class Layout:
    model: Model
    values: dict  # every parameter's physical value (initial guess or fixed value)
    vary: dict  # name -> bool
    lo: np.ndarray  # (P,) bounds of the free elements
    hi: np.ndarray
    log: np.ndarray
    names: tuple[str, ...]  # (P,) element labels, e.g. "kd[R]", "rough"
    slices: dict  # name -> (start, stop) into u for varying parameters
    local_index: np.ndarray  # (C, L) indices into u
    local_names: tuple[tuple[str, int | None], ...]  # (param name, channel or None) per local slot

    @property
    def size(self) -> int:
        return len(self.names)

    def _key(self):
        """What traced code depends on: the structure, bounds and the fixed values (not the guess)."""
        fixed = tuple((n, tuple(np.ravel(v))) for n, v in self.values.items() if not self.vary[n])
        return (self.model, self.names, tuple(self.lo), tuple(self.hi), tuple(self.log), fixed,
                tuple(map(tuple, self.local_index)))

    def __hash__(self):
        return hash(self._key())

    def __eq__(self, other):
        return isinstance(other, Layout) and self._key() == other._key()

    # -- u <-> parameters -----------------------------------------------------------------
    def pack(self, values: dict) -> np.ndarray:
        parts = [np.ravel(values[n]) for n in self.slices]
        p = np.concatenate(parts) if parts else np.zeros(0)
        return transforms.to_unbounded(p, self.lo, self.hi, self.log)

    def physical(self, u):
        """Physical values of ``u``: NumPy for a NumPy ``u``, JAX for a JAX or traced one."""
        if isinstance(u, np.ndarray):
            return transforms.to_physical_host(u, self.lo, self.hi, self.log)
        return transforms.to_physical(u, self.lo, self.hi, self.log)

    def unpack(self, u) -> dict:
        """u -> dict of every parameter (free ones from u, fixed ones from ``values``); NumPy
        arrays for a NumPy ``u``."""
        p = self.physical(u)
        host = isinstance(p, np.ndarray)
        out = {}
        for spec in self.model.params:
            if spec.name in self.slices:
                a, b = self.slices[spec.name]
                out[spec.name] = p[a:b] if spec.per_channel else p[a]
            else:
                out[spec.name] = self.values[spec.name] if host else jnp.asarray(self.values[spec.name])
        return out


def make_layout(model: Model, values: dict, fixed: set[str], channels: tuple[str, ...]) -> Layout:
    vary = {p.name: p.name not in fixed for p in model.params}
    C = model.n_channels
    lo, hi, log, names, slices = [], [], [], [], {}
    k = 0
    for p in model.params:
        if not vary[p.name]:
            v = np.asarray(values[p.name])
            if np.any(v < p.lower) or np.any(v > p.upper):
                raise FitterError(f"fixed value of '{p.name}' = {v} is outside its bounds "
                                  f"[{p.lower:g}, {p.upper:g}]")
            continue
        n = C if p.per_channel else 1
        slices[p.name] = (k, k + n)
        k += n
        lo += [p.lower] * n
        hi += [p.upper] * n
        log += [p.scale == "log"] * n
        names += [f"{p.name}[{ch}]" for ch in channels] if p.per_channel else [p.name]
    local_names = []
    for p in model.params:
        if vary[p.name]:
            local_names.append((p.name, 0 if p.per_channel else None))
    local_index = np.zeros((C, len(local_names)), int)
    for c in range(C):
        for j, (name, ch) in enumerate(local_names):
            a, _ = slices[name]
            local_index[c, j] = a + (c if ch is not None else 0)
    return Layout(model, {n: np.asarray(v, float) for n, v in values.items()}, vary, np.asarray(lo, float),
                  np.asarray(hi, float), np.asarray(log, bool), tuple(names), slices, local_index,
                  tuple(local_names))
