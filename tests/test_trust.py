"""Every number a user reads says whether it can be trusted: the cases the trust issue observed
(a fit that does not fit, a retro-reflective tape, parameters the data cannot determine), and no
false alarm on a fit that is right."""
import json

import numpy as np
import pytest
from conftest import DATA

import fitter
from fitter.cli import main
from fitter.fit import FitResult, fit
from fitter.synthetic import scattered_measurement

pytestmark = pytest.mark.xdist_group("trust")  # its module fixture is computed once


@pytest.fixture(scope="module")
def blue_paint():
    return fit(fitter.load(DATA / "blue-paint-slice.exr"))  # the default model: a misfit


def test_a_fit_that_does_not_fit_says_so_everywhere(blue_paint, tmp_path):
    r = blue_paint
    assert r.verdict["grade"] == "inadequate" and not r.adequate
    assert any("off by more than 2x" in x for x in r.verdict["reasons"])
    assert r.verdict["suggestions"]  # and says what to try
    d = json.loads(r.dumps())
    assert any(w.startswith("fit is INADEQUATE") for w in d["warnings"])
    assert d["verdict"]["grade"] == "inadequate"
    assert "verdict            = INADEQUATE" in r.report()
    from fitter.report.html import fit_page, index_page

    page = fit_page(r, {}, [], tmp_path, "blue")
    assert "Can I trust this fit?" in page and "verdict: inadequate" in page
    row = {"name": "blue", "model": r.model, "status": "done", "metrics": r.metrics, "verdict": "inadequate",
           "aic": r.aic, "bic": r.bic}
    assert ">inadequate<" in index_page([row])


def test_the_samples_the_fit_misses_are_counted_over_all_that_stand_clear_of_the_noise_floor():
    """The verdict counts the samples the fit misses by 2x among those whose datum stands clear of
    the noise floor, the noise's additive part.  Not of the whole sigma a fit's data carry: its
    proportional part scales with the fit's value, so with ``b >= 2/3`` it kept only samples the
    fit missed, and a fit that misses a third of its samples was said to miss all of them.  The
    truth here is counted from the data and the fit's values directly; a tenth of the samples lie
    below the floor and are not counted."""
    import dataclasses

    from fitter.fit.adequacy import measure

    v = scattered_measurement("lambert", {"kd": [0.3]}, n=4000, channels=("Y",)).valid()
    rho, i = v.values.copy(), np.arange(v.n_samples)[:, None]
    a = np.array([1e-3])
    d = np.where(i % 10 == 9, 2e-3, rho * np.where(i % 10 < 3, 3.0, 1.2))  # 3/10 missed by 3x; 1/10 at 2a
    carried = np.sqrt(a ** 2 + (0.8 * rho) ** 2)  # the sigma a fit's data carry: from the model values
    clear, ratio = d > 3 * a, d / rho
    truth = np.count_nonzero(clear & ((ratio > 2) | (ratio < 0.5))) / np.count_nonzero(clear)
    assert abs(truth - 1 / 3) < 0.01 and np.all(ratio[d > 3 * carried] > 2)  # the old choice: only misses
    got = measure(dataclasses.replace(v, values=d, sigma=carried), rho, floor=a)
    assert got["n_clear"] == np.count_nonzero(clear)
    assert got["off_by"] == pytest.approx(truth, abs=1e-12)


@pytest.mark.slow(seconds=5)
def test_a_large_proportional_noise_reports_the_share_of_samples_missed():
    """End to end: data that scatter by a factor exp(N(0, 1)) about a Lambert + GGX surface, fitted
    with that model, get a proportional noise estimate above 2/3 (and an inadequate verdict: no
    measurement is that noisy).  The share of samples off by 2x that the verdict reports is the
    share among the data and fit values, counted directly over the samples above 3 a (the
    log-normal scatter is not of the noise model's form, and its additive part is large: a third
    of the samples stand clear of it)."""
    import dataclasses

    spec = "lambert+ggx"
    v = scattered_measurement(spec, {"kd": [0.2, 0.3, 0.4], "ks": [0.5, 0.5, 0.5], "alpha": 0.3}, n=3000, seed=4).valid()
    d = v.values * np.exp(np.random.default_rng(9).normal(0.0, 1.0, v.values.shape))
    r = fit(dataclasses.replace(v, values=d), spec)
    assert min(r.noise["b"]) > 2 / 3 and r.verdict["grade"] == "inadequate"
    rho = r.eval(v.wi, v.wo)
    off, clear = (d > 2 * rho) | (d < rho / 2), d > 3 * np.asarray(r.noise["a"])
    direct = np.count_nonzero(off & clear) / np.count_nonzero(clear)
    assert np.mean(clear) > 0.2 and 0.2 < direct < 0.8
    old = d > 3 * np.sqrt(np.asarray(r.noise["a"]) ** 2 + (np.asarray(r.noise["b"]) * rho) ** 2)
    assert np.all(off[old])  # what the whole sigma chose: misses only
    assert r.verdict["checks"]["off_by_2x_fraction"] == pytest.approx(direct, abs=1e-9)
    assert f"{100 * direct:.0f}% of the samples are off by more than 2x" in r.verdict["reasons"]


@pytest.mark.slow
def test_the_true_model_gets_a_good_verdict_and_calibrated_noise():
    """No false alarm: grey felt is lambert+beckmann*dielectric with 2% multiplicative noise."""
    r = fit(fitter.load(DATA / "grey-felt.alta"), "lambert+beckmann*dielectric")
    assert r.verdict["grade"] == "good", r.verdict
    assert r.noise["form"] == "auto" and abs(r.noise["b"][0] - 0.02) < 0.004  # the noise it was made with
    assert 0.85 < r.redchi < 1.15
    st = r.statistics
    assert st["ndata"] == 936 and st["nvarys"] == 4 and st["nfree"] == 932
    assert st["bic"] - st["aic"] == pytest.approx(st["k"] * (np.log(936) - 2))
    assert all(p.determined for p in r.parameters.values() if p.vary)


def test_sigma_columns_are_used_and_judged(tmp_path):
    r = fit(fitter.load(DATA / "red-plastic.csv"), "lambert+ggx*dielectric")
    assert r.noise["form"] == "sigma" and r.verdict["grade"] == "good"
    # the same data with the sigma columns claiming 3x less noise than they have: chi-square says so
    m = fitter.load(DATA / "red-plastic.csv")
    import dataclasses

    small = dataclasses.replace(m, sigma=m.sigma / 3)
    bad = fit(small, "lambert+ggx*dielectric")
    assert bad.verdict["grade"] == "inadequate" and any("sigma" in x for x in bad.verdict["reasons"])


@pytest.mark.slow
def test_retro_reflection_is_named(shared):
    m = fitter.load(shared / "alta_measured" / "retro-gray-tape.dat",
                    options={"param_out": "INV_STERADIAN_COSINE_FACTOR"})
    for spec in ("lambert+ggx*fresnel", "lambert+blinn-phong"):
        r = fit(m, spec)
        assert r.verdict["grade"] == "inadequate"
        assert any(x.startswith("retro-reflection") for x in r.verdict["reasons"]), r.verdict["reasons"]
        assert any("retro-reflection" in t for t in r.verdict["suggestions"])


@pytest.mark.slow(seconds=5)
def test_parameters_the_data_cannot_determine_get_the_profile_likelihoods_interval(shared):
    """pink felt is one theta_h slice: ks and eta (one Fresnel value per angle) trade off exactly.
    The curvature's error bar along that ridge is small and wrong; on a file this small the profile
    likelihood gives the interval instead: one-sided for ks, which F <= 1 bounds below only (ks F
    is the datum), up to the bound above.  Unweighted (no likelihood to profile) they get none."""
    m = fitter.load(shared / "alta_measured" / "pink-felt-1d.alta")
    r = fit(m, "lambert+ggx*dielectric")
    ks = r.parameters["ks"]
    for name in ("ks", "eta"):
        p = r.parameters[name]
        assert not p.determined and p.tradeoff
        assert np.all(np.isfinite(np.asarray(p.stderr, float))) and p.profile is not None
    lo1, hi1 = ks.interval(1)
    lo2, _ = ks.interval(2)
    value = np.asarray(ks.value, float)
    assert np.all((lo2 < lo1) & (lo1 < value) & (0 < lo2)), (lo1, lo2, value)  # bounded below by the data
    assert np.all(hi1 == ks.max)  # and not above: the ridge runs to the bound
    d = json.loads(r.dumps())
    assert d["parameters"]["ks"]["determined"] is False and d["parameters"]["ks"]["profile"]["upper_1se"] == [ks.max] * 3
    report = r.report()
    assert "profile likelihood;" in report and "not determined alone: trades off with eta[R]" in report
    assert any("not determined by these data" in w and "profile likelihood" in w for w in r.warnings)
    assert any("not determined" in n and "profile likelihood" in n for n in r.verdict["notes"])
    again = FitResult.from_json(d)
    assert not again.parameters["eta"].determined and again.parameters["eta"].tradeoff == r.parameters["eta"].tradeoff
    assert again.parameters["ks"].interval(1)[0].tolist() == lo1.tolist()

    assert "ks[R]:" in report and "+(to its bound)/-" in report  # no distance to a bound passed as an error
    # a conductor's ks on the same slice: k falls to its bound as ks rises, and a march that
    # released k there restarted far from its path and met a false cliff (limits 73, 14 and 4.6)
    metal = fit(m, "lambert+ggx*fresnel").parameters["ks"]
    assert np.all(metal.interval(1)[1] == metal.max) and np.all(metal.interval(2)[1] == metal.max)

    flat = fit(m, "lambert+ggx*dielectric", noise="none")
    for name in ("ks", "eta"):
        p = flat.parameters[name]
        assert not p.determined and np.all(np.isnan(np.asarray(p.stderr, float)))
    assert "not determined: trades off with" in flat.report()
    assert any("get no error bar" in w for w in flat.warnings)
    assert any("with no error bar" in n for n in flat.verdict["notes"])


def test_exact_data_are_not_reweighted():
    truth = {"kd": np.array([0.2, 0.3, 0.4]), "ks": np.array([0.5, 0.6, 0.7]), "exponent": np.array(60.0)}
    m = scattered_measurement("lambert+blinn-phong-normalized", truth, n=800, seed=2)
    r = fit(m, "lambert+blinn-phong-normalized")
    assert r.noise["form"] == "none"  # residuals at rounding level: nothing to estimate
    np.testing.assert_allclose(r.parameters["exponent"].value, 60.0, rtol=1e-8)


@pytest.mark.slow(seconds=5)
def test_fit_models_ranks_by_bic_with_verdicts(tmp_path, capsys):
    main(["fit", str(DATA / "grey-felt.alta"), "--models", "lambert,lambert+beckmann*dielectric", "-o", str(tmp_path)])
    best = json.loads((tmp_path / "grey-felt.fit.json").read_text())
    assert best["model"] == "lambert+beckmann*dielectric"
    lam = json.loads((tmp_path / "grey-felt-lambert.fit.json").read_text())
    assert lam["statistics"]["bic"] > best["statistics"]["bic"] and lam["verdict"]["grade"] != "good"
    err = capsys.readouterr()
    assert "ranked by BIC" in err.out and "lambert+beckmann*dielectric" in err.out
    assert "best by BIC: lambert+beckmann*dielectric" in err.err


def test_noise_options_are_checked(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["fit", str(DATA / "grey-felt.alta"), "--noise", "sigma", "-o", str(tmp_path)])
    assert e.value.code == 2 and "needs sigma columns" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["fit", str(DATA / "grey-felt.alta"), "--noise", "bogus", "-o", str(tmp_path)])
    assert e.value.code == 2 and "--noise: Input should be" in capsys.readouterr().err


def test_the_noise_likelihood_gradient_and_estimate():
    """The analytic gradient equals central differences, and the estimate recovers a mixed noise
    drawn with NumPy (50,000 residuals per channel: a within 6% and b within 3% of the truth)."""
    from fitter.fit import noise

    rng = np.random.default_rng(7)
    m = rng.lognormal(-1.0, 1.5, (50_000, 2))
    a, b = np.array([0.01, 0.002]), np.array([0.05, 0.02])
    e = rng.normal(0.0, np.sqrt(a ** 2 + (b * m) ** 2))
    for form in ("auto", "proportional"):
        theta = np.log([0.02, 0.03])
        f, g = noise._neg_log_lik(theta, e[:, 0] ** 2, m[:, 0] ** 2, form)
        h = 1e-6
        num = [(noise._neg_log_lik(theta + d, e[:, 0] ** 2, m[:, 0] ** 2, form)[0]
                - noise._neg_log_lik(theta - d, e[:, 0] ** 2, m[:, 0] ** 2, form)[0]) / (2 * h)
               for d in (np.array([h, 0.0]), np.array([0.0, h]))]
        np.testing.assert_allclose(g, num, rtol=1e-6, atol=1e-6 * abs(f))
    est = noise.estimate(e, m, "auto")
    np.testing.assert_allclose(est.a, a, rtol=0.06)
    np.testing.assert_allclose(est.b, b, rtol=0.03)


def test_whether_the_noise_weights_changed_is_decided_as_over_every_sample():
    """:func:`noise.changed` reads two values per channel (the smallest and the largest |rho|); it
    must answer as the comparison of the two sigmas at every sample does, on both sides of the
    10% threshold, with floors and proportional parts moving in either direction."""
    from fitter.fit import noise

    rng = np.random.default_rng(3)
    rho = np.concatenate([rng.lognormal(-2.0, 2.0, (20_000, 3)), [[0.0, 1e-9, 50.0]]])
    answers = []
    for _ in range(400):
        a0, b0 = rng.lognormal(-5, 1.5, 3), rng.lognormal(-3, 1.0, 3)
        a1, b1 = a0 * rng.lognormal(0, 0.08, 3), b0 * rng.lognormal(0, 0.08, 3)
        old, new = noise.NoiseEstimate("auto", a0, b0), noise.NoiseEstimate("auto", a1, b1)
        brute = bool(np.max(np.abs(new.sigma(rho) / old.sigma(rho) - 1.0)) > 0.1)
        assert noise.changed(old, new, rho) == brute
        answers.append(brute)
    assert 40 < sum(answers) < 360  # both answers were exercised


@pytest.mark.parametrize("form", ["auto", "proportional"])
def test_the_noise_likelihood_is_minimised_as_scipy_does(form):
    """fitter's own two-parameter minimiser against SciPy's L-BFGS-B (the independent reference)
    on the same likelihood and box: mixed, nearly additive, nearly proportional and bound-held
    noise; it must reach a likelihood at least as low, at the same point."""
    from scipy.optimize import minimize

    from fitter.fit import noise

    rng = np.random.default_rng(11)
    for a, b in [(0.01, 0.05), (0.05, 1e-6), (1e-7, 0.03), (0.003, 0.2), (0.0, 0.0)]:
        m = rng.lognormal(-1.0, 1.5, 20_000)
        e = rng.normal(0.0, np.sqrt(a ** 2 + (b * m) ** 2 + 1e-30))
        e2, m2 = e ** 2, m ** 2
        lo, hi = np.log([1e-8, 1e-7]), np.log([1.0, 20.0])
        start = np.log([0.02, 0.1])
        free = [form != "proportional", True]
        if form == "proportional":
            start[0] = lo[0]
        ours = noise.minimise_likelihood(e2, m2, form, start, lo, hi, free)

        def f(t, lo=lo, e2=e2, m2=m2):
            x = np.array([lo[0], t[0]]) if form == "proportional" else t
            val, g = noise._neg_log_lik(x, e2, m2, form)
            return val, (g[1:] if form == "proportional" else g)

        x0 = start[1:] if form == "proportional" else start
        bounds = list(zip(lo, hi, strict=True))[1:] if form == "proportional" else list(zip(lo, hi, strict=True))
        ref = minimize(f, x0, jac=True, method="L-BFGS-B", bounds=bounds, options={"ftol": 1e-15, "gtol": 1e-12})
        f_ours = f(ours[1:] if form == "proportional" else ours)[0]
        assert f_ours <= ref.fun + 1e-9 * abs(ref.fun)
        np.testing.assert_allclose(ours[1:] if form == "proportional" else ours, ref.x, atol=2e-3)


def test_the_likelihood_under_another_fits_noise_bounds_the_profiled_one_from_above():
    """``nll_given`` holds the noise at one fit's estimate: at that fit's model values it is the
    profiled -log L, and at any other model values it is at least theirs (the profiled one
    minimises over the noise), which is what lets the one-optimum path test hold the winner's
    noise and err only towards two basins.  The data: mixed noise drawn around a truth, the
    candidates scaled and tilted copies of it."""
    from fitter.fit.noise import nll_given, profiled, profiled_nll

    rng = np.random.default_rng(3)
    truth = rng.uniform(0.01, 2.0, size=(4000, 3))
    values = truth + rng.normal(size=truth.shape) * np.sqrt((0.03 * truth) ** 2 + 0.002 ** 2)
    a = truth * 1.01
    nll_a, est_a = profiled(values, a, "auto", 0, truth)
    assert nll_given(est_a, values, a, 0, truth) == pytest.approx(nll_a, rel=1e-12)
    for b in (truth * 0.97, truth * (1.0 + 0.05 * np.linspace(-1, 1, 3)), truth + 0.01):
        assert nll_given(est_a, values, b, 0, truth) >= profiled_nll(values, b, "auto", 0, truth) - 1e-9
    far = truth * 0.8  # a misfit whose own estimate grows its noise: held, the noise cannot excuse it
    assert nll_given(est_a, values, far, 0, truth) > profiled_nll(values, far, "auto", 0, truth) + 100.0


def test_a_basin_the_data_cannot_reject_leaves_the_elements_it_changes_without_an_error_bar():
    """Two optima whose negative log-likelihoods differ by less than half the chi-square(1) 95%
    point: the elements that differ between them by more than two standard errors are not
    determined (an error bar from one mode's curvature describes that mode only); a basin the
    data reject, or an element that agrees within its error bar, changes nothing."""
    from fitter.fit.adequacy import AMBIGUOUS_NLL, Identifiability, other_basin

    names = ["ks[R]", "eta[R]", "k[R]"]
    ident = Identifiability(np.ones(3, bool), [(), (), ()], [])
    p, err = np.array([1.0, 0.5, 3.0]), np.array([0.01, 0.02, 0.1])
    p_other = np.array([1.015, 2.5, 3.05])  # ks within 2 SE, eta 100 SE away, k within 1 SE
    near = other_basin(ident, names, p, p_other, err, margin=0.5)
    assert near.determined.tolist() == [True, False, True]
    assert "another basin" in near.partners[1] and any("another basin" in m for m in near.messages)
    assert other_basin(ident, names, p, p_other, err, margin=AMBIGUOUS_NLL + 1.0) is ident


def test_two_starts_are_one_optimum_only_where_no_ridge_lies_between_them():
    """A -log L with two minima 0.1 apart in depth and a ridge of 3 between them (a double well
    along the first axis, a flat valley along the second): points of one well, or along the
    valley, are one optimum; the two wells are not, however close their depths."""
    from fitter.fit.basins import ONE_OPTIMUM_NLL, one_optimum

    def nll(u):
        x, y = u
        return 3.0 * (x * x - 1.0) ** 2 + 0.05 * x + 1e-4 * y * y

    a, b = np.array([-1.0, 0.0]), np.array([1.0, 0.0])
    assert not one_optimum(nll, a, b, nll(a), nll(b))
    along = np.array([-1.0, 9.0])  # 8e-3 higher, down the valley
    assert one_optimum(nll, a, along, nll(a), nll(along))
    assert one_optimum(nll, a, a + 1e-6, nll(a), nll(a + 1e-6))
    # a shallow ridge (its rise on the path just over the tolerance) still parts two optima
    def shallow(u):
        return 2.0 * ONE_OPTIMUM_NLL * (u[0] * u[0] - 1.0) ** 2

    assert not one_optimum(shallow, a, b, shallow(a), shallow(b))


def test_a_fresnel_channel_at_a_favoured_bound_leaves_its_other_elements_without_an_error_bar():
    """k[B] at its lower bound 0 (which the data favour) makes channel B a dielectric-like Fresnel:
    the error bars of ks[B] and eta[B] hold only with k[B] there, so they are not shown; channel
    R, whose elements are all inside, keeps its error bars."""
    from fitter.fit.adequacy import Identifiability, conditional_on_a_bound

    names = ["ks[R]", "ks[B]", "eta[R]", "eta[B]", "k[R]", "k[B]"]
    ident = Identifiability(np.ones(6, bool), [()] * 6, [])
    groups = [[0, 2, 4], [1, 3, 5]]  # (ks, eta, k) of R, of B
    out = conditional_on_a_bound(ident, names, groups, held={5})
    assert out.determined.tolist() == [True, False, True, False, True, True]
    assert "k[B]" in out.partners[1] and "k[B]" in out.partners[3]
    assert any("k[B] sits at its bound" in m for m in out.messages)
    assert conditional_on_a_bound(ident, names, groups, held=set()).determined.all()


def test_every_conductor_lobes_fresnel_channel_is_one_group():
    from fitter.fit.basins import fresnel_channels
    from fitter.fit.layout import make_layout
    from fitter.models.model import parse_model

    model = parse_model("lambert+ggx*fresnel+ggx*fresnel", 3)
    values = {p.name: (np.full(3, p.default) if p.per_channel else p.default) for p in model.params}
    layout = make_layout(model, values, set(), ("R", "G", "B"))
    groups = fresnel_channels(model, layout)
    assert len(groups) == 6
    for g in groups:
        labels = sorted(layout.names[j] for j in g)
        channel = labels[0][-2]
        prefix = labels[0].split(".")[0]
        assert labels == sorted(f"{prefix}.{n}[{channel}]" for n in ("eta", "k", "ks")), labels


GOLDISH = {"kd": [0.05, 0.04, 0.02], "ks": [0.9, 0.8, 0.6], "alpha": 0.2, "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]}


def _perturbed(rel_noise=0.0, ripple=0.0, seed=3):
    """Exact ``lambert+ggx*fresnel`` data times ``(1 + ripple cos(6 theta_h))`` (structure the model
    cannot follow) plus proportional Gaussian noise, without sigma columns."""
    import dataclasses

    m = scattered_measurement("lambert+ggx*fresnel", {k: np.asarray(x, float) for k, x in GOLDISH.items()},
                              n=4000, seed=seed)
    h = m.wi + m.wo
    theta_h = np.arccos(np.clip(h[:, 2] / np.linalg.norm(h, axis=1), -1, 1))
    rng = np.random.default_rng(seed + 1)
    values = m.values * (1 + ripple * np.cos(6 * theta_h))[:, None]
    return dataclasses.replace(m, values=values * (1 + rel_noise * rng.standard_normal(values.shape)), sigma=None)


@pytest.mark.slow(seconds=8)
def test_data_exact_to_their_stored_precision_are_not_reweighted_and_say_so():
    """Relative noise of 1e-6 (a renderer's single-precision table) is no noise to estimate: the
    fit is unweighted, and its noise record says why; 1e-3 (a very good instrument) is estimated."""
    for rel, form in ((1e-6, "none"), (1e-3, "auto")):
        r = fit(_perturbed(rel_noise=rel), "lambert+ggx*fresnel")
        assert r.noise["form"] == form, (rel, r.noise)
        assert any("rounding level" in n for n in r.noise.get("notes", [])) == (form == "none")
        assert not any("variance is not uniform" in w for w in r.warnings), r.warnings


@pytest.mark.slow(seconds=6)
def test_a_single_precision_table_with_a_sharp_peak_is_exact():
    """A renderer's float32 table of a sharp conductor spans five orders of magnitude: its peak's
    rounding (1e-7 of thousands per sr) is above 1e-4 of the median value, yet it is no noise, and the fit
    stays unweighted.  The same table with 0.1% proportional noise is estimated."""
    import dataclasses

    truth = {"ks": [1.0, 1.0, 1.0], "alpha": 0.01, "eta": [0.2, 0.5, 1.4], "k": [3.5, 2.6, 1.9]}
    m = scattered_measurement("ggx*fresnel", {k: np.asarray(v, float) for k, v in truth.items()}, n=4000, seed=3)
    single = dataclasses.replace(m, values=m.values.astype(np.float32).astype(float)).valid()
    r = fit(single, "ggx*fresnel")
    assert r.noise["form"] == "none" and any("rounding level" in n for n in r.noise["notes"]), r.noise
    np.testing.assert_allclose(r.values()["alpha"], 0.01, rtol=1e-5)
    left = single.values - r.eval(single.wi, single.wo)  # the case: measured by the median, not exact
    assert (np.sqrt((left ** 2).mean(0)) > 1e-4 * np.median(single.values, 0)).any()
    rng = np.random.default_rng(4)
    noisy = dataclasses.replace(m, values=m.values * (1 + 1e-3 * rng.standard_normal(m.values.shape)))
    assert fit(noisy, "ggx*fresnel").noise["form"] == "auto"


def test_structure_too_small_to_see_is_a_note_and_structure_that_shows_a_reason():
    """Every residual of exact data with a ripple in theta_h is structure.  At 0.02% no rendering
    shows it: the grade is good and a note says how small it is; at 10% it is a reason."""
    small = fit(_perturbed(ripple=2e-4), "lambert+ggx*fresnel")
    assert small.verdict["checks"]["structure_fraction"] > 0.10  # statistically, structure
    assert small.verdict["grade"] == "good", small.verdict["summary"]
    assert any("below what a rendering shows" in n for n in small.verdict["notes"]), small.verdict["notes"]
    large = fit(_perturbed(ripple=0.1), "lambert+ggx*fresnel")
    assert large.verdict["grade"] != "good" and any("systematic residuals" in t for t in large.verdict["reasons"])


def test_the_verdict_suggests_the_lobes_own_other_distribution():
    """A misfit's advice comes from the lobes (``Lobe.siblings``), not from matching their names:
    a GGX fit is told to try Beckmann and the reverse; a lobe with no sibling is told to try a
    microfacet lobe."""
    from fitter.fit.adequacy import _suggest
    from fitter.models.model import parse_model

    assert "lambert+beckmann*fresnel (the other distribution)" in _suggest(parse_model("lambert+ggx*fresnel", 3))
    assert "ggx*dielectric (the other distribution)" in _suggest(parse_model("beckmann*dielectric", 3))
    phong = _suggest(parse_model("lambert+phong", 3))
    assert "lambert+ggx*fresnel (a microfacet lobe)" in phong and not any("other distribution" in s for s in phong)


def test_grazing_advice_fits_the_model_it_is_given_to():
    """Data 2.5x a fit at grazing angles only: the verdict names the region, and its advice is one
    the model can take.  A model whose specular lobe has a Fresnel term is not told to add one
    (it is told the other distribution), one without is; no advice repeats the "try:" before it."""
    import dataclasses

    from fitter.fit.adequacy import assess, measure
    from fitter.models.model import parse_model

    v = scattered_measurement("lambert", {"kd": [0.3]}, n=4000, channels=("Y",)).valid()
    ti, to = np.arccos(v.wi[:, 2]), np.arccos(v.wo[:, 2])
    grazing = np.maximum(ti, to) > np.radians(80)
    assert 0.05 < grazing.mean() < 0.5
    d = dataclasses.replace(v, values=np.where(grazing[:, None], 2.5, 1.0) * v.values)
    advice = {}
    for spec in ("lambert+ggx*fresnel", "lambert+phong"):
        verdict = assess(d, v.values, parse_model(spec, 1), "none", None, {"nfree": 3990}, {}, True, False, False,
                         measured=measure(d, v.values))
        assert any(r.startswith("grazing:") for r in verdict["reasons"]), verdict["summary"]
        assert "try: try" not in verdict["summary"] and verdict["suggestions"], verdict["summary"]
        named = [s.split(" (")[0] for s in verdict["suggestions"]]
        assert len(named) == len(set(named)), verdict["suggestions"]  # no model suggested twice
        advice[spec] = " ".join(verdict["suggestions"])
    assert "Fresnel" not in advice["lambert+ggx*fresnel"] and "lambert+beckmann*fresnel" in advice["lambert+ggx*fresnel"]
    assert "a Fresnel term" in advice["lambert+phong"]


def test_the_typical_error_is_the_noises_own_size_and_every_view_shows_it(tmp_path):
    """On the true model, the typical error a user reads is the size of the noise the data carry:
    log-normal scatter of 3% (not the Gaussian the likelihood assumes) has a median |log| of
    0.6745 x 3%, counted here from the data and the noise-free values directly.  The terminal, the
    JSON, the HTML report, the batch index and the presets' header all show it, and the terminal
    says that the relative RMS is ruled by the darkest samples."""
    import dataclasses

    from fitter.report.html import fit_page, index_page

    spec = "lambert+ggx*dielectric"
    clean = scattered_measurement(spec, {"kd": [0.3, 0.2, 0.1], "ks": [0.8, 0.8, 0.8], "alpha": 0.2, "eta": [1.5] * 3},
                                  n=1500, seed=7)
    noisy = clean.values * np.exp(0.03 * np.random.default_rng(8).standard_normal(clean.values.shape))
    r = fit(dataclasses.replace(clean, values=noisy), spec)
    direct = float(np.expm1(np.median(np.abs(np.log(noisy / clean.values)))))
    assert abs(direct - np.expm1(0.6745 * 0.03)) < 0.002  # the noise drawn is the noise meant
    median, p90 = r.typical_error
    assert median == pytest.approx(direct, rel=0.08) and median < p90 < 4 * median
    assert r.verdict["typical_error"]["median"] == median
    assert json.loads(r.dumps())["verdict"]["typical_error"]["p90"] == pytest.approx(p90)
    text = r.report()
    assert f"typical error      = {100 * median:.3g}%" in text
    assert "relative" in text and "the darkest samples rule it" in text
    assert f"{100 * median:.3g}%" in fit_page(r, {}, [], tmp_path, "plastic")
    row = {"name": "plastic", "model": r.model, "status": "done", "metrics": r.metrics, "verdict": "good",
           "typical_error": [median, p90], "aic": r.aic, "bic": r.bic}
    assert f">{100 * median:.3g}%<" in index_page([row])
    assert FitResult.from_json(json.loads(r.dumps())).typical_error == pytest.approx((median, p90))
    from fitter.presets import export

    (osl,) = export(r, "osl", tmp_path, "plastic")
    assert f"typical error of the fit: {100 * median:.3g}%" in osl.read_text()
