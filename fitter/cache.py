"""The persistent XLA compilation cache: compile once per machine, not once per process.

A fit's executables (the solver loop, the normal equations, the model on a sample grid) take
seconds to compile and milliseconds to load.  fitter points JAX's persistent compilation cache at

* ``$FITTER_CACHE_DIR`` when set (``off``, ``none`` or an empty value disables the cache), else
* ``--cache-dir`` on the command line (it sets the same variable for the process and its workers),
* else the user's cache folder (``platformdirs.user_cache_dir("brdf-fitter")``),

in a subfolder named after the fitter, jax and jaxlib versions, so a new release never loads an
old release's entries (JAX's own key already covers the computation, the device and the flags;
the subfolder makes ``brdf-fit cache clear`` able to drop old releases wholesale).

Concurrent processes and batch workers share it safely: JAX takes a file lock around every read
and write when the cache has a size limit (:data:`MAX_BYTES`, least recently used entries are
evicted), which is why fitter always sets one.  The folder is created private (0700): JAX
documents the cache as trusted, since an executable read from it runs as the user.

The cache is switched on by the first fitter call that computes with JAX (:func:`enable`, from
:mod:`fitter._x64`), unless the caller has already chosen a JAX cache folder, which is respected.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

ENV = "FITTER_CACHE_DIR"
OFF = ("", "off", "none", "0", "false")
MAX_BYTES = 2 * 1024 ** 3
_enabled: Path | None | bool = False  # False: not decided yet; None: off; Path: in use


def root() -> Path | None:
    """The cache folder before the version subfolder, or None when the cache is off."""
    value = os.environ.get(ENV)
    if value is not None:
        return None if value.strip().lower() in OFF else Path(value).expanduser()
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("brdf-fitter", appauthor=False)) / "xla"


def version_key() -> str:
    import jax
    import jaxlib

    from ._version import __version__

    return f"fitter-{__version__}-jax-{jax.__version__}-jaxlib-{jaxlib.__version__}"  # pyright: ignore[reportPrivateImportUsage]


def location() -> Path | None:
    """The folder this process's entries go to, or None when the cache is off."""
    base = root()
    return None if base is None else base / version_key()


def enable() -> Path | None:
    """Point JAX's persistent cache at :func:`location` (once per process; idempotent).

    Returns the folder in use, or None when the cache is off, the caller configured JAX's cache
    already, or the folder cannot be created (a read-only home: fitter then just compiles)."""
    global _enabled
    if _enabled is not False:
        return _enabled if isinstance(_enabled, Path) else None
    import jax

    if jax.config.jax_compilation_cache_dir:  # the caller's own choice wins  # pyright: ignore[reportAttributeAccessIssue]
        _enabled = None
        return None
    path = location()
    if path is not None:
        try:
            path.mkdir(parents=True, exist_ok=True, mode=0o700)
        except OSError:
            path = None
    if path is not None:
        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # the small ones add up
        jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)  # also turns on JAX's file lock
    _enabled = path
    return path


def info() -> dict:
    """What the cache holds: folder, entries and bytes for this release and for older ones."""
    from .traced import FOLDER, SUFFIX

    base = root()
    if base is None:
        return {"enabled": False, "root": None, "location": None, "env": ENV}
    here = location()
    versions = {}
    if base.is_dir():
        for d in sorted(p for p in base.iterdir() if p.is_dir()):
            files = [f for f in d.iterdir() if f.is_file() and f.name.endswith("-cache")]
            traced = d / FOLDER  # fitter.traced: compiled programs, so that a process need not trace them
            stored = [f for f in traced.iterdir() if f.name.endswith(SUFFIX)] if traced.is_dir() else []
            versions[d.name] = {"entries": len(files), "traced": len(stored),
                                "bytes": sum(f.stat().st_size for f in files + stored)}
    return {"enabled": True, "root": str(base), "location": str(here), "env": ENV,
            "entries": versions.get(here.name, {}).get("entries", 0) if here else 0,
            "traced": versions.get(here.name, {}).get("traced", 0) if here else 0,
            "bytes": sum(v["bytes"] for v in versions.values()), "versions": versions}


def clear(old_only: bool = False) -> int:
    """Delete cached executables (every release's, or ``old_only``: all but this release's);
    returns the number of folders removed."""
    base = root()
    if base is None or not base.is_dir():
        return 0
    here = location()
    keep = here.name if old_only and here is not None else None
    n = 0
    for d in base.iterdir():
        if d.is_dir() and d.name.startswith("fitter-") and d.name != keep:
            shutil.rmtree(d, ignore_errors=True)
            n += 1
    return n
