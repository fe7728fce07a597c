"""Optical constants n(lambda), k(lambda) from refractiveindex.info YAML files.

``DATA`` is a list of blocks: ``tabulated nk`` (rows ``wavelength_um n k``), ``tabulated n``,
``tabulated k`` (rows ``wavelength_um value``) and ``formula 1`` ... ``formula 9`` with
``coefficients`` and ``wavelength_range`` (micrometres), as defined in the database's
``Dispersion formulas.pdf``.  The complex index is ``n + i k`` with ``k >= 0`` for absorption.
Tabulated values are interpolated linearly; evaluating outside a block's range is an error.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FitterError, InputError
from ._parsing import safe_yaml
from ._registry import Format, register


def _formula(num: int, c: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Refractive index n(lambda) for refractiveindex.info formula ``num`` (lambda in um)."""
    l2 = lam ** 2
    c = np.concatenate([c, np.zeros(max(0, 17 - len(c)))])
    if num == 1:  # Sellmeier
        s = c[0] + sum(c[i] * l2 / (l2 - c[i + 1] ** 2) for i in range(1, 16, 2))
        return np.sqrt(s + 1.0)
    if num == 2:  # Sellmeier-2
        s = c[0] + sum(c[i] * l2 / (l2 - c[i + 1]) for i in range(1, 16, 2) if c[i] != 0)
        return np.sqrt(s + 1.0)
    if num == 3:  # polynomial
        return np.sqrt(c[0] + sum(c[i] * lam ** c[i + 1] for i in range(1, 16, 2)))
    if num == 4:  # RefractiveIndex.INFO
        s = c[0]
        s = s + c[1] * lam ** c[2] / (l2 - c[3] ** c[4]) + c[5] * lam ** c[6] / (l2 - c[7] ** c[8])
        s = s + sum(c[i] * lam ** c[i + 1] for i in range(9, 16, 2))
        return np.sqrt(s)
    if num == 5:  # Cauchy
        return c[0] + sum(c[i] * lam ** c[i + 1] for i in range(1, 16, 2))
    if num == 6:  # gases
        return 1.0 + c[0] + sum(c[i] / (c[i + 1] - lam ** -2.0) for i in range(1, 16, 2) if c[i] != 0)
    if num == 7:  # Herzberger
        q = 1.0 / (l2 - 0.028)
        return c[0] + c[1] * q + c[2] * q ** 2 + c[3] * l2 + c[4] * l2 ** 2 + c[5] * l2 ** 3
    if num == 8:  # retro
        a = c[0] + c[1] * l2 / (l2 - c[2]) + c[3] * l2
        return np.sqrt((1 + 2 * a) / (1 - a))
    if num == 9:  # exotic
        return np.sqrt(c[0] + c[1] / (l2 - c[2]) + c[3] * (lam - c[4]) / ((lam - c[4]) ** 2 + c[5]))
    raise ValueError(num)


@dataclass(frozen=True)
class _Block:
    kind: str  # "nk" | "n" | "k" | "formula"
    provides: tuple[str, ...]
    lo: float
    hi: float
    table: np.ndarray | None = None  # (M, 2 or 3)
    formula: int | None = None
    coefficients: np.ndarray | None = None

    def eval(self, what: str, lam: np.ndarray) -> np.ndarray:
        if self.kind == "formula":
            assert self.formula is not None and self.coefficients is not None
            return _formula(self.formula, self.coefficients, lam)
        assert self.table is not None
        col = 1 if (self.kind != "nk" or what == "n") else 2
        return np.interp(lam, self.table[:, 0], self.table[:, col])


@dataclass(frozen=True)
class OpticalConstants:
    """A material's complex refractive index ``n + i k`` as a function of wavelength (um)."""

    source: str
    blocks: tuple[_Block, ...]
    references: str = ""

    def _block(self, what) -> _Block | None:
        for b in self.blocks:
            if what in b.provides:
                return b
        return None

    def _n_block(self) -> _Block:
        b = self._block("n")
        assert b is not None  # read_optical refuses a file without one
        return b

    @property
    def range_um(self) -> tuple[float, float]:
        b = self._n_block()
        lo, hi = b.lo, b.hi
        kb = self._block("k")
        if kb is not None:
            lo, hi = max(lo, kb.lo), min(hi, kb.hi)
        return lo, hi

    def nk(self, wavelength_um) -> tuple[np.ndarray, np.ndarray]:
        lam = np.asarray(wavelength_um, float)
        lo, hi = self.range_um
        if lam.min() < lo - 1e-9 or lam.max() > hi + 1e-9:
            raise FitterError(f"{self.source}: wavelengths {lam.min():g}-{lam.max():g} um lie "
                              f"outside the data's range {lo:g}-{hi:g} um")
        n = self._n_block().eval("n", lam)
        kb = self._block("k")
        k = kb.eval("k", lam) if kb is not None else np.zeros_like(lam)
        if not (np.all(np.isfinite(n)) and np.all(n > 0)):  # a dispersion formula outside its validity
            i = int(np.argmax(~(np.isfinite(n) & (n > 0))))
            raise FitterError(f"{self.source}: the dispersion formula gives n = {n[i]:g} at {lam[i]:g} um")
        return n, k

    def summary(self) -> dict:
        lo, hi = self.range_um
        lam = np.linspace(lo, hi, 5)
        n, k = self.nk(lam)
        return {"source": self.source, "format": "refractiveindex", "kind": "optical constants",
                "range_um": [lo, hi], "blocks": [b.kind if b.kind != "formula" else
                                                 f"formula {b.formula}" for b in self.blocks],
                "absorbing": self._block("k") is not None,
                "samples": {f"{lv:.4g}um": [float(nv), float(kv)] for lv, nv, kv in zip(lam, n, k, strict=False)}}


def _table(path, text, names, block_no):
    """Rows ``wavelength_um value...`` of one tabulated block; ``names`` are the value columns
    (``("n", "k")``, ``("n",)``, ``("k",)``): wavelengths must be positive, n positive, k >= 0."""
    t = _numbers(path, text, 1 + len(names), block_no)
    where = f"DATA[{block_no}]"
    checks = [(0, "wavelength", t[:, 0] <= 0, "must be positive (micrometres)")]
    checks += [(j, name, t[:, j] <= 0 if name == "n" else t[:, j] < 0,
                "must be positive (a negative index is not a reflecting surface)" if name == "n" else
                "must be >= 0 (k < 0 would be a gain medium)") for j, name in enumerate(names, 1)]
    for j, name, bad, why in checks:
        if bad.any():
            r = int(np.argmax(bad))
            raise InputError(path, f"{where} row {r + 1}: {name} = {t[r, j]:g} {why}", field=f"{where}.data")
    return t


def _numbers(path, text, ncols, block_no):
    rows = []
    for i, line in enumerate(str(text).strip().splitlines(), 1):
        parts = line.split()
        if len(parts) != ncols:
            raise InputError(path, f"DATA[{block_no}] row {i}: expected {ncols} numbers, found "
                                   f"{len(parts)}", field=f"DATA[{block_no}].data")
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise InputError(path, f"DATA[{block_no}] row {i}: non-numeric value",
                             field=f"DATA[{block_no}].data") from None
    t = np.asarray(rows)
    if len(t) < 1 or not np.isfinite(t).all():
        raise InputError(path, f"DATA[{block_no}] has no usable rows", field=f"DATA[{block_no}]")
    if np.any(np.diff(t[:, 0]) <= 0):
        raise InputError(path, f"DATA[{block_no}]: wavelengths must increase", field=f"DATA[{block_no}]")
    return t


def read_optical(path: Path) -> OpticalConstants:
    doc, _ = safe_yaml(path)
    if not isinstance(doc, dict) or "DATA" not in doc or not isinstance(doc["DATA"], list):
        raise InputError(path, "not a refractiveindex.info file: no DATA list", field="DATA")
    blocks = []
    for i, entry in enumerate(doc["DATA"]):
        if not isinstance(entry, dict):
            raise InputError(path, f"DATA[{i}] is a {type(entry).__name__}, not a block with 'type' and 'data'",
                             field=f"DATA[{i}]")
        kind = str(entry.get("type", "")).strip()
        if kind == "tabulated nk":
            t = _table(path, entry.get("data", ""), ("n", "k"), i)
            blocks.append(_Block("nk", ("n", "k"), t[0, 0], t[-1, 0], table=t))
        elif kind in ("tabulated n", "tabulated k"):
            w = kind[-1]
            t = _table(path, entry.get("data", ""), (w,), i)
            blocks.append(_Block(w, (w,), t[0, 0], t[-1, 0], table=t))
        elif kind.startswith("formula"):
            parts = kind.split()
            num = int(parts[1]) if len(parts) == 2 and parts[1].isdigit() else 0
            if not 1 <= num <= 9:
                raise InputError(path, f"unknown dispersion formula '{kind}' (known: formula 1-9)",
                                 field=f"DATA[{i}].type")
            try:
                coeff = np.asarray(str(entry["coefficients"]).split(), float)
                lo, hi = (float(v) for v in str(entry["wavelength_range"]).split())
            except (KeyError, ValueError):
                raise InputError(path, "formula block needs numeric 'coefficients' and "
                                       "'wavelength_range'", field=f"DATA[{i}]") from None
            if not 0 < lo < hi:
                raise InputError(path, f"DATA[{i}]: wavelength_range {lo:g} {hi:g} must be positive and increasing",
                                 field=f"DATA[{i}].wavelength_range")
            blocks.append(_Block("formula", ("n",), lo, hi, formula=num, coefficients=coeff))
        else:
            raise InputError(path, f"unknown DATA type '{kind}' (known: tabulated nk, tabulated n, "
                                   "tabulated k, formula 1-9)", field=f"DATA[{i}].type")
    if not any("n" in b.provides for b in blocks):
        raise InputError(path, "no block gives the refractive index n", field="DATA")
    return OpticalConstants(str(path), tuple(blocks), str(doc.get("REFERENCES", "")).strip())


def _sniff(head: bytes) -> bool:
    return b"refractiveindex.info" in head[:400] or (b"DATA:" in head and b"type:" in head)


register(Format("refractiveindex", "refractiveindex.info optical constants n, k (YAML)",
                (".yml", ".yaml"), read_optical, _sniff, kind="optical-constants"))
