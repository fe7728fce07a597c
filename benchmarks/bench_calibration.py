"""Calibration of the uncertainty: coverage of the truth by the reported intervals.

For each noise case of ``tests/calibration.py`` (an independent NumPy lambert+GGX x Fresnel truth on
MERL-like pairs; proportional, additive, mixed with lost bins, and sigma columns), ``--replicates``
measurements are fitted with the default settings; the share of the 5 x replicates checks in which
the truth lies within +-1 and +-2 standard errors (Laplace) and within the posterior's 16/84 and
2.5/97.5 percentiles is printed, beside the nominal 0.683 / 0.954.  For comparison the old default
(loss log, no noise model, homoscedastic s^2 (J^T J)^-1) is run on the proportional case.  Then a
full MERL-layout table with 3% multiplicative noise and 5% lost bins: each parameter's distance
from the truth in standard errors.

Run: ``python benchmarks/bench_calibration.py [--replicates 40] [--steps 700] [--skip-posterior]``.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import calibration as cal  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--replicates", type=int, default=40)
    ap.add_argument("--steps", type=int, default=700)
    ap.add_argument("--skip-posterior", action="store_true")
    ap.add_argument("--skip-merl", action="store_true")
    a = ap.parse_args()
    print(f"{'noise case':44} {'checks':>6} {'+-1 SE':>7} {'+-2 SE':>7} {'post 68':>8} {'post 95':>8} {'s':>6}")
    pooled = np.zeros(6, int)
    for key, case in cal.CASES.items():
        t = time.perf_counter()
        c = cal.run(key, a.replicates, posterior=not a.skip_posterior, steps=a.steps)
        (h1, h2, n), (p1, p2, pn) = c["laplace"], c["posterior"]
        pooled += [h1, h2, n, p1, p2, pn]
        post = f"{p1 / pn:8.3f} {p2 / pn:8.3f}" if pn else f"{'-':>8} {'-':>8}"
        print(f"{case.name:44} {n:6d} {h1 / n:7.3f} {h2 / n:7.3f} {post} {time.perf_counter() - t:6.0f}")
    h1, h2, n, p1, p2, pn = pooled
    post = f"{p1 / pn:8.3f} {p2 / pn:8.3f}" if pn else f"{'-':>8} {'-':>8}"
    print(f"{'pooled':44} {n:6d} {h1 / n:7.3f} {h2 / n:7.3f} {post}")
    print(f"{'nominal':44} {'':6} {0.683:7.3f} {0.954:7.3f} {0.683:8.3f} {0.954:8.3f}")

    from fitter.fit import fit

    hits1 = hits2 = total = 0
    for i in range(a.replicates):
        m = cal.replicate(cal.CASES["proportional"], i)
        r = fit(m, cal.SPEC, loss="log", noise="none")
        for name, t in cal.TRUTH.items():
            p = r.parameters[name]
            v, se = float(np.ravel(p.value)[0]), float(np.ravel(p.stderr_model)[0])
            hits1 += abs(v - t) <= se
            hits2 += abs(v - t) <= 2 * se
            total += 1
    print(f"{'old default (log loss, s^2 (J^T J)^-1), prop.':44} {total:6d} {hits1 / total:7.3f} {hits2 / total:7.3f}")

    if not a.skip_merl:
        merl_case()


def merl_case():
    """A full MERL-layout table, 3% multiplicative noise, 5% of the bins lost."""
    from fitter.fit import fit
    from fitter.synthetic import merl_measurement

    truth = {"kd": np.array([0.1, 0.2, 0.3]), "ks": np.array([1.0, 0.9, 0.8]), "alpha": np.array(0.2),
             "eta": np.array([1.5, 1.3, 0.9]), "k": np.array([0.3, 1.5, 2.5])}
    m = merl_measurement("lambert+ggx*fresnel", truth, noise=0.03, seed=4)
    keep = np.random.default_rng(4).uniform(size=m.n_samples) > 0.05
    m = m.subset(np.flatnonzero(keep))
    t = time.perf_counter()
    r = fit(m, "lambert+ggx*fresnel")
    wall = time.perf_counter() - t
    print(f"\nfull MERL layout, 3% noise, 5% lost ({m.n_samples:,} bins), default settings, {wall:.1f} s:")
    worst = 0.0
    for name, want in truth.items():
        p = r.parameters[name]
        z = (np.atleast_1d(p.value) - np.atleast_1d(want)) / np.atleast_1d(p.stderr)
        worst = max(worst, float(np.max(np.abs(z))))
        print(f"    {name:6} |value - truth| / SE = {np.array2string(np.abs(z), precision=2)}")
    print(f"    largest {worst:.2f} SE; noise estimate b = {r.noise['b']}; verdict {r.verdict['grade']}")


if __name__ == "__main__":
    main()
