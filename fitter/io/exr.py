"""OpenEXR BRDF slices, read and write.

An EXR slice is an image whose pixel (row, column) stands for a direction pair.  The
parameterisation and angle ranges come from header attributes, which fitter writes:

``fitter:parameterisation``  ``theta_h_theta_d`` or ``stark_2d``
``fitter:x_range``, ``fitter:y_range``  the ranges the columns and the rows span (radians for
    angles); pixel centres sit at ``lo + (i + 0.5) / n * (hi - lo)``; row 0 is ``y`` low.
``fitter:phi_d``  the fixed phi_d of a ``theta_h_theta_d`` slice (radians)
``fitter:theta_h_mapping``  ``linear`` (columns are theta_h in radians) or ``merl`` (columns are
    ``u`` in [0, 1] with ``theta_h = u^2 pi/2``, MERL's bin spacing)
``fitter:quantity``  ``brdf`` or ``brdf*cos_o``

Parameterisations:

``theta_h_theta_d``
    columns theta_h, rows theta_d, at fixed phi_d (Rusinkiewicz angles).
``stark_2d``
    ALTA's STARK_2D (Stark et al. 2005; Barla et al. 2015): columns ``||h_p||``, the norm of the
    projected half vector ``(L + V)/2``, rows ``||b||``, the norm of ``(L - V)/2``;
    ``L = (h_p, -b, sqrt(1 - h_p^2 - b^2))`` and ``V = (h_p, b, sqrt(...))``; pixels with
    ``h_p^2 + b^2 > 1`` are not directions and are masked.

A file without the attributes (such as ALTA's red-fabric slice) needs them as options
(``--option parameterisation=stark_2d``, ``x_range=0,1``, ...).  Channels R, G, B (or Y) are
read as BRDF values in 1/sr; A is ignored; negative pixels are masked.
"""
from __future__ import annotations

import contextlib
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .. import geometry
from ..errors import InputError
from ..measurement import Grid, Measurement, Meta
from ..runtime.atomic import atomic_path
from ._parsing import above_horizon, divide_cosine, option_float
from ._registry import Format, register

PARAMS = {"theta_h_theta_d": ("theta_h", "theta_d"), "stark_2d": ("h_p", "b")}
DEFAULT_RANGES = {"theta_h_theta_d": ((0.0, np.pi / 2), (0.0, np.pi / 2)),
                  "stark_2d": ((0.0, 1.0), (0.0, 1.0))}
ATTR = "fitter:"


def _pair(path, name, value):
    if isinstance(value, str):
        parts = value.replace(",", " ").split()
    else:
        parts = list(np.ravel(value))
    try:
        lo, hi = (float(v) for v in parts)
    except (ValueError, TypeError):
        raise InputError(path, f"{name} must be two numbers 'lo,hi', got '{value}'", field=name) from None
    if not hi > lo:
        raise InputError(path, f"{name} must have lo < hi, got {lo:g}, {hi:g}", field=name)
    return lo, hi


def slice_directions(param, shape, x_range, y_range, phi_d=np.pi / 2, theta_h_mapping="linear"):
    """``(wi, wo, valid, (x, y))`` at every pixel centre of a (rows, cols) slice."""
    rows, cols = shape
    x = x_range[0] + (np.arange(cols) + 0.5) / cols * (x_range[1] - x_range[0])
    y = y_range[0] + (np.arange(rows) + 0.5) / rows * (y_range[1] - y_range[0])
    X, Y = np.meshgrid(x, y)
    if param == "theta_h_theta_d":
        # merl mapping: the column coordinate is u = sqrt(theta_h / (pi/2)) in [0, 1]
        th = X if theta_h_mapping == "linear" else X ** 2 * (np.pi / 2)
        wi, wo = geometry.rusinkiewicz_to_directions(th, Y, phi_d)
        valid = np.ones(X.shape, bool)
    else:
        s = X ** 2 + Y ** 2
        valid = s <= 1.0
        hz = np.sqrt(np.clip(1.0 - s, 0.0, None))
        wi = np.stack([X, -Y, hz], -1)
        wo = np.stack([X, Y, hz], -1)
    valid &= above_horizon(wi, wo)
    return wi.reshape(-1, 3), wo.reshape(-1, 3), valid.reshape(-1), (x, y)


@contextlib.contextmanager
def _library_stderr_dropped():
    """The process's stderr (file descriptor 2) sent to a scratch file while inside.  OpenEXR's C
    library prints its own lines there before the binding raises (17 for one truncated file);
    the one line the user reads is the error raised after them.  A process without a usable
    descriptor 2 is left as it is."""
    import os
    import sys
    import tempfile

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def read_exr(path: Path, parameterisation=None, x_range=None, y_range=None, phi_d=None,
             theta_h_mapping=None, quantity=None) -> Measurement:
    import OpenEXR

    try:
        with _library_stderr_dropped():
            f = OpenEXR.File(str(path), separate_channels=True)
            header = f.header()
            channels = {k: np.asarray(v.pixels, np.float64) for k, v in f.channels().items()}
    except Exception as e:  # the binding raises bare RuntimeError/OSError on corrupt files
        raise InputError(path, f"not a readable OpenEXR file ({e})") from None

    def attr(name, given):
        if given is not None:
            return given
        return header.get(ATTR + name)

    param = attr("parameterisation", parameterisation)
    if param is None:
        raise InputError(path, "EXR has no fitter:parameterisation attribute; give one with "
                               f"--option parameterisation=NAME (known: {', '.join(PARAMS)}) and the "
                               "ranges with x_range=lo,hi y_range=lo,hi", field="fitter:parameterisation")
    param = param.decode() if isinstance(param, bytes) else str(param)
    if param not in PARAMS:
        raise InputError(path, f"unknown EXR parameterisation '{param}' (known: {', '.join(PARAMS)})",
                         field="parameterisation")
    xr = _pair(path, "x_range", attr("x_range", x_range) if attr("x_range", x_range) is not None
               else DEFAULT_RANGES[param][0])
    yr = _pair(path, "y_range", attr("y_range", y_range) if attr("y_range", y_range) is not None
               else DEFAULT_RANGES[param][1])
    pd = option_float(path, "phi_d", attr("phi_d", phi_d) if attr("phi_d", phi_d) is not None else np.pi / 2)
    mapping = str(attr("theta_h_mapping", theta_h_mapping) or "linear")
    if mapping not in ("linear", "merl"):
        raise InputError(path, f"theta_h_mapping must be linear or merl, got '{mapping}'",
                         field="theta_h_mapping")
    limits = {"theta_h_theta_d": ((0.0, 1.0) if mapping == "merl" else (0.0, np.pi / 2), (0.0, np.pi / 2)),
              "stark_2d": ((0.0, 1.0), (0.0, 1.0))}[param]
    for name, (lo, hi), (a, b) in (("x_range", xr, limits[0]), ("y_range", yr, limits[1])):
        if lo < a - 1e-9 or hi > b + 1e-9:  # beyond its axis, an angle would wrap round silently
            raise InputError(path, f"{name} {lo:g},{hi:g} lies outside [{a:g}, {b:.6g}], the axis of a {param} "
                                   f"slice{' (u = sqrt(theta_h / (pi/2)))' if mapping == 'merl' and name == 'x_range' else ''}"
                                   " (radians for angles)", field=name)
    if not -2 * np.pi <= pd <= 2 * np.pi:
        raise InputError(path, f"phi_d {pd:g} is more than a turn from 0 (radians)", field="phi_d")
    qty = str(attr("quantity", quantity) or "brdf")
    if qty not in ("brdf", "brdf*cos_o"):
        raise InputError(path, f"quantity must be brdf or brdf*cos_o, got '{qty}'", field="quantity")
    names = [c for c in ("R", "G", "B") if c in channels] or [c for c in ("Y",) if c in channels]
    if not names:
        raise InputError(path, f"EXR has no R, G, B or Y channel (has {', '.join(channels)})")
    img = np.stack([channels[c] for c in names], -1)
    if not np.isfinite(img).all():
        r, c, _ = np.argwhere(~np.isfinite(img))[0]
        raise InputError(path, f"non-finite pixel value at row {r}, column {c}")
    rows, cols = img.shape[:2]
    wi, wo, valid, (x, y) = slice_directions(param, (rows, cols), xr, yr, pd, mapping)
    values = img.reshape(-1, len(names))
    valid &= (values >= 0).all(-1)
    stored = "none"
    if qty == "brdf*cos_o":
        stored = "cos_o"
        values, _, valid, _ = divide_cosine(values, wo[:, 2], valid)
    flat = np.flatnonzero(valid)
    grid = Grid(param, ("y", "x"), (rows, cols), (y, x), flat.astype(np.int32))
    notes = []
    if (~valid).any():
        notes.append(f"{int((~valid).sum())} pixels are not data (outside the domain, below the "
                     "horizon or negative) and are masked")
    meta = Meta(source=str(path), format="exr", stored_cosine=stored, grid=grid, notes=tuple(notes),
                extra=MappingProxyType({"parameterisation": param, "x_range": xr, "y_range": yr,
                                        "phi_d": pd, "theta_h_mapping": mapping}))
    return Measurement(wi[flat], wo[flat], values[flat], tuple(names), np.ones(flat.size, bool), meta)


def write_exr_slice(path, image, parameterisation, x_range, y_range, phi_d=np.pi / 2,
                    theta_h_mapping="linear", quantity="brdf", extra: dict | None = None) -> Path:
    """Write a (rows, cols, C) float image as an EXR slice with fitter's attributes, atomically."""
    import OpenEXR

    image = np.asarray(image, np.float32)
    names = ("R", "G", "B") if image.shape[-1] == 3 else ("Y",)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              ATTR + "parameterisation": parameterisation,
              ATTR + "x_range": np.asarray(x_range, np.float64),
              ATTR + "y_range": np.asarray(y_range, np.float64),
              ATTR + "phi_d": float(phi_d), ATTR + "theta_h_mapping": theta_h_mapping,
              ATTR + "quantity": quantity}
    for k, v in (extra or {}).items():
        header[ATTR + k] = v
    chans = {n: np.ascontiguousarray(image[..., i]) for i, n in enumerate(names)}
    path = Path(path)
    with atomic_path(path, suffix=".exr") as tmp:
        OpenEXR.File(header, chans).write(str(tmp))
    return path


def write_exr(measurement: Measurement, path) -> Path:
    grid = measurement.meta.grid
    if grid is None or grid.parameterisation not in PARAMS:
        raise InputError(path, "only EXR-gridded measurements can be written as an EXR slice")
    rows, cols = grid.shape
    img = -np.ones((rows * cols, measurement.n_channels))
    img[grid.index] = measurement.values
    e = measurement.meta.extra
    return write_exr_slice(path, img.reshape(rows, cols, -1), grid.parameterisation, e["x_range"],
                           e["y_range"], e["phi_d"], e["theta_h_mapping"])


def _sniff(head: bytes) -> bool:
    return head[:4] == b"\x76\x2f\x31\x01"


register(Format("exr", "OpenEXR BRDF slice (read/write)", (".exr",), read_exr, _sniff, write_exr,
                options=("parameterisation", "x_range", "y_range", "phi_d", "theta_h_mapping",
                         "quantity")))
