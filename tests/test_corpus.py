"""Fits on data nobody tuned fitter to: BRDF values from Mitsuba 3 (a third party's code, not
fitter's models), with noise drawn as proportional plus additive Gaussian and no sigma columns,
fitted by the default fit with the truth's own family (benchmarks/corpus.py makes the data).

The issue's metal (kd 0.08/0.06/0.03, GGX alpha 0.25, eta 0.27/0.68/1.32, k 3.61/2.62/2.29, 3,000
MERL-like pairs, 3% + 0.002 /sr) landed in a false optimum (a channel at eta 0.02, k 20: a scaled
perfect mirror) in 21 of 30 replicates; every replicate here must reach a likelihood no worse than
the truth's, be graded good, and cover the truth as often as its error bars say (binomial bounds)."""
from __future__ import annotations

import sys

import numpy as np
import pytest
from conftest import ROOT
from scipy.stats import binom

sys.path.insert(0, str(ROOT / "benchmarks"))
import corpus  # noqa: E402

from fitter.fit import fit  # noqa: E402
from fitter.fit.engine import bound_checks, prepare, start_point  # noqa: E402
from fitter.fit.noise import profiled_nll  # noqa: E402
from fitter.fit.problem import build_problem  # noqa: E402

pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
pytestmark = pytest.mark.xdist_group("corpus")

METAL = corpus.conductor("issue metal", (0.27, 0.68, 1.32), (3.61, 2.62, 2.29), alpha=0.25, kd=(0.08, 0.06, 0.03))
GOLD = corpus.conductor("gold-like", (0.18, 0.42, 1.37), (3.42, 2.35, 1.77), alpha=0.15)
REPS = 8


def _coverage_bounds(n: int, p: float, alpha: float = 1e-3) -> tuple[float, float]:
    """The central 1 - alpha interval of a Binomial(n, p) count, as fractions."""
    return binom.ppf(alpha / 2, n, p) / n, binom.ppf(1 - alpha / 2, n, p) / n


@pytest.mark.slow(seconds=20)
def test_the_issue_metal_reaches_its_optimum_in_every_replicate():
    inside1 = inside2 = total = 0
    for seed in range(REPS):
        m, rho = corpus.measurement(METAL, "merl-like", n=3000, proportional=0.03, additive=0.002, seed=seed)
        r = fit(m, "lambert+ggx*fresnel")
        rm = r.eval(m.wi, m.wo)
        assert profiled_nll(m.values, rm) <= profiled_nll(m.values, rho), seed  # no worse than the truth
        assert np.all(np.asarray(r.parameters["k"].value) < 10), (seed, r.parameters["k"].value)  # no mirror corner
        assert r.verdict["grade"] == "good", (seed, r.verdict["summary"])
        for name, true in METAL.values.items():
            (lo1, hi1), (lo2, hi2) = r.parameters[name].interval(1), r.parameters[name].interval(2)
            t = np.atleast_1d(true)
            inside1 += int(np.sum((lo1 <= t) & (t <= hi1)))
            inside2 += int(np.sum((lo2 <= t) & (t <= hi2)))
            total += t.size
    lo1, hi1 = _coverage_bounds(total, 0.6827)
    lo2, hi2 = _coverage_bounds(total, 0.9545)
    assert lo1 <= inside1 / total <= hi1, (inside1, total)
    assert lo2 <= inside2 / total <= hi2, (inside2, total)


@pytest.mark.slow(seconds=8)
def test_a_pure_conductor_fitted_with_a_diffuse_term_holds_kd_at_zero_as_an_answer():
    """Mitsuba's roughconductor has no diffuse part: kd at 0 is the truth, at its bound.  It is
    reported as a constrained optimum with a one-sided limit, and the verdict stays good, noisy
    or noise-free; its readable error (median |log(fit / data)|) is small."""
    for p, a in ((0.03, 0.002), (0.0, 0.0)):
        m, _ = corpus.measurement(GOLD, "merl-like", n=3000, proportional=p, additive=a, seed=3)
        r = fit(m, "lambert+ggx*fresnel")
        held = r.constrained()
        kd, se = np.asarray(r.parameters["kd"].value), np.asarray(r.parameters["kd"].stderr, float)
        for j, c in enumerate("RGB"):  # at 0 and held there, or a noisy hair above it
            assert f"kd[{c}]" in held or kd[j] < 3 * se[j], (c, kd, se, held)
        assert held and all(0 < h["one_sided_95"] < 0.01 for h in held.values())
        if not p:
            assert len(held) == 3
        assert r.verdict["grade"] == "good", r.verdict["summary"]
        assert not any("bound" in w for w in r.warnings), r.warnings
        assert r.verdict["checks"]["log_error_median"] < (0.03 if p else 1e-4)


def test_a_bound_the_cost_falls_away_from_is_a_trap():
    """The classifier itself, on the issue metal's data at the truth with kd[R] moved onto its
    bound 0: moving it inward lowers the cost (a trap); held at 1e-9 of the truth's ks is not."""
    m, _ = corpus.measurement(METAL, "merl-like", n=1200, proportional=0.03, additive=0.002, seed=11)
    v, model, loss, layout, _ = prepare(m, "lambert+ggx*fresnel", "l2", None, METAL.values, (), 0, guess=False)
    prob = build_problem(v, model, loss, layout)
    u = start_point(layout, {**METAL.values})
    lo, hi = layout.slices["kd"]
    u[lo] = -30.0  # kd[R] at 0, while the data have 0.08
    from fitter.fit.solvers import cost_jit

    cost = float(cost_jit(prob, u))
    checks = bound_checks(prob, layout, u, cost, prob.n_residuals - u.size)
    assert set(checks) == {lo} and checks[lo]["favoured"] is False and "limit" not in checks[lo]


@pytest.mark.slow(seconds=10)
def test_own_family_fits_of_a_sparse_in_plane_scan_are_graded_good():
    """A sparse gonioreflectometer scan near the plane of incidence cannot fix a conductor's eta
    and k per channel: those parameters are printed "not determined" and the verdict says so in a
    note, but the fit of the truth's own family is graded good, noisy or noise-free (an
    identifiability limit of the layout is not a misfit of the model, nor a failure of the solve)."""
    noted = 0
    for truth in (METAL, GOLD):
        for p, a in ((0.03, 0.002), (0.0, 0.0)):
            for seed in range(3):
                m, _ = corpus.measurement(truth, "gonio", proportional=p, additive=a, seed=seed)
                r = fit(m, truth.family)
                assert r.verdict["grade"] == "good", (truth.name, p, seed, r.verdict["summary"])
                undetermined = [n for n, par in r.parameters.items() if not par.determined]
                said = [n for n in r.verdict["notes"] if "not determined" in n]
                assert bool(undetermined) == bool(said), (undetermined, r.verdict["notes"])
                noted += bool(undetermined)
    assert noted  # the layout's limit shows in some of them


@pytest.mark.slow(seconds=15)
def test_a_two_lobe_blend_reaches_its_optimum_in_every_replicate():
    """Mitsuba's blendbsdf of two conductors, fitted with ggx*fresnel+ggx*fresnel: a lobe's channel
    left in the mirror corner (eta 0.02, k 20) is scanned out of it lobe by lobe."""
    blend = corpus.blend("blend", GOLD, corpus.conductor("al", (1.66, 0.88, 0.52), (9.2, 6.27, 4.84), alpha=0.05), 0.4)
    for seed in range(4):
        m, rho = corpus.measurement(blend, "merl-like", n=3000, proportional=0.03, additive=0.002, seed=seed)
        r = fit(m, blend.family)
        assert profiled_nll(m.values, r.eval(m.wi, m.wo)) <= profiled_nll(m.values, rho), seed
        assert r.verdict["grade"] == "good", (seed, r.verdict["summary"])


@pytest.mark.slow(seconds=12)
def test_a_sparse_scan_of_a_metal_reaches_its_optimum_not_a_scaled_dielectric():
    """On the sparse in-plane scan a conductor channel can end at k = 0 with ks 2.2-2.4 (a low,
    dielectric-like F scaled up), a few units of log-likelihood worse than the metal's basin: the
    replicates below did (aluminium-like noisy, gold-like noise-free), and the issue metal's seed 1
    reached the metal's basin only by a solve that used up its passes on a ridge.  Each must reach
    a likelihood no worse than the truth's (noise-free: the truth itself) and be graded good."""
    aluminium = corpus.conductor("aluminium-like", (1.66, 0.88, 0.52), (9.2, 6.27, 4.84), alpha=0.05)
    for truth, (p, a), seeds in ((aluminium, (0.03, 0.002), (2, 10, 18)), (GOLD, (0.0, 0.0), (15, 26)),
                                 (METAL, (0.03, 0.002), (1,))):
        for seed in seeds:
            m, rho = corpus.measurement(truth, "gonio", proportional=p, additive=a, seed=seed)
            r = fit(m, truth.family)
            rm = r.eval(m.wi, m.wo)
            if p:
                assert profiled_nll(m.values, rm) <= profiled_nll(m.values, rho), (truth.name, seed)
            else:
                lit = rho > 1e-12
                assert np.max(np.abs(rm[lit] - rho[lit]) / rho[lit]) < 1e-3, (truth.name, seed)
            assert r.verdict["grade"] == "good", (truth.name, seed, r.verdict["summary"])


@pytest.mark.slow(seconds=15)
def test_a_large_table_screens_its_starts_on_a_subsample_and_still_reaches_the_optimum():
    """A table of 40,000 pairs whose fit starts in the scaled mirror's corner (blue at eta 0.02,
    k 20): the other starts are solved on a subsample first, only the one that comes close there
    is solved on the whole table, and the fit reaches a likelihood no worse than the truth's."""
    m, rho = corpus.measurement(GOLD, "merl-like", n=40000, seed=3)
    r = fit(m, GOLD.family, init={"eta": [0.18, 0.42, 0.02], "k": [3.42, 2.35, 20.0], "ks": [1.0, 1.0, 0.5]})
    b = r.solver["basins"]
    assert b["screened"]["samples"] < m.n_samples and len(b["screened"]["negative_log_likelihood"]) == len(b["tried"])
    assert b["chosen"] != "default start" and len(b["negative_log_likelihood"]) == 2  # one full solve more
    assert profiled_nll(m.values, r.eval(m.wi, m.wo)) <= profiled_nll(m.values, rho)
    assert np.all(np.asarray(r.parameters["k"].value) < 10) and r.verdict["grade"] == "good", r.verdict["summary"]


@pytest.mark.slow(seconds=4)
def test_starts_that_end_at_one_optimum_are_not_called_two_basins():
    """Two MERL-like replicates of Mitsuba's principled metal fitted with ggx*fresnel whose default
    start ends in the dielectric corner (k[B] at 0): the scan's start ends at the same optimum, its
    k[B] within 2e-5 of 0.  That is no other basin: no warning says one fits about as well, and
    the record names the start as ending at the same optimum.  An in-plane aluminium-like replicate
    keeps its genuine other basin (the dielectric one, ks[B] 2.3 against 1.2, 0.2 behind in -log
    L): the warning names it, and the record its start as the runner-up."""
    metal = corpus.principled("p-metal", (0.9, 0.6, 0.3), 0.35, 1.0, "ggx*fresnel")
    for seed in (33, 52):
        m, _ = corpus.measurement(metal, "merl-like", n=3000, proportional=0.03, additive=0.002, seed=seed)
        r = fit(m, metal.family)
        b = r.solver["basins"]
        assert b["same_optimum"] and "runner_up" not in b, (seed, b)
        assert b["margin"] < 1e-3, (seed, b)  # the premise: a margin the old record called a rival's
        assert not any("another basin of the likelihood" in w for w in r.warnings), (seed, r.warnings)
        assert "ended at the same optimum" in r.report()
    aluminium = corpus.conductor("aluminium-like", (1.66, 0.88, 0.52), (9.2, 6.27, 4.84), alpha=0.05)
    m, _ = corpus.measurement(aluminium, "gonio", proportional=0.03, additive=0.002, seed=59)
    r = fit(m, aluminium.family)
    b = r.solver["basins"]
    assert "runner_up" in b and 0.0 < b["margin"] < 1.92, b
    assert any(w.startswith("ks[B]") and "another basin of the likelihood" in w for w in r.warnings), r.warnings


@pytest.mark.slow(seconds=5)
def test_a_family_that_does_not_contain_the_truth_is_flagged():
    """Mitsuba's gold (GGX) fitted with Blinn-Phong, and its copper (Beckmann) with GGX: neither
    family holds the truth, and the verdict must not call those fits good."""
    copper = corpus.conductor("copper-like", (0.27, 0.68, 1.22), (3.61, 2.62, 2.29), alpha=0.3, dist="beckmann")
    for truth, family in ((GOLD, "blinn-phong*fresnel"), (copper, "ggx*fresnel")):
        for seed in range(2):
            m, _ = corpus.measurement(truth, "merl-like", n=3000, proportional=0.03, additive=0.002, seed=seed)
            r = fit(m, family)
            assert r.verdict["grade"] != "good", (truth.name, family, seed, r.verdict["summary"])


@pytest.mark.slow(seconds=10)
def test_principled_is_flagged_where_the_family_departs_and_good_where_it_is_within_the_noise():
    """Mitsuba's principled BSDF, which no fitter family contains.  Its diffuse part reflects back
    towards the light, which Lambert cannot: a dielectric one fitted with lambert+ggx*dielectric is
    flagged.  A metallic one fitted with ggx*fresnel departs from the truth by far less than the
    noise (its Schlick-style Fresnel is close to a conductor's), so good is the honest grade, and
    the test checks that premise against the truth itself.  One replicate each here; the
    benchmark's eight (benchmarks/README.md) grade all alike."""
    dielectric = corpus.principled("p-dielectric", (0.6, 0.2, 0.1), 0.4, 0.0, "lambert+ggx*dielectric")
    metal = corpus.principled("p-metal", (0.9, 0.6, 0.3), 0.35, 1.0, "ggx*fresnel")
    for seed, truth in ((0, dielectric), (1, metal)):
        m, rho = corpus.measurement(truth, "merl-like", n=3000, proportional=0.03, additive=0.002, seed=seed)
        r = fit(m, truth.family)
        sigma = np.sqrt((0.03 * rho) ** 2 + 0.002 ** 2)
        departure = float(np.mean(((r.eval(m.wi, m.wo) - rho) / sigma) ** 2))
        if truth is metal:
            assert departure < 0.3 and r.verdict["grade"] == "good", (seed, departure, r.verdict["summary"])
        else:
            assert departure > 0.5 and r.verdict["grade"] != "good", (seed, departure, r.verdict["summary"])


@pytest.mark.slow(seconds=3)
def test_exact_data_leave_the_scaled_dielectrics_basin_in_the_coarse_solve(monkeypatch):
    """Exact gold-like in-plane replicates whose coarse solve from the guess ends with two
    channels in the scaled dielectric's basin (ks 2.5, k 0): the scanned basins are solved there
    too, so the unweighted optimum is the truth, the data are found exact, and no basin search
    under an estimated noise follows.  Without those starts the same fits take that search
    (three whole solves, each with its own noise estimate) to reach the truth.  The guess's
    alternative in the metal's basin (the next test) is left out: it mends these two as well."""
    from fitter.fit import engine, init

    monkeypatch.setattr(init, "METAL_KS_MAX", np.inf)

    for seed in (48, 85):
        m, rho = corpus.measurement(GOLD, "gonio", proportional=0.0, additive=0.0, seed=seed)
        r = fit(m, GOLD.family)
        assert "basins" not in r.solver and r.noise["form"] == "none", seed
        lit = rho > 1e-12
        assert np.max(np.abs(r.eval(m.wi, m.wo)[lit] - rho[lit]) / rho[lit]) < 1e-3, seed
        assert r.verdict["grade"] == "good", (seed, r.verdict["summary"])
    monkeypatch.setattr(engine, "_scanned_starts", lambda *args: None)
    assert "basins" in fit(m, GOLD.family).solver


@pytest.mark.slow(seconds=3)
def test_a_guess_in_the_scaled_dielectrics_basin_has_an_alternative_in_the_metals(monkeypatch):
    """A silver-like in-plane replicate whose guess is a low F scaled up (ks 2.7, eta 2.5, k 0.05
    in every channel): an absolute least-squares score tells it from a metal's by the few grazing
    samples only.  The guess's alternative has every conductor channel in the metal's basin (ks at
    most 1.5: a metal's within the width grid's step), and with it among the coarse solve's starts
    that solve reaches the truth; without it every channel ends cornered (the scanned starts, which
    would mend that, are left out here)."""
    from fitter.fit import basins, engine

    silver = corpus.conductor("silver-like", (0.16, 0.14, 0.13), (4.0, 3.6, 2.6), alpha=0.2, kd=(0.02, 0.02, 0.02))
    m, _ = corpus.measurement(silver, "gonio", proportional=0.0, additive=0.0, seed=45)
    others: list = []
    v, model, loss, layout, guess = prepare(m, silver.family, "l2", None, None, (), 0, alternatives=others)
    assert np.all(guess["ks"] > 2.0) and len(others) == 1 and np.all(others[0]["ks"] <= 1.5)
    sub = engine.coarse_problem(v, model, loss, layout, 0, None, 1.0)
    monkeypatch.setattr(engine, "_scanned_starts", lambda *args: None)

    def coarse(alternatives):
        u, _ = engine.coarse_start(v, model, loss, layout, start_point(layout, guess), 4, 0, None, 1.0,
                                   engine.SolverOptions(), sub, others=[start_point(layout, g) for g in alternatives])
        return u, layout.unpack(u)

    u, values = coarse(others)
    assert not basins.cornered(model, layout, u)
    for name, true in silver.values.items():
        assert np.allclose(values[name], true, rtol=1e-3, atol=1e-5), name
    u, _ = coarse([])
    assert len(basins.cornered(model, layout, u)) == 3


def test_a_channel_in_the_scaled_dielectrics_basin_is_tried_from_the_metals():
    """k near 0 under a lobe weight above 1 is the third basin of ks F(eta, k): flagged as a corner
    is, so the fit starts that channel again from the metal's basin; a metal channel and a plain
    dielectric (ks at most 1) are not."""
    from fitter.fit import basins
    from fitter.fit.layout import make_layout
    from fitter.models.model import parse_model

    model = parse_model("ggx*fresnel")
    values = {"ks": np.array([1.0, 2.15, 0.9]), "alpha": np.array(0.2), "eta": np.array([0.19, 3.89, 1.5]),
              "k": np.array([3.9, 0.0013, 0.001])}
    layout = make_layout(model, values, set(), ("R", "G", "B"))
    assert basins.cornered(model, layout, layout.pack(values)) == [("", 1)]


@pytest.mark.slow(seconds=5)
def test_a_large_tables_fit_is_its_own_weighted_optimum_under_the_noise_it_reports():
    """40,000 pairs, more than the coarse subsample: the likelihood's rounds run on the subsample
    and the table is solved under the weights they end at.  The result must be the table's own:
    its noise estimate near the noise drawn, and its values the table's weighted optimum under the
    sigma it reports (sigma at the reported reference), which a fit of the table with those sigma
    as its columns, started at the truth, reaches too (within a tenth of an error bar: the rounds
    stop where the weights move by less than 10%)."""
    import dataclasses

    from fitter.models.model import parse_model

    m, _ = corpus.measurement(GOLD, "merl-like", n=40000, seed=5)
    r = fit(m, GOLD.family)
    a, b = np.asarray(r.noise["a"]), np.asarray(r.noise["b"])
    assert np.all(np.abs(b / 0.03 - 1) < 0.1) and np.all(np.abs(a / 0.002 - 1) < 0.2), (a, b)
    reference = parse_model(GOLD.family)({k: np.asarray(x) for k, x in r.noise["reference"].items()}, m.wi, m.wo)
    columns = dataclasses.replace(m, sigma=np.sqrt(a ** 2 + (b * reference) ** 2))
    again = fit(columns, GOLD.family, noise="sigma", init=GOLD.values)
    for name, p in r.parameters.items():
        z = (np.asarray(again.parameters[name].value) - np.asarray(p.value)) / np.asarray(p.stderr)
        assert np.all(np.abs(z) < 0.1), (name, z)


@pytest.mark.slow(seconds=3)
def test_the_coarse_solves_starts_race_and_the_winner_is_unchanged(monkeypatch):
    """An aluminium-like MERL-like replicate, noise-free, whose coarse solve converges from the
    guess in a few iterations while a perturbation start crawls to the iteration limit in a worse
    basin.  Racing (``starts_args(race=True)``), that start gives up at its allowance (RACE_FACTOR
    times the cheapest earlier start's iterations, at least RACE_MIN) with its cost still above
    that start's; every start that finishes within its allowance is solved exactly as without the
    race, and so is the winner."""
    from fitter.fit import engine, solvers

    aluminium = corpus.conductor("aluminium-like", (1.66, 0.88, 0.52), (9.2, 6.27, 4.84), alpha=0.05)
    m, _ = corpus.measurement(aluminium, "merl-like", n=3000, proportional=0.0, additive=0.0, seed=36)
    calls: list = []
    real = engine.compiled_call
    monkeypatch.setattr(engine, "compiled_call", lambda *a: calls.append(a) or real(*a))
    fit(m, aluminium.family)
    key, fn, problem, us, active, keep, settings = calls[0]  # the coarse solve's first call
    assert settings[solvers.RACE_FLAG] == solvers.RACE_FACTOR

    def solve(race: float):
        (u, c, _, it, res, _), _, _ = real(key, fn, problem, us, active, keep, np.r_[settings[:solvers.RACE_FLAG], race])
        return np.asarray(u), np.asarray(c), np.asarray(it), np.asarray(res)

    raced, full = solve(solvers.RACE_FACTOR), solve(0.0)
    gave_up = raced[2] < full[2]
    assert gave_up.any() and raced[2].sum() < full[2].sum() / 2, (raced[2], full[2])
    for i in range(us.shape[0]):
        cheapest = min(range(i), key=lambda j: raced[1][j], default=None)
        if gave_up[i]:
            assert cheapest is not None and raced[3][i] == solvers.RESULTS.max_iter
            assert raced[2][i] == max(solvers.RACE_MIN, solvers.RACE_FACTOR * raced[2][cheapest])
            assert raced[1][i] > raced[1][cheapest] and full[1][i] > full[1].min()
        else:
            assert np.array_equal(raced[0][i], full[0][i]) and raced[1][i] == full[1][i], i
    assert np.argmin(raced[1]) == np.argmin(full[1])
