"""fitter.runtime.prewarm: the later stages' modules imported on a thread once the fit lets it, and
joined before they are used."""
import sys
import time

from fitter.runtime import prewarm
from fitter.settings import validated
from fitter.workflow import later_modules


def _probe(tmp_path, name):
    (tmp_path / f"{name}.py").write_text("import threading\nTHREAD = threading.current_thread().name\n")
    return name


def test_modules_are_imported_on_the_thread_only_after_go(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    a, b = _probe(tmp_path, "fitter_probe_a"), _probe(tmp_path, "fitter_probe_b")
    try:
        prewarm.start([a, "fitter_no_such_module", b])
        time.sleep(0.3)
        assert a not in sys.modules, "imported before go(): it would slow the work before the solves"
        prewarm.go()
        prewarm.wait()
        # a module that does not import is skipped; the ones after it are still imported
        assert sys.modules[a].THREAD == sys.modules[b].THREAD == "fitter prewarm"
        assert "fitter_no_such_module" not in sys.modules
    finally:
        for n in (a, b):
            sys.modules.pop(n, None)


def test_wait_lets_a_thread_go_that_nothing_released(tmp_path, monkeypatch):
    """Where no fit called ``go`` (a caller of ``finish`` with a result from elsewhere), ``wait``
    releases the thread itself and joins it: the modules are there, and nothing hangs."""
    monkeypatch.syspath_prepend(str(tmp_path))
    c = _probe(tmp_path, "fitter_probe_c")
    try:
        prewarm.start([c])
        t0 = time.perf_counter()
        prewarm.wait()
        assert c in sys.modules and time.perf_counter() - t0 < 30
        prewarm.start([c])  # all loaded: no thread
        assert not prewarm._THREADS
    finally:
        sys.modules.pop(c, None)


def test_a_second_start_while_a_thread_waits_adds_none(tmp_path, monkeypatch):
    """A sweep fits several models, and each fit asks for the same modules: one thread imports them."""
    monkeypatch.syspath_prepend(str(tmp_path))
    d = _probe(tmp_path, "fitter_probe_d")
    try:
        prewarm.start([d])
        prewarm.start([d])
        assert len(prewarm._THREADS) == 1
        prewarm.wait()
        assert d in sys.modules and not prewarm._THREADS
    finally:
        sys.modules.pop(d, None)


def test_later_modules_follow_the_settings():
    assert later_modules(validated()) == []
    report = later_modules(validated(report=True))
    assert "matplotlib.figure" in report and "fitter.report" in report and "mitsuba" not in report
    assert "mitsuba" in later_modules(validated(report=True, exports=["mitsuba"]))
    assert later_modules(validated(exports=["json"])) == ["fitter.presets"]
    assert "emcee" in later_modules(validated(uncertainty="mcmc"))
