"""Traced solvers kept on disk, so that a new process skips tracing and lowering them as well.

JAX's persistent compilation cache (:mod:`fitter.cache`) saves the XLA compile, but every process
still traces and lowers each function to find the cache key: for the coarse multi-start solve, the
full Levenberg-Marquardt solve and the standard errors' pass that was about 1.3 s of a 7 s
command-line fit, paid again by every process and every batch worker.  This module stores each of
those programs as ``jax.export`` serialised StableHLO under a key built from what the trace depends
on; a later process deserialises it (milliseconds), and its compile is a hit in JAX's cache.  The
process that stores a program runs the same exported program, so every process runs the same
HLO and gets the same numbers, bit for bit (tested).

The key must change whenever the traced program could: it holds

* the call site's own key (e.g. ``("lm", SolverOptions(...))``) and the function's qualified name;
* each argument's static description (``trace_key()``: the model's spec and parameters, the loss,
  the layout's bounds and fixed values, the chunk size), the pytree paths, shapes and dtypes of
  its arrays;
* a digest of fitter's own source files (a development checkout edited in place never loads a
  program of the old code), the jax and jaxlib versions (the folder, :func:`fitter.cache.location`),
  the device, the ``XLA_FLAGS`` and the 64-bit mode.

An argument without a ``trace_key`` (or one that returns None: a model with a lobe or a loss from
outside fitter, whose code the digest does not cover) keeps the call in memory only.  A program
``jax.export`` refuses (optimistix's solvers hold host callbacks) is marked so that later processes
trace it once, not twice.  Anything that goes wrong reading or writing an entry is ignored (the
call compiles as before); entries are written atomically and the folder keeps the
:data:`MAX_ENTRIES` most recently used.  Like JAX's cache the folder is trusted (an entry holds a
pickled output structure besides the StableHLO), which is why :func:`fitter.cache.enable` creates
it private; whoever can write there can already replace JAX's cached executables.
"""
from __future__ import annotations

import functools
import hashlib
import os
import pickle
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from . import cache

SUFFIX = ".stablehlo"
REFUSED = ".refused"  # a marker: jax.export could not serialise this program
MAX_ENTRIES = 256
FOLDER = "traced"  # inside fitter.cache.location()


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """sha256 of every Python source file of the fitter package (a few ms, once per process)."""
    return digest(Path(__file__).resolve().parent)


def digest(root: Path) -> str:
    """sha256 of the names and contents of every ``*.py`` file under ``root``."""
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def code_id(fn) -> tuple | None:
    """Where a function's code is (module, name, first line) when that is in fitter's own source
    (which :func:`code_digest` covers), else None."""
    code = getattr(fn, "__code__", None)
    module = getattr(fn, "__module__", None) or ""
    if code is None or not module.startswith("fitter."):
        return None
    return module, fn.__qualname__, code.co_firstlineno


def folder() -> Path | None:
    """Where programs are stored (inside this release's compilation-cache folder), or None."""
    base = cache.enable()
    return None if base is None else base / FOLDER


def key(site: Any, fn: Callable, args: tuple) -> str | None:
    """The entry's name for calling ``fn(*args)`` at ``site``, or None when some argument has no
    stable description (the call is then compiled in memory only)."""
    import jax

    static = []
    for a in args:
        if hasattr(a, "trace_key"):
            k = a.trace_key()
            if k is None:
                return None
            static.append(k)
        elif not hasattr(a, "shape"):
            return None
        else:
            static.append("array")
    leaves = jax.tree_util.tree_flatten_with_path(args)[0]
    arrays = tuple((jax.tree_util.keystr(p), np.shape(x), str(jax.numpy.result_type(x))) for p, x in leaves)
    dev = jax.devices()[0]
    text = repr((site, fn.__module__, fn.__qualname__, tuple(static), arrays, code_digest(),
                 dev.platform, dev.device_kind, len(jax.devices()), os.environ.get("XLA_FLAGS", ""),
                 bool(jax.config.read("jax_enable_x64"))))
    return hashlib.sha256(text.encode()).hexdigest()


def load_or_compile(site: Any, fn: Callable, args: tuple) -> Callable:
    """``fn`` compiled for ``args`` as a callable: loaded from the store when an earlier process
    stored it, else traced, stored where the call has a stable key, and compiled."""
    import jax

    name = key(site, fn, args)
    where = folder() if name is not None else None
    if name is not None and where is not None and not (where / (name + REFUSED)).exists():
        call = load(where, name, args)
        if call is not None:
            return call
        try:
            call, exported, proto = compile_flat(fn, args)
        except Exception:  # noqa: BLE001  (jax.export refuses the program, e.g. a host callback in it)
            _touch(where / (name + REFUSED))  # so that later processes trace it once, not twice
        else:
            store(where, name, exported, proto)
            return call
    return jax.jit(fn).lower(*args).compile()


def _touch(path: Path) -> None:
    try:
        path.parent.mkdir(mode=0o700, exist_ok=True)
        path.touch()
    except OSError:
        pass


def compile_flat(fn: Callable, args: tuple):
    """``(call, exported, proto)``: ``fn`` traced and lowered once (``jax.export``) on the flat
    leaves of ``args`` and compiled; ``call(*args)`` runs it with the output rebuilt.  ``proto``
    is the output with zeros for leaves, the structure to rebuild with (a tree definition holding
    an equinox module, a solver's outcome, does not survive pickling; its instance does)."""
    import jax

    leaves, in_tree = jax.tree_util.tree_flatten(args)
    holder = {}

    def flat(*xs):
        out = fn(*jax.tree_util.tree_unflatten(in_tree, xs))
        out_leaves, holder["tree"] = jax.tree_util.tree_flatten(out)
        return out_leaves

    exported = jax.export.export(jax.jit(flat))(*leaves)
    tree = holder["tree"]
    proto = jax.tree_util.tree_unflatten(tree, [0] * tree.num_leaves)
    return _caller(exported, leaves, tree), exported, proto


def _caller(exported, leaves, out_tree):
    """The exported program compiled (JAX's persistent cache holds the compile) as a callable."""
    import jax

    compiled = jax.jit(exported.call).lower(*leaves).compile()

    def call(*args):
        return jax.tree_util.tree_unflatten(out_tree, compiled(*jax.tree_util.tree_leaves(args)))

    return call


def load(where: Path, name: str, args: tuple):
    """The program ``name`` stored in ``where``, compiled for ``args``, as a callable; None when it
    is missing or unreadable (a bad entry is deleted; the caller then traces afresh and stores it)."""
    path = where / (name + SUFFIX)
    if not path.is_file():
        return None
    try:
        import jax

        blob, proto = pickle.loads(path.read_bytes())
        exported = jax.export.deserialize(bytearray(blob))
        call = _caller(exported, jax.tree_util.tree_leaves(args), jax.tree_util.tree_structure(proto))
        os.utime(path)  # most recently used
        return call
    except Exception:  # noqa: BLE001  (a bad entry is a miss)
        path.unlink(missing_ok=True)
        return None


def store(where: Path, name: str, exported, proto) -> Path | None:
    """Write the program as entry ``name`` in ``where`` (atomically); returns its path, or None if
    it could not."""
    try:
        import jax

        blob = pickle.dumps((bytes(exported.serialize()), proto))
        if jax.tree_util.tree_structure(pickle.loads(blob)[1]) != jax.tree_util.tree_structure(proto):
            return None  # the output's structure would not come back whole
        where.mkdir(mode=0o700, exist_ok=True)
        path = where / (name + SUFFIX)
        tmp = where / f".{name}.{os.getpid()}.{threading.get_ident()}.tmp"  # one writer per file
        tmp.write_bytes(blob)
        os.replace(tmp, path)
        _evict(where)
        return path
    except Exception:  # noqa: BLE001  (a program that cannot be serialised is simply not stored)
        return None


def _evict(where: Path) -> None:
    """Keep the MAX_ENTRIES most recently used entries; drop temporary files a killed writer left."""
    import time

    entries = sorted([*where.glob("*" + SUFFIX), *where.glob("*" + REFUSED)], key=lambda p: p.stat().st_mtime)
    stale = [p for p in where.glob(".*.tmp") if time.time() - p.stat().st_mtime > 3600]
    for p in entries[:max(0, len(entries) - MAX_ENTRIES)] + stale:
        p.unlink(missing_ok=True)

