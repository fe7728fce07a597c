"""MERL BRDF database ``.binary`` (Matusik et al. 2003), read and write; also ``.binary.gz``.

Layout (FORMATS.md): three little-endian int32 ``90 90 180`` (bins in theta_h, theta_d, phi_d),
then 3 x 90 x 90 x 180 little-endian float64, channel-major (R, G, B), flat index
``i_phi_d + 180 * (i_theta_d + 90 * i_theta_h)``.  Values are scaled to 1/sr on read by
``(1, 1.15, 1.66) / 1500`` and negative bins (no measurement) are masked.

Bin-centre convention of this loader: each sample sits at the centre of its bin *in the index
space of the reference lookup*, i.e. the lookup maps inverted at ``index + 0.5``:
``theta_h = ((i + 0.5) / 90)^2 * pi/2``, ``theta_d = (j + 0.5) / 90 * pi/2``,
``phi_d = (k + 0.5) / 180 * pi``.  Each bin's solid-angle measure (for the ``ngan`` loss) is the
Rusinkiewicz change of variables ``d wi d wo = 4 cos theta_d sin theta_h sin theta_d dtheta_h
dphi_h dtheta_d dphi_d`` integrated over the bin (midpoint rule; phi_h integrated out).
"""
from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..measurement import Grid, Measurement, Meta
from ..runtime.atomic import atomic_path
from ._registry import Format, register

N_TH, N_TD, N_PD = 90, 90, 180
SHAPE = (N_TH, N_TD, N_PD)
N_BINS = N_TH * N_TD * N_PD
SCALE = np.array([1.0, 1.15, 1.66]) / 1500.0
HEADER_BYTES = 12
FILE_BYTES = HEADER_BYTES + 3 * N_BINS * 8


# -- the reference bin lookup ---------------------------------------------------------------
def theta_h_index(theta_h):
    """``floor(sqrt(theta_h / (pi/2)) * 90)``, theta_h <= 0 maps to 0, clamped to [0, 89]."""
    th = np.asarray(theta_h, float)
    idx = np.floor(np.sqrt(np.clip(th, 0.0, None) / (np.pi / 2)) * N_TH)
    return np.clip(np.where(th <= 0, 0, idx), 0, N_TH - 1).astype(np.int64)


def theta_d_index(theta_d):
    idx = np.floor(np.asarray(theta_d, float) / (np.pi / 2) * N_TD)
    return np.clip(idx, 0, N_TD - 1).astype(np.int64)


def phi_d_index(phi_d):
    """After adding pi to a negative phi_d (reciprocity: phi_d and phi_d + pi are one bin)."""
    pd = np.asarray(phi_d, float)
    pd = np.where(pd < 0, pd + np.pi, pd)
    idx = np.floor(pd / np.pi * N_PD)
    return np.clip(idx, 0, N_PD - 1).astype(np.int64)


def flat_index(i_th, i_td, i_pd):
    return i_pd + N_PD * (i_td + N_TD * i_th)


def bin_centres():
    """Axis coordinates of the bin centres (radians): theta_h, theta_d, phi_d."""
    th = ((np.arange(N_TH) + 0.5) / N_TH) ** 2 * (np.pi / 2)
    td = (np.arange(N_TD) + 0.5) / N_TD * (np.pi / 2)
    pd = (np.arange(N_PD) + 0.5) / N_PD * np.pi
    return th, td, pd


def _split(flat):
    i_th, rest = np.divmod(flat, N_TD * N_PD)
    i_td, i_pd = np.divmod(rest, N_PD)
    return i_th, i_td, i_pd


def grid_directions(flat, chunk: int = 1 << 16):
    """``(wi, wo)`` at the bin centres of the given flat indices (computed in chunks, so the
    temporaries stay small next to the table).

    The arithmetic of :func:`fitter.geometry.rusinkiewicz_to_directions` (``phi_h = 0``), with
    each angle's sine and cosine read from its axis' table (90, 90 and 180 values) instead of
    computed for every bin: the same numbers bit for bit (tested), in a fraction of the time."""
    th, td, pd = bin_centres()
    s_th, c_th, s_td, c_td, s_pd, c_pd = np.sin(th), np.cos(th), np.sin(td), np.cos(td), np.sin(pd), np.cos(pd)
    n = len(flat)
    wi, wo = np.empty((n, 3)), np.empty((n, 3))
    for a in range(0, n, chunk):
        i_th, i_td, i_pd = _split(np.asarray(flat[a:a + chunk], np.int64))
        st, ct, sd = s_th[i_th], c_th[i_th], s_td[i_td]
        dx, dy, dz = sd * c_pd[i_pd], sd * s_pd[i_pd], c_td[i_td]  # d = spherical_to_vector(td, pd)
        x, z = ct * dx + st * dz, -st * dx + ct * dz  # d rotated about y by th (y stays dy)
        # wo = reflect(wi, h), h = (sin th, 0, cos th): 2 (h.wi) h - wi, h.wi summed as dot() does
        k = 2.0 * (st * x + ct * z)
        i = slice(a, a + chunk)
        wi[i, 0], wi[i, 1], wi[i, 2] = x, dy, z
        wo[i, 0], wo[i, 1], wo[i, 2] = k * st - x, -dy, k * ct - z
    return wi, wo


def grid_solid_angles(flat):
    """Relative solid-angle measure of the bins at the given flat indices: the Rusinkiewicz change of
    variables ``4 cos theta_d sin theta_h sin theta_d dtheta_h dtheta_d dphi_d`` (phi_h integrated
    out) by the midpoint rule on each bin, computed in chunks without the full table."""
    th, td, _ = bin_centres()
    edges_h = (np.arange(N_TH + 1) / N_TH) ** 2 * (np.pi / 2)
    w_h = np.sin(th) * np.diff(edges_h)
    w_d = 4.0 * np.cos(td) * np.sin(td) * (np.pi / 2 / N_TD) * (np.pi / N_PD)
    out = np.empty(len(flat))
    for a in range(0, len(flat), 1 << 17):
        i_th, i_td, _ = _split(np.asarray(flat[a:a + (1 << 17)]))
        np.multiply(w_h[i_th], w_d[i_td], out=out[a:a + (1 << 17)])
    return out


# -- read ---------------------------------------------------------------------------------------
def _is_gz(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(2) == b"\x1f\x8b"


def _read_body(path: Path) -> np.ndarray:
    """The raw table, shape (3, N_BINS), after checking header and size before allocating; a
    damaged or truncated gzip stream is one line (typer would turn its EOFError into an abort)."""
    import zlib

    try:
        return _read_body_unchecked(path)
    except (EOFError, gzip.BadGzipFile, zlib.error) as e:
        raise InputError(path, f"damaged or truncated gzip data ({type(e).__name__}: {e})") from None


def _read_body_unchecked(path: Path) -> np.ndarray:
    gz = _is_gz(path)
    opener = gzip.open if gz else open
    with opener(path, "rb") as f:
        header = f.read(HEADER_BYTES)
        if len(header) < HEADER_BYTES:
            raise InputError(path, f"truncated MERL header: {len(header)} of {HEADER_BYTES} bytes")
        dims = np.frombuffer(header, "<i4")
        if tuple(int(d) for d in dims) != SHAPE:
            raise InputError(path, f"MERL header dimensions {' '.join(map(str, dims))}, expected "
                                   "90 90 180; refusing to allocate", field="header")
        if not gz:
            size = path.stat().st_size
            if size != FILE_BYTES:
                kind = "truncated" if size < FILE_BYTES else "oversized"
                raise InputError(path, f"{kind} MERL file: expected {FILE_BYTES} bytes, got {size}")
            body = np.fromfile(f, dtype="<f8", count=3 * N_BINS)
        else:
            data = f.read(3 * N_BINS * 8 + 1)
            if len(data) != 3 * N_BINS * 8:
                got = HEADER_BYTES + len(data)
                kind = "truncated" if got < FILE_BYTES else "oversized"
                raise InputError(path, f"{kind} MERL file (decompressed): expected {FILE_BYTES} "
                                       f"bytes, got {got if got < FILE_BYTES else 'more'}")
            body = np.frombuffer(data, "<f8").copy()
    return body.reshape(3, N_BINS)


def read_merl(path: Path) -> Measurement:
    body = _read_body(path)
    finite = np.isfinite(body)
    if not finite.all():
        c, b = np.argwhere(~finite)[0]
        i_th, rest = divmod(int(b), N_TD * N_PD)
        raise InputError(path, f"non-finite value {body[c, b]} in channel {'RGB'[c]} at bin "
                               f"(theta_h {i_th}, theta_d {rest // N_PD}, phi_d {rest % N_PD})")
    flat = np.flatnonzero((body >= 0).all(axis=0)).astype(np.int32)
    values = np.empty((flat.size, 3))
    for c in range(3):
        np.multiply(body[c, flat], SCALE[c], out=values[:, c])
    del body  # the raw table is not needed past here: keep the peak near the data's own size
    wi, wo = grid_directions(flat)
    n_masked = N_BINS - flat.size
    grid = Grid("merl_th_td_pd", ("theta_h", "theta_d", "phi_d"), SHAPE, bin_centres(), flat)
    meta = Meta(source=str(path), format="merl", grid=grid,
                notes=(f"{n_masked} bins hold negative values (no measurement) and are masked",)
                if n_masked else ())
    return Measurement(wi, wo, values, ("R", "G", "B"), np.ones(flat.size, bool), meta,
                       solid_angle=grid_solid_angles(flat))


def _sniff(head: bytes) -> bool:
    return len(head) >= 12 and tuple(np.frombuffer(head[:12], "<i4")) == SHAPE


# -- write --------------------------------------------------------------------------------------
def _unscale(table: np.ndarray) -> np.ndarray:
    """Raw file values whose scaled value is exactly ``table`` where one exists (so that
    read -> write -> read is exact): divide, then nudge by one ulp where the product misses."""
    s = SCALE[:, None, None, None]
    raw = table / s
    for _ in range(2):
        miss = raw * s != table
        if not miss.any():
            break
        up = np.nextafter(raw, np.where(raw * s < table, np.inf, -np.inf))
        raw = np.where(miss & (up * s == table), up, raw)
    return raw


def write_merl_table(path, table: np.ndarray) -> Path:
    """Write a (3, 90, 90, 180) table of BRDF values (1/sr; negative = missing) atomically."""
    table = np.asarray(table, float)
    if table.shape != (3, *SHAPE):
        raise ValueError(f"MERL table must have shape (3, 90, 90, 180), got {table.shape}")
    raw = np.where(table < 0, -1.0, _unscale(table))
    path = Path(path)
    with atomic_path(path) as tmp:
        payload = np.asarray(SHAPE, "<i4").tobytes() + raw.astype("<f8").tobytes()
        if path.name.endswith(".gz"):
            with gzip.open(tmp, "wb") as f:
                f.write(payload)
        else:
            tmp.write_bytes(payload)
    return path


def write_merl(measurement: Measurement, path) -> Path:
    """Write a MERL-gridded measurement back to ``.binary`` (missing bins as -1)."""
    grid = measurement.meta.grid
    if grid is None or grid.parameterisation != "merl_th_td_pd":
        raise InputError(path, "only MERL-gridded measurements can be written as MERL; "
                               "tabulate a fitted model instead (brdf-fit export FIT.json --format merl)")
    table = -np.ones((3, N_BINS))
    ok = measurement.mask
    table[:, grid.index[ok]] = measurement.values[ok].T
    return write_merl_table(path, table.reshape(3, *SHAPE))


def dense_table(measurement: Measurement) -> np.ndarray:
    """``(N_BINS, C)``: a MERL-gridded measurement's values at their flat bins, NaN where no data."""
    grid = measurement.meta.grid
    assert grid is not None and grid.parameterisation == "merl_th_td_pd"
    table = np.full((N_BINS, measurement.n_channels), np.nan)
    table[grid.index[measurement.mask]] = measurement.values[measurement.mask]
    return table


def lookup(table: np.ndarray, wi, wo) -> np.ndarray:
    """``(N, C)`` values of a :func:`dense_table` at arbitrary pairs: each pair's bin, as MERL's own
    lookup finds it; NaN where the bin holds no data or a direction is below the horizon."""
    from ..geometry import directions_to_rusinkiewicz

    wi = np.asarray(wi, float).reshape(-1, 3)
    wo = np.asarray(wo, float).reshape(-1, 3)
    out = np.full((len(wi), table.shape[1]), np.nan)
    up = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    th, _, td, pd = directions_to_rusinkiewicz(wi[up], wo[up])
    out[up] = table[flat_index(theta_h_index(th), theta_d_index(td), phi_d_index(pd))]
    return out


def table_directions():
    """``(wi, wo)`` at every bin centre, in flat order; useful to tabulate a model."""
    return grid_directions(np.arange(N_BINS))


register(Format("merl", "MERL BRDF database table (read/write, .gz too)", (".binary", ".binary.gz"),
                read_merl, _sniff, write_merl))
