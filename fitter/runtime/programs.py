"""Compiled programs kept on disk, so that a new process neither traces, lowers nor compiles them.

JAX's persistent compilation cache (:mod:`fitter.runtime.cache`) saves the XLA compile, but every process
still traces and lowers each function to find the cache key: for the solvers, the standard
errors' pass and the dozen small programs around them (features, data transforms, model values,
metrics) that is a large share of a command-line fit, paid again by every process and every
batch worker.  This module stores each program's compiled executable
(``jax.experimental.serialize_executable``) under a key built from what the trace depends on; a
later process deserialises it and runs it at once (loading an executable is the one cost left,
far below a trace and a lowering).  The process that stores a program
runs the executable it stores, so every process runs the same machine code and gets the same
numbers, bit for bit (tested).

The key must change whenever the compiled program could: it holds

* the call site's own key (e.g. ``("starts",)`` or ``("optx", "lm", SolverOptions(...))``) and the function's qualified name;
* each argument's static description (``trace_key()``: the model's spec and parameters, the loss,
  the layout's bounds and fixed values, the chunk size), the pytree paths, shapes and dtypes of
  its arrays;
* a digest of fitter's own source files (a development checkout edited in place never loads a
  program of the old code), the jax and jaxlib versions (the folder, :func:`fitter.runtime.cache.location`),
  the device, the host CPU's model and instruction-set flags (an executable compiled for one CPU
  may not run on another sharing the folder), the ``XLA_FLAGS``, the compile options
  (:func:`compile_options`) and the 64-bit mode.

An argument without a ``trace_key`` (or one that returns None: a model with a lobe or a loss from
outside fitter, whose code the digest does not cover) keeps the call in memory only.  A program
that cannot be serialised (a host callback in it: optimistix's solvers hold some) is marked so that
later processes compile it the ordinary way at once.  Anything that goes wrong reading or writing
an entry is ignored (the call compiles as before); entries are written atomically and the folder
keeps the most recently used within :data:`MAX_ENTRIES` and :data:`MAX_BYTES`.

An entry is a pickle, and unpickling runs code, so nothing is unpickled that this process cannot
vouch for: the folder must be the user's own and private (:func:`fitter.runtime.cache.untrusted`, checked
for the release folder by :func:`fitter.runtime.cache.enable` and here for the store's own folder), each
entry file must belong to the user and be writable by nobody else, and its first bytes are
:data:`MAGIC` and the sha256 of the entry's name and payload (:func:`seal`), checked before the
payload is read.  An entry that fails (garbled on disk: XLA would run the damaged machine code
and die with SIGILL; swapped with another key's entry; planted) is removed with one line on
standard error and compiled afresh, so a damaged entry breaks no fit, not even once.

:func:`jit` is ``jax.jit`` for fitter's small jitted functions with this store behind it.
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import pickle
import platform
import re
import stat
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from . import cache

SUFFIX = cache.STORE_SUFFIX  # a serialised executable and its output structure
REFUSED = ".refused"  # a marker: this program could not be serialised
# the store keeps its most recently used entries within both limits: a test suite or a batch sweep
# over many models and sizes needs several hundred programs (about 140 KB each), and one evicted
# while still in use is compiled again by the next process that needs it
MAX_ENTRIES = 4096
MAX_BYTES = 1024 ** 3
FOLDER = cache.STORE_FOLDER  # inside fitter.runtime.cache.location()
MAGIC = b"fitter-program/2\n"  # then the seal (32 bytes), then the payload


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """sha256 of every Python source file of the fitter package (a few ms, once per process)."""
    return digest(Path(__file__).resolve().parent.parent)  # fitter/, not this runtime/ folder


def digest(root: Path) -> str:
    """sha256 of the names and contents of every ``*.py`` file under ``root``."""
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def bytecode(code) -> tuple:
    """A code object's bytecode, constants and names, nested code (comprehensions, lambdas) by its
    own bytecode: not by ``repr``, which names its memory address, different in every process."""
    consts = tuple(bytecode(c) if hasattr(c, "co_code") else repr(c) for c in code.co_consts)
    return code.co_code.hex(), consts, code.co_names


def code_id(fn) -> tuple | None:
    """Where a function's code is (module, name, first line) when that is in fitter's own source
    (which :func:`code_digest` covers), else None."""
    code = getattr(fn, "__code__", None)
    module = getattr(fn, "__module__", None) or ""
    if code is None or not module.startswith("fitter."):
        return None
    return module, fn.__qualname__, code.co_firstlineno


def folder() -> Path | None:
    """Where programs are stored (inside this release's compilation-cache folder), or None when
    the cache is off or the store's folder is not the user's own and private (said once)."""
    base = cache.store_root()
    if base is None:
        return None
    where = base / FOLDER
    return None if _checked_folder(where) is not None else where


@functools.lru_cache(maxsize=8)
def _checked_folder(where: Path) -> str | None:
    """Why the store at ``where`` must not be used (said once), or None; a folder not made yet
    is fine (:func:`store` makes it private).  Once per folder and process: an lstat."""
    if not where.exists() and not where.is_symlink():
        return None
    why = cache.untrusted(where)
    if why is not None:
        cache.say(f"stored programs are not used: {where} {why}; compiling them afresh")
    return why


def seal(name: str, payload: bytes) -> bytes:
    """The 32 bytes that vouch for ``payload`` stored as entry ``name``: sha256 of both, so an
    entry renamed to another key's name fails as surely as a garbled one."""
    return hashlib.sha256(name.encode() + b"\0" + payload).digest()


@functools.lru_cache(maxsize=1)
def host_cpu() -> str:
    """The host CPU's architecture, model name and instruction-set flags (``/proc/cpuinfo`` where
    there is one), which compiled CPU code depends on."""
    text = ""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f.read(1 << 16).splitlines() if ln.startswith(("model name", "flags", "Features"))]
        text = "\n".join(dict.fromkeys(lines))  # the first processor's lines (every core repeats them)
    except OSError:
        pass
    # not platform.processor(): on Linux it runs `uname -p` in a subprocess, and adds nothing
    return hashlib.sha256(f"{platform.machine()}\n{text}".encode()).hexdigest()


def program(fn) -> tuple[Callable, tuple]:
    """``(function, static values)`` of a program: a module-level function, or a
    ``functools.partial`` of one over plain values (whose reprs are part of its key).  A closure
    is refused: the values it holds are in no key, and a stored program built from one would run
    with the values of whichever call compiled it (a solver's tolerance, once)."""
    inner, static = fn, ()
    if isinstance(fn, functools.partial):
        inner, static = fn.func, (repr(fn.args), repr(sorted(fn.keywords.items())))
    inner = getattr(inner, "__wrapped__", inner)
    if getattr(inner, "__closure__", None):
        raise TypeError(f"{getattr(inner, '__qualname__', inner)!r} closes over values: a program is a module-level "
                        "function (static values as functools.partial arguments), so that its key names them")
    return inner, static


def static_key(x) -> Any:
    """A static argument's description for :func:`key`: its ``trace_key()``, or a plain value's
    type and repr; None when it has neither (the call is not stored)."""
    if hasattr(x, "trace_key"):
        return x.trace_key()
    if x is None or isinstance(x, bool | int | float | str):
        return (type(x).__name__, repr(x))
    return None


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
        else:
            static.append("array")
    leaves = jax.tree_util.tree_flatten_with_path(args)[0]
    if not all(hasattr(x, "shape") or isinstance(x, float | int) for _, x in leaves):
        return None
    arrays = tuple((jax.tree_util.keystr(p), np.shape(x), str(jax.numpy.result_type(x))) for p, x in leaves)
    try:
        inner, bound = program(fn)
    except TypeError:  # a closure: its values are in no key, so it is never stored
        return None
    code = getattr(inner, "__code__", None)
    if code is None:
        return None
    # fitter's own code is covered by the source digest; anyone else's by its bytecode and constants
    own = code_id(inner) is not None or bytecode(code)
    dev = jax.devices()[0]
    text = repr((site, inner.__module__, inner.__qualname__, bound, own, tuple(static), arrays, code_digest(),
                 cache.version_key(),
                 dev.platform, dev.device_kind, len(jax.devices()), host_cpu(), os.environ.get("XLA_FLAGS", ""),
                 sorted(compile_options(site).items()), bool(jax.config.read("jax_enable_x64"))))
    return hashlib.sha256(text.encode()).hexdigest()


def load_or_compile(site: Any, fn: Callable, args: tuple) -> Callable:
    """``fn`` compiled for ``args`` as a callable: loaded from the store when an earlier process
    stored it, else compiled, and stored where the call has a stable key."""
    import jax

    name = key(site, fn, args)
    where = folder() if name is not None else None
    if name is not None and where is not None and not (where / (name + REFUSED)).exists():
        call = load(where, name)
        if call is not None:
            return call
        call, blob, storable = compile_flat(fn, args, compile_options(site))
        if not storable:  # never serialisable (a host callback in it): later processes skip the try
            _touch(where / (name + REFUSED))
        elif blob is not None:
            store(where, name, blob)
        return call
    return _compile_with(jax.jit(fn).lower(*args), compile_options(site))


def _touch(path: Path) -> None:
    try:
        path.parent.mkdir(mode=0o700, exist_ok=True)
        path.touch()
    except OSError:
        pass


def compile_flat(fn: Callable, args: tuple, options: dict):
    """``(call, blob, storable)``: ``fn`` compiled on the flat leaves of ``args``; ``call(*args)``
    runs it with the output rebuilt; ``blob`` is the serialised executable with ``proto`` (the
    output with zeros for leaves: the structure to rebuild with, since a tree definition holding an
    equinox module, a solver's outcome, does not survive pickling while its instance does) and
    whether it calls LAPACK, or None; ``storable`` is False for a program that can never be stored
    (custom calls other than LAPACK's: host callbacks; an output that does not pickle)."""
    import jax
    from jax.experimental import serialize_executable

    leaves, in_tree = jax.tree_util.tree_flatten(args)
    holder = {}

    def flat(*xs):
        out = fn(*jax.tree_util.tree_unflatten(in_tree, xs))
        out_leaves, holder["tree"] = jax.tree_util.tree_flatten(out)
        return out_leaves

    lowered = jax.jit(flat).lower(*leaves)
    targets = set(re.findall(r"custom_call\s*@([\w.]+)", lowered.as_text()))
    compiled, fresh = _compile_fresh(lowered, options)
    tree = holder["tree"]
    call = _caller(compiled, tree)
    if not all(t.startswith("lapack_") for t in targets):
        return call, None, False
    if not fresh:
        return call, None, True  # from JAX's cache: usable, not storable this time
    try:
        proto = jax.tree_util.tree_unflatten(tree, [0] * tree.num_leaves)
        lapack = any(t.startswith("lapack_") for t in targets)
        blob = pickle.dumps((serialize_executable.serialize(compiled), proto, lapack))
        if jax.tree_util.tree_structure(pickle.loads(blob)[1]) != tree:
            return call, None, False  # the output's structure would not come back whole
    except Exception:  # noqa: BLE001  (an unpicklable output)
        return call, None, False
    return call, blob, True


_COMPILING = threading.local()


@functools.cache
def _listen() -> None:
    import jax

    def on_event(event: str, **_):
        if event == "/jax/compilation_cache/cache_hits":
            _COMPILING.hit = True

    jax.monitoring.register_event_listener(on_event)


STORE_OPTIONS = {"xla_cpu_enable_fast_math": False}  # XLA's default, set explicitly: see _compile_fresh
# XLA:CPU's elemental emitters instead of its newer fusion emitters: the fit path's programs compile
# in 35-50% less time and compute the same numbers (bit for bit for GGX, within an ulp or two for
# Beckmann's passes: tested), and most run as fast or faster (the standard errors' pass 18% faster,
# the vmapped coarse solve 6-12%, optimistix's LM 10%).  The full-data Levenberg-Marquardt pass runs
# 5-15% slower with them, so its site (:data:`HOT_SITES`) keeps XLA's default: it is compiled once
# per machine and runs in every warm fit of a large table.  jaxopt's two solvers, the second
# choice, compile 12-22% faster with them and run up to a third slower (benchmarks/README.md), and a
# process that picks one mostly pays its compile, so they are quick sites.  LLVM's optimisation
# level 1 instead of 2 takes a further 10-20% off their backend compile and runs them as fast (the
# multi-start LM to 1%; level 0 compiles in half the time and runs 5x slower).  Each program has
# one setting (it is in the key), so every process still runs the same machine code for it.
QUICK_OPTIONS = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 1}
HOT_SITES = frozenset({"pass"})
# XLA:CPU's YNNPACK fusions (on by default in jaxlib 0.10) take a reduction over a vmapped axis, and
# the elementwise model code fused into it, out of XLA's vectorised loops: a posterior's
# log-probability on a few hundred to a few thousand samples (a goniophotometer file) runs about
# 2x slower with them, a vmapped cost up to 26x.  On a reduced full table (4,000-16,384 samples,
# three channels) they are 10-25% faster, which the chain's Python steps mostly hide; the fit
# passes run the same either way.  Off for every fitter program on the CPU: the large loss is
# avoided, the small one accepted (benchmarks/README.md has the figures).
CPU_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}


def compile_options(site: Any) -> dict:
    """The XLA options a program of ``site`` (its key's first element names the solver or pass)
    compiles with: on the CPU :data:`CPU_OPTIONS`, and :data:`QUICK_OPTIONS` except at :data:`HOT_SITES`."""
    import jax

    name = site[0] if isinstance(site, tuple) and site else site
    cpu = jax.default_backend() == "cpu"
    quick = cpu and name not in HOT_SITES
    return {**STORE_OPTIONS, **(CPU_OPTIONS if cpu else {}), **(QUICK_OPTIONS if quick else {})}


def _compile_fresh(lowered, options: dict):
    """``(compiled, fresh)``: the lowered program compiled for the store, and whether XLA
    compiled it here.  An executable JAX's cache gives back must not be stored: serialised again
    it lacks its kernels (XLA:CPU keeps no object code of a loaded executable), and a process that
    loads it fails with "Function ... not found" (seen, and tested).  So programs for the store
    compile with :data:`STORE_OPTIONS`, XLA's default stated explicitly (the same code; a JAX cache
    key of its own, unlike the ordinary compile an older fitter wrote to JAX's cache), without
    writing JAX's cache (the store is their home): no JAX cache entry can answer them.  Should
    one still (another program under that key), it is used and not stored.  ``options`` are the
    site's (:func:`compile_options`: they include :data:`STORE_OPTIONS`); a backend that does not
    know one compiles with its defaults."""
    import contextlib

    _listen()
    _COMPILING.hit = False
    try:
        from jax._src import config as jax_config

        no_write = jax_config.persistent_cache_min_compile_time_secs(float("inf"))
    except Exception:  # noqa: BLE001  (another jax: JAX's cache then keeps a copy too)
        no_write = contextlib.nullcontext()
    with no_write:
        compiled = _compile_with(lowered, options)
    return compiled, not _COMPILING.hit


def _compile_with(lowered, options: dict):
    """``lowered`` compiled with ``options``, or with the backend's defaults where it refuses one."""
    try:
        return lowered.compile(options)
    except Exception:  # noqa: BLE001  (a backend or jaxlib without that option)
        return lowered.compile()


def _caller(compiled, out_tree):
    def call(*args):
        import jax

        return jax.tree_util.tree_unflatten(out_tree, compiled(*jax.tree_util.tree_leaves(args)))

    return call


def load(where: Path, name: str):
    """The program ``name`` stored in ``where`` as a callable; None when it is missing, or fails
    its checks (:func:`_read_sealed`: removed, with one line), or does not load (removed; the
    caller then compiles afresh and stores it)."""
    path = where / (name + SUFFIX)
    if _checked_folder(where) is not None:
        return None
    payload = _read_sealed(path, name)
    if payload is None:
        return None
    try:
        import jax
        from jax.experimental import serialize_executable

        (data, in_tree, out_tree), proto, lapack = pickle.loads(payload)
        if lapack:
            _initialise_lapack()
        compiled = serialize_executable.deserialize_and_load(data, in_tree, out_tree)
        call = _caller(compiled, jax.tree_util.tree_structure(proto))
    except Exception:  # noqa: BLE001  (a sealed entry this jax cannot load is a miss)
        _discard(path)
        return None
    with contextlib.suppress(OSError):  # a read-only store still loads
        os.utime(path)  # most recently used
    return call


def _read_sealed(path: Path, name: str) -> bytes | None:
    """The payload of the entry at ``path`` when the file is the user's own, writable by nobody
    else, and its seal matches ``name`` and the payload; else None (a missing file silently, a
    failing one removed with one line on standard error)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        return None
    except OSError as e:
        cache.say(f"stored program {path.name} cannot be read ({e.strerror or e}); compiling it afresh", once="read")
        return None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        foreign = hasattr(os, "getuid") and st.st_uid != os.getuid()
        if foreign or st.st_mode & 0o022 or not stat.S_ISREG(st.st_mode):
            why = "belongs to another user" if foreign else "may be written by others"
            cache.say(f"stored program {path.name} {why}; not loaded, compiling it afresh", once="owner")
            _discard(path)
            return None
        blob = f.read()
    head = len(MAGIC) + 32
    if blob[:len(MAGIC)] != MAGIC or len(blob) <= head or blob[len(MAGIC):head] != seal(name, blob[head:]):
        cache.say(f"stored program {path.name} failed its integrity check (damaged, or not this key's); "
                  "removed, compiling it afresh (and any other such entry, without another line)", once="seal")
        _discard(path)
        return None
    return blob[head:]


def _discard(path: Path) -> None:
    with contextlib.suppress(OSError):  # a read-only store keeps it, and each process skips it
        path.unlink()


def _initialise_lapack() -> None:
    """Load the LAPACK kernels XLA's CPU custom calls use (jax does it when it lowers one; an
    executable loaded from the store calls them without any lowering, and crashes without
    this).  Once per process, and only for an entry that needs it, since it imports SciPy's LAPACK."""
    from jax._src.lax import linalg

    linalg.initialize_lapack()


def store(where: Path, name: str, blob: bytes) -> Path | None:
    """Write a serialised program as entry ``name`` in ``where`` (atomically); returns its path,
    or None if it could not."""
    try:
        where.mkdir(mode=0o700, exist_ok=True)
        path = where / (name + SUFFIX)
        tmp = where / f".{name}.{os.getpid()}.{threading.get_ident()}.tmp"  # one writer per file
        tmp.write_bytes(MAGIC + seal(name, blob) + blob)
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
        _evict(where)
        return path
    except Exception:  # noqa: BLE001  (a program that cannot be written is simply not stored)
        return None


_SCALARS = (bool, int, float, complex)


def _leaf_signature(x) -> Any:
    """What an executable needs of an argument leaf to accept it, for the in-memory lookup (the
    64-bit mode beside it decides the canonical dtype): its shape, dtype and weak type, or a
    Python scalar's type.  ``jnp.result_type`` says the same far more slowly, and a small fit calls
    these functions about 150 times with up to a dozen leaves each."""
    dtype = getattr(x, "dtype", None)
    if dtype is not None:
        return x.shape, dtype, bool(getattr(x, "weak_type", False))
    if type(x) in _SCALARS:
        return type(x)
    import jax

    return np.shape(x), str(jax.numpy.result_type(x))


def signature(leaves) -> tuple:
    """What an executable in memory is found by, besides its call site: the arguments' leaves
    (:func:`_leaf_signature`) and the 64-bit mode, which decides their canonical dtypes."""
    import jax

    return tuple(map(_leaf_signature, leaves)), bool(jax.config.read("jax_enable_x64"))


class Memory:
    """The executables this process holds: one cache for every program (the solvers' and passes'
    :func:`fitter.fit.solvers.compiled_call` and the :func:`jit` functions), the
    :attr:`size` most recently used kept, and those being made ahead on a thread
    (:meth:`compile_ahead`), which the call that needs one waits for instead of compiling it
    again.  A lock guards both, since fits on several threads (a Dask worker's) share them.

    A key is a tuple whose first element names the kind of call; a key's maker returns the
    executable, or None for a call that is not compiled here (then nothing is kept)."""

    def __init__(self, size: int):
        self.size = size
        self.done: OrderedDict = OrderedDict()
        self.ahead: dict = {}  # key -> Future of an executable being made on a thread
        self.lock = threading.Lock()
        self.threads: list[threading.Thread] = []

    def get(self, sig, make: Callable) -> tuple[Any, bool]:
        """``(executable, made)``: the one held under ``sig``, else the one being made ahead
        (waited for), else ``make()``; ``made`` says it was not held yet."""
        with self.lock:
            call = self.done.get(sig)
            if call is not None:
                self.done.move_to_end(sig)
                return call, False
            ahead = self.ahead.pop(sig, None)
        if ahead is not None:
            try:
                call = ahead.result()
            except Exception:  # noqa: BLE001  (made here instead)
                call = None
        if call is None:
            call = make()
        if call is not None:
            with self.lock:
                self.done[sig] = call
                while len(self.done) > self.size:
                    self.done.popitem(last=False)
        return call, True

    def compile_ahead(self, entries) -> None:
        """Start making the executables of ``entries`` (``[(sig, make)]``) one after another on
        a daemon thread.  XLA compiles without the interpreter lock, so a fit's later programs
        compile on the second core while its first ones run."""
        from concurrent.futures import Future

        from .x64 import x64

        todo = []
        with self.lock:
            for sig, make in entries:
                if sig not in self.done and sig not in self.ahead:
                    self.ahead[sig] = Future()
                    todo.append((self.ahead[sig], make))
            while len(self.ahead) > self.size:  # one a fit never asked for (its full solve was skipped)
                self.ahead.pop(next(iter(self.ahead)))
        if not todo:
            return

        @x64  # fit's own setting: a new thread starts with the process's default
        def work():
            for done, make in todo:
                try:
                    done.set_result(make())
                except BaseException as e:  # noqa: BLE001  (the call compiles it itself)
                    done.set_exception(e)

        t = threading.Thread(target=work, name="fitter compile ahead", daemon=True)
        with self.lock:
            if not self.threads:
                import atexit

                atexit.register(self.join)
            self.threads[:] = [x for x in self.threads if x.is_alive()] + [t]
        t.start()

    def join(self, timeout: float = 120.0) -> None:
        """Wait for compiles still running on a thread (at exit: a daemon thread inside XLA when
        the interpreter tears down aborts the process, "FATAL: exception not rethrown")."""
        with self.lock:
            threads = list(self.threads)
        for t in threads:
            t.join(timeout)

    def clear(self) -> None:
        with self.lock:
            self.done.clear()


MEMORY = Memory(256)


class _Stored:
    """A jitted function whose executables come from the store (see :func:`jit`)."""

    def __init__(self, fn: Callable, static_argnums: tuple[int, ...]):
        import jax

        functools.update_wrapper(self, fn)
        self.fn, self.static = fn, tuple(static_argnums)
        self.plain = jax.jit(fn, static_argnums=self.static)  # under a trace, and for unstorable statics

    def __call__(self, *args):
        call, dynamic = self._resolve(args)
        return self.plain(*args) if call is None else call(*dynamic)

    def bind(self, *args, vary: int) -> Callable:
        """``f(x)``: this function of ``args`` with argument ``vary`` replaced by ``x`` (an array).
        The other arguments are put on the device once and the executable is found once per
        shape of ``x``, for a caller that evaluates one function thousands of times on one
        problem (a posterior's chain): each call then passes one array."""
        import jax

        def put(a):
            return jax.tree_util.tree_map(lambda x: jax.device_put(x) if isinstance(x, np.ndarray) else x, a)

        placed = [a if i in self.static or i == vary else put(a) for i, a in enumerate(args)]
        j = sum(1 for i in range(vary) if i not in self.static)
        calls: dict = {}

        def bound(x):
            entry = calls.get((np.shape(x), x.dtype))
            if entry is None:
                placed[vary] = x
                call, dynamic = self._resolve(tuple(placed))
                entry = calls[(np.shape(x), x.dtype)] = (call, list(dynamic))
            call, dynamic = entry
            if call is None:  # an ordinary jitted call (a static argument without a description)
                placed[vary] = x
                return self.plain(*placed)
            dynamic[j] = x
            return call(*dynamic)

        return bound

    def _resolve(self, args):
        """``(call, dynamic)``: the executable for ``args`` (from memory, the store, or compiled)
        and the arguments it takes; ``call`` is None where the call is an ordinary jitted one
        (under a trace, or a static argument without a description)."""
        import jax
        from jax.core import Tracer

        statics = tuple(args[i] for i in self.static)
        dynamic = tuple(a for i, a in enumerate(args) if i not in self.static)
        leaves, tree = jax.tree_util.tree_flatten(dynamic)
        if any(isinstance(x, Tracer) for x in leaves):
            return None, dynamic
        def make():
            keys = tuple(static_key(x) for x in statics)
            return None if None in keys else load_or_compile(("jit", keys), self._bound(statics), dynamic)

        call, _ = MEMORY.get(("jit", self, statics, tree, *signature(leaves)), make)
        return call, dynamic

    def _bound(self, statics):
        """``fn`` with the static arguments in place, named as ``fn`` (the store's key names it)."""
        def bound(*dynamic):
            it, st = iter(dynamic), iter(statics)
            return self.fn(*(next(st) if i in self.static else next(it) for i in range(len(statics) + len(dynamic))))

        bound.__module__, bound.__qualname__ = self.fn.__module__, self.fn.__qualname__
        bound.__wrapped__ = self.fn  # type: ignore[attr-defined]  (what the key describes)
        return bound


def forget() -> None:
    """Drop every executable this process holds in memory (a test's "new process")."""
    MEMORY.clear()


def jit(fn: Callable | None = None, *, static_argnums: int | tuple[int, ...] = ()) -> Any:
    """``jax.jit`` (positional static arguments only) whose compiled programs are kept in the
    store: a new process loads each (shape, statics) executable instead of tracing, lowering and
    compiling it.  Static arguments are described by :func:`static_key` (a model, a loss, plain
    values); one without a description, or a call under a trace, is an ordinary ``jax.jit`` call."""
    nums = (static_argnums,) if isinstance(static_argnums, int) else tuple(static_argnums)
    if fn is None:
        return functools.partial(jit, static_argnums=nums)
    return _Stored(fn, nums)


def _evict(where: Path) -> None:
    """Keep the most recently used entries within :data:`MAX_ENTRIES` and :data:`MAX_BYTES`; drop
    temporary files a killed writer left."""
    import time

    entries = []
    for p in [*where.glob("*" + SUFFIX), *where.glob("*" + REFUSED)]:
        with contextlib.suppress(OSError):  # removed meanwhile by another process's eviction
            st = p.stat()
            entries.append((st.st_mtime, st.st_size, p))
    entries.sort(key=lambda e: e[0], reverse=True)  # newest first
    total, drop = 0, []
    for i, (_, size, p) in enumerate(entries):
        total += size
        if i >= MAX_ENTRIES or total > MAX_BYTES:
            drop.append(p)
    stale = [p for p in where.glob(".*.tmp") if time.time() - p.stat().st_mtime > 3600]
    stale += list(where.glob("*.stablehlo"))  # the StableHLO entries of releases before executables were stored
    for p in drop + stale:
        p.unlink(missing_ok=True)