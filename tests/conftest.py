import atexit
import os
import shutil
import tempfile
from pathlib import Path

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)
os.environ.setdefault("MPLBACKEND", "Agg")
# one compilation cache for the whole run (this process and every CLI subprocess), never the
# user's own; a developer may point FITTER_CACHE_DIR at a lasting folder to reuse it across runs
if "FITTER_CACHE_DIR" not in os.environ:
    os.environ["FITTER_CACHE_DIR"] = tempfile.mkdtemp(prefix="fitter-test-cache-")
    atexit.register(shutil.rmtree, os.environ["FITTER_CACHE_DIR"], True)
# the test processes are fitter's own, as the command's is: JAX's cache there too (a library
# user's process, where a fit changes no JAX setting, is tested in a subprocess: test_speed.py)
from fitter.runtime import cache  # noqa: E402

cache.own_process()

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
DATA = ROOT / "data"


@pytest.fixture
def shared():
    if not SHARED.is_dir():
        pytest.skip("../shared/data is absent (a user's fresh clone does not have it)")
    return SHARED


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def pytest_collection_modifyitems(items):
    """The long tests first (stable order otherwise): on several workers they then run side by side
    from the start instead of ending the run one after another.  A slow mark that states a few
    seconds (``@pytest.mark.slow(seconds=5)``) only keeps a test out of the ``-m "not slow"``
    development lane; putting those first too made the full run longer (three heavy tests then
    met each other on the two workers)."""
    def first(item):
        mark = item.get_closest_marker("slow")
        return 0 if mark is not None and float(mark.kwargs.get("seconds", 60)) >= 10 else 1

    items.sort(key=first)


def materialx_document(text: str):
    """A MaterialX document read from ``text`` with the standard data libraries imported, after
    it validates (the check every MaterialX preset test makes)."""
    mx = pytest.importorskip("MaterialX", reason="the test extra installs materialx")
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    doc = mx.createDocument()
    doc.importLibrary(lib)
    mx.readFromXmlString(doc, text)
    ok, msg = doc.validate()
    assert ok, msg
    return doc


class Compiles:
    """Counts XLA compilations and persistent-cache loads while active (both mean a new executable),
    and, apart, traces to a jaxpr (``traces``: a program fitter.runtime.programs stores is loaded without one)."""

    def __init__(self):
        self.on, self.events, self.traces = False, [], []
        jax.monitoring.register_event_duration_secs_listener(self._duration)
        jax.monitoring.register_event_listener(self._event)

    def _duration(self, name, secs, **kw):
        if self.on and name == "/jax/core/compile/backend_compile_duration":
            self.events.append(name)
        if self.on and name == "/jax/core/compile/jaxpr_trace_duration":
            self.traces.append(kw.get("fun_name", name))

    def _event(self, name, **kw):
        if self.on and name == "/jax/compilation_cache/cache_hits":
            self.events.append(name)

    def __enter__(self):
        self.events, self.traces, self.on = [], [], True
        return self

    def __exit__(self, *exc):
        self.on = False


def run_main(args, capsys) -> tuple[int, str, str]:
    """fitter's CLI in this process: its exit code, stdout and stderr."""
    from fitter.cli import main

    try:
        main([str(a) for a in args])
        code = 0
    except SystemExit as e:
        code = e.code or 0
    out = capsys.readouterr()
    return int(code), out.out, out.err
