"""Traced solvers stored on disk (fitter.traced): a later process loads them instead of tracing,
gets the same numbers bit for bit, and never loads a program traced for something else."""
import dataclasses
from collections import OrderedDict

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fitter import synthetic, traced
from fitter.fit import fit, solvers
from fitter.fit.engine import prepare, start_point
from fitter.fit.losses import LOSSES
from fitter.fit.problem import build_problem
from fitter.presets.approx import RADIANCE

pytestmark = pytest.mark.xdist_group("speed")

P = {"kd": [0.3, 0.2, 0.1], "ks": [0.8, 0.7, 0.5], "alpha": 0.2, "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]}
SPEC = "lambert+ggx*fresnel"


@pytest.fixture
def store(tmp_path, monkeypatch):
    """An empty store, and an empty in-process executable cache: each fit below starts as a new
    process would (with JAX's own compilation cache warm, as on a user's machine)."""
    monkeypatch.setattr(traced, "folder", lambda: tmp_path / "traced")
    monkeypatch.setattr(solvers, "_COMPILED", OrderedDict())
    return tmp_path / "traced"


def _numbers(r):
    return ({n: (p.value, p.stderr, p.stderr_robust) for n, p in r.parameters.items()}, r.objective,
            r.statistics, r.metrics, r.noise, r.correlation)


def test_a_stored_solver_is_loaded_not_traced_and_gives_the_same_numbers(store, monkeypatch):
    m = dataclasses.replace(synthetic.scattered_measurement(SPEC, P, n=3000, noise=0.03, seed=11), sigma=None)
    first = fit(m, SPEC)  # no sigma columns: the noise is estimated, and the refit is a full solve
    assert first.noise["form"] == "auto"
    names = sorted(p.name for p in store.glob("*" + traced.SUFFIX))
    assert len(names) == 3  # the coarse multi-start solve, the full solve, the standard errors' pass

    def no_tracing(fn, args):
        raise AssertionError(f"{fn.__qualname__} was traced although it is stored")

    monkeypatch.setattr(solvers, "_COMPILED", OrderedDict())  # a new process's empty memory
    monkeypatch.setattr(traced, "compile_flat", no_tracing)
    second = fit(m, SPEC)
    assert _numbers(second) == _numbers(first)
    assert sorted(p.name for p in store.glob("*" + traced.SUFFIX)) == names  # nothing new stored


@pytest.mark.slow(seconds=5)
def test_a_damaged_entry_is_a_miss_and_is_replaced(store):
    m = synthetic.scattered_measurement(SPEC, P, n=1500, noise=0.03, seed=12)
    first = fit(m, SPEC)
    entries = sorted(store.glob("*" + traced.SUFFIX))
    for i, p in enumerate(entries):
        p.write_bytes(b"" if i % 2 else b"\x80\x04 not a pickle")
    solvers._COMPILED.clear()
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
    base = traced.key(site, fn, (prob, u))
    assert base is not None
    # other data of the same shape: the same program
    other, u2 = _problem(seed=14)
    assert traced.key(site, fn, (other, u2)) == base
    # anything that changes the traced program changes the key
    changed = {
        "solver options": traced.key(("lm", solvers.SolverOptions(max_iter=7)), fn, (prob, u)),
        "call site": traced.key(("coarse", solvers.SolverOptions()), fn, (prob, u)),
        "function": traced.key(site, solvers._sandwich_terms, (prob, u)),
        "model": traced.key(site, fn, _problem("lambert+beckmann*fresnel")),
        "loss": traced.key(site, fn, _problem(loss="log")),
        "a loss of fitter's own outside the registry": traced.key(site, fn, _problem(loss=RADIANCE)),
        "fixed value": traced.key(site, fn, _problem(fix={"alpha": 0.3})),
        "another fixed value": traced.key(site, fn, _problem(fix={"alpha": 0.31})),
        "robust loss": traced.key(site, fn, (dataclasses.replace(prob, robust="huber"), u)),
        "sample bucket": traced.key(site, fn, _problem(n=40000)),
        "parameter vector": traced.key(site, fn, (prob, jnp.concatenate([u, u]))),
    }
    assert None not in changed.values()
    assert len(set(changed.values()) | {base}) == len(changed) + 1, changed


def test_code_from_outside_fitter_is_never_stored():
    prob, u = _problem()
    mine = dataclasses.replace(LOSSES["l2"], transform=lambda rho, c: rho * 2.0)  # same name, other code
    assert traced.key(("cost",), solvers._cost, (dataclasses.replace(prob, loss=mine), u)) is None
    assert traced.key(("cost",), solvers._cost, (prob, u, "a string")) is None


def test_a_program_jax_export_refuses_is_traced_once_per_process(store, monkeypatch):
    """A host callback cannot be serialised: the first process marks the key, and a later one goes
    straight to the ordinary compile (one trace, not a failed export and then a second trace)."""
    prob, u = _problem()

    def with_callback(p, x):
        return jax.pure_callback(lambda a: np.asarray(a) * 2.0, jax.ShapeDtypeStruct(x.shape, x.dtype), x)

    out, _, _ = solvers.compiled_call(("callback",), with_callback, prob, u)
    np.testing.assert_array_equal(np.asarray(out), 2.0 * np.asarray(u))
    assert list(store.glob("*" + traced.REFUSED)) and not list(store.glob("*" + traced.SUFFIX))
    monkeypatch.setattr(solvers, "_COMPILED", OrderedDict())
    monkeypatch.setattr(traced, "compile_flat", lambda fn, args: pytest.fail("export tried again"))
    out, _, _ = solvers.compiled_call(("callback",), with_callback, prob, u)
    np.testing.assert_array_equal(np.asarray(out), 2.0 * np.asarray(u))


def test_the_code_digest_changes_with_any_source_file(tmp_path):
    import shutil
    from pathlib import Path

    import fitter

    pkg = Path(fitter.__file__).parent
    shutil.copytree(pkg, tmp_path / "fitter", ignore=shutil.ignore_patterns("__pycache__"))
    copy = tmp_path / "fitter"
    assert traced.digest(copy) == traced.digest(pkg) == traced.code_digest()
    lobes = copy / "models" / "lobes.py"
    lobes.write_text(lobes.read_text() + "\n# an edit in place\n")
    edited = traced.digest(copy)
    (copy / "models" / "new_lobe.py").write_text("")
    assert len({traced.code_digest(), edited, traced.digest(copy)}) == 3
