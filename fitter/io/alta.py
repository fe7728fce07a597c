"""ALTA BRDF library text format (``.dat``, ``.alta``).

Header lines start with ``#``: ``#DIM n_in n_out``, ``#PARAM_IN name``, ``#PARAM_OUT name`` and
optional ``#VS``, ``#SAMPLE``, ``#ORIGIN``, ``#URL``, ``#CMD``.  Then rows of ``n_in`` inputs and
``n_out`` outputs.  Input parameterisations read here (radians):

``ISOTROPIC_TL_TV_PROJ_DPHI``
    ``[theta_l, theta_v cos(dphi), theta_v sin(dphi)]``; the light is at azimuth 0.
``COS_TH``
    ``cos(theta_h)`` only (a 1-D slice).  The slice's theta_d is not in the file; it is taken as
    0 (``wi = wo = h``) unless the ``theta_d`` option (radians) says otherwise, and that
    assumption is recorded in the measurement's notes.
``RUSIN_TH_TD_PD``
    ``[theta_h, theta_d, phi_d]``.

Outputs: ``INV_STERADIAN`` (BRDF, 1/sr), ``INV_STERADIAN_COSINE_FACTOR`` (BRDF x cos theta_o,
divided out on load; samples with cos theta_o < 1e-3 cannot be divided and are masked), and
``RGB_COLOR`` (RGB BRDF in 1/sr, as ALTA writes MERL-derived data).  Anything else is an error
that names the parameterisation.  A file without ``#PARAM_OUT`` (ALTA's ``retro-gray-tape.dat`` is
one) is refused rather than guessed: the ``param_out`` option states it (``param_in`` likewise).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import geometry
from ..errors import InputError
from ..measurement import Measurement, Meta
from ._parsing import GRAZING_COS, above_horizon, check_number_text, divide_cosine, is_number, option_float
from ._registry import Format, register

INPUTS = {"ISOTROPIC_TL_TV_PROJ_DPHI": 3, "COS_TH": 1, "RUSIN_TH_TD_PD": 3}
OUTPUTS = ("INV_STERADIAN", "INV_STERADIAN_COSINE_FACTOR", "RGB_COLOR")


def _directions(param: str, x: np.ndarray, theta_d: float):
    if param == "ISOTROPIC_TL_TV_PROJ_DPHI":
        theta_l = x[:, 0]
        theta_v = np.hypot(x[:, 1], x[:, 2])
        dphi = np.arctan2(x[:, 2], x[:, 1])
        wi = geometry.spherical_to_vector(theta_l, np.zeros_like(theta_l))
        wo = geometry.spherical_to_vector(theta_v, dphi)
        return wi, wo, {"theta_l": theta_l, "theta_v": theta_v}
    if param == "COS_TH":
        theta_h = np.arccos(x[:, 0])
        wi, wo = geometry.rusinkiewicz_to_directions(theta_h, theta_d, np.pi / 2)
        return wi, wo, {"theta_h": theta_h}
    wi, wo = geometry.rusinkiewicz_to_directions(x[:, 0], x[:, 1], x[:, 2])
    return wi, wo, {"theta_h": x[:, 0], "theta_d": x[:, 1]}


def _check_range(path, name, values, lo, hi, first_line):
    bad = np.flatnonzero((values < lo - 1e-9) | (values > hi + 1e-9))
    if bad.size:
        i = int(bad[0])
        hint = " (degrees where radians are required?)" if values[i] > hi and hi < 7 else ""
        raise InputError(path, f"{name} = {values[i]:g} outside [{lo:g}, {hi:g}]{hint}",
                         line=_line_of(path, first_line, i), field=name)


def read_alta(path: Path, theta_d: float | str = 0.0, param_in: str | None = None,
              param_out: str | None = None) -> Measurement:
    theta_d = option_float(path, "theta_d", theta_d)
    header: dict[str, str] = {}
    rows: list[list[float]] = []
    first_data_line = None
    layout = None  # (n_in, n_out, param, out) once the header is read
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            s = line.strip()
            if not s:
                continue
            if s.startswith("#"):
                key, _, rest = s[1:].partition(" ")
                header[key.strip().upper()] = rest.strip()
                continue
            if "DIM" not in header:
                raise InputError(path, "data before the '#DIM n_in n_out' header line", line=lineno)
            if layout is None:
                layout = _layout(path, header, param_in, param_out)
                first_data_line = lineno
            parts = s.split()
            check_number_text(path, s, lineno, parts)
            if len(parts) != layout[0] + layout[1]:
                raise InputError(path, f"expected {layout[0] + layout[1]} columns, found {len(parts)}", line=lineno)
            try:
                rows.append([float(p) for p in parts])
            except ValueError:
                bad = next(p for p in parts if not is_number(p))
                raise InputError(path, f"non-numeric value '{bad}'", line=lineno) from None
    if layout is None:
        raise InputError(path, "no data rows (is this an ALTA file with a #DIM header?)")
    n_in, _, param, out = layout
    data = np.asarray(rows, float)
    if not np.isfinite(data).all():
        r = int(np.argwhere(~np.isfinite(data))[0][0])
        raise InputError(path, "NaN or inf value", line=_line_of(path, first_data_line, r))
    x, y = data[:, :n_in], data[:, n_in:]
    _check_inputs(path, param, x, first_data_line)
    wi, wo, _ = _directions(param, x, theta_d)
    notes = []
    mask = np.ones(len(data), bool)
    stored = "none"
    if out == "INV_STERADIAN_COSINE_FACTOR":
        stored = "cos_o"
        y, _, mask, n_grazing = divide_cosine(y, wo[:, 2], mask)
        if n_grazing:
            notes.append(f"{n_grazing} samples at grazing view (cos theta_o < {GRAZING_COS})"
                         " cannot be divided by the cosine and are masked")
    below = ~above_horizon(wi, wo)
    if below.any():
        mask &= ~below
        notes.append(f"{int(below.sum())} samples below the horizon are masked")
    if param == "COS_TH":
        notes.append(f"COS_TH slice: theta_d is not stated in the file; assumed theta_d = "
                     f"{theta_d:g} rad (option theta_d)")
    channels = ("R", "G", "B") if y.shape[1] == 3 else (("Y",) if y.shape[1] == 1 else
                                                          tuple(f"c{i}" for i in range(y.shape[1])))
    extra = {k.lower(): v for k, v in header.items() if k in ("SAMPLE", "ORIGIN", "URL", "CMD")}
    from types import MappingProxyType

    meta = Meta(source=str(path), format="alta", colour_space="linear-srgb" if y.shape[1] == 3 else None,
                stored_cosine=stored, notes=tuple(notes),
                extra=MappingProxyType({"param_in": param, "param_out": out, **extra}))
    return Measurement(wi, wo, y, channels, mask, meta)


def _layout(path, header: dict, param_in, param_out) -> tuple[int, int, str, str]:
    """``(n_in, n_out, input parameterisation, output parameterisation)`` from the header (the
    reader's options override it), or an InputError naming the header field."""
    try:
        n_in, n_out = (int(v) for v in header["DIM"].split())
    except ValueError:
        raise InputError(path, f"bad #DIM line '{header['DIM']}'", field="DIM") from None
    if not 1 <= n_out <= 4096:
        raise InputError(path, f"#DIM says {n_out} outputs: a BRDF file has at least one value "
                               "column (and at most 4096)", field="DIM")
    param = param_in or (header.get("PARAM_IN", "").split() or [""])[0]
    if param not in INPUTS:
        raise InputError(path, f"unknown ALTA input parameterisation '{param or '(none)'}'"
                               f" (known: {', '.join(INPUTS)})", field="PARAM_IN")
    if INPUTS[param] != n_in:
        raise InputError(path, f"{param} has {INPUTS[param]} inputs but #DIM says {n_in}", field="DIM")
    out = param_out or (header.get("PARAM_OUT", "").split() or [""])[0]
    if not out:
        raise InputError(path, "no #PARAM_OUT line: the file does not say whether values "
                               "are BRDF or BRDF x cos; state it with --option "
                               f"param_out=NAME ({', '.join(OUTPUTS)})", field="PARAM_OUT")
    if out not in OUTPUTS:
        raise InputError(path, f"unknown ALTA output parameterisation '{out or '(none)'}'"
                               f" (known: {', '.join(OUTPUTS)})", field="PARAM_OUT")
    return n_in, n_out, param, out


def _check_inputs(path, param: str, x, first_data_line) -> None:
    """Each input column within its parameterisation's range (radians, or a cosine)."""
    if param == "ISOTROPIC_TL_TV_PROJ_DPHI":
        _check_range(path, "theta_l", x[:, 0], 0, np.pi / 2, first_data_line)
        _check_range(path, "theta_v", np.hypot(x[:, 1], x[:, 2]), 0, np.pi / 2, first_data_line)
    elif param == "COS_TH":
        _check_range(path, "cos_theta_h", x[:, 0], 0, 1, first_data_line)
    else:  # Rusinkiewicz angles, radians
        _check_range(path, "theta_h", x[:, 0], 0, np.pi / 2, first_data_line)
        _check_range(path, "theta_d", x[:, 1], 0, np.pi / 2, first_data_line)
        _check_range(path, "phi_d", x[:, 2], -2 * np.pi, 2 * np.pi, first_data_line)


def _line_of(path, first_data_line, row_index):
    """Line number of the row_index-th data row (counting from first_data_line, skipping #/blank)."""
    with open(path, encoding="utf-8", errors="replace") as f:
        k = -1
        for lineno, line in enumerate(f, 1):
            if lineno < first_data_line:
                continue
            s = line.strip()
            if s and not s.startswith("#"):
                k += 1
                if k == row_index:
                    return lineno
    return None


def _sniff(head: bytes) -> bool:
    return head.lstrip().startswith(b"#") and b"#DIM" in head and b"#PARAM_IN" in head


def write_alta(measurement: Measurement, path) -> Path:
    """Write the valid samples as ALTA text (``RUSIN_TH_TD_PD`` in, ``INV_STERADIAN`` out: BRDF
    values in 1/sr, Rusinkiewicz angles in radians; phi_h is not stored, so the data are taken as
    isotropic, as the parameterisation assumes), atomically."""
    from ..runtime.atomic import write_text

    v = measurement.valid()
    th, _, td, pd = geometry.directions_to_rusinkiewicz(v.wi, v.wo)
    pd = np.mod(pd, 2 * np.pi)
    lines = [f"#DIM 3 {v.n_channels}", "#PARAM_IN RUSIN_TH_TD_PD", "#PARAM_OUT INV_STERADIAN",
             f'#ORIGIN "fitter: {comment_text(v.meta.source)}"']
    body = np.column_stack([th, td, pd, v.values])
    lines += [" ".join(f"{x:.17g}" for x in row) for row in body]
    return write_text(path, "\n".join(lines) + "\n")


def comment_text(s: str) -> str:
    """One printable line without quotes, for a header field."""
    return "".join(ch if 32 <= ord(ch) < 127 and ch != '"' else "?" for ch in str(s))[:200]


register(Format("alta", "ALTA text BRDF samples (read/write)", (".dat", ".alta"), read_alta, _sniff, write_alta,
                options=("theta_d", "param_in", "param_out")))
