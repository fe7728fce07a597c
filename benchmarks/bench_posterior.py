"""Posterior speed: the 13-parameter ``lambert+blinn-phong*fresnel`` posterior (plus the noise
scale) of a full MERL-layout table with emcee; effective samples (walkers x steps / tau) per second.

Run: ``python benchmarks/bench_posterior.py [--steps N] [--walkers N] [--reduce N]``."""
from __future__ import annotations

import argparse
import time

from _common import SPEC, table

import fitter  # noqa: F401
from fitter.fit import fit
from fitter.uncertainty import sample_posterior


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--walkers", type=int, default=32)
    ap.add_argument("--reduce", type=int, default=4000)
    a = ap.parse_args()
    m = table()
    r = fit(m, SPEC, loss="ngan")
    sample_posterior(m, r, walkers=a.walkers, steps=20, reduce=a.reduce, progress=False)  # compile
    t = time.perf_counter()
    post = sample_posterior(m, r, walkers=a.walkers, steps=a.steps, reduce=a.reduce, progress=False)
    wall = time.perf_counter() - t
    d = post.diagnostics()
    print(f"{SPEC} posterior, {m.n_samples:,} bins reduced to {post.reduced_to:,} (stratified), "
          f"{a.walkers} walkers x {a.steps} steps")
    print(f"wall {wall:.1f} s (warm); acceptance {d['acceptance_fraction']:.2f}; max tau {max(d['tau']):.0f}; "
          f"effective samples {post.ess:,.0f} = {post.ess / wall:.0f} per second; "
          f"optimum shift {d['optimum_shift_in_stderr']:.2f} (reduced-sample standard errors)")
    for w in d["warnings"]:
        print("warning:", w)


if __name__ == "__main__":
    main()
