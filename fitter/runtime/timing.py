"""Wall-clock stages of one run (load, initial guess, solves, errors, posterior, presets, report),
for the user's terminal and the fit JSON (``timings``).

The workflow and the fit engine mark their stages with :func:`stage`; nothing is recorded unless a
caller opened :func:`recording` (the CLI and batch tasks do), so library calls pay nothing.  Only
the outermost stage counts: the small fits a preset approximation runs inside ``export`` are
export time, not solve time.  Compilation is timed where it happens (:func:`add_compile`) and
reported beside the stages it belongs to.
"""
from __future__ import annotations

import contextlib
import time
from contextvars import ContextVar


class Timings:
    def __init__(self, listener=None):
        self.t0 = time.perf_counter()
        self.seconds: dict[str, float] = {}
        self.compile = 0.0
        self.depth = 0
        self.listener = listener

    def to_json(self) -> dict:
        return {"stages": {k: round(v, 4) for k, v in self.seconds.items()}, "compile": round(self.compile, 4),
                "total": round(time.perf_counter() - self.t0, 4)}

    def summary(self) -> str:
        """One line: every stage's wall time, the compile time within them, the total."""
        parts = [f"{k} {v:.2f} s" for k, v in self.seconds.items()]
        if self.compile:
            parts.append(f"(compile {self.compile:.2f} s of it)")
        return "time: " + ", ".join(parts) + f"; total {time.perf_counter() - self.t0:.2f} s"


_current: ContextVar[Timings | None] = ContextVar("fitter_timings", default=None)


@contextlib.contextmanager
def recording(listener=None):
    """Record the stages run inside; ``listener`` (optional) has ``begin(name)`` and
    ``end(name, seconds, detail)``."""
    t = Timings(listener)
    token = _current.set(t)
    try:
        yield t
    finally:
        _current.reset(token)


@contextlib.contextmanager
def stage(name: str):
    """Time the enclosed work as stage ``name``; the yielded dict takes a ``detail`` line
    (``"23 iterations, cost 1.2e-05"``) for the terminal."""
    info: dict = {}
    t = _current.get()
    if t is None or t.depth:
        yield info
        return
    t.depth += 1
    if t.listener is not None:
        t.listener.begin(name)
    start = time.perf_counter()
    try:
        yield info
    finally:
        dt = time.perf_counter() - start
        t.depth -= 1
        t.seconds[name] = t.seconds.get(name, 0.0) + dt
        if t.listener is not None:
            t.listener.end(name, dt, info.get("detail"))


def add_compile(seconds: float) -> None:
    t = _current.get()
    if t is not None and t.depth <= 1:
        t.compile += seconds


def current() -> Timings | None:
    return _current.get()


class TerminalProgress:
    """Stages on a terminal: a spinner for the running one, and a line for each finished one once
    the run has taken more than ``after`` seconds (a quick run prints nothing extra)."""

    def __init__(self, console, after: float = 1.0):
        self.console, self.after = console, after
        self.t0 = time.perf_counter()
        self.pending: list[str] = []
        self.status = None

    def begin(self, name: str) -> None:
        self._stop()
        self.status = self.console.status(f"{name} ...", spinner="dots")
        self.status.start()

    def end(self, name: str, seconds: float, detail: str | None) -> None:
        self._stop()
        line = f"  {name:<14} {seconds:7.2f} s" + (f"  {detail}" if detail else "")
        self.pending.append(line)
        if time.perf_counter() - self.t0 > self.after:
            for text in self.pending:
                self.console.print(text, highlight=False, markup=False)
            self.pending = []

    def _stop(self) -> None:
        if self.status is not None:
            self.status.stop()
            self.status = None
