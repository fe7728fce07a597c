"""Posterior speed: the 13-parameter ``lambert+blinn-phong*fresnel`` posterior (plus the noise
scale) of a full MERL-layout table with emcee; effective samples (walkers x steps / tau) per second.

Baselines, in the same process: emcee's own ``EnsembleSampler`` driving the same moves over the
same log-probability (fitter drives emcee's moves itself: the chains are equal, step for step),
the same log-probability compiled with XLA's default options (fitter's programs on the CPU turn
its YNNPACK fusions off), and the ``corner`` package's corner plot of the same samples where it is
installed (fitter draws its own on one canvas).  Each prints the ratio baseline / fitter.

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
    baselines(m, r, a, post)


def baselines(m, r, a, post):
    import tempfile
    from pathlib import Path

    import emcee
    import numpy as np

    from fitter.runtime.x64 import x64
    from fitter.uncertainty.plots import corner_plot
    from fitter.uncertainty.posterior import _Reduced, _run_chain

    steps = min(a.steps, 1000)

    @x64
    def chains():
        red = _Reduced.of(m, r, 0, a.reduce)
        _, log_prob, p0 = red.walkers_start(a.walkers, 0)
        t = time.perf_counter()
        mine, _, _ = _run_chain(emcee, log_prob, p0, steps, 0, steps, 0, None, "", False)
        t_mine = time.perf_counter() - t
        s = emcee.EnsembleSampler(*p0.shape, log_prob, vectorize=True)
        s.random_state = np.random.RandomState(0).get_state()
        t = time.perf_counter()
        s.run_mcmc(p0, steps, progress=False)
        t_emcee = time.perf_counter() - t
        same = np.array_equal(mine, s.get_chain())
        print(f"{steps} stretch steps: fitter's driver {t_mine:.2f} s, emcee's EnsembleSampler {t_emcee:.2f} s "
              f"(ratio {t_emcee / t_mine:.2f}); the same chain: {same}")
        log_prob_options(red, p0)

    chains()
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        corner_plot(post, Path(d) / "c.png")
        t_mine = time.perf_counter() - t
        try:
            import corner
        except ImportError:
            print(f"corner plot {t_mine:.2f} s (the corner package is not installed: no baseline)")
            return
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        k = min(post.samples.shape[1], 14)
        fig = Figure(figsize=(2.0 * k, 2.0 * k))
        FigureCanvasAgg(fig)
        t = time.perf_counter()
        corner.corner(post.samples[:, :k], labels=post.names[:k], truths=post.optimum[:k],
                      quantiles=[0.16, 0.5, 0.84], show_titles=True, fig=fig)
        fig.savefig(Path(d) / "corner.png", dpi=80)
        t_corner = time.perf_counter() - t
        print(f"corner plot of {k} parameters: fitter {t_mine:.2f} s, corner.corner {t_corner:.2f} s "
              f"(ratio {t_corner / t_mine:.2f})")


def log_prob_options(red, p0):
    """The chain's log-probability (one half-ensemble, as the stretch move calls it) compiled with
    fitter's options for the CPU and with XLA's defaults, which add YNNPACK fusions."""
    import numpy as np

    from fitter.runtime import programs
    from fitter.uncertainty.posterior import _log_prob

    lay = red.layout
    X = np.asarray(p0[: len(p0) // 2], float)
    args = (red.problem, X, np.asarray(lay.lo, float), np.asarray(lay.hi, float), np.asarray(lay.log, bool),
            np.asarray(red.full_n / red.sub.n_samples, float), np.asarray(float(red.sub.n_samples * red.sub.n_channels)))
    times = []
    for options in (programs.compile_options(("jit",)), {**programs.STORE_OPTIONS, **programs.QUICK_OPTIONS}):
        call, _, _ = programs.compile_flat(_log_prob.fn, args, options)
        np.asarray(call(*args))
        n, t = 0, time.perf_counter()
        while n < 20 or time.perf_counter() - t < 2.0:
            np.asarray(call(*args))
            n += 1
        times.append((time.perf_counter() - t) / n)
    mine, default = times
    print(f"log-probability of {len(X)} walkers on {red.sub.n_samples:,} samples: fitter's compile options "
          f"{1e3 * mine:.2f} ms, XLA's default (YNNPACK fusions) {1e3 * default:.2f} ms (ratio {default / mine:.2f})")

if __name__ == "__main__":
    main()
