"""Bucketed array lengths: every data-sized array fitter hands to JAX is padded to one of a small
set of lengths, so tables of different sizes share compiled executables (in a process, and from
the persistent cache, :mod:`fitter.runtime.cache`) instead of compiling once per sample count.

Lengths are powers of two from 256 to :data:`CHUNK` (16384), then multiples of ``CHUNK`` with
sixteen steps per octave from 16 chunks on (at most 6.25% of padding there: a full MERL table of
1,096,216 valid bins runs on 68 chunks, 1.6% more than it needs).  Padding rows carry zero weight wherever they
could count (the fit's residual multipliers, the metrics' mask), so they change no result: the
sums they join gain exact zeros (tested bit for bit in ``tests/test_speed.py``).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

CHUNK = 16384


def bucket(n: int) -> int:
    """The padded length for ``n`` rows (``n <= bucket(n)``; at most 2x up to 16 chunks, 1.0625x above)."""
    n = max(int(n), 1)
    if n <= CHUNK:
        return max(256, 1 << (n - 1).bit_length())
    chunks = -(-n // CHUNK)
    step = max(1, (1 << (chunks.bit_length() - 1)) // 16)
    return -(-chunks // step) * step * CHUNK


def fine_bucket(n: int) -> int:
    """A finer length for arrays evaluated thousands of times on one size (a posterior's samples):
    eight steps per octave, at least 32 rows (at most 12.5% padding, against up to 2x for
    :func:`bucket`), so that replicate data sets a few samples apart still share one executable."""
    n = max(int(n), 1)
    step = max(32, (1 << (n.bit_length() - 1)) // 8)
    return -(-n // step) * step


def pad_rows(a: ArrayLike, total: int, value: float | np.ndarray = 0.0) -> np.ndarray:
    """``a`` (NumPy) padded along its first axis to ``total`` rows of ``value``."""
    a = np.asarray(a)
    extra = total - a.shape[0]
    if extra <= 0:
        return a
    return np.concatenate([a, np.full((extra,) + a.shape[1:], value, dtype=a.dtype)])


UP = np.array([0.0, 0.0, 1.0])  # a padding direction: the normal, where every model is finite


def by_column(fn, a) -> np.ndarray:
    """``fn`` (an array -> number reduction) of each column of a 2-D array.  NumPy reduces an
    ``(N, 3)`` array along axis 0 with an inner loop of three, several times slower than three
    strided columns."""
    a = np.asarray(a)
    return np.array([fn(a[:, c]) for c in range(a.shape[1])])
