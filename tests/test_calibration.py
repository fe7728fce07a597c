"""Calibration of the reported uncertainty, with the default settings, under noise the fit does not
assume: 40 replicate measurements per noise case, truth evaluated by an independent NumPy BRDF
(tests/calibration.py), five parameters each (200 checks per case).

Bounds: for the four cases pooled (800 checks) the 99.9% binomial range around the nominal
coverage, which is the issue's 0.62-0.74 for +-1 SE and 0.92-0.98 for +-2 SE; for each case alone
(200 checks) the 99.9% range [114, 158] and [180, 200].  The parameters of one replicate are
correlated, so the true spread of the counts is a little wider than binomial: the bounds are
generous for a calibrated method and still far from an uncalibrated one (the old log-loss errors
covered 48% and 78%).
"""
import calibration as cal
import numpy as np
import pytest
from scipy.stats import binom

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("calibration")]


def binomial_range(n, p, level=0.999):
    lo, hi = binom.ppf((1 - level) / 2, n, p), binom.isf((1 - level) / 2, n, p)
    return int(lo), int(hi)


POSTERIOR_CASE = "proportional"


@pytest.fixture(scope="module")
def counts():
    """One pass over the replicates: every case's Laplace counts, and the posterior's for one case
    (the same 40 fits serve both)."""
    return {key: cal.run(key, replicates=40, posterior=key == POSTERIOR_CASE, steps=700) for key in cal.CASES}


@pytest.fixture(scope="module")
def laplace_counts(counts):
    return {key: c["laplace"] for key, c in counts.items()}


@pytest.mark.parametrize("key", list(cal.CASES))
def test_standard_errors_cover_the_truth_in_every_noise_case(laplace_counts, key):
    h1, h2, n = laplace_counts[key]
    assert n == 200
    lo1, hi1 = binomial_range(n, 0.6827)
    lo2, hi2 = binomial_range(n, 0.9545)
    assert lo1 <= h1 <= hi1, (key, h1 / n)
    assert lo2 <= h2 <= hi2, (key, h2 / n)


def test_pooled_coverage_is_in_the_nominal_band(laplace_counts):
    h1, h2, n = (sum(c[i] for c in laplace_counts.values()) for i in range(3))
    assert n == 800
    assert 0.62 <= h1 / n <= 0.74, h1 / n
    assert 0.92 <= h2 / n <= 0.98, h2 / n
    assert (binomial_range(n, 0.6827)[0] <= h1) and (binomial_range(n, 0.9545)[0] <= h2)


def test_posterior_intervals_cover_the_truth(counts):
    """The emcee posterior (stretch move, 700 steps) under proportional noise, the likelihood's
    weights being the estimated noise model's: the 16/84 and 2.5/97.5 percentiles."""
    h1, h2, n = counts[POSTERIOR_CASE]["posterior"]
    assert n == 200
    lo1, hi1 = binomial_range(n, 0.6827)
    lo2, hi2 = binomial_range(n, 0.9545)
    assert lo1 <= h1 <= hi1, h1 / n
    assert lo2 <= h2 <= hi2, h2 / n


def test_the_reference_brdf_is_the_model_fitted():
    """The independent truth and fitter's model agree (else coverage would test nothing)."""
    from fitter.models import parse_model

    wi, wo = cal.merl_like_pairs(3000, np.random.default_rng(1))
    ref = cal.reference_brdf(wi, wo, **cal.TRUTH)
    p = {k: np.asarray([v]) if k in ("kd", "ks", "eta", "k") else np.asarray(v) for k, v in cal.TRUTH.items()}
    got = np.asarray(parse_model(cal.SPEC, 1)(p, wi, wo))[:, 0]
    np.testing.assert_allclose(got, ref, rtol=1e-10)


def test_the_old_unweighted_model_errors_were_too_small():
    """What the issue observed, kept as a check that the calibration test can fail: unweighted log
    residuals with the homoscedastic s^2 (J^T J)^-1 under proportional noise cover far less."""
    from fitter.fit import fit

    hits = total = 0
    for i in range(12):
        m = cal.replicate(cal.CASES["proportional"], 100 + i)
        r = fit(m, cal.SPEC, loss="log", noise="none")
        # the model-based (homoscedastic) errors of the same optimum
        se = {n: float(np.ravel(p.stderr_model)[0]) for n, p in r.parameters.items()}
        for name, t in cal.TRUTH.items():
            hits += abs(float(np.ravel(r.parameters[name].value)[0]) - t) <= se[name]
            total += 1
    assert hits / total < 0.62, hits / total
