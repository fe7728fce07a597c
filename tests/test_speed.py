"""Compile once: bucketed shapes (padding that changes no result), no recompilation for a second
table size, and the persistent compilation cache (fitter.runtime.cache, `brdf-fit cache`).  Speed itself is
measured in benchmarks/, never asserted here."""
import dataclasses
import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import Compiles

from fitter import synthetic
from fitter.fit import fit, problem
from fitter.models.model import parse_model
from fitter.runtime import cache, programs, shapes

pytestmark = pytest.mark.xdist_group("speed")  # its module fixture is computed once

P = {"kd": [0.3, 0.2, 0.1], "ks": [0.8, 0.7, 0.5], "alpha": 0.2, "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]}
SPEC = "lambert+ggx*fresnel"


def test_buckets_cover_and_waste_little():
    sizes = np.unique(np.r_[np.arange(1, 5000, 7), np.geomspace(5000, 3e6, 400).astype(int)])
    b = np.array([shapes.bucket(n) for n in sizes])
    assert np.all(b >= sizes) and np.all(np.diff(b) >= 0)
    big = sizes > 16 * shapes.CHUNK
    assert np.all(b[big] % shapes.CHUNK == 0) and np.all(b[big] / sizes[big] <= 1.0625 + 1e-12)
    assert np.all(b[~big] / sizes[~big] <= np.maximum(2.0, 256.0 / sizes[~big]))
    # a few executables serve every size: 1,000 sizes from 1 to 3 million fall in about 80 buckets
    assert len(set(b)) < 100


def test_fine_buckets_cover_waste_at_most_an_eighth_and_give_the_same_cost():
    """The posterior's finer padding: every size covered, at most 12.5% (or 31 rows) of padding,
    and the cost of a problem padded either way is the same number."""
    sizes = np.arange(1, 20000)
    b = np.array([shapes.fine_bucket(n) for n in sizes])
    assert np.all(b >= sizes) and np.all(np.diff(b) >= 0)
    assert np.all((b - sizes <= 31) | (b / sizes <= 1.125 + 1e-12))
    m = synthetic.scattered_measurement(SPEC, P, n=1200, noise=0.03, seed=5)
    from fitter.fit.engine import prepare, start_point
    from fitter.fit.solvers import cost_jit

    v, model, loss, layout, guess = prepare(m, SPEC, "l2", None, None, (), 0)
    u = start_point(layout, guess)
    coarse, fine = (problem.build_problem(v, model, loss, layout, fine=f) for f in (False, True))
    assert fine.td.shape[1] == shapes.fine_bucket(v.n_samples) < coarse.td.shape[1]
    np.testing.assert_allclose(float(cost_jit(fine, u)), float(cost_jit(coarse, u)), rtol=1e-13)


@pytest.fixture(scope="module")
def compiles():
    return Compiles()


def test_a_second_table_size_compiles_nothing(compiles):
    """Two tables of different sizes in one bucket: the second fit (guess, coarse starts, noise
    model, solve, errors, metrics) runs entirely on executables the first one made."""
    a = synthetic.scattered_measurement(SPEC, P, n=2600, noise=0.03, seed=1)
    b = synthetic.scattered_measurement(SPEC, P, n=3700, noise=0.03, seed=2)
    assert a.n_valid != b.n_valid and shapes.bucket(a.n_valid) == shapes.bucket(b.n_valid)
    fit(a, SPEC)
    with compiles as c:
        r = fit(b, SPEC)
    assert r.verdict["grade"] != "inadequate"
    assert c.events == [], f"{len(c.events)} compilations for a second table size"


@pytest.mark.slow(seconds=5)
def test_padding_changes_no_result(monkeypatch):
    """Three more chunks of zero-weight padding: every number of the result is bit for bit the same
    (the sums gain exact zeros, the chunks keep their size)."""
    m = synthetic.scattered_measurement(SPEC, P, n=20000, noise=0.03, seed=3)  # 2 chunks: a real loop
    base = fit(m, SPEC, coarse_starts=0)
    orig = shapes.bucket
    monkeypatch.setattr(problem, "bucket", lambda n: orig(n) + 3 * min(shapes.CHUNK, orig(n)))
    monkeypatch.setattr(problem, "chunk_size", lambda n: min(problem.PASS_CHUNK, orig(n)))  # the base fit's chunks
    padded = fit(m, SPEC, coarse_starts=0)
    assert problem.bucket(m.n_valid) > orig(m.n_valid)
    for name, p in base.parameters.items():
        q = padded.parameters[name]
        assert (q.value, q.stderr, q.stderr_robust) == (p.value, p.stderr, p.stderr_robust), name
    assert padded.statistics == base.statistics and padded.metrics == base.metrics
    assert padded.objective == base.objective and padded.correlation == base.correlation


@pytest.mark.slow(seconds=15)
def test_a_cos_d_table_changes_no_result():
    """A MERL table's rows share few values of cos_d, so its features keep a table of them and
    every Fresnel factor is gathered from it; the cost, the normal equations, the sandwich's
    meat, the residual vector and the model values equal those computed row by row.  Scattered
    directions keep no table."""
    from conftest import DATA

    from fitter import load
    from fitter.fit.engine import prepare

    m = load(DATA / "gold-ggx.binary.gz").valid().subsample(20000, 0)
    v, model, loss, layout, guess = prepare(m, "lambert+ggx*fresnel+ggx*dielectric", "ngan", None, None, (), 0)
    tabled = problem.build_problem(v, model, loss, layout)
    f = tabled.feats
    assert f.d_table is not None and f.d_index is not None
    assert 4 * f.d_table.shape[0] <= f.cos_d.shape[0]
    np.testing.assert_array_equal(np.asarray(f.d_table)[np.asarray(f.d_index)], np.asarray(f.cos_d))
    rows = dataclasses.replace(tabled, feats=dataclasses.replace(f, d_index=None, d_table=None))
    u = jax.numpy.asarray(layout.pack(guess))
    for name, fn in (("normal equations", lambda p: p.normal_equations(u)), ("sandwich", lambda p: p.sandwich_terms(u)),
                     ("residuals", lambda p: p.residuals(u)),
                     ("model", lambda p: p.model.eval_features(layout.unpack(u), p.feats))):
        got, want = (jax.tree.leaves(jax.jit(fn)(p)) for p in (tabled, rows))
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=0, err_msg=name)
    scattered = synthetic.scattered_measurement(SPEC, P, n=20000, seed=3)
    assert problem.padded_features(scattered).d_table is None


def test_model_on_padded_rows_equals_traced_evaluation():
    model = parse_model(SPEC, 3)
    m = synthetic.scattered_measurement(SPEC, P, n=777, seed=4)
    direct = model(P, m.wi, m.wo)
    under_trace = jax.jit(lambda wi, wo: model(P, wi, wo))(m.wi, m.wo)  # tracers: evaluated unpadded
    assert direct.shape == (m.n_samples, 3)
    # XLA compiles the two shapes (a padded block of 16,384 rows, 777 rows) to different loops,
    # whose float64 pow and exp may differ in the last bits (2e-14 seen): rounding, not rows mixed
    np.testing.assert_allclose(direct, np.asarray(under_trace), rtol=1e-13, atol=0)


def _brdf(*args, env):
    return subprocess.run([sys.executable, "-m", "fitter.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=600)


def _entries(folder):
    """JAX's cache entries and fitter's stored programs (fitter.runtime.programs): every executable on disk."""
    return sorted(p.name for p in [*folder.rglob("*-cache"), *folder.rglob("*" + programs.SUFFIX)])


@pytest.mark.slow
def test_cache_fills_once_and_a_second_process_compiles_nothing(tmp_path):
    from conftest import DATA

    env = {**os.environ, cache.ENV: str(tmp_path / "xla")}
    args = ("fit", DATA / "red-plastic.csv", "--model", "lambert+blinn-phong", "-o", tmp_path / "fits")
    first = _brdf(*args, env=env)
    assert first.returncode == 0, first.stderr
    folder = tmp_path / "xla" / engine_version_key()
    made = _entries(folder)
    assert len(made) > 5 and oct(folder.stat().st_mode & 0o777) == "0o700"
    second = _brdf(*args, env=env)
    assert second.returncode == 0, second.stderr
    assert _entries(folder) == made  # every executable came from the cache: nothing new was compiled
    a = json.loads((tmp_path / "fits" / "red-plastic.fit.json").read_text())
    info = _brdf("cache", "info", "--json", env=env)
    s = json.loads(info.stdout)
    assert s["location"] == str(folder) and s["entries"] + s["traced"] == len(made) and s["bytes"] > 0
    assert a["parameters"]["kd"]["value"]  # the fit itself is whole
    cleared = _brdf("cache", "clear", env=env)
    assert cleared.returncode == 0 and not folder.exists()


def engine_version_key():
    return cache.version_key()


@pytest.mark.slow
def test_concurrent_processes_share_an_empty_cache(tmp_path):
    """Two fits started together on one empty cache (JAX's file lock guards every read and write):
    both succeed with the same numbers, and the cache is then complete for a third."""
    from conftest import DATA

    env = {**os.environ, cache.ENV: str(tmp_path / "xla")}
    procs = [subprocess.Popen([sys.executable, "-m", "fitter.cli", "fit", str(DATA / "red-plastic.csv"), "--model",
                               "lambert+blinn-phong", "-o", str(tmp_path / f"fits{i}")], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
        assert "Error reading persistent compilation cache" not in err
    vals = [json.loads((tmp_path / f"fits{i}" / "red-plastic.fit.json").read_text())["parameters"] for i in range(2)]
    assert vals[0] == vals[1]


@pytest.mark.slow
def test_cache_off_writes_nothing(tmp_path):
    from conftest import DATA

    env = {**os.environ, cache.ENV: "off", "HOME": str(tmp_path / "home"), "XDG_CACHE_HOME": str(tmp_path / "c")}
    r = _brdf("--cache-dir", "off", "fit", DATA / "red-plastic.csv", "--model", "lambert", "-o", tmp_path / "f",
              env=env)
    assert r.returncode == 0, r.stderr
    assert not (tmp_path / "c").exists() and not (tmp_path / "home").exists()
    info = _brdf("cache", "info", env=env)
    assert "off" in info.stdout


def test_the_callers_own_jax_cache_is_respected(tmp_path):
    code = ("import jax, sys; jax.config.update('jax_compilation_cache_dir', sys.argv[1]); "
            "from fitter.runtime import cache; print(cache.enable()); print(jax.config.jax_compilation_cache_dir)")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "mine")], capture_output=True, text=True,
                       env={**os.environ, cache.ENV: str(tmp_path / "fitters")}, timeout=120)
    assert r.stdout.split() == ["None", str(tmp_path / "mine")]


@pytest.mark.slow(seconds=13)
def test_the_full_solves_programs_are_compiled_ahead_and_change_nothing(monkeypatch):
    """A fit whose full solve will run (more samples than the coarse subsample) makes that solve's
    LM programs (its half pass and its turn) and its sandwich on a thread while the coarse solve runs, and the coarse solve's on
    another while the guess is computed: all are made there, each is used by the call it was made
    for (none is left waiting), and the fit's numbers are those of a fit that makes them in line.
    A small fit whose solve may be the coarse one makes only the multi-start program ahead (its
    later solves and its standard errors' pass run in that program: no program of their own)."""
    from fitter.fit import engine

    m = synthetic.scattered_measurement(SPEC, P, n=20000, noise=0.03, seed=11)
    made = []
    real = programs.load_or_compile

    def record(site, fn, args):
        import threading

        made.append((site[0], threading.current_thread() is not threading.main_thread()))  # (site, off the caller's thread)
        return real(site, fn, args)

    monkeypatch.setattr(programs, "load_or_compile", record)
    programs.forget()
    small = synthetic.scattered_measurement(SPEC, P, n=3000, noise=0.0, seed=12)  # negligible noise: no full solve
    fit(small, SPEC, loss="log")
    assert ("starts", True) in made, made
    assert not any(s in ("pass", "lm turn", "sandwich") for s, _ in made), made
    assert not programs.MEMORY.ahead  # nothing made that no call used
    made.clear()
    ahead = fit(m, SPEC, loss="log")
    assert {("pass", True), ("lm turn", True), ("sandwich", True), ("starts", True)} <= set(made), made
    assert not programs.MEMORY.ahead
    monkeypatch.setattr(engine, "_compile_ahead", lambda *a, **k: None)
    monkeypatch.setattr(engine, "compile_ahead", lambda programs: None)
    programs.forget()
    made.clear()
    inline = fit(m, SPEC, loss="log")
    assert made and not any(off for _, off in made)  # every program made by the call that needs it
    assert ahead.objective == inline.objective
    assert {k: np.asarray(v).tolist() for k, v in ahead.values().items()} == \
        {k: np.asarray(v).tolist() for k, v in inline.values().items()}
    assert [p.stderr for p in ahead.parameters.values()] == [p.stderr for p in inline.parameters.values()]


@pytest.mark.slow(seconds=7)
def test_a_fit_in_a_library_users_process_changes_no_jax_setting(tmp_path):
    """JAX's cache folder holds for the whole process: a notebook's own programs must not land in
    fitter's cache because it called fit().  fitter's programs still come from its store: the
    second process compiles none of them."""
    code = ("import jax, sys; from fitter import synthetic; from fitter.fit import fit; "
            "m = synthetic.scattered_measurement('lambert+ggx', {'kd': [0.3, 0.2, 0.1], 'ks': [0.5, 0.5, 0.5], "
            "'alpha': 0.2}, n=500, noise=0.02, seed=1); r = fit(m, 'lambert+ggx'); "
            "print(jax.config.jax_compilation_cache_dir, r.timings['compile'] if r.timings else 0.0)")
    env = {**os.environ, "FITTER_CACHE_DIR": str(tmp_path / "c")}
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
            for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), runs[-1].stderr
    first, second = (r.stdout.split()[0] for r in runs)
    assert first == second == "None"
    assert list((tmp_path / "c").glob("fitter-*/traced/*"))  # fitter's own store was written and read
    assert not list((tmp_path / "c").glob("fitter-*/*-cache"))  # nothing in JAX's cache format


def test_two_fits_on_two_threads_give_the_numbers_of_two_fits_in_turn():
    """A Dask worker with several threads runs fits side by side: the executables in memory, the
    programs compiled ahead and the import thread are shared, and must stay consistent."""
    import threading

    specs = [("lambert+ggx*fresnel", P, 1500), ("lambert+blinn-phong", {"kd": [0.2, 0.2, 0.2], "ks": [0.6, 0.5, 0.4],
                                                                      "rough": 0.1}, 900)]
    ms = [synthetic.scattered_measurement(s, p, n=n, noise=0.03, seed=5 + i) for i, (s, p, n) in enumerate(specs)]
    alone = [fit(m, s).values() for m, (s, _, _) in zip(ms, specs, strict=True)]
    def one(i, out):
        try:
            out[i] = fit(ms[i], specs[i][0]).values()
        except BaseException as e:  # noqa: BLE001
            out[i] = e

    for _ in range(2):
        out: dict = {}
        threads = [threading.Thread(target=one, args=(i, out)) for i in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(300)
        for i in range(2):
            assert not isinstance(out[i], BaseException), out[i]
            for name, value in alone[i].items():
                np.testing.assert_allclose(out[i][name], value, rtol=1e-9, atol=1e-12)


HEAP_PROBE = """
import ctypes, sys
import numpy as np
class Info(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL(None)
libc.mallinfo2.restype = Info
if sys.argv[1] == "own":
    from fitter.runtime import cache
    cache.own_process()
where = []
def work():  # on a thread, as a fit's verdict pass runs
    a = np.ones((1_114_112, 3))  # a full table's (N, C) array: 27 MB
    b = a * 2.0
    where.extend((a.ctypes.data, b.ctypes.data))
    del a, b
import threading
t = threading.Thread(target=work)
t.start()
t.join()
free = libc.mallinfo2().fordblks  # free bytes in the heap's arenas
c = np.empty((1_114_112, 3))  # the main thread's next array of that size
print(free, int(c.ctypes.data in where))
"""


def test_fitters_own_process_keeps_the_memory_numpy_frees_for_the_next_array():
    """In fitter's own process (the command, a batch worker) a full table's arrays freed on a thread
    stay in the one C heap, free for the next (glibc otherwise returns them to the system, and the
    next array of that size pays its page faults again, and a thread's arena holds apart from the
    main one); a library user's process keeps glibc's behaviour."""
    import ctypes

    try:
        ctypes.CDLL(None).mallinfo2  # noqa: B018
    except AttributeError:
        pytest.skip("the C library is not glibc 2.33 or later")
    free, reused = {}, {}
    for kind in ("library", "own"):
        r = subprocess.run([sys.executable, "-c", HEAP_PROBE, kind], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        free[kind], reused[kind] = (int(x) for x in r.stdout.split()[-2:])
    assert free["own"] >= 2 * 25 * 2 ** 20 > 8 * free["library"], free  # both arrays kept; none kept
    assert reused["own"], "the main thread's array took no memory the thread had freed: two arenas"
