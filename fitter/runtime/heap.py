"""The C heap of fitter's own processes keeps the memory NumPy frees, for NumPy's next array.

A full MERL table's arrays are 26 MB each (1.1 M rows by three channels), and a fit's last passes
make dozens of them in turn (the verdict's ratios, logs, masks and cell indices).  glibc's malloc
serves an allocation that large with a fresh ``mmap`` and returns it to the system when freed, so
every such temporary pays its page faults again: the kernel zeroes each of its 6,500 pages.  In a
new process (every ``brdf-fit`` command) the verdict's pass over a full table took 0.57-0.75 s
against 0.29-0.36 s for the same pass run a second time, and it is the last of the fit's stages
to finish.  With the thresholds raised, freed memory stays in the heap and the next array of
that size takes those pages, already mapped.  And every thread allocates from the one (main)
arena: the verdict's pass runs on a thread of its own, whose own arena held none of the memory
the fit's earlier stages had freed (the pass took 1.2-1.3 s of a fresh process with its own arena,
0.8 s with the main one).

Only fitter's own processes (the command, batch workers: as :func:`fitter.runtime.cache.own_process`)
change this: the setting holds for the whole process, whose peak resident memory then stays
mapped until it exits.  A library user's process is left as it is.  Where the C library is not
glibc (macOS, musl), nothing changes.
"""
from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
M_ARENA_MAX = -8
# allocations below this come from the heap, not from mmap: above any one array of a full table
# (a (C, N) float64 array of 1.1 M padded rows is 27 MB)
MMAP_THRESHOLD = 1 << 30
TRIM_THRESHOLD = 1 << 30  # free memory at the heap's top kept up to this (mallopt takes a C int)


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process and keep every thread on the main
    arena; whether glibc took the settings."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # noqa: B018  (glibc's own function: a C library without it is not glibc)
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return all(mallopt(param, value) for param, value in
               ((M_MMAP_THRESHOLD, MMAP_THRESHOLD), (M_TRIM_THRESHOLD, TRIM_THRESHOLD), (M_ARENA_MAX, 1)))
