"""Statistics of the posterior: analytic agreement, calibration, Laplace vs MCMC, reproducibility."""
import json
import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import ROOT

from fitter.errors import FitterError
from fitter.fit import fit
from fitter.measurement import Measurement, Meta
from fitter.models.albedo import random_directions
from fitter.synthetic import scattered_measurement
from fitter.uncertainty import attach, check_data, sample_posterior


def lambert_gaussian(n=2000, sigma=0.01, kd=(0.3, 0.5, 0.7), seed=0):
    rng = np.random.default_rng(seed)
    wi, wo = random_directions(rng, n), random_directions(rng, n)
    d = np.asarray(kd) / np.pi + sigma * rng.standard_normal((n, 3))
    return Measurement(wi, wo, d, ("R", "G", "B"), np.ones(n, bool), Meta("gaussian", "synthetic"),
                       sigma=np.full((n, 3), sigma))


@pytest.mark.slow(seconds=8)
def test_linear_gaussian_posterior_matches_the_analytic_one():
    """rho = kd/pi is linear in kd: with Gaussian noise and flat priors the posterior of kd_c is
    Gaussian, mean pi * mean(d_c), sd pi * s / sqrt(n) (s the fitted noise scale, ~sigma)."""
    m = lambert_gaussian()
    r = fit(m, "lambert", loss="l2")
    post = sample_posterior(m, r, walkers=16, steps=3000, seed=1, progress=False)
    s = post.summary()
    n = m.n_samples
    resid = (m.values - np.asarray(r.values()["kd"]) / np.pi) / m.sigma
    scale = np.sqrt((resid ** 2).sum() / (3 * n))
    mean = np.pi * m.values.mean(0)
    sd = np.pi * 0.01 * scale / np.sqrt(n)
    # the Monte Carlo error of each median from batch means over ten contiguous stretches of the
    # chain (a statistic of the chain itself, not emcee's tau): 4.3 of them is t(9)'s two-sided
    # 99.8% point.  sd / sqrt(ess) was tighter than the chain's real error: across four seeds the
    # medians strayed up to 7.3 such units, and up to 3.7 batch-means errors (which put the chain's
    # effective size near 600, not the 2,000 emcee's tau gives)
    batches = np.array_split(post.samples[:, :3], 10)
    mc_se = np.std([np.median(b, axis=0) for b in batches], axis=0, ddof=1) / np.sqrt(10)
    for c in range(3):
        assert abs(s["median"][c] - mean[c]) < 4.3 * mc_se[c] + 0.05 * sd, (s["median"][c] - mean[c], mc_se[c], sd)
        assert abs(s["std"][c] / sd - 1) < 0.12, (s["std"][c], sd)
    corr = np.asarray(s["correlation"])[:3, :3]
    assert np.abs(corr - np.eye(3)).max() < 0.15  # independent channels
    assert abs(s["median"][3] - np.log(scale)) < 0.02  # the noise scale is recovered


@pytest.mark.slow
def test_laplace_and_mcmc_agree_on_a_well_conditioned_problem():
    spec = "lambert+blinn-phong-normalized"
    truth = {"kd": np.array([0.2, 0.3, 0.4]), "ks": np.array([0.5, 0.6, 0.7]), "exponent": np.array(60.0)}
    m = scattered_measurement(spec, truth, n=1500, noise=0.03, seed=3)
    r = fit(m, spec, loss="log")
    post = sample_posterior(m, r, walkers=32, steps=1500, seed=0, progress=False)
    sd = np.asarray(post.summary()["std"])[:-1]
    laplace = np.concatenate([np.ravel(r.parameters[n].stderr) for n in ("kd", "ks", "exponent")])
    assert np.all(np.abs(sd / laplace - 1) < 0.2), sd / laplace


@pytest.mark.slow
def test_mcmc_reveals_the_eta_k_correlation():
    spec = "blinn-phong-normalized*fresnel"
    truth = {"ks": np.array([1.0]), "exponent": np.array(40.0), "eta": np.array([0.6]), "k": np.array([2.5])}
    m = scattered_measurement(spec, truth, n=800, noise=0.03, seed=4, channels=("Y",))
    r = fit(m, spec, loss="l2")
    post = sample_posterior(m, r, walkers=32, steps=2500, seed=0, progress=False)
    names = post.names
    C = np.asarray(post.summary()["correlation"])
    rho = C[names.index("eta[Y]"), names.index("k[Y]")]
    assert abs(rho) > 0.7, rho
    attached = attach(r, post)
    assert attached.parameters["eta"].posterior["std"][0] > 0
    assert "[[Posterior]]" in attached.report()


def _coverage(steps: int, adapted: bool):
    """(in68, in95) over 40 noisy measurements x 5 parameters of one-channel
    lambert+blinn-phong-normalized*fresnel with known truth: 200 interval checks."""
    spec = "lambert+blinn-phong-normalized*fresnel"
    truth = {"kd": np.array([0.3]), "ks": np.array([0.8]), "exponent": np.array(50.0), "eta": np.array([1.6]),
             "k": np.array([0.8])}
    in68 = in95 = total = 0
    for i in range(40):
        m = scattered_measurement(spec, truth, n=400, noise=0.03, seed=100 + i, channels=("Y",))
        r = fit(m, spec, loss="l2")
        post = sample_posterior(m, r, walkers=24, steps=steps, seed=i, progress=False)
        assert (post.discard >= 500) == adapted  # adaptation discards its 500 stretch steps
        s = post.summary()
        for j, name in enumerate(post.names[:-1]):
            t = float(truth[name.split("[")[0]].ravel()[0])
            in68 += s["p16"][j] <= t <= s["p84"][j]
            in95 += s["p2.5"][j] <= t <= s["p97.5"][j]
            total += 1
    assert total == 200
    return in68, in95


@pytest.mark.slow
def test_adapted_chains_are_calibrated_too():
    """68% and 95% intervals over 200 checks (see _coverage) for chains long enough (2,000 steps) to
    use the covariance-adapted Metropolis moves after 500 stretch steps.  Tolerance: the 99.9%
    binomial range for 200 independent checks, [114, 158] for 68% and >= 180 for 95%.  (The
    700-step stretch-move chains are checked by tests/test_calibration.py, under noise the
    likelihood does not assume and against an independent truth.)"""
    in68, in95 = _coverage(2000, adapted=True)
    assert 114 <= in68 <= 158, in68
    assert in95 >= 180, in95


def _small_fit():
    """A 600-sample ``lambert+blinn-phong-normalized`` measurement with 3% noise, and its log-loss fit."""
    spec = "lambert+blinn-phong-normalized"
    truth = {"kd": np.array([0.2, 0.3, 0.4]), "ks": np.array([0.5, 0.6, 0.7]), "exponent": np.array(60.0)}
    m = scattered_measurement(spec, truth, n=600, noise=0.03, seed=3)
    return m, fit(m, spec, loss="log")


def test_a_chain_is_sampled_in_64_bit_whatever_the_callers_mode():
    """A library user's process has JAX's default 32-bit mode: the chain's likelihood still runs in
    float64 there, so the chain is the one sampled with 64-bit on, step for step (in float32 the
    acceptance decisions differ within a few steps)."""
    m, r = _small_fit()
    a = sample_posterior(m, r, steps=40, seed=2, progress=False)
    jax.config.update("jax_enable_x64", False)
    try:
        b = sample_posterior(m, r, steps=40, seed=2, progress=False)
    finally:
        jax.config.update("jax_enable_x64", True)
    np.testing.assert_array_equal(a.samples, b.samples)


@pytest.mark.slow(seconds=8)
def test_the_adapted_walkers_move_independently_and_the_effective_sample_size_says_so(tmp_path):
    """The adapted chain's Metropolis steps are drawn for each walker on its own.  emcee's
    ``GaussianMove`` with a full covariance moves every walker by one shared step: the 32 walkers
    then moved together like about 3, and the effective sample size, computed as for independent
    walkers, was 10x what the scatter of 16 chains' means showed.  On one 2,000-step chain: the
    mean of the walkers at a step varies as one walker's variance over their number (ratio 1 for
    independent walkers, about 0.2 the estimate's spread here; 10.6 with the shared step), and the
    reported effective sample size is not above twice one computed from the series of walker
    means, which assumes nothing about the walkers' independence."""
    import emcee

    from fitter.uncertainty.posterior import load_chain

    m, r = _small_fit()
    path = tmp_path / "chain.npz"
    p = sample_posterior(m, r, steps=2000, seed=5, progress=False, chain_path=path)
    chain = load_chain(path).chain[p.discard:]
    T, walkers, _ = chain.shape
    mean = chain.mean(1)  # (T, ndim): the walkers' mean at each step
    ratio = mean.var(0) * walkers / chain.reshape(-1, chain.shape[2]).var(0)
    assert np.all(ratio < 1.8) and np.all(ratio > 0.5), ratio
    tau_mean = emcee.autocorr.integrated_time(mean[:, None, :], tol=0)
    ess_mean = T * chain.reshape(-1, chain.shape[2]).var(0) / (mean.var(0) * tau_mean)
    # one series per parameter gives a noisy estimate each (793-4204 here): their median, against
    # the reported size (which takes the slowest parameter's tau), 10x apart with the shared step
    assert 0.2 < p.ess / np.median(ess_mean) < 2.0, (p.ess, ess_mean)


@pytest.mark.slow
def test_same_seed_same_chain_and_resume(tmp_path):
    m, r = _small_fit()
    a = sample_posterior(m, r, walkers=20, steps=400, seed=7, progress=False)
    b = sample_posterior(m, r, walkers=20, steps=400, seed=7, progress=False)
    assert np.array_equal(a.samples, b.samples)
    path = tmp_path / "chain.npz"
    sample_posterior(m, r, walkers=20, steps=200, seed=7, progress=False, chain_path=path)
    resumed = sample_posterior(m, r, walkers=20, steps=400, seed=7, progress=False, chain_path=path)
    assert np.array_equal(resumed.samples, a.samples)
    c = sample_posterior(m, r, walkers=20, steps=400, seed=8, progress=False)
    assert not np.array_equal(c.samples, a.samples)


def test_the_chain_is_emcees_sampler_chain_step_for_step(tmp_path):
    """The chain drives emcee's moves itself (no per-step copy of the random state, no per-walker
    loop over log-probabilities): for one seed it must be the chain emcee's own
    ``EnsembleSampler`` samples, through the stretch steps, the switch to the adapted moves after
    them, and a resume from a saved block.  A correlated Gaussian stands in for a posterior."""
    import emcee

    from fitter.uncertainty.posterior import _adapted, _run_chain

    A = np.array([[2.0, 0.9, 0.0], [0.9, 1.0, 0.3], [0.0, 0.3, 0.5]])

    def log_prob(X):
        return -0.5 * np.einsum("wi,ij,wj->w", X, np.linalg.inv(A), X)

    p0 = np.random.default_rng(3).standard_normal((10, 3))
    steps, adapt, seed = 260, 100, 11
    chain, lp, _ = _run_chain(emcee, log_prob, p0, steps, adapt, 40, seed, None, "x", False)

    s = emcee.EnsembleSampler(10, 3, log_prob, vectorize=True)
    s.random_state = np.random.RandomState(seed).get_state()
    s.run_mcmc(p0, adapt, progress=False)
    first = s.get_chain()
    moves, weights = _adapted(emcee, first[adapt // 2:], 3)
    t = emcee.EnsembleSampler(10, 3, log_prob, vectorize=True, moves=list(zip(moves, weights, strict=True)))
    t.random_state = s.random_state
    t.run_mcmc(first[-1], steps - adapt, progress=False)
    np.testing.assert_array_equal(chain, np.concatenate([first, t.get_chain()]))
    np.testing.assert_array_equal(lp, np.concatenate([s.get_log_prob(), t.get_log_prob()]))
    assert np.any(chain[adapt + 1:] != chain[adapt:-1])  # the adapted steps moved the walkers

    path = tmp_path / "chain.npz"
    _run_chain(emcee, log_prob, p0, 140, adapt, 40, seed, path, "x", False)
    resumed, _, notes = _run_chain(emcee, log_prob, p0, steps, adapt, 40, seed, path, "x", False)
    assert not notes
    np.testing.assert_array_equal(resumed, chain)


@pytest.mark.slow
def test_reduction_keeps_the_optimum_and_the_width():
    from fitter.synthetic import merl_measurement

    spec = "lambert+blinn-phong-normalized"
    truth = {"kd": np.array([0.2, 0.3, 0.4]), "ks": np.array([0.5, 0.6, 0.7]), "exponent": np.array(60.0)}
    m = merl_measurement(spec, truth, noise=0.03, seed=2)
    m = m.subset(np.arange(0, m.n_samples, 4))  # 274k bins
    r = fit(m, spec, loss="log")
    post = sample_posterior(m, r, walkers=20, steps=600, seed=0, reduce=8000, progress=False)
    assert post.reduced_to < 8100 and post.full_samples == m.n_samples
    assert post.optimum_shift_sigma < 3.0  # in the subsample's own standard errors
    s = post.summary()
    sd = np.asarray(s["std"])[:-1]
    laplace = np.concatenate([np.ravel(r.parameters[n].stderr) for n in ("kd", "ks", "exponent")])
    assert np.all(np.abs(sd / laplace - 1) < 0.35), sd / laplace  # the full table's width, not the subsample's
    opt = np.concatenate([np.ravel(r.parameters[n].value) for n in ("kd", "ks", "exponent")])
    assert np.all(np.abs(np.asarray(s["median"])[:-1] - opt) < 0.5 * laplace)  # and its location


def test_an_unreduced_table_reports_no_shift_even_with_a_parameter_at_a_bound():
    """Data smaller than the reduction size are sampled whole: no shift of the optimum is
    reported, and no warning tells the user to increase a reduction that did not happen (a
    parameter at a bound, which has no standard error, had made it say 20 standard errors)."""
    spec = "lambert+ggx*fresnel"
    truth = {"kd": [0.3, 0.2, 0.1], "ks": [0.8, 0.7, 0.5], "alpha": 0.2, "eta": [1.5, 1.5, 1.5], "k": [0.0, 0.0, 0.0]}
    m = scattered_measurement(spec, {k: np.asarray(v, float) for k, v in truth.items()}, n=1500, noise=0.03, seed=2)
    r = fit(m, spec)
    assert any(np.any(np.ravel(p.at_bound) != 0) for p in r.parameters.values() if p.at_bound is not None)
    post = sample_posterior(m, r, walkers=30, steps=60, seed=0, progress=False)
    assert post.reduced_to == post.full_samples == m.n_samples
    assert post.optimum_shift_sigma == 0.0
    assert not any("reduced table" in w for w in post.warnings), post.warnings


@pytest.mark.slow(seconds=10)
def test_a_new_process_loads_the_chains_programs_and_traces_nothing(tmp_path, monkeypatch):
    """The reduced problem's re-optimisation and the walkers' log posterior are stored programs
    (fitter.runtime.programs): a process that finds them traces and compiles nothing, and samples the same
    chain."""
    from conftest import Compiles

    from fitter.runtime import programs

    m, r = _small_fit()
    monkeypatch.setattr(programs, "folder", lambda: tmp_path / "traced")
    programs.forget()
    first = sample_posterior(m, r, walkers=20, steps=40, seed=1, progress=False)

    def no_tracing(fn, args, options):
        raise AssertionError(f"{fn.__qualname__} was traced although it is stored")

    programs.forget()  # a new process's empty memory
    jax.clear_caches()  # jax.jit's own in-memory programs too
    monkeypatch.setattr(programs, "compile_flat", no_tracing)
    try:
        with Compiles() as c:
            second = sample_posterior(m, r, walkers=20, steps=40, seed=1, progress=False)
        assert (c.events, c.traces) == ([], [])
    finally:
        programs.forget()  # nothing loaded from this test's store outlives it
    assert np.array_equal(second.samples, first.samples)


def test_a_second_posterior_replaces_the_first_ones_warnings():
    """Sampling a saved fit again (a longer chain, as the warning advises) replaces the earlier
    chain's warnings instead of listing both."""
    m, r = _small_fit()
    short = sample_posterior(m, r, walkers=20, steps=30, seed=1, progress=False)
    longer = sample_posterior(m, r, walkers=20, steps=60, seed=2, progress=False)
    assert short.warnings and short.warnings != longer.warnings  # chains shorter than 50 tau, each its own
    again = attach(attach(r, short), longer)
    assert [w for w in again.warnings if w.startswith("posterior: ")] == [f"posterior: {w}" for w in longer.warnings]
    assert [w for w in again.warnings if not w.startswith("posterior: ")] == list(r.warnings)


def test_a_corner_plot_of_samples_piled_at_a_bound_is_drawn_quietly(tmp_path, capfd):
    """Parameters held at a bound (nearly every sample one value, four outliers; one constant
    column) are drawn without a warning (the suite makes warnings errors) or a line on stderr."""
    from fitter.uncertainty.plots import corner_plot

    rng = np.random.default_rng(0)

    def piled(c):
        x = np.full(400, c)
        x[:4] += rng.uniform(0.0, 1.0, 4)
        return x

    class Post:
        names = ["a", "b", "c", "log_sigma"]
        optimum = np.array([1.0, 2.0, 0.0, 0.0])
        samples = np.column_stack([piled(1.0), piled(2.0), np.zeros(400), rng.normal(size=400)])

    out = corner_plot(Post, tmp_path / "c.png")
    assert out.exists() and out.stat().st_size > 1000
    assert capfd.readouterr().err == ""


def test_wrong_data_is_refused():
    m = lambert_gaussian(n=300)
    r = fit(m, "lambert", loss="l2")
    with pytest.raises(FitterError, match="not the data the fit was made on"):
        check_data(r, lambert_gaussian(n=300, seed=5))


@pytest.mark.slow
def test_cli_fit_mcmc_and_posterior_command(tmp_path):
    src = ROOT / "data" / "grey-felt.alta"
    run = lambda *a: subprocess.run([sys.executable, str(ROOT / "cli.py"), *map(str, a)], capture_output=True,  # noqa
                                    text=True, timeout=600)
    r = run("fit", src, "--model", "lambert+beckmann*dielectric", "--out", tmp_path, "-u", "mcmc", "--steps", "300",
            "--walkers", "16", "--report")
    assert r.returncode == 0, r.stderr
    d = json.loads((tmp_path / "grey-felt.fit.json").read_text())
    assert "posterior" in d["parameters"]["alpha"] and d["extra"]["posterior"]["diagnostics"]["steps"] == 300
    png = tmp_path / "grey-felt.corner.png"
    assert png.stat().st_size > 10_000
    r = run("posterior", tmp_path / "grey-felt.fit.json", "--steps", "400", "--walkers", "16")
    assert r.returncode == 0, r.stderr
    d = json.loads((tmp_path / "grey-felt.fit.json").read_text())
    assert d["extra"]["posterior"]["diagnostics"]["steps"] == 400
    page = (tmp_path / "grey-felt.report.html").read_text()  # the report beside it is regenerated
    assert "16 walkers x 400 steps" in page and "x 300 steps" not in page


def test_the_corner_plot_draws_each_pair_the_right_way_round():
    """A curved pair (b = a^2, a uniform on [-1, 1]) drawn in the panel of b (up) against a
    (across): ink on the curve (a = -0.9, 0, 0.9), none beside it (b = 0 at a = +-0.9; b = 0.81
    at a = 0).  A panel drawn upside down, or with its axes swapped, fails; the optimum's marks
    are red."""
    from types import SimpleNamespace

    from fitter.uncertainty.plots import GAP, corner_figure, panel_ranges

    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, 20000)
    samples = np.column_stack([a, a ** 2 + 0.03 * rng.standard_normal(a.size)])
    post = SimpleNamespace(samples=samples, names=["a", "b"], optimum=np.array([0.0, 0.0]))
    fig, ax = corner_figure(post)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(float)
    lo, hi = panel_ranges(samples, post.optimum)

    def ink(va, vb):  # darkness (0 white, 1 black) at (a, b) in the panel of row 1, column 0 (k = 2)
        x = GAP / 2 + (1 - GAP) * (va - lo[0]) / (hi[0] - lo[0])
        y = GAP / 2 + (1 - GAP) * (vb - lo[1]) / (hi[1] - lo[1])
        px, py = ax.transData.transform((x, y))
        r, c = int(round(image.shape[0] - py)), int(round(px))
        return 1 - image[r - 1:r + 2, c - 1:c + 2].mean() / 255

    on = [ink(-0.9, 0.81), ink(0.9, 0.81), ink(0.0, 0.02)]
    off = [ink(-0.9, 0.0), ink(0.9, 0.0), ink(0.0, 0.81)]
    assert min(on) > 0.1 and max(off) < 0.02, (on, off)
    assert ((image[..., 0] - image[..., 2]) > 100).any()  # the optimum's red marks
