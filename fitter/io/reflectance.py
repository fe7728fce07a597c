"""Spectral reflectance tables: spectrophotometer exports and plain wavelength/reflectance tables.

Two dialects are read:

* The Nix spectrophotometer CSV export (``../shared/data/spectral_reflectance/*__nix_export.csv``):
  a ``sep=;`` line, metadata rows, a header row with ``R400 nm ... R700 nm`` and one data row per
  scan.  The device's own colorimetry (illuminant, observer, XYZ, L*a*b*) is kept in
  ``meta.extra`` so it can be checked against ours.
* A two-column table ``wavelength, reflectance`` (any of , ; tab or spaces).  Wavelengths in nm or
  micrometres (values below 10 are taken as micrometres and said so); reflectance as a fraction or
  in percent (a maximum above 1.5 is taken as percent and said so).

A reflectance spectrum has no angular information: it is taken as a diffuse
(directional-hemispherical) reflectance R(lambda), stored as the Lambertian BRDF ``R / pi`` (1/sr)
for a single normal-incidence sample, one channel per wavelength.  Several scans in one export give
several samples.
"""
from __future__ import annotations

import re
from pathlib import Path
from types import MappingProxyType

import numpy as np

from ..errors import InputError
from ..measurement import Measurement, Meta
from ._parsing import is_number, sniff_separator
from ._registry import Format, register

_RCOL = re.compile(r"^R\s*(\d+(?:\.\d+)?)\s*nm$", re.I)
DEVICE_FIELDS = ("Illuminant", "Observer", "X", "Y", "Z", "Measurement Mode", "Nix Device",
                 "User Color Name")


def _num(path, s, lineno, field):
    try:
        return float(s)
    except ValueError:
        raise InputError(path, f"non-numeric value '{s}'", line=lineno, field=field) from None


MAX_REFLECTANCE = 1.5  # fluorescent or retro-reflective samples exceed 1 a little; nothing reaches 1.5


def _fraction(path, refl, notes):
    """Reflectance as a fraction.  A scan is in percent when its *typical* value (the median) is
    above 1.5, so one mistyped cell cannot rescale a whole scan; then a value that is not a
    reflectance in the scan's own unit (above 150% or 1.5) is refused, not scaled."""
    refl = np.asarray(refl, float)
    percent = np.median(refl) > MAX_REFLECTANCE
    if percent:
        refl = refl / 100.0
        notes.append("reflectance read as percent (median above 1.5)")
    if (refl > MAX_REFLECTANCE).any():
        v = refl.flat[int(np.argmax(refl > MAX_REFLECTANCE))] * (100.0 if percent else 1.0)
        unit = "%" if percent else " (the scan's other values are fractions)"
        raise InputError(path, f"reflectance {v:g}{unit} is not a reflectance: above "
                               f"{MAX_REFLECTANCE * (100 if percent else 1):g}{'%' if percent else ''}")
    return refl


def _measurement(path, wavelengths, refl, notes, extra):
    wavelengths = np.asarray(wavelengths, float)
    refl = np.atleast_2d(np.asarray(refl, float))
    if not np.isfinite(refl).all():
        raise InputError(path, "NaN or inf reflectance")
    if (refl < 0).any():
        raise InputError(path, "negative reflectance")
    if np.any(np.diff(wavelengths) <= 0):
        raise InputError(path, "wavelengths must increase")
    if wavelengths.min() < 100 or wavelengths.max() > 20000:
        raise InputError(path, f"wavelengths {wavelengths.min():g}-{wavelengths.max():g} nm are not where "
                               "reflectance is measured (100-20000 nm)")
    n = refl.shape[0]
    z = np.tile([0.0, 0.0, 1.0], (n, 1))
    meta = Meta(source=str(path), format="spectral", colour_space=None,
                wavelengths_nm=tuple(float(w) for w in wavelengths), notes=tuple(notes),
                extra=MappingProxyType({"quantity": "diffuse reflectance (stored as R/pi)", **extra}))
    return Measurement(z, z, refl / np.pi, tuple(f"{w:g}nm" for w in wavelengths),
                       np.ones(n, bool), meta)


def read_spectral(path: Path) -> Measurement:
    text = path.read_text(encoding="utf-8-sig", errors="replace")
    lines = text.splitlines()
    sep = None
    if lines and lines[0].strip().lower().startswith("sep="):
        sep = lines[0].strip()[4:5] or ";"
    # Nix dialect: find the header row with R<nnn> nm columns
    for hi, line in enumerate(lines):
        cells = [c.strip().strip('"') for c in line.split(sep or sniff_separator(line) or ",")]
        rcols = [(j, float(m.group(1))) for j, c in enumerate(cells) if (m := _RCOL.match(c))]
        if len(rcols) >= 3:
            return _read_nix(path, lines, hi, cells, rcols, sep or sniff_separator(line))
    return _read_two_column(path, lines)


def _read_nix(path, lines, hi, header, rcols, sep):
    wl = [w for _, w in rcols]
    scans, device = [], []
    for lineno in range(hi + 2, len(lines) + 1):
        line = lines[lineno - 1]
        if not line.strip():
            continue
        cells = [c.strip().strip('"') for c in line.split(sep)]
        if len(cells) != len(header):
            raise InputError(path, f"row has {len(cells)} cells, header has {len(header)}", line=lineno)
        scans.append([_num(path, cells[j], lineno, header[j]) for j, _ in rcols])
        device.append({f: cells[header.index(f)] for f in DEVICE_FIELDS if f in header})
    if not scans:
        raise InputError(path, "header row but no scan rows", line=hi + 1)
    refl = _fraction(path, np.asarray(scans), notes := [])
    return _measurement(path, wl, refl, notes, {"device": tuple(MappingProxyType(d) for d in device),
                                                "dialect": "nix"})


def _read_two_column(path, lines):
    wl, r = [], []
    header_seen = False
    for lineno, line in enumerate(lines, 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cells = [c.strip() for c in (s.split(sniff_separator(s)) if sniff_separator(s) else s.split())]
        if len(cells) != 2:
            raise InputError(path, f"expected 2 columns (wavelength, reflectance), found {len(cells)}"
                                   " (not a spectral table)", line=lineno)
        try:
            a, b = float(cells[0]), float(cells[1])
        except ValueError:
            if not header_seen and not wl:
                header_seen = True
                continue
            bad = cells[0] if not is_number(cells[0]) else cells[1]
            raise InputError(path, f"non-numeric value '{bad}'", line=lineno) from None
        wl.append(a)
        r.append(b)
    if len(wl) < 2:
        raise InputError(path, "fewer than two wavelength rows")
    wl = np.asarray(wl)
    r = np.asarray(r)
    notes = []
    if wl.max() < 10:
        wl = wl * 1000.0
        notes.append("wavelengths read as micrometres (all below 10)")
    r = _fraction(path, r, notes)
    return _measurement(path, wl, r[None, :], notes, {"dialect": "two-column"})


def _sniff(head: bytes) -> bool:
    return head.lstrip().lower().startswith(b"sep=") or (b"R400 nm" in head and b"R700" in head)


register(Format("spectral", "spectral reflectance (spectrophotometer export or wavelength table)",
                (".spd", ".spectrum"), read_spectral, _sniff))
