"""Anisotropic fits on tables nobody tuned fitter to: Mitsuba 3's anisotropic ``roughconductor``
(GGX alpha_u 0.1, alpha_v 0.3, its tangent turned by 0.5 rad; eta, k of a gold-like metal)
rendered in two layouts, a sparse one (3,000 MERL-like half vectors at every azimuth) and the
full hemisphere of the UTIA grid (6 x 48 x 6 x 48 directions), noise-free and with 3%
proportional + 0.002 /sr Gaussian noise.

Per table it prints the fit of ``ggx-aniso*fresnel`` (the first fit in the process, then a
second on another noise draw, warm), the largest relative error of alpha_u, alpha_v, eta, k, the
largest error of eta and k in their standard errors, the error of the rotation, and the
baseline: ``scipy.optimize.least_squares(method="trf")`` on a NumPy implementation of the same
model with its finite-difference Jacobian, started from fitter's own initial guess, on the same
data (unweighted, as fitter's ``noise="none"`` fit).

    python benchmarks/bench_anisotropy.py
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_anisotropy import TRUTH, _render  # noqa: E402  (Mitsuba 3's anisotropic roughconductor)

from fitter import geometry  # noqa: E402
from fitter.fit import fit  # noqa: E402
from fitter.fit.init import initial_guess  # noqa: E402
from fitter.fit.losses import LOSSES  # noqa: E402
from fitter.io import utia  # noqa: E402
from fitter.measurement import Measurement, Meta  # noqa: E402
from fitter.models.model import parse_model  # noqa: E402

SPEC = "ggx-aniso*fresnel"


def _layouts():
    rng = np.random.default_rng(5)
    n = 3000
    th, td = (np.pi / 2) * rng.uniform(size=n) ** 2, rng.uniform(0, np.radians(88), n)
    wi, wo = (np.asarray(a) for a in geometry.rusinkiewicz_to_directions(th, td, rng.uniform(0, np.pi, n),
                                                                          rng.uniform(0, 2 * np.pi, n)))
    yield "sparse, 3,000 pairs", wi, wo
    yield "full hemisphere (UTIA grid)", *utia.grid_directions()


def _numpy_model(x, wi, wo):
    """ggx-aniso*fresnel in NumPy: x = (ks[3], alpha_u, alpha_v, rotation, eta[3], k[3])."""
    ks, au, av, rot, eta, k = x[:3], x[3], x[4], x[5], x[6:9], x[9:12]
    c, s = np.cos(rot), np.sin(rot)

    def turn(v):
        return c * v[:, 0] + s * v[:, 1], c * v[:, 1] - s * v[:, 0], v[:, 2]

    h = wi + wo
    h = h / np.linalg.norm(h, axis=1, keepdims=True)
    hx, hy, hz = turn(h)
    d = 1 / (np.pi * au * av * ((hx / au) ** 2 + (hy / av) ** 2 + hz ** 2) ** 2)

    def g1(v):
        x_, y_, z_ = turn(v)
        return 2 / (1 + np.sqrt(1 + ((x_ * au) ** 2 + (y_ * av) ** 2) / z_ ** 2))

    cd = np.sum(wi * h, 1)[:, None]
    g = np.sqrt((eta + 1j * k) ** 2 - 1 + cd ** 2 + 0j)
    fr = 0.5 * np.abs((g - cd) / (g + cd)) ** 2 * (1 + np.abs((cd * (g + cd) - 1) / (cd * (g - cd) + 1)) ** 2)
    return ks * fr * (d * g1(wi) * g1(wo) / (4 * wi[:, 2] * wo[:, 2]))[:, None]


def _errors(v):
    au, av, rot = float(v["alpha_u"]), float(v["alpha_v"]), float(v["rotation"])
    if abs(au - TRUTH["alpha_u"]) > abs(av - TRUTH["alpha_u"]):  # the same lobe named the other way round
        au, av, rot = av, au, rot - np.pi / 2
    rot = (rot - TRUTH["rotation"] + np.pi / 2) % np.pi - np.pi / 2
    rel = max(abs(au / TRUTH["alpha_u"] - 1), abs(av / TRUTH["alpha_v"] - 1),
              *np.abs(np.asarray(v["eta"]) / TRUTH["eta"] - 1), *np.abs(np.asarray(v["k"]) / TRUTH["k"] - 1))
    return rel, abs(rot)


def _measurement(wi, wo, values, name):
    return Measurement(wi, wo, values, ("R", "G", "B"), np.ones(len(wi), bool), Meta(source=name, format="synthetic"))


def main():
    print(f"{'layout':<30} {'noise':<14} {'fit s (1st)':>11} {'fit s (2nd)':>11} {'max rel err':>12} "
          f"{'max err/SE':>10} {'rot err':>9} {'scipy s':>8} {'scipy err':>10} {'ratio':>6}")
    model = parse_model(SPEC)
    for name, wi, wo in _layouts():
        keep = (wi[:, 2] > 0.05) & (wo[:, 2] > 0.05)
        wi, wo = wi[keep], wo[keep]
        clean = _render(wi, wo)
        for noise in ("none", "3% + 0.002"):
            draws = []
            for seed in (1, 2):
                rng = np.random.default_rng(seed)
                v = clean if noise == "none" else clean * (1 + 0.03 * rng.standard_normal(clean.shape)) \
                    + 0.002 * rng.standard_normal(clean.shape)
                draws.append(_measurement(wi, wo, v, name))
            times = []
            for m in draws:
                t = time.perf_counter()
                r = fit(m, SPEC, noise="none" if noise == "none" else "auto")
                times.append(time.perf_counter() - t)
            rel, rot = _errors(r.values())
            z = max(float(np.max(np.abs(np.asarray(r.parameters[k].value) - TRUTH[k]) / r.parameters[k].stderr))
                    for k in ("eta", "k")) if r.parameters["eta"].stderr is not None else float("nan")
            m = draws[1]
            g = initial_guess(model, m, LOSSES["l2"])
            x0 = np.concatenate([np.ravel(g[k]) for k in ("ks", "alpha_u", "alpha_v", "rotation", "eta", "k")])
            lo = np.r_[np.full(3, 1e-8), 1e-3, 1e-3, -np.pi, np.full(3, 0.02), np.zeros(3)]
            hi = np.r_[np.full(3, 100.0), 2.0, 2.0, np.pi, np.full(3, 10.0), np.full(3, 20.0)]
            t = time.perf_counter()
            sol = least_squares(lambda x, m=m: (_numpy_model(x, m.wi, m.wo) - m.values).ravel(),
                                np.clip(x0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), method="trf")
            t_scipy = time.perf_counter() - t
            sv = {"alpha_u": sol.x[3], "alpha_v": sol.x[4], "rotation": sol.x[5], "eta": sol.x[6:9], "k": sol.x[9:12]}
            s_rel, _ = _errors(sv)
            print(f"{name:<30} {noise:<14} {times[0]:>11.2f} {times[1]:>11.2f} {rel:>12.2e} {z:>10.2f} {rot:>9.2e} "
                  f"{t_scipy:>8.2f} {s_rel:>10.2e} {t_scipy / times[1]:>6.1f}")


if __name__ == "__main__":
    main()
