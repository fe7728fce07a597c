"""Profile-likelihood limits (fitter.fit.profile): where the profile is known in closed form, on a
solver other than fitter's, and on fits whose truth is rendered by Mitsuba 3 (coverage with
binomial bounds)."""
from __future__ import annotations

import dataclasses
import functools
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ROOT
from scipy.optimize import least_squares, minimize
from scipy.stats import binom

from fitter.fit import fit
from fitter.fit.defaults import DEFAULT_LOSS
from fitter.fit.engine import prepare, start_point
from fitter.fit.problem import build_problem
from fitter.fit.profile import LEVEL_TOLERANCE, _check_start, crossing, needs_profile, profile
from fitter.fit.solvers import SolverOptions, lm_solve, lm_solves
from fitter.fit.transforms import to_unbounded


def _valley(u):
    """``0.5 (e^u0 - 1)^2 + 0.5 (u1 - 2 sin u0)^2``: u1 follows a curved valley, so the profile over
    u1 is exactly ``0.5 (e^u0 - 1)^2``; its z = |e^u0 - 1| reaches 1 and 2 at ln 2 and ln 3 above
    the optimum and never reaches 1 below it (e^u0 - 1 > -1)."""
    return 0.5 * (np.expm1(u[0]) ** 2 + (u[1] - 2.0 * np.sin(u[0])) ** 2)


def _each(solve):
    """A profile's ``solve(requests)`` from a function of one ``(start, keep)``."""
    return lambda requests: [solve(start, keep) for start, keep in requests]


def _held_minimum(start, keep, f=_valley):
    """``f``'s minimum (the valley's by default) over the elements ``keep`` frees, by SciPy (not
    fitter's solver)."""
    free = np.flatnonzero(keep > 0)

    def cost(x):
        v = start.copy()
        v[free] = x
        return f(v)

    r = minimize(cost, start[free], method="BFGS", options={"gtol": 1e-12})
    v = start.copy()
    v[free] = r.x
    return v, f(v)


def test_limits_follow_a_curved_valley_to_the_closed_form_profile_and_to_a_bound():
    u = np.zeros(2)
    # the curvature's covariance at the optimum: A = J^T J with J = [[1, 0], [-2, 1]]
    cov = np.linalg.inv(np.array([[5.0, -2.0], [-2.0, 1.0]]))
    assert needs_profile(lambda pts: [_valley(p) for p in pts], u, 0.0, cov, 1.0, [0]) == [0]  # the line leaves the valley
    layout = SimpleNamespace(lo=np.array([0.0, 0.0]), hi=np.array([1.0, 1.0]), log=np.array([False, False]))
    found = profile(_each(_held_minimum), layout, u, 0.0, cov, 1.0, [0])
    lim = found.limits[0]
    for level, want_u in ((1.0, np.log(2.0)), (2.0, np.log(3.0))):
        got_u = np.log(lim.upper[int(level) - 1] / (1.0 - lim.upper[int(level) - 1]))  # the map's inverse
        # z = e^u - 1 has slope e^u there: z within LEVEL_TOLERANCE of its level puts u within this
        assert abs(got_u - want_u) <= LEVEL_TOLERANCE * level / np.exp(want_u), (level, got_u, want_u)
    assert lim.lower == (0.0, 0.0) and lim.to_bound[:2] == (True, True)  # below 1 all the way to the bound
    assert found.lower is None


def test_a_crossing_lies_beyond_a_solve_that_is_below_the_level():
    """The crossing of level 2 between path points at z 1.85 and 3.06, solved at their
    interpolation: where the solve there is above the level, between its neighbours, the crossing
    is interpolated towards the point below; where it is below the level, beyond it, towards the
    point above, also where it is below its left neighbour (a dip: aluminium-like in-plane seed
    43's eta[B], z 1.85 at 2.4 and 1.79 at 3.1, whose limit the interpolation alone had put at the
    dip); where it is above the point above, the solve is astray and the interpolation stands."""
    below, above, level = (0.87, 1.85), (1.99, 3.06), 2.0
    t = below[0] + (level - below[1]) * (above[0] - below[0]) / (above[1] - below[1])
    assert below[0] < crossing(below, (t, 2.3), above, level) < t
    for z_t in (1.95, 1.79):  # below the level: beyond t, at the line from it to the point above
        want = t + (level - z_t) * (above[0] - t) / (above[1] - z_t)
        assert crossing(below, (t, z_t), above, level) == pytest.approx(want) and want > t
    assert crossing(below, (t, 9.0), above, level) == t


def test_a_profile_that_finds_a_lower_cost_can_stop_there():
    """A fit that stopped short of the optimum (the valley's, moved to u0 = 0.3, "fitted" at 0):
    the march up u0 passes costs below the fit's.  With ``stop_lower`` the profile ends at the
    first round that finds one, with that point and no limits, in fewer solves than the whole
    profile, which its caller would throw away: it solves on from the point and profiles again."""
    def shifted(u):
        return _valley(u - np.array([0.3, 0.0]))

    u, cost = np.zeros(2), shifted(np.zeros(2))
    cov = np.linalg.inv(np.array([[5.0, -2.0], [-2.0, 1.0]]))
    layout = SimpleNamespace(lo=np.array([0.0, 0.0]), hi=np.array([1.0, 1.0]), log=np.array([False, False]))
    counted = []

    def solve(requests):
        counted.append(len(requests))
        return [_held_minimum(start, keep, shifted) for start, keep in requests]

    whole = profile(solve, layout, u, cost, cov, 1.0, [0])
    n_whole, counted[:] = sum(counted), []
    stopped = profile(solve, layout, u, cost, cov, 1.0, [0], stop_lower=True)
    assert whole.lower is not None and whole.limits  # the whole profile finds it too, and goes on
    assert stopped.limits == {} and stopped.lower is not None
    assert stopped.lower[0] < cost - 0.01 and abs(stopped.lower[0] - shifted(stopped.lower[1])) < 1e-12
    assert 0 < sum(counted) < n_whole, (sum(counted), n_whole)


def test_a_quadratic_likelihood_keeps_its_curvature_error():
    """Where the cost is quadratic, neither check asks for a profile."""
    A = np.array([[4.0, 1.0], [1.0, 2.0]])
    cov = np.linalg.inv(A)
    quad = lambda p: 0.5 * p @ A @ p  # noqa: E731
    assert needs_profile(lambda pts: [quad(p) for p in pts], np.zeros(2), 0.0, cov, 1.0, [0, 1]) == []
    layout = SimpleNamespace(lo=np.zeros(2), hi=np.ones(2), log=np.zeros(2, bool))

    def held(start, keep):
        free = np.flatnonzero(keep > 0)
        v = start.copy()
        fixed = np.flatnonzero(keep == 0)
        v[free] = -np.linalg.solve(A[np.ix_(free, free)], A[np.ix_(free, fixed)] @ start[fixed])
        return v, quad(v)

    assert profile(_each(held), layout, np.zeros(2), 0.0, cov, 1.0, [0, 1]).limits == {}


def test_a_check_starts_from_the_cheaper_of_the_line_and_the_held_element_moved():
    """The check's solve at +-2 SE starts on the quadratic's line where that is cheaper (a quadratic
    valley: the line is the profile), else from the optimum with the held element alone moved (the
    curved valley, where the line leaves it); without ``cost_at``, on the line."""
    A = np.array([[5.0, -2.0], [-2.0, 1.0]])
    cov = np.linalg.inv(A)
    d = cov[:, 0] / np.sqrt(cov[0, 0])
    u = np.zeros(2)
    for t in (-2.0, 2.0):
        line, moved = u + t * d, np.array([t, 0.0])
        np.testing.assert_allclose(_check_start(lambda pts: [_valley(p) for p in pts], u, d, 0, t), moved, atol=1e-12)
        np.testing.assert_allclose(_check_start(lambda pts: [0.5 * p @ A @ p for p in pts], u, d, 0, t), line, atol=1e-12)
        np.testing.assert_array_equal(_check_start(None, u, d, 0, t), line)


def _beside_a_bound(u):
    """``0.5 (u0 - r)^2 + 0.5 u0^2 + 0.1 r`` with ``r = 3 sigmoid(-u1)``: the optimum holds u1 at its
    bound (r = 0, as the logistic map's end), but held at ``u0 = t > 0.1`` the profile takes
    ``r = t - 0.1`` off it, so that ``z^2 = t^2 + 0.2 t - 0.01`` there; left at the bound,
    ``z^2 = 2 t^2``.  Below the optimum r = 0 is the profile's either way."""
    r = 3.0 / (1.0 + np.exp(u[1]))
    return 0.5 * (u[0] - r) ** 2 + 0.5 * u[0] ** 2 + 0.1 * r


def test_a_profile_beside_a_bound_releases_its_partner_from_the_bound():
    """A conductor channel whose k ends at its bound: the profile of its eta must let k leave the
    bound (the logistic map is flat at its end, so no solve from there moves it).  Solved by SciPy
    from the starts the march asks for; the closed-form limits with the partner released, and the
    conditional ones without it as a partner."""
    held = functools.partial(_held_minimum, f=_beside_a_bound)
    u = np.array([0.0, 30.0])  # the partner at its bound (|u| beyond U_EDGE)
    cost0 = _beside_a_bound(u)
    cov = np.array([[0.5, 0.0], [0.0, 0.0]])  # the curvature's, the pinned element held
    layout = SimpleNamespace(lo=np.array([0.0, 0.0]), hi=np.array([1.0, 1.0]), log=np.array([False, False]))

    def upper_u(found, level):
        x = found.limits[0].upper[level - 1]
        return np.log(x / (1.0 - x))

    released = profile(_each(held), layout, u, cost0, cov, 1.0, [0], partners={0: (0, 1)})
    for level in (1, 2):
        want = (-0.2 + np.sqrt(0.04 + 4 * (level ** 2 + 0.01))) / 2  # t^2 + 0.2 t - 0.01 = level^2
        # z = sqrt(t^2 + 0.2 t - 0.01) has slope (t + 0.1) / z: z within LEVEL_TOLERANCE puts t within this
        assert abs(upper_u(released, level) - want) <= LEVEL_TOLERANCE * level ** 2 / (want + 0.1), (level, want)
        lower = released.limits[0].lower[level - 1]
        assert abs(np.log(lower / (1.0 - lower)) + level / np.sqrt(2)) <= LEVEL_TOLERANCE * level  # r = 0 below
    # the same curvature without the partner: a quadratic profile (z^2 = 2 t^2), which the check confirms
    assert profile(_each(held), layout, u, cost0, cov, 1.0, [0]).limits == {}


def test_a_bounds_one_sided_limit_is_the_profiles_with_the_others_free():
    """The toy above seen from its bound: r (element 1, at its bound 0) held at rho costs
    ``0.25 rho^2 + 0.1 rho`` with u0 free (u0 = rho / 2), against ``0.5 rho^2 + 0.1 rho`` with u0
    held, so the one-sided 95% limit (z = 1.645) is rho = 2.135 (the held one: 1.461).  ``t`` is
    the fraction of the range inward from the bound, here rho / 3."""
    from fitter.fit.profile import inward

    held = functools.partial(_held_minimum, f=_beside_a_bound)
    u = np.array([0.0, 30.0])
    z = 1.6448536269514722
    want = (-0.4 + np.sqrt(0.16 + 8 * z * z)) / 2  # 0.5 rho^2 + 0.2 rho = z^2
    got = inward(_each(held), u, _beside_a_bound(u), 1.0, [1], z)
    assert abs(3.0 * got[1] - want) < 0.01 * want, (3.0 * got[1], want)
    assert abs(want - 2.135) < 1e-3 and 3.0 * got[1] > 1.47  # wider than the conditional limit


def test_another_basin_within_a_level_widens_that_level_to_its_value():
    """The likelihood-ratio set of an element whose other basin fits about as well is two
    intervals; the stated one is their hull, at each level that basin's rise is within."""
    from fitter.fit.profile import Limits, reaching

    lim = {0: Limits((0.8, 0.6), (1.2, 1.4), (False, False, False, False))}
    x, other, se = np.array([1.0, 5.0]), np.array([3.0, 5.5]), np.array([0.2, 0.1])
    lo, hi = np.array([0.0, 0.0]), np.array([10.0, 10.0])
    assert reaching(lim, [0, 1], x, other, 4.5, se, lo, hi) == lim  # beyond 2 SE: no change
    two = reaching(lim, [0, 1], x, other, 2.0, se, lo, hi)  # within 2 SE only
    assert two[0] == Limits((0.8, 0.6), (1.2, 3.0), (False, False, False, False))
    assert two[1].lower == (4.9, 4.8) and two[1].upper == (5.1, 5.5)  # from the curvature's bar
    one = reaching(lim, [0], x, np.array([0.1, 0.0]), 0.5, se, lo, hi)
    assert one[0].lower == (0.1, 0.1) and one[0].upper == (1.2, 1.4)


def _sparse_problem(seed=4):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import corpus

    truth = corpus.conductor("aluminium-like", (1.66, 0.88, 0.52), (9.2, 6.27, 4.84), alpha=0.05)
    m, rho = corpus.measurement(truth, "gonio", proportional=0.03, additive=0.002, seed=seed)
    return truth, m, rho


@pytest.mark.slow(seconds=6)
def test_a_held_solve_reaches_the_constrained_optimum_scipy_finds():
    """fitter's LM with one element held (the profile's solve) against SciPy's least squares over
    the other elements, from the same start, on a weighted problem of a Mitsuba-rendered metal;
    the solves holding different elements in one call of the multi-start program (a profile's
    round) end where each one alone does, to the bit."""
    pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    import jax

    truth, m, rho = _sparse_problem()
    sigma = np.sqrt(0.002 ** 2 + (0.03 * rho) ** 2)
    v, model, loss, layout, guess = prepare(dataclasses.replace(m, sigma=sigma), truth.family, DEFAULT_LOSS,
                                            None, None, (), 0)
    problem = build_problem(v, model, loss, layout)
    u = start_point(layout, guess)
    best = lm_solve(problem, u, SolverOptions())
    residuals = jax.jit(problem.residuals)
    alone = []
    for name, shift in (("alpha", 0.05), ("k[R]", 0.7)):  # one well determined, one along the eta-k valley
        j = list(layout.names).index(name)
        start = np.asarray(best.u, float).copy()
        start[j] += shift
        keep = np.ones_like(start)
        keep[j] = 0.0
        held = lm_solve(problem, start, SolverOptions(), keep)
        alone.append(((start, keep), (np.asarray(held.u), held.normal[0])))
        assert np.asarray(held.u)[j] == start[j]  # held exactly
        free = np.flatnonzero(keep > 0)

        def r(x, start=start, free=free):
            w = start.copy()
            w[free] = x
            return np.asarray(residuals(w))

        ref = least_squares(r, start[free], xtol=1e-14, ftol=1e-14, gtol=1e-14)  # from the same start
        assert held.normal[0] <= ref.cost * (1 + 1e-7) + 1e-12, (name, held.normal[0], ref.cost)  # nothing lower
        if name == "alpha":
            assert held.normal[0] > best.normal[0] * (1 + 1e-3)  # holding it away from its optimum costs
    together = lm_solves(problem, [request for request, _ in alone] * 3, SolverOptions())  # two calls of 4 and 2 rows
    for (u_t, c_t), (_, (u_a, c_a)) in zip(together, alone * 3, strict=True):
        np.testing.assert_array_equal(u_t, u_a)
        assert c_t == c_a


@pytest.mark.slow(seconds=10)
def test_a_held_solve_stops_once_its_z_is_known_to_what_a_limit_needs(monkeypatch):
    """A profile's held solves (:func:`fitter.fit.engine.profile_options`) measure their ftol
    against the cost's rise above the optimum, so that far above it they stop where only a change
    of z no limit could see is left; near it they must stop as finely as a solve to 1e-13.  Every
    third held solve of one fit's profiles is run again to 1e-13 from its start: where that one
    ends between z = 0.5 and 3, the fit's z is within 0.005 of it (a quarter of a 1-SE limit's 2%
    tolerance) and never below it (the same path, stopped sooner).  The case is the
    aluminium-like in-plane replicate whose profiles creep into k's bound tail, far above the
    levels (the premise: solves that the tight tolerance keeps going past the pass limit)."""
    pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    from fitter.fit import engine

    held, asked = engine._held_solves, []

    def recording(problem, cv):
        solve = held(problem, cv)

        def solved(requests):
            asked.extend((problem, cv, start, keep) for start, keep in requests)
            return solve(requests)
        return solved

    monkeypatch.setattr(engine, "_held_solves", recording)
    truth, m, _ = _sparse_problem(seed=46)
    fit(m, truth.family)
    tight = SolverOptions(max_iter=500, ftol=1e-13, xtol=1e-13, gtol=1e-13)
    near = creeping = 0
    for problem, cv, start, keep in asked[::3]:
        a, b = lm_solve(problem, start, engine.profile_options(cv), keep), lm_solve(problem, start, tight, keep)
        za, zb = (2.0 * (x.normal[0] - cv.cost) / cv.s2 for x in (a, b))
        assert za >= zb - 1e-9 * cv.cost / cv.s2, (za, zb)
        if 0.25 <= zb <= 9.0:
            near += 1
            assert np.sqrt(za) - np.sqrt(zb) <= 0.005, (za, zb, a.iterations, b.iterations)
        creeping += zb > 9.0 and b.iterations >= engine.PROFILE_OPTIONS.max_iter
    assert near >= 20 and creeping >= 3, (near, creeping)  # the premise: the limits' region, and creep far above it


@pytest.mark.slow(seconds=10)
def test_a_limit_does_not_exclude_values_where_a_held_solve_finds_the_profile_low(monkeypatch):
    """Held solves to 1e-13, started from the optimum with one element alone moved (not the
    march's starts), bound the profile from above: where one ends below a level, the interval at
    that level must contain its value.  The issue metal's in-plane replicate of seed 37 ends with
    k[B] at 0.05, near its bound 0, where the logistic map is flat (a curvature error of thousands
    in u, the range 28): a march that moved it as the quadratic says started its solves off the
    valley and stated a 1-SE upper limit of 0.70, where such solves find z 0.09 and 0.18 at 1.5
    and 2.0.  The aluminium-like replicate of seed 43 has eta[B]'s profile on a plateau under the
    2-SE level (z 1.72 at 3.5, 1.61 at 4.0), which a march with coarser steps cut off at 3.1."""
    pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import corpus

    from fitter.fit import engine

    got = {}
    profiled = engine._profiled

    def recording(problem, layout, u, cv, *args, **kwargs):
        got.update(problem=problem, layout=layout, u=np.asarray(u, float), cv=cv)
        return profiled(problem, layout, u, cv, *args, **kwargs)

    monkeypatch.setattr(engine, "_profiled", recording)
    metal = corpus.conductor("issue metal", (0.27, 0.68, 1.32), (3.61, 2.62, 2.29), alpha=0.25, kd=(0.08, 0.06, 0.03))
    aluminium = corpus.conductor("aluminium-like", (1.66, 0.88, 0.52), (9.2, 6.27, 4.84), alpha=0.05)
    tight = SolverOptions(max_iter=2000, ftol=1e-13, xtol=1e-13, gtol=1e-13)
    for truth, seed, name, level, values in ((metal, 37, "k", 1, (1.5, 2.0)), (aluminium, 43, "eta", 2, (3.5, 4.0))):
        m, _ = corpus.measurement(truth, "gonio", proportional=0.03, additive=0.002, seed=seed)
        r = fit(m, truth.family)
        problem, layout, u, cv = got["problem"], got["layout"], got["u"], got["cv"]
        j = layout.names.index(f"{name}[B]")
        keep = np.ones_like(u)
        keep[j] = 0.0
        lo, hi = r.parameters[name].interval(level)
        for x in values:
            start = u.copy()
            start[j] = to_unbounded(x, layout.lo[j], layout.hi[j], layout.log[j])
            z = np.sqrt(max(2.0 * (lm_solve(problem, start, tight, keep).normal[0] - cv.cost) / cv.s2, 0.0))
            assert z < level - 0.2, (name, x, z)  # the premise: the profile is below the level there
            assert lo[2] <= x <= hi[2], (name, x, z, lo[2], hi[2])


def _coverage_bounds(n: int, p: float, alpha: float = 1e-3) -> tuple[float, float]:
    return binom.ppf(alpha / 2, n, p) / n, binom.ppf(1 - alpha / 2, n, p) / n


@pytest.mark.slow(seconds=25)
def test_intervals_of_a_sparse_in_plane_scan_cover_the_truth_as_often_as_they_say():
    """Conductors rendered by Mitsuba 3 on the sparse in-plane layout, noise drawn as proportional
    plus additive Gaussian (the fit estimates it; no sigma columns): the eta-k valley is long and
    curved there, and the curvature's +-2 SE intervals covered 0.86-0.90 of the truths (30
    replicates a truth).  The intervals the result states (profile limits where the curvature's
    fails the check) must cover as their level says, pooled over every element with a bar, the
    ones the data do not determine alone included: a bar withheld from those, which are the fits
    that end far along the valley, left the others covering 0.77-0.81 at +-1 SE."""
    pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import corpus

    truths = [corpus.conductor("aluminium-like", (1.66, 0.88, 0.52), (9.2, 6.27, 4.84), alpha=0.05),
              corpus.conductor("copper-like", (0.27, 0.68, 1.22), (3.61, 2.62, 2.29), alpha=0.3, dist="beckmann")]
    inside = {1: 0, 2: 0}
    total = profiled = undetermined = 0
    for truth in truths:
        for seed in range(10):
            m, _ = corpus.measurement(truth, "gonio", proportional=0.03, additive=0.002, seed=seed)
            r = fit(m, truth.family)
            for name, true in truth.values.items():
                par = r.parameters[name]
                if par.stderr is None:
                    continue
                has = np.isfinite(np.atleast_1d(np.asarray(par.stderr, float)))
                total += int(has.sum())
                undetermined += int(has.sum()) if not par.determined else 0
                profiled += int(sum(x is not None for x in np.atleast_1d(
                    np.asarray((par.profile or {}).get("lower_2se", [None] * has.size), object))))
                for k in (1, 2):
                    lo, hi = par.interval(k)
                    t = np.atleast_1d(true)
                    inside[k] += int(np.sum(has & (lo <= t) & (t <= hi)))
    assert profiled > 0.2 * total, (profiled, total)  # the premise: the valley is there to profile
    assert undetermined > 0.1 * total, (undetermined, total)  # and ridges whose elements get its interval
    for k, p in ((1, 0.6827), (2, 0.9545)):
        lo, hi = _coverage_bounds(total, p)
        assert lo <= inside[k] / total <= hi, (k, inside[k], total)


@pytest.mark.slow(seconds=6)
def test_profile_limits_are_stated_in_the_json_the_text_and_the_intervals():
    """A fit whose eta-k valley is profiled says so where a user reads it (the text, the HTML
    table, the JSON, the intervals), and its file round-trips; a file whose limits do not match
    the parameter's shape is refused by field."""
    pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    import json

    from fitter.errors import FitterError
    from fitter.fit.result import FitResult

    truth, m, _ = _sparse_problem()
    r = fit(m, truth.family)
    name = next(n for n, p in r.parameters.items() if p.profile)
    p = r.parameters[name]
    i = next(i for i, x in enumerate(np.atleast_1d(np.asarray(p.profile["lower_2se"], object))) if x is not None)
    lo, hi = p.interval(2)
    assert (lo[i], hi[i]) == (np.atleast_1d(p.profile["lower_2se"])[i], np.atleast_1d(p.profile["upper_2se"])[i])
    assert lo[i] <= np.atleast_1d(p.value)[i] <= hi[i]
    assert "profile likelihood" in r.report()
    from fitter.report.html import param_table

    assert "(profile)" in param_table(r)  # the HTML report's table too
    again = FitResult.from_json(json.loads(r.dumps()))
    assert again.parameters[name].profile == json.loads(r.dumps())["parameters"][name]["profile"]
    d = json.loads(r.dumps())
    d["parameters"][name]["profile"]["upper_1se"] = [1.0]
    with pytest.raises(FitterError, match=rf"parameters\.{name}\.profile\.upper_1se"):
        FitResult.from_json(d)


@pytest.mark.slow(seconds=4)
def test_a_profile_point_below_the_fit_sends_the_solve_on_from_there():
    """On this replicate a profile point reached a cost 0.17 below the fit's (in -2 log L): the
    solve had stopped short.  The fit goes on from that point, so the result is the lower one and
    no warning is left; its limits bracket its values."""
    pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    truth, m, rho = _sparse_problem(seed=1)
    r = fit(m, truth.family)
    assert not [w for w in r.warnings if "found a cost below" in w], r.warnings
    assert r.solver["converged"]
    for p in r.parameters.values():
        if p.profile:
            lo, hi = p.interval(2)
            v = np.atleast_1d(np.asarray(p.value, float))
            has = np.isfinite(lo) & np.isfinite(hi)
            assert np.all(lo[has] <= v[has]) and np.all(v[has] <= hi[has])


@pytest.mark.slow(seconds=4)
def test_the_solve_from_a_profiles_lower_point_goes_on_along_its_ridge():
    """A gold-like in-plane replicate whose first profile finds a cost below the fit's: the solve
    on from that point runs along a ks-eta-k ridge and used up its passes there ("did not
    converge", graded questionable) until it went on from where it stopped, as the fit's own
    solves do (``engine.gone_on``)."""
    pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import corpus

    truth = corpus.conductor("gold-like", (0.18, 0.42, 1.37), (3.42, 2.35, 1.77), alpha=0.15)
    m, _ = corpus.measurement(truth, "gonio", proportional=0.03, additive=0.002, seed=32)
    r = fit(m, truth.family)
    assert r.solver["converged"], r.warnings
    assert r.verdict["grade"] == "good", r.verdict


def test_an_interval_from_the_curvature_stays_within_the_parameters_bounds():
    """value +- k SE is cut at the bounds (an albedo's interval does not reach below 0); profile
    limits are used as they are; an element without a bar has none."""
    from fitter.fit.result import ParameterResult

    p = ParameterResult("kd", [0.01, 0.5, 0.2], [0.02, 0.1, float("nan")], 0.0, 1.0, True, True,
                        profile={"lower_1se": [None, 0.45, None], "upper_1se": [None, 0.7, None],
                                 "lower_2se": [None, 0.4, None], "upper_2se": [None, 0.9, None]})
    lo, hi = p.interval(2)
    assert (lo[0], hi[0]) == (0.0, 0.01 + 2 * 0.02) and (lo[1], hi[1]) == (0.4, 0.9)
    assert np.isnan(lo[2]) and np.isnan(hi[2])
    assert ParameterResult("ks", 1.0, None, 0.0, 2.0, True, False).interval(1) is None
