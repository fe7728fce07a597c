"""Directions in the local shading frame: the one implementation of every vector identity.

Conventions (used everywhere in fitter):

* Local frame, z-up: the surface normal is ``N = (0, 0, 1)``.
* ``wi`` points from the surface towards the light, ``wo`` towards the viewer; both are unit
  vectors, arrays of shape ``(..., 3)``.
* Angles are in radians.  ``theta`` is the polar angle from +z, ``phi`` the azimuth from +x.
* Rusinkiewicz (1998) half/difference angles: ``theta_h, phi_h`` locate the half vector
  ``h = normalize(wi + wo)``; ``theta_d, phi_d`` locate ``wi`` in the frame where ``h`` is the pole
  (rotate by ``-phi_h`` about z, then by ``-theta_h`` about y).

Every function works on NumPy and on JAX arrays (it uses the namespace of its input), so the
models, the loaders and the tests share one definition of the half vector and of the reflection
vector.
"""
from __future__ import annotations

from typing import Any

import numpy as np


def _xp(*arrays):
    for a in arrays:
        if type(a).__module__.startswith("jax"):
            import jax.numpy as jnp

            return jnp
    return np


def dot(a, b) -> Any:
    """Dot product over the last axis."""
    return (a * b).sum(axis=-1)


def normalize(v) -> Any:
    xp = _xp(v)
    return v / xp.sqrt(dot(v, v))[..., None]


def half_vector(wi, wo) -> Any:
    """``h = normalize(wi + wo)``: Blinn's halfway vector."""
    return normalize(wi + wo)


def reflect(w, n=None) -> Any:
    """Mirror reflection of ``w`` about ``n`` (default the normal +z): ``2 (n.w) n - w``.

    ``w`` points away from the surface (as ``wi`` does); the seed writes this ``reflect(-L, N)``.
    """
    xp = _xp(w)
    if n is None:
        return w * xp.asarray([-1.0, -1.0, 1.0])
    return 2.0 * dot(n, w)[..., None] * n - w


def spherical_to_vector(theta, phi) -> Any:
    """Unit vector from polar angle ``theta`` and azimuth ``phi`` (radians), z-up."""
    xp = _xp(theta, phi)
    s = xp.sin(theta)
    return xp.stack([s * xp.cos(phi), s * xp.sin(phi), xp.cos(theta) + 0.0 * phi], axis=-1)


def vector_to_spherical(v) -> Any:
    """``(theta, phi)`` of unit vectors ``v``; ``phi`` in ``(-pi, pi]``."""
    xp = _xp(v)
    theta = xp.arccos(xp.clip(v[..., 2], -1.0, 1.0))
    phi = xp.arctan2(v[..., 1], v[..., 0])
    return theta, phi


def _rotate_z(v, angle) -> Any:
    xp = _xp(v, angle)
    c, s = xp.cos(angle), xp.sin(angle)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return xp.stack([c * x - s * y, s * x + c * y, z], axis=-1)


def _rotate_y(v, angle) -> Any:
    xp = _xp(v, angle)
    c, s = xp.cos(angle), xp.sin(angle)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return xp.stack([c * x + s * z, y, -s * x + c * z], axis=-1)


def rusinkiewicz_to_directions(theta_h, theta_d, phi_d, phi_h: Any = 0.0) -> Any:
    """Directions ``(wi, wo)`` from half/difference angles (radians).

    ``h = (sin theta_h cos phi_h, sin theta_h sin phi_h, cos theta_h)``; the difference vector
    ``d = (sin theta_d cos phi_d, sin theta_d sin phi_d, cos theta_d)`` is rotated about y by
    ``theta_h`` (then about z by ``phi_h``) to give ``wi``; ``wo`` is the mirror of ``wi`` about
    ``h``, ``wo = 2 (wi.h) h - wi`` (FORMATS.md, MERL section).
    """
    xp = _xp(theta_h, theta_d, phi_d, phi_h)
    theta_h, theta_d, phi_d, phi_h = xp.broadcast_arrays(
        *(xp.asarray(a, dtype=float) for a in (theta_h, theta_d, phi_d, phi_h))
    )
    h = spherical_to_vector(theta_h, phi_h)
    d = spherical_to_vector(theta_d, phi_d)
    wi = _rotate_z(_rotate_y(d, theta_h), phi_h)
    wo = reflect(wi, h)
    return wi, wo


def directions_to_rusinkiewicz(wi, wo) -> Any:
    """``(theta_h, phi_h, theta_d, phi_d)`` of direction pairs (radians)."""
    h = half_vector(wi, wo)
    theta_h, phi_h = vector_to_spherical(h)
    d = _rotate_y(_rotate_z(wi, -phi_h), -theta_h)
    theta_d, phi_d = vector_to_spherical(d)
    return theta_h, phi_h, theta_d, phi_d


def cos_theta(w) -> Any:
    """Cosine of the polar angle: ``N . w`` with ``N = +z``."""
    return w[..., 2]
