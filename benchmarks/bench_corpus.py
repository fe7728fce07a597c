"""Fits on data nobody tuned fitter to: Mitsuba 3's conductors (benchmarks/corpus.py), in two
layouts, with mixed noise and noise-free, each fitted with its own family by the default fit.

Per truth and layout it prints:
- the share of replicates whose fit reaches a likelihood no worse than the truth's (the noise
  profiled out for both; noise-free: the fit within 0.1% of the truth everywhere), in
  parentheses for a family that does not contain the truth, where "graded good" should be low
  unless the misfit is within the noise;
- the pooled coverage of the +-1 and +-2 standard-error intervals over every element with a
  known true value, with its 95% range from a bootstrap over whole replicates (the elements of
  one fit share its data and cover or miss together: 30 replicates pin a row's coverage to
  about +-0.06);
- how many fits were graded good, and how many ended with a conductor channel at the mirror
  corner before the second start (`solver.basins`);
- the fit time (median, max) in one warm process, and the max over the median (with `--repeat
  K` each fit's time is the fastest of K runs of it: the fit's own cost, not the machine's
  moment).

    python benchmarks/bench_corpus.py            # 8 replicates per row
    python benchmarks/bench_corpus.py --reps 30
    python benchmarks/bench_corpus.py --reps 100 --first-seed 30 --layout gonio   # fresh replicates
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
NOISES = {"mixed 3% + 0.002": (0.03, 0.002), "noise-free": (0.0, 0.0), "mixed 1% + 0.001": (0.01, 0.001),
          "mixed 5% + 0.005": (0.05, 0.005)}
GOLD, ALUMINIUM = TRUTHS[1], TRUTHS[2]
# (truth, layout, noise, lost fraction): a two-lobe blend, lost bins, other noise levels, and
# families that do not contain the truth (whose fits should be flagged unless within the noise)
EXTRA = [
    (corpus.blend("blend: 60% gold-like GGX 0.15 + 40% aluminium-like GGX 0.05", GOLD, ALUMINIUM, 0.4),
     "merl-like", "mixed 3% + 0.002", 0.0),
    (TRUTHS[0], "merl-like", "mixed 3% + 0.002", 0.3),
    (TRUTHS[0], "merl-like", "mixed 1% + 0.001", 0.0),
    (TRUTHS[0], "merl-like", "mixed 5% + 0.005", 0.0),
    (corpus.refamily(TRUTHS[3], "ggx*fresnel", "copper-like Beckmann fitted with ggx*fresnel"),
     "merl-like", "mixed 3% + 0.002", 0.0),
    (corpus.refamily(TRUTHS[1], "blinn-phong*fresnel", "gold-like GGX fitted with blinn-phong*fresnel"),
     "merl-like", "mixed 3% + 0.002", 0.0),
    (corpus.plastic("roughplastic GGX 0.1 fitted with lambert+ggx*dielectric", (0.5, 0.1, 0.1)),
     "merl-like", "mixed 3% + 0.002", 0.0),
    (corpus.principled("principled dielectric (roughness 0.4) fitted with lambert+ggx*dielectric",
                       (0.6, 0.2, 0.1), 0.4, 0.0, "lambert+ggx*dielectric"), "merl-like", "mixed 3% + 0.002", 0.0),
    (corpus.principled("principled metal (roughness 0.35) fitted with ggx*fresnel", (0.9, 0.6, 0.3), 0.35, 1.0,
                       "ggx*fresnel"), "merl-like", "mixed 3% + 0.002", 0.0),
]


def _lobes_in_truth_order(r, truth) -> dict:
    """``{truth's parameter name: the fit's}``: a two-lobe fit may return its lobes in either order;
    they are matched by alpha (the lobe with the smaller alpha is the truth's with the smaller)."""
    names = {n: n for n in truth.values}
    if "spec1.alpha" in truth.values and "spec1.alpha" in r.parameters:
        fitted = r.parameters["spec1.alpha"].value > r.parameters["spec2.alpha"].value
        if fitted != (truth.values["spec1.alpha"] > truth.values["spec2.alpha"]):
            names = {n: n.replace("spec1.", "spec#.").replace("spec2.", "spec1.").replace("spec#.", "spec2.")
                     for n in truth.values}
    return names


def _interval(par, k: int):
    """An element's interval at ``k`` standard errors' level: the result's own (profile-likelihood
    limits where it has them), or ``value +- k stderr`` from a fitter that has no intervals."""
    if hasattr(par, "interval"):
        return par.interval(k)
    v, e = np.atleast_1d(np.asarray(par.value, float)), np.atleast_1d(np.asarray(par.stderr, float))
    return v - k * e, v + k * e


def coverage_range(per_fit, level: float = 0.95, draws: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` of the pooled +-1 and +-2 SE coverages at ``level``: a bootstrap that
    resamples whole replicates (rows of ``per_fit``: hits at 1 SE, hits at 2 SE, elements), since
    the elements of one fit share its data and cover or miss together."""
    a = np.asarray(per_fit, float)
    pooled = a[np.random.default_rng(0).integers(0, len(a), (draws, len(a)))].sum(axis=1)
    share = pooled[:, :2] / np.maximum(pooled[:, 2:], 1.0)
    return np.percentile(share, 50 * (1 - level), axis=0), np.percentile(share, 50 * (1 + level), axis=0)


def row(truth, layout, noise, reps, lost=0.0, first_seed=0, repeat=1):
    p, a = NOISES[noise]
    reached = good = cornered = 0
    per_fit = []  # (hits at 1 SE, hits at 2 SE, elements) of each replicate
    times = []
    for seed in range(first_seed, first_seed + reps):
        m, rho = corpus.measurement(truth, layout, n=3000, proportional=p, additive=a, lost=lost, seed=seed)
        best = np.inf
        for _ in range(repeat):  # the fastest of `repeat` runs: the fit's own time, without the machine's hiccups
            t0 = time.perf_counter()
            r = fit(m, truth.family)
            best = min(best, time.perf_counter() - t0)
        times.append(best)
        rm = r.eval(m.wi, m.wo)
        if p or a:
            reached += profiled_nll(m.values, rm) <= profiled_nll(m.values, rho) + 1e-6
        else:  # noise-free: the fit reproduces the truth wherever it is not zero
            lit = rho > 1e-12
            reached += float(np.max(np.abs(rm[lit] - rho[lit]) / rho[lit])) < 1e-3
        good += r.verdict["grade"] == "good"
        cornered += "basins" in r.solver
        names = _lobes_in_truth_order(r, truth)
        counts = [0, 0, 0]
        for name, true in truth.values.items():
            par = r.parameters[names[name]]
            if par.stderr is None or not par.vary:
                continue
            for k in (1, 2):
                lo, hi = _interval(par, k)
                known = np.isfinite(lo) & np.isfinite(hi)
                counts[k - 1] += int(np.sum(known & (lo <= np.atleast_1d(true)) & (np.atleast_1d(true) <= hi)))
            counts[2] += int(np.sum(np.isfinite(np.atleast_1d(np.asarray(par.stderr, float)))))
        per_fit.append(counts)
    hits1, hits2, total = np.sum(per_fit, axis=0)
    if total and (p or a):
        lo, hi = coverage_range(per_fit)
        cov = f"{hits1 / total:.2f} / {hits2 / total:.2f}"
        spread = f"{lo[0]:.2f}-{hi[0]:.2f} / {lo[1]:.2f}-{hi[1]:.2f}"
    else:
        cov = spread = "-"
    where = layout + (f", {lost:.0%} of the pairs lost" if lost else "")
    reached_text = f"{reached}/{reps}" if truth.own else f"({reached}/{reps})"
    return (f"| {truth.name} | {where} | {noise} | {reached_text} | {cov} | {spread} | {good}/{reps} | {cornered} | "
            f"{np.median(times):.2f} / {max(times):.2f} | {max(times) / np.median(times):.1f}x |")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=8)
    ap.add_argument("--first-seed", type=int, default=0, help="the first replicate's seed (a later one: fresh data)")
    ap.add_argument("--quick", action="store_true", help="the first truth only")
    ap.add_argument("--extra", action="store_true", help="only the extra rows (blend, lost bins, noise levels, "
                                                         "other families)")
    ap.add_argument("--only", default="", help="only the rows whose truth's name contains this text")
    ap.add_argument("--layout", default="", help="only the rows of this layout (merl-like or gonio)")
    ap.add_argument("--repeat", type=int, default=1, help="time each fit as the fastest of this many runs "
                                                          "(the same data and result each time)")
    args = ap.parse_args()
    print("| truth (Mitsuba 3) | layout | noise | optimum reached | coverage +-1 / +-2 SE | its 95% range | "
          "graded good | second start | fit s (median / max) | max / median |")
    print("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    main_rows = [] if args.extra else [(t, layout, noise, 0.0) for t in (TRUTHS[:1] if args.quick else TRUTHS)
                                       for layout in ("merl-like", "gonio") for noise in list(NOISES)[:2]]
    rows = [r for r in main_rows + ([] if args.quick else EXTRA)
            if args.only in r[0].name and args.layout in ("", r[1])]
    warm = {(t.family, layout): (t, layout) for t, layout, _, _ in rows}  # compile outside the timings
    for truth, layout in warm.values():
        m, _ = corpus.measurement(truth, layout, n=3000, seed=99)
        fit(m, truth.family)
    for truth, layout, noise, lost in rows:
        print(row(truth, layout, noise, args.reps, lost, args.first_seed, args.repeat), flush=True)


if __name__ == "__main__":
    main()
