"""Fit speed: a full MERL-layout table (1,096,216 valid bins x 3 channels), model
``lambert+blinn-phong*fresnel`` (13 parameters), loss ``ngan``, from fitter's default initial
guess; fitter (warm, compile reported separately) against ``scipy.optimize.least_squares(
method="trf")`` with a NumPy implementation of the same model and its finite-difference Jacobian,
started from the same guess, in one process.

Run: ``python benchmarks/bench_fit.py [--skip-scipy]``."""
from __future__ import annotations

import argparse
import time

import numpy as np
import numpy_reference as ref
from _common import SPEC, TRUTH, peak_rss_mb, table

import fitter  # noqa: F401
from fitter.fit import fit


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-scipy", action="store_true")
    a = ap.parse_args()

    m = table(seed=1)
    warm_up = table(seed=2)
    t = time.perf_counter()
    fit(warm_up, SPEC, loss="ngan")
    cold = time.perf_counter() - t
    t = time.perf_counter()
    r = fit(m, SPEC, loss="ngan")
    wall = time.perf_counter() - t
    rss = peak_rss_mb()
    print(f"table: {m.n_samples:,} bins x 3 channels; model {SPEC}; loss ngan")
    print(f"fitter lm   : {wall:6.2f} s wall warm (solver {r.solver['seconds']:.2f} s, "
          f"{r.solver['iterations']} iterations; first fit in the process {cold:.1f} s incl. compile); "
          f"objective {r.objective:.10g}; peak RSS {rss:,.0f} MB")
    # the objective scipy minimises below: unweighted ngan (no noise model), timed the same way
    fit(warm_up, SPEC, loss="ngan", noise="none")
    t = time.perf_counter()
    r0 = fit(m, SPEC, loss="ngan", noise="none")
    wall0 = time.perf_counter() - t
    print(f"fitter lm, --noise none (scipy's objective): {wall0:6.2f} s wall warm (solver "
          f"{r0.solver['seconds']:.2f} s, {r0.solver['iterations']} iterations); objective {r0.objective:.10g}")
    for name, want in TRUTH.items():
        got = np.asarray(r.parameters[name].value)
        print(f"    {name:6} {np.array2string(np.atleast_1d(got), precision=4)}  truth "
              f"{np.array2string(np.atleast_1d(want), precision=4)}")

    if not a.skip_scipy:
        from scipy.optimize import least_squares

        from fitter.fit.engine import prepare

        v, model, loss, layout, guess = prepare(m, SPEC, "ngan", None, None, (), 0)
        theta0 = np.concatenate([guess["kd"], guess["ks"], [guess["rough"]], guess["eta"], guess["k"]])
        lo = np.array([0] * 3 + [1e-8] * 3 + [1e-4] + [0.02] * 3 + [0] * 3, float)
        hi = np.array([1] * 3 + [1e4] * 3 + [10] + [20] * 3 + [20] * 3, float)
        sa = v.solid_angle
        sqrt_w = np.sqrt(sa / sa.sum())
        wi, wo, d = v.wi, v.wo, v.values
        t = time.perf_counter()
        s = least_squares(ref.ngan_residuals, np.clip(theta0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi),
                          method="trf", x_scale="jac", ftol=1e-10, xtol=1e-10, gtol=1e-10,
                          args=(wi, wo, d, sqrt_w))
        t_scipy = time.perf_counter() - t
        cost_scipy = s.cost
        rel = abs(cost_scipy - r0.objective) / r0.objective
        print(f"scipy trf   : {t_scipy:6.2f} s wall ({s.nfev} evaluations, status {s.status}); "
              f"objective {cost_scipy:.10g}; |difference| from fitter's --noise none {rel:.2e} relative")
        print(f"speed-up    : same objective {t_scipy / wall0:.1f}x wall, {t_scipy / r0.solver['seconds']:.1f}x "
              f"solver-only; the default fit (noise model estimated, refitted) {t_scipy / wall:.1f}x wall")


if __name__ == "__main__":
    main()
