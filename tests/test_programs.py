"""Compiled programs stored on disk (fitter.runtime.programs): a later process loads them instead of tracing,
lowering and compiling, gets the same numbers bit for bit, and never loads a program compiled for
something else."""
import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import Compiles

from fitter import synthetic
from fitter.fit import fit, solvers
from fitter.fit.engine import prepare, start_point
from fitter.fit.losses import LOSSES
from fitter.fit.problem import build_problem
from fitter.presets.approx import RADIANCE
from fitter.runtime import programs

pytestmark = pytest.mark.xdist_group("speed")

P = {"kd": [0.3, 0.2, 0.1], "ks": [0.8, 0.7, 0.5], "alpha": 0.2, "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]}
SPEC = "lambert+ggx*fresnel"


@pytest.fixture
def store(tmp_path, monkeypatch):
    """An empty store, and empty in-process executable caches: each fit below starts as a new
    process would (with JAX's own compilation cache warm, as on a user's machine)."""
    monkeypatch.setattr(programs, "folder", lambda: tmp_path / "traced")
    programs.forget()
    yield tmp_path / "traced"
    programs.forget()  # nothing loaded from this test's store outlives it


def _numbers(r):
    return ({n: (p.value, p.stderr, p.stderr_robust) for n, p in r.parameters.items()}, r.objective,
            r.statistics, r.metrics, r.noise, r.correlation)


@pytest.mark.slow(seconds=8)
def test_a_stored_program_is_loaded_not_traced_and_gives_the_same_numbers(store, monkeypatch):
    m = dataclasses.replace(synthetic.scattered_measurement(SPEC, P, n=3000, noise=0.03, seed=11), sigma=None)
    made = []  # what the fit compiles (the synthetic data's model values are stored already)
    monkeypatch.setattr(programs, "compile_flat",
                        lambda fn, args, options, f=programs.compile_flat: made.append(fn) or f(fn, args, options))
    before = set(store.glob("*" + programs.SUFFIX))
    first = fit(m, SPEC)  # no sigma columns: the noise is estimated, and the refit is a full solve
    assert first.noise["form"] == "auto"
    names = sorted(p.name for p in store.glob("*" + programs.SUFFIX))
    assert len(names) - len(before) == len(made) >= 9  # each compiled program is stored
    # the multi-start solve among them: on one chunk of data it is the coarse starts, every later
    # solve and the standard errors' pass (no second LM program, no sandwich program)
    made_names = {programs.program(f)[0].__qualname__ for f in made}
    assert "_lm_starts" in made_names and not {"_half_pass", "_half_sandwich"} & made_names

    def no_tracing(fn, args, options):
        raise AssertionError(f"{programs.program(fn)[0].__qualname__} was traced although it is stored")

    programs.forget()  # a new process's empty memory
    monkeypatch.setattr(programs, "compile_flat", no_tracing)
    with Compiles() as c:
        second = fit(m, SPEC)
    assert (c.events, c.traces) == ([], [])  # no compile, no cache load, no trace: executables from the store
    assert _numbers(second) == _numbers(first)
    assert sorted(p.name for p in store.glob("*" + programs.SUFFIX)) == names  # nothing new stored


@pytest.mark.slow(seconds=5)
def test_a_damaged_entry_is_a_miss_and_is_replaced(store):
    m = synthetic.scattered_measurement(SPEC, P, n=1500, noise=0.03, seed=12)
    first = fit(m, SPEC)
    entries = sorted(store.glob("*" + programs.SUFFIX))
    for i, p in enumerate(entries):
        p.write_bytes(b"" if i % 2 else b"\x80\x04 not a pickle")
    programs.forget()
    second = fit(m, SPEC)
    assert _numbers(second) == _numbers(first)
    assert all(p.stat().st_size > 1000 for p in entries)  # each was traced again and rewritten


def _problem(spec=SPEC, loss="l2", fix=None, n=1200, seed=13, **kw):
    m = synthetic.scattered_measurement(spec, P, n=n, noise=0.02, seed=seed)
    v, model, loss_obj, layout, guess = prepare(m, spec, loss, fix, None, (), 0)
    return build_problem(v, model, loss_obj, layout, **kw), jnp.asarray(start_point(layout, guess))


def test_the_key_changes_with_everything_the_trace_depends_on():
    prob, u = _problem()
    site = ("lm", solvers.SolverOptions())
    fn = solvers._cost
    base = programs.key(site, fn, (prob, u))
    assert base is not None
    # other data of the same shape: the same program
    other, u2 = _problem(seed=14)
    assert programs.key(site, fn, (other, u2)) == base
    # anything that changes the traced program changes the key
    changed = {
        "solver options": programs.key(("lm", solvers.SolverOptions(max_iter=7)), fn, (prob, u)),
        "call site": programs.key(("starts",), fn, (prob, u)),
        "function": programs.key(site, solvers._channel_costs, (prob, u)),
        "model": programs.key(site, fn, _problem("lambert+beckmann*fresnel")),
        "loss": programs.key(site, fn, _problem(loss="log")),
        "a loss of fitter's own outside the registry": programs.key(site, fn, _problem(loss=RADIANCE)),
        "fixed value": programs.key(site, fn, _problem(fix={"alpha": 0.3})),
        "another fixed value": programs.key(site, fn, _problem(fix={"alpha": 0.31})),
        "robust loss": programs.key(site, fn, (dataclasses.replace(prob, robust="huber"), u)),
        "sample bucket": programs.key(site, fn, _problem(n=40000)),
        "parameter vector": programs.key(site, fn, (prob, jnp.concatenate([u, u]))),
        "compile options": _with_options({"xla_cpu_use_fusion_emitters": True},
                                         lambda: programs.key(("starts",), fn, (prob, u))),
    }
    assert None not in changed.values()
    assert len(set(changed.values()) | {base}) == len(changed) + 1, changed


def test_a_small_problems_standard_errors_pass_is_the_multi_start_programs_own():
    """On a problem of one chunk the standard errors' terms (cost, J^T J and the sandwich's meat)
    come from the multi-start program's pass at its start: no step taken, the meat summed.  They
    equal the separate pass's to rounding; a solve's rows carry no meat (the branch is off), and
    a problem of several chunks keeps a program of its own."""
    prob, u = _problem(n=3000)
    u = np.asarray(u)
    key, fn, args = solvers.sandwich_call(prob, u)
    assert key == solvers.starts_program()[0]
    (us, cost, A, it, _, B), _, _ = solvers.compiled_call(key, fn, *args)
    assert int(it[0]) == 0 and np.array_equal(np.asarray(us[0]), u)  # the start's pass, no step
    want = [np.asarray(x) for x in jax.jit(lambda p, x: p.sandwich_terms(x))(prob, u)]
    for got, ref in zip((cost[0], A[0], B[0]), want, strict=True):
        np.testing.assert_allclose(np.asarray(got), ref, rtol=1e-12, atol=1e-14 * float(np.max(np.abs(ref))))
    assert np.max(np.abs(want[2])) > 0  # the meat was there to compare
    solve = solvers.starts_args(prob, np.stack([u] * solvers.STARTS), solvers.SolverOptions(max_iter=3))
    *_, it, _, B_solve = solvers.compiled_call(key, fn, *solve)[0]
    assert np.all(np.asarray(it) > 0) and not np.any(np.asarray(B_solve))
    big, u_big = _problem(n=40000)
    assert solvers.sandwich_call(big, np.asarray(u_big))[0] == ("sandwich",)


@pytest.mark.slow(seconds=8)
def test_a_large_problems_passes_in_halves_sum_to_the_whole_and_its_solve_takes_the_loops_steps():
    """A problem of several chunks makes each pass in two halves (every other chunk), one thread
    each: the halves' sums are the whole pass's to rounding (the normal equations, the sandwich's
    terms, the channel costs), and fitter's LM driven from the host over them takes the compiled
    loop's steps, held elements included: the same iterations, outcome and optimum."""
    from fitter.fit.lm import holding

    prob, u = _problem(n=40000)
    assert not solvers.one_chunk(prob) and prob.td.shape[1] // prob.chunk >= 8
    u = np.asarray(u)

    def close(got, want, what):
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want), strict=True):
            b = np.asarray(b)
            np.testing.assert_allclose(np.asarray(a), b, rtol=1e-11, atol=1e-13 * float(np.max(np.abs(b))), err_msg=what)

    whole = jax.jit(lambda p, x: p.normal_equations(x))(prob, u)
    close(solvers.halves_call(("pass",), solvers._half_pass, prob, u)[0], whole, "normal equations")
    close(solvers.sandwich_jit(prob, u), jax.jit(lambda p, x: p.sandwich_terms(x))(prob, u), "sandwich")
    close(solvers.channel_costs_jit(prob, u), jax.jit(lambda p, x: p.channel_costs(x))(prob, u), "channel costs")
    assert np.max(np.abs(np.asarray(whole[2]))) > 0  # a gradient to compare: not the optimum
    o = solvers.SolverOptions()
    for keep in (np.ones(u.size), np.where(np.arange(u.size) == 6, 0.0, 1.0)):  # alpha held
        loop = jax.jit(lambda p, x, k: solvers.run_lm(holding(p.normal_equations, k), x, o))(prob, u, keep)
        host = solvers.lm_solve(prob, u, o, keep)
        assert host.iterations == int(loop[3]) > 3 and host.converged and solvers.converged(loop[4])
        np.testing.assert_allclose(host.u, np.asarray(loop[0]), rtol=1e-9, atol=1e-9)
        assert host.u[6] == u[6] or keep[6] == 1


def _with_options(quick, fn):
    saved = programs.QUICK_OPTIONS
    programs.QUICK_OPTIONS = quick
    try:
        return fn()
    finally:
        programs.QUICK_OPTIONS = saved


@pytest.mark.slow(seconds=27)
def test_quick_compile_options_change_no_result():
    """The fit path's programs compiled with the CPU's and the quick options
    (:data:`fitter.runtime.programs.CPU_OPTIONS`, :data:`~fitter.runtime.programs.QUICK_OPTIONS`) and
    with XLA's defaults compute the same thing: the options choose how XLA emits code.  On the
    fit's own problems, for two models: a pass's normal equations and the standard errors' terms
    agree to rounding (a few units in the last place: the emitters may order a sum differently), and
    the coarse multi-start solve ends at the same optimum within its tolerance (relative, for an
    unbounded coordinate thousands of units out: a parameter pressed against its bound)."""
    o = solvers.SolverOptions(max_iter=60, ftol=1e-10, xtol=1e-10, gtol=1e-10)

    def coarse(p, xs):
        return jax.vmap(lambda x: solvers.run_lm(p.normal_equations, x, o))(xs)

    for spec, loss in ((SPEC, "ngan"), ("lambert+beckmann*fresnel", "log")):
        prob, u = _problem(spec, loss, n=5000)
        us = jnp.stack([u, u + 0.3, u - 0.2])
        sites = {"normal equations": (lambda p, x: p.normal_equations(x), (prob, u)),
                 "sandwich": (lambda p, x: p.sandwich_terms(x), (prob, u)),
                 "coarse": (coarse, (prob, us))}
        got = {}
        for name, (fn, args) in sites.items():
            leaves, tree = jax.tree_util.tree_flatten(args)
            lowered = jax.jit(lambda *xs, fn=fn, tree=tree: jax.tree_util.tree_leaves(
                fn(*jax.tree_util.tree_unflatten(tree, xs)))).lower(*leaves)
            got[name] = [[np.asarray(x) for x in lowered.compile(opts)(*leaves)]
                         for opts in (programs.STORE_OPTIONS, programs.compile_options(("starts",)))]
        for name in ("normal equations", "sandwich"):
            for a, b in zip(*got[name], strict=True):
                np.testing.assert_allclose(b, a, rtol=0, atol=1e-14 * float(np.max(np.abs(a))), err_msg=f"{spec} {name}")
        (u_d, c_d, *_, res_d), (u_q, c_q, *_, res_q) = got["coarse"]
        assert all(solvers.converged(r) for r in (*res_d, *res_q))
        np.testing.assert_allclose(c_q, c_d, rtol=1e-9)
        np.testing.assert_allclose(u_q, u_d, rtol=1e-9, atol=1e-6)
    if jax.default_backend() == "cpu":
        assert programs.compile_options(("starts",)) != programs.compile_options(("pass",))  # the test compared something


def test_an_option_the_jaxlib_does_not_know_falls_back_to_its_defaults(store, monkeypatch):
    """An older jaxlib without the quick option still compiles every program (with its defaults)
    and computes the same values."""
    monkeypatch.setattr(programs, "QUICK_OPTIONS", {"xla_cpu_no_such_option_in_any_jaxlib": True})
    prob, u = _problem()
    assert np.isfinite(float(solvers.cost_jit(prob, np.asarray(u))))  # a stored program, compiled anyway
    assert list(store.glob("*" + programs.SUFFIX))


def test_code_from_outside_fitter_is_never_stored():
    prob, u = _problem()
    mine = dataclasses.replace(LOSSES["l2"], transform=lambda rho, c: rho * 2.0)  # same name, other code
    assert programs.key(("cost",), solvers._cost, (dataclasses.replace(prob, loss=mine), u)) is None
    assert programs.key(("cost",), solvers._cost, (prob, u, "a string")) is None


def test_a_program_that_cannot_be_stored_is_traced_once_per_process(store, monkeypatch):
    """A host callback cannot be serialised: the first process marks the key, and a later one goes
    straight to the ordinary compile (one trace, not a failed store and then a second trace)."""
    prob, u = _problem()

    def with_callback(p, x):
        return jax.pure_callback(lambda a: np.asarray(a) * 2.0, jax.ShapeDtypeStruct(x.shape, x.dtype), x)

    stored = set(store.glob("*" + programs.SUFFIX))  # building the problem stored its small programs
    out, _, _ = solvers.compiled_call(("callback",), with_callback, prob, u)
    np.testing.assert_array_equal(np.asarray(out), 2.0 * np.asarray(u))
    assert list(store.glob("*" + programs.REFUSED)) and set(store.glob("*" + programs.SUFFIX)) == stored
    programs.forget()
    monkeypatch.setattr(programs, "compile_flat", lambda fn, args, options: pytest.fail("store tried again"))
    out, _, _ = solvers.compiled_call(("callback",), with_callback, prob, u)
    np.testing.assert_array_equal(np.asarray(out), 2.0 * np.asarray(u))


def test_the_code_digest_changes_with_any_source_file(tmp_path):
    import shutil
    from pathlib import Path

    import fitter

    pkg = Path(fitter.__file__).parent
    shutil.copytree(pkg, tmp_path / "fitter", ignore=shutil.ignore_patterns("__pycache__"))
    copy = tmp_path / "fitter"
    assert programs.digest(copy) == programs.digest(pkg) == programs.code_digest()
    lobes = copy / "models" / "lobes.py"
    lobes.write_text(lobes.read_text() + "\n# an edit in place\n")
    edited = programs.digest(copy)
    (copy / "models" / "new_lobe.py").write_text("")
    assert len({programs.code_digest(), edited, programs.digest(copy)}) == 3


def test_the_key_names_the_host_cpu(monkeypatch):
    """An executable is machine code for one CPU: a folder shared by other machines (a cluster's
    home directory) must never hand it to a CPU with other instruction-set flags."""
    prob, u = _problem()
    site, fn = ("cost",), solvers._cost
    here = programs.key(site, fn, (prob, u))
    monkeypatch.setattr(programs, "host_cpu", lambda: "another cpu")
    assert programs.key(site, fn, (prob, u)) not in (None, here)


_LAPACK_CHILD = """
import sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from fitter.runtime import programs
from pathlib import Path
programs.folder = lambda: Path(sys.argv[1])

@programs.jit
def solve(m, b):  # LAPACK custom calls (potrf, trsm) in the executable
    return jax.scipy.linalg.solve(m, b, assume_a="pos")

m = np.array([[4.0, 1.0], [1.0, 3.0]])
print(repr(np.asarray(solve(m, np.array([1.0, 2.0]))).tolist()))
"""


def test_an_executable_calling_lapack_runs_in_a_process_that_lowered_nothing(tmp_path):
    """XLA's CPU LAPACK kernels are loaded when jax lowers a linear-algebra call; a process that
    only loads a stored executable never lowers one, and the executable crashed (SIGSEGV) until
    the store loaded them first."""
    import subprocess
    import sys

    runs = [subprocess.run([sys.executable, "-c", _LAPACK_CHILD, str(tmp_path)], capture_output=True, text=True,
                           timeout=300) for _ in range(2)]  # the first stores, the second only loads
    assert [r.returncode for r in runs] == [0, 0], runs[-1].stderr[-2000:]
    assert len(list(tmp_path.glob("*" + programs.SUFFIX))) == 1
    want = np.linalg.solve([[4.0, 1.0], [1.0, 3.0]], [1.0, 2.0])
    for r in runs:
        np.testing.assert_allclose(eval(r.stdout.strip()), want, rtol=1e-14)


def test_stored_jit_under_a_trace_and_with_an_undescribed_static_is_plain_jit(store):
    @programs.jit(static_argnums=0)
    def scaled(k, x):
        return k.factor * x if hasattr(k, "factor") else k * x

    x = np.arange(3.0)
    np.testing.assert_array_equal(np.asarray(scaled(2.0, x)), 2.0 * x)
    assert len(list(store.glob("*" + programs.SUFFIX))) == 1  # a float static: described, stored
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda y: scaled(3.0, y))(x)), 3.0 * x)  # under a trace

    class Factor:  # no trace_key: kept in memory only
        factor = 4.0

    np.testing.assert_array_equal(np.asarray(scaled(Factor(), x)), 4.0 * x)
    assert len(list(store.glob("*" + programs.SUFFIX))) == 1


def test_one_memory_keeps_the_most_recent_and_waits_for_what_is_made_ahead():
    """The process's one executable cache: it keeps its ``size`` most recently used (an older one is
    made again), a key made ahead on a thread is waited for and never made twice, a maker that
    fails on the thread is made by the call, and a maker returning None keeps nothing."""
    import threading

    memory = programs.Memory(2)
    made: list = []

    def maker(name, fail=False):
        def make():
            made.append((name, threading.current_thread().name))
            if fail:
                raise RuntimeError("no")
            return name.upper()
        return make

    assert memory.get(("a",), maker("a")) == ("A", True)
    assert memory.get(("b",), maker("b")) == ("B", True)
    assert memory.get(("a",), maker("a")) == ("A", False)  # held: a is now the most recent
    assert memory.get(("c",), maker("c")) == ("C", True)  # drops b, the least recently used
    assert memory.get(("b",), maker("b"))[1] and memory.get(("a",), maker("a"))[1]  # b made again, then a
    made.clear()
    memory.compile_ahead([(("d",), maker("d")), (("e",), maker("e", fail=True))])
    assert memory.get(("d",), maker("d")) == ("D", True)
    with pytest.raises(RuntimeError):
        memory.get(("e",), maker("e", fail=True))
    memory.join()
    assert made == [("d", "fitter compile ahead"), ("e", "fitter compile ahead"), ("e", "MainThread")]
    assert not memory.ahead
    assert memory.get(("f",), lambda: None) == (None, True) and memory.get(("f",), lambda: None)[1]


def test_a_bound_program_computes_what_the_call_does_for_any_shape(store):
    """``bind`` fixes every argument but one: the bound function equals NumPy's value and the full
    call for each shape of the free argument (each its own executable), also with a static
    argument that has no description (the ordinary jitted call)."""
    @programs.jit(static_argnums=0)
    def affine(k, a, x, b):
        return (k.factor if hasattr(k, "factor") else k) * (a @ x) + b

    a, b = np.arange(6.0).reshape(2, 3), np.array([1.5])

    class Factor:
        factor = 0.5

    for k, factor in ((2.0, 2.0), (Factor(), 0.5)):
        f = affine.bind(k, a, None, b, vary=2)
        for x in (np.array([1.0, 2.0, 3.0]), np.arange(12.0).reshape(3, 4) / 7, np.array([-1.0, 0.0, 4.0])):
            np.testing.assert_allclose(np.asarray(f(x)), factor * (a @ x) + b, rtol=1e-14)
            np.testing.assert_array_equal(np.asarray(f(x)), np.asarray(affine(k, a, x, b)))


_JAX_CACHE_CHILD = """
import sys
from pathlib import Path
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
from fitter.runtime import cache, programs
cache.enable()  # FITTER_CACHE_DIR: JAX's cache, shared by the three processes
programs.folder = lambda: Path(sys.argv[2])
hits = []
jax.monitoring.register_event_listener(lambda e, **k: hits.append(e) if e.endswith("cache_hits") else None)
if sys.argv[1] == "old":  # an older fitter: the ordinary compile, written to JAX's cache too
    programs._compile_fresh = lambda lowered, options: (lowered.compile(), True)

@programs.jit
def shifted(x):
    return jax.numpy.exp(x) * 3.0 - x / 7.0

x = np.linspace(0.0, 1.0, 37)
print(repr(np.asarray(shifted(x)).tolist()), len(hits))
if sys.argv[1] == "old":
    for p in Path(sys.argv[2]).glob("*" + programs.SUFFIX):
        p.unlink()  # its store is gone (evicted, cleared), JAX's cache keeps the program
"""


def test_a_program_in_jax_cache_is_compiled_afresh_for_the_store(tmp_path):
    """JAX's cache may hold a program (an older fitter of the same release wrote it).  Serialised
    again, the executable it gives back lacks its kernels, and a process loading that entry failed
    ("Function ... not found").  The store's compile has a JAX cache key of its own, so it never
    gets that executable: the entry it writes runs in a third process."""
    import subprocess
    import sys

    env = {**os.environ, "FITTER_CACHE_DIR": str(tmp_path / "xla")}
    runs = []
    for mode in ("old", "new", "load"):
        runs.append(subprocess.run([sys.executable, "-c", _JAX_CACHE_CHILD, mode, str(tmp_path / "store")], env=env,
                                   capture_output=True, text=True, timeout=300))
        assert runs[-1].returncode == 0, runs[-1].stderr[-2000:]
        if mode == "old":
            assert list((tmp_path / "xla").rglob("*-cache")) and not list((tmp_path / "store").glob("*" + programs.SUFFIX))
    assert runs[1].stdout.split()[-1] == "0"  # the store's compile: no JAX cache hit
    assert len(list((tmp_path / "store").glob("*" + programs.SUFFIX))) == 1
    x = np.linspace(0.0, 1.0, 37)
    for r in runs:
        np.testing.assert_allclose(eval(r.stdout.rsplit(" ", 1)[0]), np.exp(x) * 3.0 - x / 7.0, rtol=1e-15)


def test_an_executable_from_jax_cache_is_used_but_not_stored(store, monkeypatch):
    """The safety net under that: should JAX's cache answer the store's compile after all, the
    executable is used, not stored, and the program not marked as unstorable."""
    from fitter.runtime import cache

    assert cache.enable() is not None  # the run's JAX cache (conftest)

    @programs.jit
    def shifted(x):
        return jax.numpy.exp(x) * 3.0 - x / 7.0

    x = np.linspace(0.0, 1.0, 37)
    want = np.exp(x) * 3.0 - x / 7.0
    monkeypatch.setattr(programs, "STORE_OPTIONS", {})  # the store's compile under the ordinary key
    monkeypatch.setattr(programs, "QUICK_OPTIONS", {})
    monkeypatch.setattr(programs, "CPU_OPTIONS", {})
    writing = programs._compile_fresh
    monkeypatch.setattr(programs, "_compile_fresh", lambda lowered, options: (lowered.compile(), True))  # writes JAX's cache
    np.testing.assert_allclose(np.asarray(shifted(x)), want, rtol=1e-15)
    for p in store.glob("*" + programs.SUFFIX):
        p.unlink()
    programs.forget()
    monkeypatch.setattr(programs, "_compile_fresh", writing)
    with Compiles() as c:
        got = np.asarray(shifted(x))
    assert "/jax/compilation_cache/cache_hits" in c.events  # it did come from JAX's cache
    np.testing.assert_allclose(got, want, rtol=1e-15)
    assert not list(store.glob("*" + programs.SUFFIX)) and not list(store.glob("*" + programs.REFUSED))


def test_code_from_outside_fitter_is_keyed_by_its_bytecode():
    """A function that is not fitter's own (the source digest does not cover it) is told apart by
    its bytecode and constants: an edit under the same name never loads the old program."""
    prob, u = _problem()

    def a(p, x):
        return x * 2.0

    def b(p, x):
        return x * 3.0

    b.__qualname__ = a.__qualname__
    assert programs.key(("x",), a, (prob, u)) != programs.key(("x",), b, (prob, u))


def test_a_functions_key_is_the_same_for_the_same_code_in_another_process():
    """Nested code (a comprehension, a lambda) is keyed by its bytecode, not by its ``repr``, which
    names a memory address: the same source compiled twice (as in two processes) gives one key,
    and a change inside the nested code gives another."""
    src = "def f(p, x):\n    g = lambda y: y * {k}\n    return sum([g(x) for _ in range(2)])\n"

    def make(k):
        ns: dict = {}
        exec(compile(src.format(k=k), "<outside fitter>", "exec"), ns)
        return ns["f"]

    one, two, other = make(2.0), make(2.0), make(3.0)
    assert one.__code__ is not two.__code__ and repr(one.__code__.co_consts) != repr(two.__code__.co_consts)
    assert programs.bytecode(one.__code__) == programs.bytecode(two.__code__) != programs.bytecode(other.__code__)
    prob, u = _problem()
    assert programs.key(("x",), one, (prob, u)) == programs.key(("x",), two, (prob, u)) != programs.key(("x",), other, (prob, u))


@pytest.mark.slow(seconds=13)
def test_a_jaxopt_solve_stops_at_its_own_tolerance_after_another_problem_of_the_same_shapes(store):
    """jaxopt's tolerance is scaled by each problem's cost: a solve of data 1e6 times larger, of the
    same shapes, run first, must not lend the next solve its (1e12 times looser) tolerance."""
    spec = "lambert+blinn-phong"
    truth = {"kd": [0.3, 0.2, 0.1], "ks": [0.8, 0.7, 0.5], "rough": 0.07}
    small = synthetic.scattered_measurement(spec, truth, n=300, seed=3)
    large = dataclasses.replace(small, values=small.values * 1e6)
    for solver in ("jaxopt-lm", "jaxopt-lbfgsb"):
        fit(large, spec, solver=solver, noise="none", coarse_starts=0, init={"rough": 0.1})
        r = fit(small, spec, solver=solver, noise="none", coarse_starts=0, init={"rough": 0.1})
        assert r.solver["converged"], (solver, r.solver["message"])
        assert abs(r.parameters["rough"].value - 0.07) < 1e-4 * 0.07, (solver, r.parameters["rough"].value)


def test_a_program_that_closes_over_values_is_refused_and_static_values_are_keyed():
    import functools

    prob, u = _problem()
    g = 1e-3

    def closure(p, x):
        return p.cost(x) * g

    assert programs.key(("x",), closure, (prob, u)) is None  # never stored
    with pytest.raises(TypeError, match="closes over values"):
        solvers.compiled_call(("x",), closure, prob, u)
    one = programs.key(("x",), functools.partial(solvers._optx_solve, "lm", solvers.SolverOptions()), (prob, u))
    two = programs.key(("x",), functools.partial(solvers._optx_solve, "lm", solvers.SolverOptions(gtol=1e-6)), (prob, u))
    assert None not in (one, two) and one != two


def test_a_traced_librarys_version_change_misses_the_store(monkeypatch):
    """optimistix's code is in the stored programs: another version of it (or of equinox, lineax,
    jaxopt, jaxtyping) means another release folder and other keys, so nothing stored is reused."""
    from fitter.runtime import cache

    prob, u = _problem()
    site = ("lm", solvers.SolverOptions())
    before_key, before_folder = programs.key(site, solvers._cost, (prob, u)), cache.version_key()
    versions = dict(cache.library_versions())
    for name in cache.TRACED_LIBRARIES:
        changed = tuple((n, v + ".post1" if n == name else v) for n, v in versions.items())
        monkeypatch.setattr(cache, "library_versions", lambda changed=changed: changed)
        assert cache.version_key() != before_folder, name
        assert programs.key(site, solvers._cost, (prob, u)) != before_key, name
    monkeypatch.undo()
    assert programs.key(site, solvers._cost, (prob, u)) == before_key


def test_the_store_keeps_the_most_recently_used_entries_within_its_limits(tmp_path, monkeypatch):
    """Past either limit (entries, bytes) the least recently used entries go, whatever order they
    were written in: a loaded entry counts as used (its time is touched), and one written last
    stays.  Under the limits nothing goes (a suite's several hundred programs all stay)."""
    import time

    where = tmp_path / "traced"
    blob = b"x" * 1000
    names = [f"{i:064x}" for i in range(6)]
    for i, name in enumerate(names):
        assert programs.store(where, name, blob) is not None
        os.utime(where / (name + programs.SUFFIX), (time.time() - 100 + i, time.time() - 100 + i))
    assert len(list(where.glob("*" + programs.SUFFIX))) == 6  # within the limits: all kept
    assert programs.load(where, names[0]) is None  # not an executable: a miss, and removed
    monkeypatch.setattr(programs, "MAX_ENTRIES", 3)
    os.utime(where / (names[1] + programs.SUFFIX))  # used just now
    programs.store(where, "f" * 64, blob)
    kept = sorted(p.stem for p in where.glob("*" + programs.SUFFIX))
    assert kept == sorted([names[1], names[5], "f" * 64]), kept
    monkeypatch.setattr(programs, "MAX_ENTRIES", 100)
    monkeypatch.setattr(programs, "MAX_BYTES", 2 * (len(programs.MAGIC) + 32 + len(blob)))
    programs.store(where, "e" * 64, blob)
    kept = sorted(p.stem for p in where.glob("*" + programs.SUFFIX))
    assert kept == sorted(["e" * 64, "f" * 64]), kept


@pytest.mark.slow(seconds=10)
def test_a_fit_that_searches_other_basins_loads_every_program_from_the_store(store):
    """A channel at k's bound 0 sends the fit through the per-channel Fresnel scan
    (fitter.fit.basins): its programs are stored too, so a new process (JAX's in-memory caches
    cleared as well, where a plain ``jax.jit`` would keep its executable) traces and compiles
    nothing there either."""
    p = {**P, "k": [3.5, 2.6, 0.0]}
    m = dataclasses.replace(synthetic.scattered_measurement(SPEC, p, n=3000, noise=0.03, seed=11), sigma=None)
    first = fit(m, SPEC)
    assert "start from a per-channel Fresnel scan" in first.solver["basins"]["tried"]
    programs.forget()
    jax.clear_caches()
    with Compiles() as c:
        second = fit(m, SPEC)
    assert (c.events, c.traces) == ([], [])
    assert _numbers(second) == _numbers(first)
