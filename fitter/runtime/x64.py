"""64-bit JAX where fitter computes, and nowhere else.

BRDF tables span six orders of magnitude and the normal equations sum millions of terms, which
float32 cannot do faithfully, so every entry point that computes with JAX runs with
``jax_enable_x64`` on: :func:`x64` turns it on for the duration of the call when the caller has not,
and restores the caller's setting afterwards.  Importing fitter changes nothing in the process
(equinox's practice: adapt to the mode, never switch it for everyone).  In fitter's own processes
(the command line, batch workers) the first such call also points JAX's persistent compilation
cache at fitter's folder (:mod:`fitter.runtime.cache`).
"""
from __future__ import annotations

import functools

from . import cache


def _enabled() -> bool:
    import jax

    return bool(jax.config.read("jax_enable_x64"))


def _context():
    import jax

    if hasattr(jax, "enable_x64"):  # jax >= 0.7
        return jax.enable_x64(True)
    from jax.experimental import enable_x64  # older jax  # pyright: ignore[reportAttributeAccessIssue]

    return enable_x64()


def x64(fn):
    """Decorator: run ``fn`` with 64-bit JAX (a no-op when the caller already has it on)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if cache.owned():  # JAX's process-wide cache, only in fitter's own processes (fitter.runtime.cache)
            cache.enable()
        if _enabled():
            return fn(*args, **kwargs)
        with _context():
            return fn(*args, **kwargs)

    return wrapper
