"""Leaving a process without the interpreter's teardown, once its work and exit handlers are done.

The teardown frees every array and XLA's client one by one and writes nothing, which a user
waits for at the end of every command.  ``brdf-fit`` (:func:`fitter.cli.run`)
and the batch's pool workers (:func:`fitter.batch.runner._init_worker`) skip it; a process with
other threads still running exits the normal way, so that they finish.
"""
from __future__ import annotations

import os
import sys
import threading


def others_running() -> bool:
    """Whether a non-daemon thread besides the main one is still alive."""
    return any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread())


def leave(code: int) -> None:
    """Flush stdout and stderr, then end the process with ``code`` at once (no teardown)."""
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    os._exit(code)
