"""Fitting: recovery of known parameters, calibrated standard errors, solver agreement."""
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

import fitter
from fitter.errors import FitterError
from fitter.fit import SOLVERS, FitResult, fit
from fitter.synthetic import scattered_measurement

TRUTH = {
    "lambert": {"kd": [0.3, 0.5, 0.7]},
    "lambert+phong": {"kd": [0.2, 0.3, 0.4], "ks": [0.5, 0.4, 0.3], "exponent": 30.0},
    "phong-modified": {"ks": [0.6, 0.5, 0.4], "exponent": 40.0},
    "lambert+blinn-phong": {"kd": [0.2, 0.3, 0.4], "ks": [0.5, 0.4, 0.3], "rough": 0.06},
    "blinn-phong-normalized*schlick": {"ks": [0.9, 0.8, 0.7], "exponent": 80.0, "r0": [0.1, 0.3, 0.6]},
    "lambert+ggx*fresnel": {"kd": [0.1, 0.2, 0.3], "ks": [1.0, 0.9, 0.8], "alpha": 0.2,
                            "eta": [1.5, 1.3, 0.9], "k": [0.3, 1.5, 2.5]},
    "beckmann*dielectric": {"ks": [0.9, 1.0, 1.1], "alpha": 0.3, "eta": [1.4, 1.6, 1.9]},
    "lambert+blinn-phong*fresnel": {"kd": [0.25, 0.18, 0.12], "ks": [0.4, 0.5, 0.6], "rough": 0.08,
                                    "eta": [1.5, 1.6, 1.7], "k": [0.3, 0.6, 1.2]},
}


def truth_of(spec):
    return {k: np.asarray(v, float) for k, v in TRUTH[spec].items()}


def assert_recovered(result, truth, rtol):
    for name, want in truth.items():
        got = np.asarray(result.parameters[name].value)
        np.testing.assert_allclose(got, want, rtol=rtol, err_msg=f"{result.model}: {name}")


@pytest.mark.slow(seconds=5)
@pytest.mark.parametrize("spec", list(TRUTH))
def test_every_model_recovers_its_parameters_from_exact_data(spec):
    m = scattered_measurement(spec, truth_of(spec), n=3000, seed=5)
    r = fit(m, spec, loss="l2", solver="lm")
    assert r.solver["converged"], r.solver
    assert_recovered(r, truth_of(spec), 1e-6)


SMALL = ["lambert+blinn-phong", "beckmann*dielectric"]


@pytest.mark.slow(seconds=5)
@pytest.mark.parametrize("spec", SMALL)
@pytest.mark.parametrize("solver", ["optx-lm", "optx-dogleg", "jaxopt-lm", "scipy-trf"])
def test_second_order_solvers_recover_exactly(spec, solver):
    m = scattered_measurement(spec, truth_of(spec), n=2000, seed=6)
    r = fit(m, spec, loss="l2", solver=solver)
    assert r.solver["converged"], r.solver
    assert_recovered(r, truth_of(spec), 1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["optx-bfgs", "jaxopt-lbfgsb"])
def test_first_order_solvers_recover_a_small_model(solver):
    spec = "lambert+blinn-phong"
    m = scattered_measurement(spec, truth_of(spec), n=2000, seed=6)
    r = fit(m, spec, loss="l2", solver=solver, coarse_starts=0)
    assert_recovered(r, truth_of(spec), 1e-6)


def test_noisy_fit_lies_within_three_standard_errors():
    spec = "lambert+ggx*fresnel"
    truth = truth_of(spec)
    m = scattered_measurement(spec, truth, n=4000, noise=0.03, seed=11)
    assert m.sigma is not None  # the known noise: the residuals are then a chi-square
    r = fit(m, spec, loss="l2")
    z = []
    for name, want in truth.items():
        p = r.parameters[name]
        z += list(np.atleast_1d((np.asarray(p.value) - want) / np.asarray(p.stderr)))
    z = np.abs(np.asarray(z))
    assert np.isfinite(z).all() and z.max() < 3.0, z
    assert z.mean() < 1.5  # and the errors are not absurdly large either: mean |z| ~ 0.8 for N(0, 1)


@pytest.mark.slow
def test_all_solvers_reach_the_same_optimum():
    spec = "lambert+blinn-phong-normalized"
    truth = {"kd": np.array([0.2, 0.3, 0.4]), "ks": np.array([0.5, 0.6, 0.7]), "exponent": np.array(60.0)}
    m = scattered_measurement(spec, truth, n=2000, noise=0.05, seed=3)
    costs = {}
    for name in SOLVERS.names():  # each from the data-driven guess, not from LM's answer
        r = fit(m, spec, loss="log", solver=name, coarse_starts=0, noise="none")
        assert r.solver["iterations"] > 1, (name, r.solver)
        costs[name] = r.objective
    ref = costs["lm"]
    for name, c in costs.items():
        assert abs(c - ref) <= 1e-6 * ref, (name, c, ref)


@pytest.mark.slow
def test_mitsuba_table_in_merl_layout_recovers_alpha(tmp_path):
    mi = pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    mi.set_variant("scalar_rgb")
    from fitter.io import merl

    alpha, eta, k, kd = 0.18, [0.2, 0.45, 1.2], [3.6, 2.7, 2.0], np.array([0.06, 0.05, 0.04])
    bsdf = mi.load_dict({"type": "roughconductor", "distribution": "ggx", "alpha": alpha,
                         "eta": {"type": "rgb", "value": eta}, "k": {"type": "rgb", "value": k}})
    wi, wo = merl.table_directions()
    ok = np.flatnonzero((wi[:, 2] > 0.05) & (wo[:, 2] > 0.05))
    pick = np.random.default_rng(0).choice(ok, 12000, replace=False)
    table = -np.ones((3, merl.N_BINS))
    ctx = mi.BSDFContext()
    for b in pick:
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*wo[b])  # Mitsuba's wi is towards the camera
        si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
        f_cos = np.asarray(bsdf.eval(ctx, si, mi.Vector3f(*wi[b])))  # rho * cos(light)
        table[:, b] = f_cos / wi[b, 2] + kd / np.pi
    path = tmp_path / "mitsuba-ggx.binary"
    merl.write_merl_table(path, table.reshape(3, *merl.SHAPE))
    m = fitter.load(path)
    assert m.n_samples == 12000
    r = fit(m, "lambert+ggx*fresnel", loss="log")
    assert abs(r.parameters["alpha"].value - alpha) / alpha < 0.02
    np.testing.assert_allclose(r.parameters["kd"].value, kd, rtol=0.05)


@pytest.mark.slow(seconds=5)
def test_fix_init_untie_and_bound_warnings():
    spec = "lambert+blinn-phong-normalized"
    truth = {"kd": np.array([0.2, 0.3, 0.4]), "ks": np.array([0.5, 0.6, 0.7]), "exponent": np.array(60.0)}
    m = scattered_measurement(spec, truth, n=1500, seed=2)
    r = fit(m, spec, loss="l2", fix={"exponent": 60.0}, init={"kd": 0.5})
    assert not r.parameters["exponent"].vary and r.parameters["exponent"].stderr is None
    assert_recovered(r, {"kd": truth["kd"], "ks": truth["ks"]}, 1e-7)
    u = fit(m, spec, loss="l2", untie=("exponent",))
    np.testing.assert_allclose(u.parameters["exponent"].value, [60, 60, 60], rtol=1e-6)
    # kd held at its bound by the data (they have no diffuse part): an answer with a one-sided
    # limit, stated where the values are, not a warning
    black = scattered_measurement("blinn-phong-normalized", {"ks": truth["ks"], "exponent": truth["exponent"]},
                                  n=1500, seed=2)
    b = fit(black, spec, loss="l2")
    held = b.constrained()
    assert {"kd[R]", "kd[G]", "kd[B]"} <= set(held) and not any("bound" in w for w in b.warnings)
    assert all(0 < held[f"kd[{c}]"]["one_sided_95"] < 0.01 for c in "RGB")
    assert "which the data favour: at most" in b.report()
    with pytest.raises(FitterError, match="unknown parameter of model .* 'alpah'"):
        fit(m, spec, fix={"alpah": 0.1})
    with pytest.raises(FitterError, match="outside its bounds"):
        fit(m, spec, fix={"kd": 3.0})


@pytest.mark.slow(seconds=5)
def test_result_json_round_trip_and_report():
    spec = "lambert+blinn-phong*fresnel"
    m = scattered_measurement(spec, truth_of(spec), n=1500, noise=0.01, seed=1)
    r = fit(m, spec)
    d = json.loads(r.dumps())
    assert d["schema"] == "fitter.fit/1" and d["model"] == spec
    assert set(d["metrics"]) == {"ngan", "log", "cuberoot", "relative", "l2"}
    assert len(d["parameters"]["eta"]["value"]) == 3 and isinstance(d["parameters"]["rough"]["value"], float)
    assert d["solver"]["iterations"] >= 1 and d["data"]["samples"] == m.n_samples
    again = FitResult.from_json(d)
    assert again.values().keys() == r.values().keys()
    text = r.report()
    for name in ("kd[R]", "eta[B]", "rough", "[[Correlations]]", "ngan"):
        assert name in text
    # eta and k of one channel are strongly anti-correlated for a dielectric-like fit
    names = d["correlation"]["names"]
    C = np.asarray(d["correlation"]["matrix"])
    assert abs(C[names.index("eta[R]"), names.index("k[R]")]) > 0.5


def test_too_few_samples():
    """Too few values for the model is refused with the count and a model they can determine: a
    spectrophotometer file holds one reading (one direction pair), which fixes an albedo only."""
    m = scattered_measurement("lambert", {"kd": np.array([0.5, 0.5, 0.5])}, n=4, seed=1)
    with pytest.raises(FitterError, match=r"4 valid samples \(12 values\) cannot determine 13 parameters.*'lambert'"):
        fit(m, "lambert+blinn-phong*fresnel")
    one = m.subset(np.arange(1))
    with pytest.raises(FitterError, match=r"1 valid sample \(3 values\) cannot determine 7 parameters.*--model lambert"):
        fit(one, "lambert+ggx")
    assert np.allclose(fit(one, "lambert", noise="none").values()["kd"], 0.5)


@pytest.mark.slow(seconds=5)
def test_cli_fit_writes_json_and_reports(tmp_path):
    spec = "lambert+blinn-phong-normalized"
    m = scattered_measurement(spec, {"kd": np.array([0.2, 0.3, 0.4]), "ks": np.array([0.5, 0.6, 0.7]),
                                     "exponent": np.array(60.0)}, n=800, seed=4)
    from fitter.io.tabular import write_table

    src = tmp_path / "sample.csv"
    write_table(m, src)
    r = subprocess.run([sys.executable, str(ROOT / "cli.py"), "fit", str(src), "--model", spec, "--out",
                        str(tmp_path / "fits"), "--name", "../../evil", "--fix", "exponent=60"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "[[Variables]]" in r.stdout and "exponent:" in r.stdout
    out = tmp_path / "fits" / "evil.fit.json"  # the name is confined to the output folder
    d = json.loads(out.read_text())
    assert d["parameters"]["exponent"]["vary"] is False
    bad = subprocess.run([sys.executable, str(ROOT / "cli.py"), "fit", str(src), "--model", "lambert+blin-phong"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "did you mean 'blinn-phong'" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.slow(seconds=5)
def test_small_data_are_solved_once_and_outcomes_are_true():
    """Up to 16,384 samples (one chunk) the multi-start solve runs on all the data with the full tolerances: the
    fit reports that solve's own outcome.  Restarted at its own optimum, LM may find no better step:
    it then says it stalled, and does not claim a convergence test passed."""
    import jax.numpy as jnp

    from fitter.fit.engine import prepare
    from fitter.fit.lm import RESULTS, converged
    from fitter.fit.problem import build_problem
    from fitter.fit.solvers import SolverOptions, run_lm

    spec = "lambert+blinn-phong-normalized"
    truth = {"kd": np.array([0.2, 0.3, 0.4]), "ks": np.array([0.5, 0.6, 0.7]), "exponent": np.array(60.0)}
    m = scattered_measurement(spec, truth, n=1500, noise=0.02, seed=8)
    r = fit(m, spec, noise="none")
    assert r.solver["converged"] and r.solver["message"].startswith("converged"), r.solver
    v, model, loss, layout, _ = prepare(m, spec, "l2", None, None, (), 0, guess=False)
    layout = type(layout)(**{**layout.__dict__, "values": {n: np.asarray(p.value) for n, p in r.parameters.items()}})
    prob = build_problem(dataclasses.replace(v, sigma=None), model, loss, layout)
    u = layout.pack({n: np.asarray(p.value) for n, p in r.parameters.items()})
    *_, outcome = run_lm(prob.normal_equations, jnp.asarray(u), SolverOptions(ftol=0.0, xtol=0.0, gtol=0.0))
    assert bool(outcome == RESULTS.stalled) or bool(outcome == RESULTS.max_iter), RESULTS[outcome]
    assert not converged(outcome) and RESULTS[outcome].startswith(("stalled", "stopped"))
    # with the default tolerances the same restart is converged at once: a step whose actual and
    # predicted reductions are both below ftol ends the solve (MINPACK's test), where the damping
    # used to climb until rounding let a step through, or to 1e16 and a false "stalled"
    u1, _, _, it, outcome = run_lm(prob.normal_equations, jnp.asarray(u), SolverOptions())
    assert converged(outcome) and int(it) <= 2, (RESULTS[outcome], int(it))
    # the fit stopped where the Gauss-Newton decrement fell below ftol of the cost: the restart's
    # step moves u by what that leaves, a few 1e-9 (the standard errors are near 1e-2)
    np.testing.assert_allclose(np.asarray(u1), u, rtol=1e-7, atol=1e-12)


@pytest.mark.slow
def test_import_changes_no_process_setting_and_fits_are_float64_anyway():
    """Run where nobody has switched JAX to 64 bits (the conftest does, for the other tests):
    importing fitter leaves the mode alone, and a fit, a model evaluation and a posterior still
    compute in float64 (exact data recovered to 1e-9; float32 could not)."""
    code = r'''
import jax, numpy as np, matplotlib
backend = matplotlib.get_backend()
import fitter
from fitter.fit import fit
from fitter.synthetic import scattered_measurement
from fitter.uncertainty import sample_posterior
from fitter.uncertainty.plots import corner_plot
assert not jax.config.read("jax_enable_x64"), "import switched x64 on"
truth = {"kd": np.array([0.2, 0.3, 0.4]), "ks": np.array([0.5, 0.6, 0.7]), "exponent": np.array(60.0)}
m = scattered_measurement("lambert+blinn-phong-normalized", truth, n=800, seed=2)
r = fit(m, "lambert+blinn-phong-normalized")
assert not jax.config.read("jax_enable_x64"), "fit left x64 on"
np.testing.assert_allclose(r.parameters["exponent"].value, 60.0, rtol=1e-9)
from fitter.models import parse_model
v = parse_model("lambert+blinn-phong-normalized")(truth, m.wi[:5], m.wo[:5])
assert v.dtype == np.float64, v.dtype
noisy = scattered_measurement("lambert+blinn-phong-normalized", truth, n=600, noise=0.02, seed=3)
post = sample_posterior(noisy, fit(noisy, "lambert+blinn-phong-normalized"), walkers=16, steps=60, progress=False)
import tempfile, os
corner_plot(post, os.path.join(tempfile.mkdtemp(), "c.png"))
assert matplotlib.get_backend() == backend, "the corner plot changed the backend"
assert not jax.config.read("jax_enable_x64")
print("ok")
'''
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                       env={**__import__("os").environ, "JAX_ENABLE_X64": "0"})
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-3000:]


def test_the_host_bound_transform_and_its_derivative_match_jax():
    """The NumPy twins that map a result to physical units (no compiled program for 13 numbers)
    agree with the jitted map and with JAX's derivative of it, on both scales and far out on
    either side of the bounds, where a naive logistic overflows."""
    import jax
    import jax.numpy as jnp

    from fitter.fit import transforms
    from fitter.runtime.x64 import x64

    u = np.array([-60.0, -14.0, -3.0, -1e-3, 0.0, 0.7, 5.0, 14.0, 60.0])
    for lo, hi, log in [(0.0, 1.0, False), (1e-4, 10.0, True), (0.05, 3e4, True), (-2.0, 5.0, False)]:
        a, b, lg = (np.full(u.shape, x) for x in (lo, hi, log))

        @x64
        def reference(a=a, b=b, lg=lg):
            p = transforms.to_physical(jnp.asarray(u), a, b, lg)
            grad = jax.vmap(jax.grad(lambda v, a_, b_, c_: transforms.to_physical(v, a_, b_, c_)))
            d = grad(jnp.asarray(u), a, b, lg)
            return np.asarray(p), np.asarray(d)

        p_jax, d_jax = reference()
        p = transforms.to_physical_host(u, a, b, lg)
        d = transforms.dphysical_du_host(u, a, b, lg)
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(d))
        np.testing.assert_allclose(p, p_jax, rtol=1e-13, atol=1e-300)
        np.testing.assert_allclose(d, d_jax, rtol=1e-11, atol=1e-300)
        assert np.all(p >= lo - 1e-15 * abs(lo)) and np.all(p <= hi + 1e-15 * abs(hi))  # exp(log hi): rounding


def test_the_initial_guess_amplitudes_are_scipys_non_negative_least_squares():
    """fitter's exact small NNLS (every support tried) against SciPy's ``nnls`` (the reference) on
    problems whose optimum has every support size, collinear columns included."""
    from scipy.optimize import nnls

    from fitter.fit.init import nnls_small

    rng = np.random.default_rng(5)
    sizes = set()
    for trial in range(300):
        T = 1 + trial % 4
        A = rng.lognormal(0.0, 1.0, (400, T))
        if trial % 7 == 0 and T > 1:
            A[:, 1] = 2.0 * A[:, 0]  # collinear: the answer is still the least-squares minimum
        b = A @ rng.normal(0.3, 1.0, T) + rng.normal(0.0, 0.2, 400)
        ours = nnls_small(A.T @ A, A.T @ b)
        ref = nnls(A, b)[0]
        assert np.all(ours >= 0)
        r_ours, r_ref = np.sum((A @ ours - b) ** 2), np.sum((A @ ref - b) ** 2)
        assert r_ours <= r_ref * (1 + 1e-9) + 1e-12
        if trial % 7:
            np.testing.assert_allclose(ours, ref, rtol=1e-6, atol=1e-8)
        sizes.add(int((ours > 0).sum()))
    assert sizes == {0, 1, 2, 3, 4}


def test_the_non_negative_least_squares_of_many_problems_at_once_are_each_ones_own():
    """The guess solves every candidate's amplitudes in all channels in one batched call: each
    problem's answer is the one it gets alone (a collinear problem, whose minimiser is not
    unique, the same minimum), and a problem that is not finite gets zero amplitudes without
    spoiling the others."""
    from fitter.fit.init import nnls_small

    rng = np.random.default_rng(11)
    for T in (1, 2, 3, 4):
        A = rng.lognormal(0.0, 1.0, (6, 5, 300, T))
        A[0, 0, :, -1] = 3.0 * A[0, 0, :, 0]  # collinear when T > 1
        b = np.einsum("kcnt,kct->kcn", A, rng.normal(0.3, 1.0, (6, 5, T))) + rng.normal(0.0, 0.2, (6, 5, 300))
        G, h = np.einsum("kcns,kcnt->kcst", A, A), np.einsum("kcnt,kcn->kct", A, b)
        G[5, 4, 0, 0] = np.nan
        together = nnls_small(G, h)
        for k in range(6):
            for c in range(5):
                alone = nnls_small(G[k, c], h[k, c])
                if (k, c) == (5, 4):
                    assert np.all(together[k, c] == 0) and np.all(alone == 0)
                elif (k, c) == (0, 0) and T > 1:
                    r = [np.sum((A[k, c] @ x - b[k, c]) ** 2) for x in (together[k, c], alone)]
                    assert abs(r[0] - r[1]) <= 1e-12 * r[1]
                else:
                    np.testing.assert_allclose(together[k, c], alone, rtol=1e-12, atol=1e-15)


def test_the_guess_alternative_takes_each_channels_best_candidate_in_the_metals_basin():
    """Per channel whose guess has a conductor weight above 1.5, the lowest score among the
    candidates whose weight is at most that (-1: the channel keeps the guess's values); no
    alternative where no channel needs one."""
    from fitter.fit.init import _metal_basin, _per_channel
    from fitter.models.model import parse_model

    model = parse_model("ggx*fresnel")
    amps = np.array([[[3.0, 0.9]], [[0.8, 0.7]], [[0.5, 2.0]]])  # (candidates, terms, channels)
    scores = np.array([[1.0, 2.0], [1.5, 1.0], [5.0, 0.5]])
    guess = np.array([[3.0, 2.0]])  # the best candidates' weights (terms, channels)
    assert _metal_basin(model, amps, scores, guess).tolist() == [1, 1]
    assert _metal_basin(model, amps, scores, np.array([[3.0, 1.2]])).tolist() == [1, -1]
    scores[1, 0] = np.nan  # an unscored candidate is never picked
    assert _metal_basin(model, amps, scores, guess).tolist() == [2, 1]
    assert _metal_basin(model, amps, scores, np.minimum(guess, 1.0)) is None
    assert _metal_basin(model, np.full_like(amps, 2.0), scores, guess) is None
    assert _metal_basin(parse_model("lambert+ggx*dielectric"), amps, scores, guess) is None
    base = {"ks": np.array([3.0, 2.0]), "eta": np.array([9.0, 9.0]), "k": np.array([9.0, 9.0])}
    cands = [{"eta": 1.0, "k": 2.0}, {"eta": 3.0, "k": 4.0}]
    trials = [dict(base, eta=np.full(2, c["eta"]), k=np.full(2, c["k"])) for c in cands]
    fres = [t for t in model.terms if t.fresnel is not None]
    picked = _per_channel(base, trials, np.array([1, -1]), fres, cands)  # -1: the base's values kept
    assert picked["eta"].tolist() == [3.0, 9.0] and picked["k"].tolist() == [4.0, 9.0] and "ks" not in picked


def test_the_guess_evaluates_its_candidates_in_batches_as_if_alone(monkeypatch):
    """The initial guess evaluates its grid of candidate widths (and then its Fresnel candidates)
    in calls of ``SCORED`` candidates padded with the last one, on rows padded with zero weight:
    every candidate's amplitudes and score are those of a call with it alone, whatever its
    position in a call, and the score is the loss summed over the real rows, evaluated here in
    NumPy."""
    from fitter.fit.init import SCORED, _evaluate, padded_rows
    from fitter.fit.losses import LOSSES
    from fitter.models import features, parse_model

    model = parse_model("lambert+ggx*fresnel")
    m = scattered_measurement("lambert+ggx*fresnel", {"kd": [0.3, 0.2, 0.1], "ks": [0.5, 0.6, 0.7], "alpha": 0.2,
                                                      "eta": [0.2, 0.4, 1.2], "k": [3.0, 2.6, 2.2]}, n=700, noise=0.03)
    n, t, d, cos_i = m.n_samples, 1024, m.values, m.wi[:, 2]
    pad = np.tile([0.0, 0.0, 1.0], (t - n, 1))
    f = features(np.concatenate([m.wi, pad]), np.concatenate([m.wo, pad]))
    w = cos_i[:, None] ** 2 * np.ones_like(d)
    rows = padded_rows(d, w, cos_i)
    assert len(rows["d"]) == t
    qs = [dict(model.defaults(), alpha=np.asarray(a), eta=np.full(3, e)) for a, e in
          zip(np.geomspace(0.01, 1.0, SCORED + 5), np.linspace(0.3, 2.5, SCORED + 5), strict=True)]
    loss = LOSSES["ngan"]
    a_all, sc_all = _evaluate(model, loss, qs[:SCORED], f, rows)
    for chunk in (qs[:SCORED], qs[SCORED:]):
        a, sc = _evaluate(model, loss, chunk, f, rows)
        assert a.shape == (len(chunk), 2, 3) and sc.shape == (len(chunk), 3)
        for i, q in enumerate(chunk):
            a1, sc1 = _evaluate(model, loss, [q], f, rows)
            np.testing.assert_allclose(a[i], a1[0], rtol=1e-10)
            np.testing.assert_allclose(sc[i], sc1[0], rtol=1e-10)
            rho = model({**q, "kd": a1[0, 0], "ks": a1[0, 1]}, m.wi, m.wo)
            r = (rho - d) * cos_i[:, None]  # ngan: rho cos_i (unit solid angles here)
            np.testing.assert_allclose(sc1[0], (r * r).sum(0), rtol=1e-9)
    # a model of more terms than every support is tried for takes SciPy's nnls: the same answer
    from fitter.fit import init

    monkeypatch.setattr(init, "NNLS_SUPPORTS", 1)
    a_scipy, sc_scipy = _evaluate(model, loss, qs[:SCORED], f, rows)
    np.testing.assert_allclose(a_scipy, a_all, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(sc_scipy, sc_all, rtol=1e-9)


def test_each_coarse_start_is_solved_as_if_alone(monkeypatch):
    """The coarse multi-start solve runs its starts one after another in one program: each start
    ends at the optimum, cost, outcome and iteration count of the same LM run from it alone.
    (What running them in sequence saves, against vmapped starts that all run as many passes as
    the slowest, is measured in benchmarks/, not here.)"""
    import jax
    import jax.numpy as jnp

    from fitter.fit import engine
    from fitter.fit.solvers import _solver

    calls = []
    orig = engine.compiled_call

    def spy(key, fn, *args):
        out = orig(key, fn, *args)
        calls.append((key, args, out[0]))
        return out

    monkeypatch.setattr(engine, "compiled_call", spy)
    spec = "lambert+ggx*fresnel"
    m = scattered_measurement(spec, {"kd": [0.3, 0.2, 0.1], "ks": [0.8, 0.7, 0.5], "alpha": 0.2,
                                     "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]}, n=3000, noise=0.03, seed=11)
    fit(m, spec, noise="none")
    coarse = [c for c in calls if c[0] == ("starts",)]
    assert coarse, "the fit ran no coarse solve"
    (prob, us, active, keep, settings), (u, cost, _, it, res, _) = coarse[0][1:]
    assert np.all(active) and np.all(keep == 1)
    from fitter.runtime import programs

    # the single-start LM program, compiled as the multi-start one is (its XLA options), so that
    # rounding cannot differ
    alone = jax.jit(lambda p, u, k, st: _solver(p, k, st)(u)).lower(prob, jnp.asarray(us[0]), keep[0], settings).compile(
        programs.compile_options(("starts",)))
    for i in range(us.shape[0]):
        u_i, c_i, _, it_i, res_i = alone(prob, jnp.asarray(us[i]), keep[i], settings)
        assert int(it_i) == int(np.asarray(it)[i]) and int(res_i) == int(np.asarray(res)[i]), i
        np.testing.assert_allclose(np.asarray(u)[i], np.asarray(u_i), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.asarray(cost)[i], float(c_i), rtol=1e-12)
    assert len(set(np.asarray(it).tolist())) > 1, "the starts took equal passes: nothing was compared"


def test_bounds_that_a_restart_sends_back_are_not_released_again():
    """A restart from released bounds whose solve ends with the same elements at the same bounds
    (a rounding-level gain in the cost) ends the tries: the bounds are the optimum's.  A restart
    that ends elsewhere, or with fewer elements pinned, goes on to the next try."""
    from types import SimpleNamespace

    from fitter.fit.engine import solve_releasing_bounds
    from fitter.fit.transforms import U_EDGE

    pinned = np.array([0.5, -2 * U_EDGE, 2 * U_EDGE])

    def solves(ends):
        starts = []

        def run(u):
            starts.append(np.array(u))
            return SimpleNamespace(u=ends[len(starts) - 1], c=10.0 - 1e-6 * len(starts))
        return run, starts

    run, starts = solves([pinned, pinned + [0.1, 0, 0], pinned])
    out = solve_releasing_bounds(run, lambda o: o.c, np.zeros(3))
    assert len(starts) == 2 and out.c == 10.0 - 2e-6  # the first solve and one restart, the cheaper kept
    assert np.all(np.abs(starts[1][1:]) < U_EDGE)  # the restart began with both released
    # one of the two bounds let go on the restart: the other is released in a second try
    freed = np.array([0.5, 1.0, 2 * U_EDGE])
    run, starts = solves([pinned, freed, freed + [0, 0.2, 0]])
    solve_releasing_bounds(run, lambda o: o.c, np.zeros(3))
    assert len(starts) == 3


@pytest.mark.slow(seconds=16)
def test_a_restart_from_a_real_bound_is_screened_out_on_the_subsample(monkeypatch):
    """Where a parameter sits at a bound that is the optimum (no diffuse in the data: kd at 0), the
    full-data restart from released bounds is tried on the coarse subsample first and skipped:
    fewer full-data solves, and the same result, bit for bit, as trying it on all the data."""
    from fitter.fit import engine

    spec = "lambert+ggx*fresnel"
    truth = {"kd": [0.0, 0.0, 0.0], "ks": [0.8, 0.7, 0.5], "alpha": 0.2, "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]}
    m = scattered_measurement(spec, truth, n=20000, noise=0.03, seed=5)  # more samples than the subsample
    lm, runs = SOLVERS["lm"], []
    monkeypatch.setitem(SOLVERS._entries, "lm", dataclasses.replace(lm, run=lambda p, u, o: runs.append(p.n) or lm.run(p, u, o)))
    screened = fit(m, spec)
    n_screened, runs[:] = len(runs), []
    monkeypatch.setattr(engine, "release_screen", lambda *a, **k: None)  # every restart on all the data
    unscreened = fit(m, spec)
    assert np.any(np.ravel(unscreened.parameters["kd"].at_bound) == -1)  # kd pinned at 0: a restart was due
    assert set(runs) == {m.n_samples} and n_screened < len(runs), (n_screened, len(runs))
    assert_same_fit(screened, unscreened)


def assert_same_fit(a: FitResult, b: FitResult) -> None:
    """The same values, error bars and statistics, bit for bit."""
    assert a.parameters.keys() == b.parameters.keys()
    for n, p in a.parameters.items():
        q = b.parameters[n]
        assert np.array_equal(p.value, q.value) and np.array_equal(p.stderr, q.stderr, equal_nan=True), n
    assert a.statistics == b.statistics


@pytest.mark.slow(seconds=6)
def test_a_release_the_coarse_solve_tested_is_not_screened_again(monkeypatch):
    """The first full solve fits the data the coarse solve fitted (exact data: unweighted), and
    where it ends with the bounds that solve released on its subsample and saw come back (kd at
    0, a full table's pure conductor), the release screen would run that test again from nearly
    the same point: it is skipped, and the result is the same, bit for bit, as with the screen run."""
    from fitter.fit import engine

    spec = "lambert+ggx*fresnel"
    truth = {"kd": [0.0, 0.0, 0.0], "ks": [0.8, 0.7, 0.5], "alpha": 0.2, "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]}
    m = scattered_measurement(spec, truth, n=20000, seed=5)
    screens: list = []
    real_screen, real_coarse = engine.release_screen, engine.coarse_start

    def counted(*a, **k):
        worth = real_screen(*a, **k)
        return lambda u, u1: screens.append(a[0]) is None and worth(u, u1)

    monkeypatch.setattr(engine, "release_screen", counted)
    skipped = fit(m, spec)
    assert np.all(np.ravel(skipped.parameters["kd"].at_bound) == -1)
    n_skipped, screens[:] = len(screens), []
    monkeypatch.setattr(engine, "coarse_start", lambda *a, tested=None, **k: real_coarse(*a, **k))  # nothing known
    screened = fit(m, spec)
    assert skipped.noise["form"] == "none" and n_skipped == 0 and len(screens) == 1, (n_skipped, len(screens))
    assert_same_fit(skipped, screened)


@pytest.mark.slow(seconds=3)
def test_the_reference_solve_stops_at_its_own_tolerance_and_moves_no_result(monkeypatch):
    """A table larger than the coarse subsample, with noise to estimate: its unweighted reference
    solve (where sigma is evaluated) stops at REFERENCE_FTOL, and the fit is the one a reference
    solved to the fit's own 1e-10 gives, to a hundredth of an error bar and a thousandth of the
    noise estimate."""
    from fitter.fit import engine

    spec = "lambert+ggx*fresnel"
    truth = {"kd": [0.05, 0.04, 0.02], "ks": [0.8, 0.7, 0.5], "alpha": 0.15, "eta": [0.2, 0.4, 1.4],
             "k": [3.5, 2.6, 1.9]}
    m = dataclasses.replace(scattered_measurement(spec, truth, n=24000, noise=0.03, seed=8), sigma=None)
    lm, ftols = SOLVERS["lm"], []
    monkeypatch.setitem(SOLVERS._entries, "lm", dataclasses.replace(
        lm, run=lambda p, u, o: ftols.append((p.n, o.ftol)) or lm.run(p, u, o)))
    loose = fit(m, spec)
    assert (m.n_samples, engine.REFERENCE_FTOL) in ftols and (m.n_samples, 1e-10) in ftols
    monkeypatch.setattr(engine, "REFERENCE_FTOL", 1e-10)
    tight = fit(m, spec)
    for n, p in loose.parameters.items():
        z = (np.asarray(p.value) - np.asarray(tight.parameters[n].value)) / np.asarray(p.stderr)
        assert np.all(np.abs(z) < 0.01), (n, z)
    for k in ("a", "b"):
        assert np.allclose(loose.noise[k], tight.noise[k], rtol=1e-3), k


@pytest.mark.slow(seconds=4)
def test_a_reference_that_proves_the_data_exact_is_solved_on_to_the_fits_tolerance(monkeypatch):
    """Exact data whose coarse optimum is not yet at the rounding level (forced here): the
    reference solve stops at its looser tolerance, finds the residuals negligible, and, being now
    the fit, goes on from where it stopped with the fit's own options."""
    from fitter.fit import engine

    spec = "ggx*fresnel"
    truth = {"ks": [0.8, 0.7, 0.5], "alpha": 0.2, "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]}
    m = scattered_measurement(spec, truth, n=20000, seed=4)
    calls, real = [], engine.noise_model.negligible
    monkeypatch.setattr(engine.noise_model, "negligible", lambda *a, **k: bool(calls.append(1) or len(calls) > 1) and real(*a, **k))
    lm, runs = SOLVERS["lm"], []
    monkeypatch.setitem(SOLVERS._entries, "lm", dataclasses.replace(
        lm, run=lambda p, u, o: runs.append((p.n, o.ftol, np.array(u))) or lm.run(p, u, o)))
    r = fit(m, spec)
    full = [x for x in runs if x[0] == m.n_samples]
    assert [x[1] for x in full[:2]] == [engine.REFERENCE_FTOL, 1e-10], [x[1] for x in full]
    assert r.noise["form"] == "none" and r.solver["converged"]
    for name, value in truth.items():
        assert np.allclose(r.parameters[name].value, value, rtol=1e-6), name


def test_the_screen_lets_a_restart_through_where_a_bound_was_a_trap():
    """The screen itself: at the truth with the diffuse albedo pinned at 0 (a trap: the data have
    kd = 0.3), a restart with it released reaches a lower cost on the subsample, so it is tried."""
    from fitter.fit import engine, transforms
    from fitter.fit.solvers import SolverOptions

    spec = "lambert+ggx*fresnel"
    truth = {"kd": [0.3, 0.2, 0.1], "ks": [0.8, 0.7, 0.5], "alpha": 0.2, "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]}
    v, model, loss, layout, _ = engine.prepare(scattered_measurement(spec, truth, n=20000, noise=0.01, seed=6), spec,
                                               "l2", None, None, (), 0)
    u = np.asarray(layout.pack({k: np.asarray(x, float) for k, x in truth.items()}), float)
    a, b = layout.slices["kd"]
    u[a:b] = -(transforms.U_EDGE + 2.0)  # pinned at kd = 0
    u1 = engine._release_bounds(u)
    assert u1 is not None
    worth = engine.release_screen(v, model, loss, layout, 0, None, 1.0, SolverOptions(), engine.COARSE_STARTS)
    assert worth(u, u1)
    assert not worth(u1, u)  # and the other way round: the pinned start is no improvement


CONDUCTOR = {"kd": [0.0, 0.0, 0.0], "ks": [1.0, 1.0, 1.0], "alpha": 0.2, "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]}


def test_an_element_reaching_its_bound_is_pinned_there_in_a_few_passes():
    """Exact data of a pure conductor (kd = 0), LM started at the truth but kd = 0.001: the
    albedo's step into the logistic map's tail pins it on 0 and the solve ends in a few passes.
    Unpinned, each step moves u by about -1 (kd shrinks e-fold a pass): the cost falls 1e20-fold
    only after some 23 passes over the data."""
    import jax.numpy as jnp

    from fitter.fit import transforms
    from fitter.fit.engine import prepare
    from fitter.fit.lm import converged
    from fitter.fit.problem import build_problem
    from fitter.fit.solvers import SolverOptions, run_lm

    spec = "lambert+ggx*fresnel"
    m = scattered_measurement(spec, CONDUCTOR, n=3000, seed=5)
    v, model, loss, layout, _ = prepare(m, spec, "l2", None, None, (), 0, guess=False)
    start = {k: np.asarray(x, float) for k, x in CONDUCTOR.items()} | {"kd": np.full(3, 1e-3)}
    u, _, _, it, outcome = run_lm(build_problem(v, model, loss, layout).normal_equations,
                                  jnp.asarray(layout.pack(start)), SolverOptions())
    a, b = layout.slices["kd"]
    assert converged(outcome) and int(it) <= 10, int(it)
    assert np.all(np.asarray(u)[a:b] <= -transforms.U_EDGE)
    got = layout.unpack(np.asarray(u))
    for name in ("ks", "alpha", "eta", "k"):
        np.testing.assert_allclose(got[name], CONDUCTOR[name], rtol=1e-8, err_msg=name)


def test_the_screen_skips_a_restart_where_the_data_favour_the_bound():
    """Mixed noise (2% proportional, 1e-3 additive) on a pure conductor: kd = 0 is the data's own
    answer, so a restart with it released gains no more than chance on the subsample (a
    likelihood-ratio test at 95%), and the full data are not solved again."""
    from fitter.fit import engine, transforms
    from fitter.fit.solvers import SolverOptions

    spec = "lambert+ggx*fresnel"
    m = scattered_measurement(spec, CONDUCTOR, n=40000, seed=7)
    rng = np.random.default_rng(8)
    noisy = dataclasses.replace(m, values=m.values * (1 + 0.02 * rng.standard_normal(m.values.shape))
                                + 1e-3 * rng.standard_normal(m.values.shape))
    v, model, loss, layout, _ = engine.prepare(noisy, spec, "l2", None, None, (), 0)
    u = np.asarray(layout.pack({k: np.asarray(x, float) for k, x in CONDUCTOR.items()}), float)
    a, b = layout.slices["kd"]
    u[a:b] = -transforms.U_PIN
    u1 = engine._release_bounds(u)
    assert u1 is not None
    worth = engine.release_screen(v, model, loss, layout, 0, None, 1.0, SolverOptions(), engine.COARSE_STARTS)
    assert not worth(u, u1)


def test_the_one_sided_limit_search_settles_in_a_pass_or_two():
    """The root of a rise that is quadratic in the parameter (an albedo's) comes from the first
    guess, checked by one pass; a cubic rise within 1% in a few more."""
    from fitter.fit.engine import _crossing_search

    def _crossing(f, target, t1, f1, f_one):  # the search driven by one function, as bound_checks drives it
        search = _crossing_search(target, t1, f1, f_one)
        t = next(search)
        while True:
            try:
                t = search.send(f(t))
            except StopIteration as done:
                return done.value

    calls: list = []

    def quadratic(t):
        calls.append(t)
        return 3.0 * t + 2e6 * t * t

    t = _crossing(quadratic, 1.0, 1e-3, 3e-3 + 2.0, 3.0 + 2e6)
    root = (-3.0 + np.sqrt(9.0 + 8e6)) / 4e6  # 2e6 t^2 + 3 t - 1 = 0
    assert abs(t - root) <= 1e-9 * root and len(calls) == 1
    calls.clear()

    def cubic(t):
        calls.append(t)
        return 1e9 * t ** 3 + 1e-2 * t

    t = _crossing(cubic, 1.0, 1e-3, 1e9 * 1e-9 + 1e-5, 1e9 + 1e-2)
    n = len(calls)
    assert abs(cubic(t) - 1.0) <= 0.01 and n <= 6, (t, n)


def test_limits_found_for_three_channels_in_shared_passes_are_each_channels_own():
    """A pure conductor's three kd, pinned at 0 on noisy data: each one-sided limit, found with
    the three moved together in one pass (each read from its channel's cost), is where the total
    cost rises by the target when that kd alone moves, found here by plain bisection of the total
    cost, one element at a time."""
    from fitter.fit import engine, transforms
    from fitter.fit.problem import build_problem
    from fitter.fit.solvers import cost_jit

    spec = "lambert+ggx*fresnel"
    m = scattered_measurement(spec, CONDUCTOR, n=3000, seed=9)
    rng = np.random.default_rng(10)
    noisy = dataclasses.replace(m, values=m.values * (1 + 0.03 * rng.standard_normal(m.values.shape)))
    v, model, loss, layout, _ = engine.prepare(noisy, spec, "l2", None, None, (), 0)
    prob = build_problem(v, model, loss, layout)
    u = np.asarray(layout.pack({k: np.asarray(x, float) for k, x in CONDUCTOR.items()}), float)
    a, b = layout.slices["kd"]
    u[a:b] = -transforms.U_PIN
    cost = float(cost_jit(prob, u))
    nfree = prob.n_residuals - u.size
    checks = engine.bound_checks(prob, layout, u, cost, nfree)
    target = 0.5 * engine.ONE_SIDED_95 * 2.0 * cost / nfree
    assert sum(checks[j]["favoured"] for j in range(a, b)) >= 2, checks
    for j in range(a, b):
        assert checks[j]["favoured"] or "limit" not in checks[j]
        if not checks[j]["favoured"]:
            continue
        lo, hi = 1e-12, 1.0
        for _ in range(60):
            mid = np.sqrt(lo * hi)
            w = u.copy()
            w[j] = np.log(mid) - np.log1p(-mid)
            lo, hi = (mid, hi) if float(cost_jit(prob, w)) - cost < target else (lo, mid)
        np.testing.assert_allclose(checks[j]["limit"], hi, rtol=0.02, err_msg=layout.names[j])
