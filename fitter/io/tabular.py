"""fitter's own plain table of BRDF samples (``.csv``, ``.tsv``, ``.txt``).

::

    # fitter-table 1
    # quantity: brdf          <- brdf | brdf*cos_o | brdf*cos_i   (default brdf)
    # angles: degrees         <- degrees | radians (or name columns theta_i_deg, theta_i_rad, ...)
    # colour_space: linear-srgb
    theta_i,phi_i,theta_o,phi_o,R,G,B,sigma_R,sigma_G,sigma_B,weight
    30,0,30,180,0.31,0.22,0.19,0.01,0.01,0.01,1

* Separator: comma, tab, semicolon or runs of spaces, found from the header row.
* Directions: angles ``theta_i, phi_i, theta_o, phi_o`` (the ``phi`` columns may be left out and
  are then 0 and 180 degrees: the incidence plane, view opposite the light), or unit vectors
  ``wi_x, wi_y, wi_z, wo_x, wo_y, wo_z``.  theta is from the normal, in [0, 90] degrees.
* Channels: every other column: ``R, G, B`` (linear RGB), ``Y`` (one channel), or wavelengths
  ``450nm`` / ``nm450``.  ``sigma_<channel>`` (or one ``sigma``) gives standard deviations, in the
  same units as the values; ``weight`` a per-sample weight.
* Angle units must be stated (header or column suffix): a table without them is ambiguous and
  refused.
"""
from __future__ import annotations

import re
from array import array
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .. import geometry
from ..errors import InputError
from ..measurement import Measurement, Meta
from ._parsing import above_horizon, check_number_text, divide_cosine, is_number, sniff_separator
from ._registry import Format, register

QUANTITIES = {"brdf": "none", "brdf*cos_o": "cos_o", "brdf*cos_i": "cos_i"}
ANGLE_COLS = ("theta_i", "phi_i", "theta_o", "phi_o")
VECTOR_COLS = ("wi_x", "wi_y", "wi_z", "wo_x", "wo_y", "wo_z")
_WAVELENGTH = re.compile(r"^(?:nm)?(\d+(?:\.\d+)?)(?:nm)?$", re.I)


def _split(line: str, sep: str | None) -> list[str]:
    return [c.strip() for c in (line.split(sep) if sep else line.split())]


def read_table(path: Path) -> Measurement:
    """Read a fitter table (see the module docstring): header, directions, channels, cosine."""
    meta_kv, header, header_line, data, lines = _rows(path)
    col = {name: data[:, j] for j, name in enumerate(header)}
    wi, wo, used = _directions(path, col, meta_kv, header_line, lines)
    values, channel_names, wavelengths, sigma, weight = _channels(path, header, col, used, header_line, lines)
    stored, values, sigma, mask, notes = _cosine(path, meta_kv, wi, wo, values, sigma)
    cs = meta_kv.get("colour_space", meta_kv.get("color_space", "linear-srgb")) if len(channel_names) == 3 else None
    meta = Meta(source=str(path), format="table", colour_space=cs, stored_cosine=stored,
                wavelengths_nm=wavelengths, notes=tuple(notes),
                extra=MappingProxyType({k: v for k, v in meta_kv.items()
                                        if k not in ("quantity", "angles", "colour_space")}))
    return Measurement(wi, wo, values, channel_names, mask, meta, sigma=sigma, weight=weight)


BLOCK = 65536


def _rows(path: Path):
    """``(metadata, header, header line, data (N, K), line number of each row)``."""
    meta_kv: dict[str, str] = {}
    header = None
    header_line = 0
    sep = None
    # streamed: rows are parsed into blocks of BLOCK rows, each kept as a float64 array, so a large
    # file costs about its size in float64 (twice, briefly, for the final join), not its size in
    # Python floats and lists
    rows: list[list[float]] = []
    blocks: list[np.ndarray] = []
    lines = array("l")
    with open(path, encoding="utf-8-sig", errors="replace") as f:
        for lineno, raw in enumerate(f, 1):
            s = raw.strip()
            if not s:
                continue
            if s.startswith("#"):
                key, colon, value = s[1:].partition(":")
                if colon:
                    meta_kv[key.strip().lower()] = value.strip()
                continue
            if header is None:
                sep = sniff_separator(s)
                header = [c.lower() if c.lower() not in ("r", "g", "b", "y") else c.upper()
                          for c in _split(s, sep)]
                header_line = lineno
                if "" in header:
                    raise InputError(path, f"column {header.index('') + 1} has no name (name every column: "
                                           "R,G,B, Y, 550nm, sigma_R, weight ...)", line=lineno)
                if len(set(header)) != len(header):
                    dup = next(c for c in header if header.count(c) > 1)
                    raise InputError(path, f"column '{dup}' appears twice", line=lineno)
                continue
            cells = _split(s, sep)
            check_number_text(path, s, lineno, cells, header)
            if len(cells) != len(header):
                raise InputError(path, f"row has {len(cells)} cells, header has {len(header)}",
                                 line=lineno)
            try:
                rows.append([float(c) for c in cells])
                if len(rows) >= BLOCK:
                    blocks.append(np.asarray(rows, float))
                    rows = []
            except ValueError:
                j = next(j for j, c in enumerate(cells) if not is_number(c))
                raise InputError(path, f"non-numeric value '{cells[j]}'", line=lineno,
                                 field=header[j]) from None
            lines.append(lineno)
    if header is None:
        raise InputError(path, "no header row")
    if rows:
        blocks.append(np.asarray(rows, float))
    if not blocks:
        raise InputError(path, "header but no data rows", line=header_line)
    data = blocks[0] if len(blocks) == 1 else np.concatenate(blocks)
    del blocks, rows
    bad = ~np.isfinite(data)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise InputError(path, f"{data[r, c]} is not a finite number", line=lines[r], field=header[c])
    return meta_kv, header, header_line, data, lines


def _directions(path, col, meta_kv, header_line, lines):
    """``(wi, wo, columns used)`` from unit-vector columns or angle columns (with their unit)."""
    units_decl = meta_kv.get("angles", "").lower()
    if units_decl not in ("", "degrees", "deg", "radians", "rad"):
        raise InputError(path, f"'# angles: {units_decl}' must be degrees or radians", field="angles")
    if all(c in col for c in VECTOR_COLS):
        wi = np.stack([col[c] for c in VECTOR_COLS[:3]], -1)
        wo = np.stack([col[c] for c in VECTOR_COLS[3:]], -1)
        for name, w in (("wi", wi), ("wo", wo)):
            err = np.abs(np.linalg.norm(w, axis=-1) - 1)
            if (err > 1e-3).any():
                r = int(np.argmax(err > 1e-3))
                raise InputError(path, f"{name} is not a unit vector (length "
                                       f"{np.linalg.norm(w[r]):.4g})", line=lines[r], field=name)
        return geometry.normalize(wi), geometry.normalize(wo), set(VECTOR_COLS)
    used = set()
    ang = {}
    for base in ANGLE_COLS:
        found = [(n, u) for n, u in ((base, None), (base + "_deg", "deg"), (base + "_rad", "rad")) if n in col]
        if not found:
            if base.startswith("phi"):
                continue
            raise InputError(path, f"missing column '{base}' (or give unit vectors "
                                   f"{', '.join(VECTOR_COLS)})", line=header_line, field=base)
        name, unit = found[0]
        unit = unit or ({"degrees": "deg", "radians": "rad"}.get(units_decl, units_decl) or None)
        if unit is None:
            raise InputError(path, f"angle unit of '{name}' is not stated: add '# angles: degrees'"
                                   " (or radians) or name the column theta_i_deg / theta_i_rad", field=name)
        v = col[name]
        used.add(name)
        if unit == "deg":
            v = np.radians(v)
        ang[base] = (v, name, unit)
    for base in ("theta_i", "theta_o"):
        v, name, unit = ang[base]
        out = np.flatnonzero((v < -1e-9) | (v > np.pi / 2 + 1e-9))
        if out.size:
            r = int(out[0])
            shown = np.degrees(v[r]) if unit == "deg" else v[r]
            hint = " (is this column in degrees?)" if unit == "rad" and v[r] <= 90 else ""
            raise InputError(path, f"{shown:g} is outside [0, {90 if unit == 'deg' else 'pi/2'}]{hint}",
                             line=lines[r], field=name)
    for base in ("phi_i", "phi_o"):
        if base in ang:
            v, name, unit = ang[base]
            out = np.flatnonzero(np.abs(v) > 4 * np.pi + 1e-9)
            if out.size:
                r = int(out[0])
                shown = np.degrees(v[r]) if unit == "deg" else v[r]
                raise InputError(path, f"{shown:g} is more than two turns ({720 if unit == 'deg' else '4 pi'}) "
                                       "from 0: not an azimuth", line=lines[r], field=name)
    n = len(ang["theta_i"][0])
    # azimuths wrapped into one turn first, so that phi and phi +- 360 deg give the same directions
    phi_i = _one_turn(col, ang["phi_i"]) if "phi_i" in ang else np.zeros(n)
    phi_o = _one_turn(col, ang["phi_o"]) if "phi_o" in ang else np.full(n, np.pi)
    wi = geometry.spherical_to_vector(ang["theta_i"][0], phi_i)
    wo = geometry.spherical_to_vector(ang["theta_o"][0], phi_o)
    return wi, wo, used


def _channels(path, header, col, used, header_line, lines):
    """``(values, channel names, wavelengths or None, sigma or None, weight or None)``."""
    sigma_cols = [c for c in header if c.startswith("sigma")]
    used = used | set(sigma_cols) | ({"weight"} & set(header))
    channels = [c for c in header if c not in used]
    if not channels:
        raise InputError(path, "no value columns (expected R,G,B, Y, or wavelength columns)", line=header_line)
    _check_channel_names(path, channels, header_line)
    values = np.stack([col[c] for c in channels], -1)
    wavelengths = None
    matches = [_WAVELENGTH.match(c) for c in channels]
    if all(matches):
        wavelengths = tuple(float(m.group(1)) for m in matches if m)
        channel_names = tuple(f"{w:g}nm" for w in wavelengths)
    else:
        channel_names = tuple(channels)
    sigma = None
    if sigma_cols:
        if sigma_cols == ["sigma"]:
            sigma = np.repeat(col["sigma"][:, None], len(channels), 1)
        else:
            missing = [f"sigma_{c.lower()}" for c in channels if f"sigma_{c.lower()}" not in col]
            if missing:
                raise InputError(path, f"missing column '{missing[0]}' (sigma columns must cover "
                                       "every channel)", line=header_line, field=missing[0])
            sigma = np.stack([col[f"sigma_{c.lower()}"] for c in channels], -1)
        if (sigma <= 0).any():
            r = int(np.argwhere(sigma <= 0)[0][0])
            raise InputError(path, "sigma must be positive", line=lines[r], field="sigma")
    weight = col.get("weight")
    if weight is not None and (weight < 0).any():
        r = int(np.argmax(weight < 0))
        raise InputError(path, "weight must be >= 0", line=lines[r], field="weight")
    if weight is not None and not (weight > 0).any():
        raise InputError(path, "every weight is 0: no sample would count in the fit", line=header_line,
                         field="weight")
    return values, channel_names, wavelengths, sigma, weight


RESERVED = ("weight", "sigma", "theta_i", "theta_o", "phi_i", "phi_o", "wi_x", "wi_y", "wi_z", "wo_x", "wo_y",
            "wo_z")


def _check_channel_names(path, channels, header_line):
    """A value column whose name is a near miss of a reserved one (``wieght``, ``sigma-R``) or that
    looks like a wavelength it is not (``1e9nm``, ``-500nm``) would be fitted as a channel: refuse."""
    import difflib

    for c in channels:
        if c.upper() in ("R", "G", "B", "Y"):
            continue
        m = _WAVELENGTH.match(c)
        if m is not None:
            if not 100.0 <= float(m.group(1)) <= 20000.0:
                raise InputError(path, f"column '{c}': {float(m.group(1)):g} nm is not a wavelength a "
                                       "reflectance is measured at (100-20000 nm)", line=header_line, field=c)
            continue
        if c.endswith("nm"):
            raise InputError(path, f"column '{c}' looks like a wavelength but is not one (write e.g. 550nm)",
                             line=header_line, field=c)
        close = difflib.get_close_matches(c.replace("-", "_"), RESERVED + tuple(f"sigma_{x}" for x in "rgby"),
                                          n=1, cutoff=0.75)
        if close:
            raise InputError(path, f"column '{c}' would be fitted as a value channel; did you mean "
                                   f"'{close[0]}'?", line=header_line, field=c)


def _one_turn(col: dict, angle: tuple) -> np.ndarray:
    """An azimuth column in radians, wrapped into [0, 2 pi) in the file's own unit (degrees wrap
    exactly where the file wrote them: 390 and 30 are one number after it)."""
    _, name, unit = angle
    if unit == "deg":
        return np.radians(np.mod(col[name], 360.0))
    return np.mod(col[name], 2 * np.pi)


def _cosine(path, meta_kv, wi, wo, values, sigma):
    """``(stored cosine, values, sigma, mask, notes)``: BRDF x cos divided back to the BRDF."""
    quantity = meta_kv.get("quantity", "brdf").replace(" ", "").lower()
    if quantity not in QUANTITIES:
        raise InputError(path, f"'# quantity: {quantity}' must be one of {', '.join(QUANTITIES)}",
                         field="quantity")
    stored = QUANTITIES[quantity]
    mask = above_horizon(wi, wo)
    notes = []
    if stored != "none":
        values, sigma, mask, n_grazing = divide_cosine(values, (wo if stored == "cos_o" else wi)[:, 2], mask, sigma)
        if n_grazing:
            notes.append(f"{n_grazing} grazing samples cannot be divided by the cosine; masked")
    elif (~mask).any():
        notes.append(f"{int((~mask).sum())} samples at or below the horizon are masked")
    return stored, values, sigma, mask, notes


def write_table(measurement: Measurement, path) -> Path:
    """Write a measurement as a fitter table (unit vectors, BRDF values), atomically."""
    from ..runtime.atomic import write_text

    cols = list(VECTOR_COLS) + list(measurement.channels)
    arrays = [measurement.wi, measurement.wo, measurement.values]
    if measurement.sigma is not None:
        cols += [f"sigma_{c}" for c in measurement.channels]
        arrays.append(measurement.sigma)
    m = measurement.mask
    body = np.concatenate([a[m] for a in arrays], axis=1)
    lines = ["# fitter-table 1", "# quantity: brdf",
             f"# colour_space: {measurement.meta.colour_space or 'none'}", ",".join(cols)]
    lines += [",".join(f"{v:.17g}" for v in row) for row in body]
    return write_text(path, "\n".join(lines) + "\n")


def _sniff(head: bytes) -> bool:
    return head.startswith(b"# fitter-table")


register(Format("table", "fitter's plain CSV/TSV table of BRDF samples", (".csv", ".tsv", ".txt"),
                read_table, _sniff, write_table))
