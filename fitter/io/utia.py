"""The UTIA BRDF database's binary files (Filip and Vavra 2014, "Template-Based Sampling of
Anisotropic BRDFs"; http://btf.utia.cas.cz/): 150 anisotropic materials, each one ``.bin`` of
float64 values, three planes (R, G, B: sRGB primaries, D65, 2 degree observer), each plane
``6 theta_i x 48 phi_i x 6 theta_v x 48 phi_v`` in row-major order: theta in steps of 15 degrees
from 0 to 75, phi in steps of 7.5 degrees from 0 to 352.5, so the flat index of a sample within a
plane is ``((i_ti * 48 + i_pi) * 6 + i_tv) * 48 + i_pv`` (the database's own reader, TBDRF.cpp by
Jiri Filip, and ALTA's ``data_utia`` plugin index it so).  The values are the BRDF in 1/sr, without
a cosine factor, as both readers use them.

Each stored sample becomes one direction pair at its grid angles (no interpolation), so the
file's 82,944 pairs are fitted as measured; the 48 azimuths at theta 0 are the same direction,
measured 48 times.  A negative value is no measurement (masked, and counted in the notes);
a value that is not finite is a damaged file, refused with the sample's angles.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..measurement import Measurement, Meta
from ..runtime.atomic import atomic_path
from ._registry import Format, register

N_THETA, N_PHI = 6, 48
STEP_THETA, STEP_PHI = 15.0, 7.5  # degrees
SHAPE = (N_THETA, N_PHI, N_THETA, N_PHI)  # theta_i, phi_i, theta_v, phi_v
PLANE = N_THETA * N_PHI * N_THETA * N_PHI
FILE_BYTES = 3 * PLANE * 8


def _direction(theta_deg, phi_deg) -> np.ndarray:
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)


def grid_angles() -> tuple[np.ndarray, ...]:
    """``(theta_i, phi_i, theta_v, phi_v)`` in degrees of every sample, in the file's flat order."""
    ti, pi_, tv, pv = np.meshgrid(np.arange(N_THETA) * STEP_THETA, np.arange(N_PHI) * STEP_PHI,
                                  np.arange(N_THETA) * STEP_THETA, np.arange(N_PHI) * STEP_PHI, indexing="ij")
    return tuple(a.ravel() for a in (ti, pi_, tv, pv))


def grid_directions() -> tuple[np.ndarray, np.ndarray]:
    """``(wi, wo)`` of every sample, in the file's flat order."""
    ti, pi_, tv, pv = grid_angles()
    return _direction(ti, pi_), _direction(tv, pv)


def read_utia(path: Path) -> Measurement:
    size = path.stat().st_size
    if size != FILE_BYTES:
        raise InputError(path, f"{'truncated' if size < FILE_BYTES else 'oversized'} UTIA BRDF file: expected "
                               f"{FILE_BYTES} bytes (3 planes of 6 x 48 x 6 x 48 float64), got {size}")
    body = np.fromfile(path, "<f8").reshape(3, PLANE)
    ti, pi_, tv, pv = grid_angles()
    finite = np.isfinite(body)
    if not finite.all():
        c, j = np.argwhere(~finite)[0]
        raise InputError(path, f"non-finite value {body[c, j]} in channel {'RGB'[c]} at theta_i {ti[j]:g}, "
                               f"phi_i {pi_[j]:g}, theta_v {tv[j]:g}, phi_v {pv[j]:g} deg")
    keep = np.asarray((body >= 0).all(axis=0), bool)
    n_masked = int(PLANE - keep.sum())
    notes = (f"{n_masked} samples hold a negative value in some channel (no measurement) and are masked",) \
        if n_masked else ()
    meta = Meta(source=str(path), format="utia", colour_space="linear-srgb", notes=notes)
    return Measurement(_direction(ti, pi_), _direction(tv, pv), np.where(keep, body, 0.0).T, ("R", "G", "B"),
                       keep, meta)


def write_utia(measurement: Measurement, path) -> Path:
    """Write a measurement on the UTIA grid (as :func:`read_utia` returns it: every sample, in
    its order) back to ``.bin``, masked samples as -1."""
    m = measurement
    want_i, want_o = grid_directions()
    if (m.n_samples != PLANE or m.n_channels != 3 or not np.allclose(m.wi, want_i, atol=1e-12)
            or not np.allclose(m.wo, want_o, atol=1e-12)):
        raise InputError(path, "only a measurement on the UTIA grid (every sample of a .bin, in its order) can be "
                               "written as UTIA")
    body = np.where(m.mask[:, None], m.values, -1.0).T.astype("<f8")
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(body.tobytes())
    return path


register(Format("utia", "UTIA BRDF database binary (anisotropic, 6x48x6x48 x RGB; read/write)", (".bin",),
                read_utia, None, write_utia))
