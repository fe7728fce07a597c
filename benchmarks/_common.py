"""Shared set-up for the benchmarks: the full MERL-layout test table and timing helpers."""
from __future__ import annotations

import resource
import time

import numpy as np

TRUTH = {"kd": np.array([0.25, 0.18, 0.12]), "ks": np.array([0.4, 0.5, 0.6]), "rough": np.array(0.05),
         "eta": np.array([1.5, 1.55, 1.6]), "k": np.array([0.1, 0.2, 0.3])}
SPEC = "lambert+blinn-phong*fresnel"


def table(noise=0.03, seed=1):
    """A full MERL-layout table (1,096,216 valid bins x 3 channels) of SPEC at TRUTH with
    multiplicative noise."""
    from fitter.synthetic import merl_measurement

    return merl_measurement(SPEC, TRUTH, noise=noise, seed=seed, source=f"synthetic {SPEC} +{noise:.0%} noise")


def best_of(fn, repeat=3):
    times = []
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
