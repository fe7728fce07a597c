"""Fits on data nobody tuned fitter to: Mitsuba 3's conductors (benchmarks/corpus.py), in two
layouts, with mixed noise and noise-free, each fitted with its own family by the default fit.

Per truth and layout it prints: the share of replicates whose fit reaches a likelihood no worse
than the truth's (the noise profiled out for both; noise-free: the fit within 0.1% of the truth
everywhere), the pooled
coverage of the +-1 and +-2 standard-error intervals over every element with a known true value,
how many fits were graded good, how many ended with a conductor channel at the mirror corner
before the second start (`solver.basins`), and the fit time (median, max) in one warm process.

    python benchmarks/bench_corpus.py            # 8 replicates per row
    python benchmarks/bench_corpus.py --reps 30
    PYTHONPATH=/path/to/older/checkout python benchmarks/bench_corpus.py   # the same corpus, older code
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import corpus  # noqa: E402

from fitter.fit import fit  # noqa: E402
from fitter.fit.noise import estimate  # noqa: E402  (in every fitter release: the baseline runs this too)


def profiled_nll(values, rho) -> float:
    """The Gaussian -log L at ``rho`` with (a, b) at their maximum for its residuals (constants
    dropped): written here, not imported, so that an older fitter can be benchmarked alike."""
    est = estimate(values - rho, rho, "auto")
    var = np.maximum(est.sigma(rho) ** 2, 1e-300)
    return float(0.5 * np.sum(np.log(var) + (values - rho) ** 2 / var))

TRUTHS = [
    corpus.conductor("issue metal (lambert+ggx*fresnel)", (0.27, 0.68, 1.32), (3.61, 2.62, 2.29), alpha=0.25,
                     kd=(0.08, 0.06, 0.03)),
    corpus.conductor("gold-like GGX a=0.15", (0.18, 0.42, 1.37), (3.42, 2.35, 1.77), alpha=0.15),
    corpus.conductor("aluminium-like GGX a=0.05", (1.66, 0.88, 0.52), (9.2, 6.27, 4.84), alpha=0.05),
    corpus.conductor("copper-like Beckmann a=0.3", (0.27, 0.68, 1.22), (3.61, 2.62, 2.29), alpha=0.3,
                     dist="beckmann"),
    corpus.conductor("silver-like GGX a=0.2, kd", (0.16, 0.14, 0.13), (4.0, 3.6, 2.6), alpha=0.2,
                     kd=(0.02, 0.02, 0.02)),
]
NOISES = {"mixed 3% + 0.002": (0.03, 0.002), "noise-free": (0.0, 0.0)}


def row(truth, layout, noise, reps):
    p, a = NOISES[noise]
    reached = good = cornered = 0
    inside1 = inside2 = total = 0
    times = []
    for seed in range(reps):
        m, rho = corpus.measurement(truth, layout, n=3000, proportional=p, additive=a, seed=seed)
        t0 = time.perf_counter()
        r = fit(m, truth.family)
        times.append(time.perf_counter() - t0)
        rm = r.eval(m.wi, m.wo)
        if p or a:
            reached += profiled_nll(m.values, rm) <= profiled_nll(m.values, rho) + 1e-6
        else:  # noise-free: the fit reproduces the truth wherever it is not zero
            lit = rho > 1e-12
            reached += float(np.max(np.abs(rm[lit] - rho[lit]) / rho[lit])) < 1e-3
        good += r.verdict["grade"] == "good"
        cornered += "basins" in r.solver
        for name, true in truth.values.items():
            par = r.parameters[name]
            if par.stderr is None or not par.vary:
                continue
            z = (np.atleast_1d(par.value) - np.atleast_1d(true)) / np.atleast_1d(par.stderr)
            z = z[np.isfinite(z)]
            inside1 += int(np.sum(np.abs(z) <= 1))
            inside2 += int(np.sum(np.abs(z) <= 2))
            total += z.size
    cov = (f"{inside1 / total:.2f} / {inside2 / total:.2f}" if total and (p or a) else "-")
    return (f"| {truth.name} | {layout} | {noise} | {reached}/{reps} | {cov} | {good}/{reps} | {cornered} | "
            f"{np.median(times):.2f} / {max(times):.2f} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=8)
    ap.add_argument("--quick", action="store_true", help="the first truth only")
    args = ap.parse_args()
    print("| truth (Mitsuba 3) | layout | noise | optimum reached | coverage +-1 / +-2 SE | graded good | "
          "second start | fit s (median / max) |")
    print("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for truth in TRUTHS[:1] if args.quick else TRUTHS:  # compile outside the timings: each family and layout once
        for layout in ("merl-like", "gonio"):
            m, _ = corpus.measurement(truth, layout, n=3000, seed=99)
            fit(m, truth.family)
    for truth in TRUTHS[:1] if args.quick else TRUTHS:
        for layout in ("merl-like", "gonio"):
            for noise in NOISES:
                print(row(truth, layout, noise, args.reps), flush=True)


if __name__ == "__main__":
    main()
