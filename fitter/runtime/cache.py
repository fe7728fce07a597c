"""The persistent XLA compilation cache: compile once per machine, not once per process.

A fit's executables (the solver loop, the normal equations, the model on a sample grid) take
seconds to compile and milliseconds to load.  fitter points JAX's persistent compilation cache at

* ``$FITTER_CACHE_DIR`` when set (``off``, ``none`` or an empty value disables the cache), else
* ``--cache-dir`` on the command line (it sets the same variable for the process and its workers),
* else the user's cache folder (``platformdirs.user_cache_dir("brdf-fitter")``),

in a subfolder named after the fitter, jax and jaxlib versions, so a new release never loads an
old release's entries (JAX's own key already covers the computation, the device and the flags;
the subfolder makes ``brdf-fit cache clear`` able to drop old releases wholesale).  Each release
folder holds a marker file (:data:`MARKER`) and ``cache clear`` removes only folders that carry it:
a user's own ``fitter-*`` folder beside them is never touched.

Concurrent processes and batch workers share it safely: JAX takes a file lock around every read
and write when the cache has a size limit (:data:`MAX_BYTES`, least recently used entries are
evicted), which is why fitter always sets one.  The folder is created private (0700): JAX
documents the cache as trusted, since an executable read from it runs as the user.  So a folder
that is not this user's own and private (:func:`untrusted`: another owner, or group or others
may write it, or it cannot be written at all) is never used: the process compiles without a
cache and says why in one line on standard error.

JAX's cache setting holds for a whole process, so fitter points it at its folder only in
processes it owns: the ``brdf-fit`` command and batch workers (:func:`own_process`; the first
computation there calls :func:`enable`), unless JAX's cache folder was chosen already, which is
respected.  In a library user's process (a notebook, a Dask worker) a fit changes no JAX
setting: fitter's programs still load from its own store (:mod:`fitter.runtime.programs`, via
:func:`store_root`), which holds only fitter's programs.
"""
from __future__ import annotations

import functools
import hashlib
import os
import re
import shutil
import stat
import sys
import threading
from pathlib import Path

ENV = "FITTER_CACHE_DIR"
OFF = ("", "off", "none", "0", "false")
MAX_BYTES = 2 * 1024 ** 3
MARKER = "fitter-release.txt"  # in each release folder fitter made: what `cache clear` may remove (a
# name JAX's cache never uses: it treats files ending in "-cache" as its entries)
MARKER_TEXT = "brdf-fitter compilation cache: `brdf-fit cache clear` removes this folder\n"
STORE_FOLDER = "traced"  # fitter.runtime.programs's stored programs, inside each release folder
STORE_SUFFIX = ".xla"  # one stored program (a serialised executable and its output structure)
_enabled: Path | None | bool = False  # False: not decided yet; None: off; Path: in use


def root() -> Path | None:
    """The cache folder before the version subfolder, or None when the cache is off."""
    value = os.environ.get(ENV)
    if value is not None:
        return None if value.strip().lower() in OFF else Path(value).expanduser()
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("brdf-fitter", appauthor=False)) / "xla"


TRACED_LIBRARIES = ("equinox", "optimistix", "lineax", "jaxopt", "jaxtyping")  # their code is in fitter's programs


@functools.lru_cache(maxsize=1)
def library_versions() -> tuple[tuple[str, str], ...]:
    """The installed versions of the libraries whose code fitter's programs trace besides JAX's
    (from their metadata: importing jaxopt only to read its version would slow every fit)."""
    from importlib import metadata

    out = []
    for name in TRACED_LIBRARIES:
        try:
            out.append((name, metadata.version(name)))
        except metadata.PackageNotFoundError:
            out.append((name, "absent"))
    return tuple(out)


def version_key() -> str:
    """The release folder's name: fitter, JAX and jaxlib by version, and the other traced
    libraries by a digest of theirs (a stored program traced with one optimistix must not run
    under another)."""
    import jax
    import jaxlib

    from .._version import __version__

    libs = hashlib.sha256(repr(library_versions()).encode()).hexdigest()[:12]
    return f"fitter-{__version__}-jax-{jax.__version__}-jaxlib-{jaxlib.__version__}-libs-{libs}"  # pyright: ignore[reportPrivateImportUsage]


def location() -> Path | None:
    """The folder this process's entries go to, or None when the cache is off."""
    base = root()
    return None if base is None else base / version_key()


def untrusted(path: Path, private: bool = True) -> str | None:
    """Why ``path`` (an existing folder) must not hold executables this process runs, or None:
    it belongs to another user, group or others may write it (``private``: may open it at all),
    or it is a link.  ``os.lstat``, so that a link planted in its place is not followed."""
    try:
        st = os.lstat(path)
    except OSError as e:
        return f"cannot be read ({e.strerror or e})"
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        return "is not a folder (a link or a file)"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"belongs to another user (uid {st.st_uid})"
    open_bits = st.st_mode & (0o077 if private else 0o022)
    if open_bits:
        return f"is open to {'others' if private else 'others to write'} (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


def prepare(path: Path) -> str | None:
    """Create the release folder ``path`` (private, with its :data:`MARKER`) or check the one that
    is there; returns why it cannot be used, or None.  The root above it must be the user's and
    not writable by others (whoever may rename inside it may swap the release folder)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        path.mkdir(exist_ok=True, mode=0o700)
    except OSError as e:
        return f"cannot be created ({e.strerror or e})"
    why = untrusted(path.parent, private=False)
    if why is not None:
        return f"{path.parent} {why}"
    why = untrusted(path)
    if why is not None:
        return f"{path} {why}"
    marker = path / MARKER
    try:
        if not marker.is_file():
            marker.write_text(MARKER_TEXT)
        probe = path / f".probe-{os.getpid()}"
        probe.touch()
        probe.unlink()
    except OSError as e:  # a read-only mount: JAX's cache lock and the store's writes would fail
        return f"{path} cannot be written ({e.strerror or e})"
    return None


_SAID: set[str] = set()


def say(line: str, once: str | None = None) -> None:
    """One line for the user on standard error, from code that keeps going (no exception); with
    ``once``, only the first line of that kind in this process (nine damaged entries: one line)."""
    if once is not None:
        if once in _SAID:
            return
        _SAID.add(once)
    try:
        sys.stderr.write(f"fitter: {line}\n")
        sys.stderr.flush()
    except (OSError, ValueError):  # a closed stderr
        pass


_LOCK = threading.Lock()
_prepared: Path | None | bool = False  # False: not looked at yet
_owned = False


def store_root() -> Path | None:
    """This release's folder, made private and checked (:func:`prepare`), or None when the cache
    is off or the folder cannot be trusted or written (said once).  Nothing in JAX changes: this
    is where fitter keeps its own stored programs (:mod:`fitter.runtime.programs`)."""
    global _prepared
    with _LOCK:
        if _prepared is False:
            path = location()
            why = prepare(path) if path is not None else None
            if why is not None:
                say(f"the compilation cache is not used: {why}; fitting without it (give --cache-dir another "
                    f"folder, or set {ENV}=off)")
                path = None
            _prepared = path
        return _prepared if isinstance(_prepared, Path) else None


def own_process() -> None:
    """Mark this process as fitter's own (the ``brdf-fit`` command, a batch worker): its first
    computation then points JAX's process-wide cache at fitter's folder (:func:`enable`), and
    its C heap keeps the memory NumPy frees (:func:`fitter.runtime.heap.keep_freed_memory`)."""
    global _owned
    from .heap import keep_freed_memory

    _owned = True
    keep_freed_memory()


def owned() -> bool:
    return _owned


def enable() -> Path | None:
    """Point JAX's persistent cache at this release's folder (once per process; idempotent).

    JAX's cache setting holds for the whole process, so fitter calls this only in processes it
    owns (:func:`own_process`); a library user who wants every JAX program of theirs cached there
    too may call it.  Returns the folder in use, or None when the cache is off, the caller
    configured JAX's cache already, or the folder cannot be trusted or written."""
    global _enabled
    with _LOCK:
        if _enabled is not False:
            return _enabled if isinstance(_enabled, Path) else None
    import jax

    path = None if jax.config.jax_compilation_cache_dir else store_root()  # pyright: ignore[reportAttributeAccessIssue]
    with _LOCK:
        if _enabled is not False:  # another thread was first
            return _enabled if isinstance(_enabled, Path) else None
        if path is not None:
            jax.config.update("jax_compilation_cache_dir", str(path))
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # the small ones add up
            jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)  # also turns on JAX's file lock
        _enabled = path
        return path


def info() -> dict:
    """What the cache holds: folder, entries and bytes for this release and for older ones."""
    base = root()
    if base is None:
        return {"enabled": False, "root": None, "location": None, "env": ENV}
    here = location()
    versions = {}
    if base.is_dir():
        for d in sorted(p for p in base.iterdir() if ours(p)):
            files = [f for f in d.iterdir() if f.is_file() and f.name.endswith("-cache")]
            traced = d / STORE_FOLDER  # fitter.runtime.programs: compiled programs, so that a process need not trace them
            stored = [f for f in traced.iterdir() if f.name.endswith(STORE_SUFFIX)] if traced.is_dir() else []
            versions[d.name] = {"entries": len(files), "traced": len(stored),
                                "bytes": sum(f.stat().st_size for f in files + stored)}
    return {"enabled": True, "root": str(base), "location": str(here), "env": ENV,
            "entries": versions.get(here.name, {}).get("entries", 0) if here else 0,
            "traced": versions.get(here.name, {}).get("traced", 0) if here else 0,
            "bytes": sum(v["bytes"] for v in versions.values()), "versions": versions}


_RELEASE = re.compile(r"fitter-[\w.+]+-jax-[\w.+]+-jaxlib-[\w.+]+(-libs-[0-9a-f]{12})?")


def ours(d: Path) -> bool:
    """Whether ``d`` is a release folder fitter made: a real folder named ``fitter-*`` holding the
    :data:`MARKER` file, or one an earlier release made before markers (named exactly as
    :func:`version_key` names them, holding nothing but JAX's entries and the ``traced`` store)."""
    if not d.name.startswith("fitter-") or d.is_symlink() or not d.is_dir():
        return False
    if (d / MARKER).is_file():
        return True
    if _RELEASE.fullmatch(d.name) is None:
        return False
    try:
        return all((c.name == "traced" and c.is_dir() and not c.is_symlink())
                   or (c.is_file() and c.name.endswith(("-cache", "-atime"))) for c in d.iterdir())
    except OSError:
        return False


def _note_error(errors: list, _fn, path, exc_info) -> None:
    errors.append(f"{path}: {getattr(exc_info[1], 'strerror', None) or exc_info[1]}")


def clear(old_only: bool = False) -> tuple[list[Path], list[str]]:
    """Delete cached executables (every release's, or ``old_only``: all but this release's):
    only the folders fitter made (:func:`ours`).  Returns the folders removed and, for each one
    that could not be removed whole, why (a read-only mount)."""
    base = root()
    if base is None or not base.is_dir():
        return [], []
    here = location()
    keep = here.name if old_only and here is not None else None
    removed, failed = [], []
    for d in sorted(base.iterdir()):
        if d.name == keep or not ours(d):
            continue
        errors: list[str] = []
        shutil.rmtree(d, onerror=functools.partial(_note_error, errors))
        if d.exists():
            failed.append(f"{d} not removed ({errors[0] if errors else 'unknown error'})")
        else:
            removed.append(d)
    return removed, failed
