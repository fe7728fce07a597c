"""Modules a run will need after its fit, imported on a thread while the fit computes.

A fit spends most of its time in XLA programs, which release the interpreter lock and leave the
second core mostly idle; the report's plotting stack (matplotlib's import alone is a sizeable
part of a report), the posterior's emcee and the preset writers can be imported then instead of
after it.

:func:`start` makes the thread, which waits for :func:`go`: the fit calls it where its long
compiled solves begin, since the thread's imports would only slow the NumPy work before them,
which holds the interpreter lock. :func:`wait`,
called before the first of those modules is used, lets the thread go and joins it, so the main
thread never imports a module the thread is still importing. An import that fails on the thread
is ignored: the main thread's own import of the module raises the error where it always did.
"""
from __future__ import annotations

import importlib
import sys
import threading

_THREADS: list[threading.Thread] = []
_GO = threading.Event()
_LOCK = threading.Lock()  # fits on several threads share the import thread


def _import_all(names: tuple[str, ...]) -> None:
    _GO.wait()
    for name in names:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001, S112  (the main thread's import reports it)
            continue


def start(names) -> None:
    """Import ``names`` (module names, in order) on a daemon thread once :func:`go` is called;
    nothing when all are loaded or an earlier thread has not finished."""
    todo = tuple(n for n in names if n not in sys.modules)
    with _LOCK:
        if not todo or any(t.is_alive() for t in _THREADS):
            return  # nothing to do, or a thread still at it (a sweep's next model): the main thread imports the rest
        _GO.clear()
        thread = threading.Thread(target=_import_all, args=(todo,), name="fitter prewarm", daemon=True)
        thread.start()
        _THREADS.append(thread)


def go() -> None:
    """Let the :func:`start` threads import: the caller is about to wait on compiled work."""
    _GO.set()


def wait() -> None:
    """Let every :func:`start` thread import, and wait for it to finish."""
    _GO.set()
    with _LOCK:
        threads, _THREADS[:] = list(_THREADS), []
    for t in threads:
        t.join()
