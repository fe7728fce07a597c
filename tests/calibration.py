"""Replicate experiments for the calibration of standard errors and posterior intervals.

The truth is evaluated here, independently of fitter's model code: a NumPy ``lambert + GGX x
Fresnel`` BRDF written from the formulas (Walter et al. 2007 for D and the separable Smith G1; the
Fresnel reflectance from the complex s and p amplitudes with NumPy's complex arithmetic, not the
seed's real-arithmetic form fitter uses), on MERL-like direction pairs drawn here.  Noise comes
from models other than the one the fit assumes or in mixtures: proportional, additive, mixed, with
lost bins (a missing region plus random drop-outs) and with sigma columns.

Used by ``tests/test_calibration.py`` (pinned with binomial bounds) and
``benchmarks/bench_calibration.py`` (the coverage table in ``benchmarks/README.md``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TRUTH = {"kd": 0.25, "ks": 0.8, "alpha": 0.18, "eta": 1.4, "k": 1.2}
SPEC = "lambert+ggx*fresnel"


def fresnel_complex_amplitudes(cos_i, eta, k):
    """Unpolarised reflectance (|r_s|^2 + |r_p|^2)/2 for the index eta + i k (outside: 1)."""
    n = eta + 1j * k
    c = np.clip(cos_i, 1e-12, 1.0).astype(complex)
    s2 = 1.0 - c * c
    ct = np.sqrt(1.0 - s2 / (n * n))
    rs = (c - n * ct) / (c + n * ct)
    rp = (n * c - ct) / (n * c + ct)
    return 0.5 * (np.abs(rs) ** 2 + np.abs(rp) ** 2)


def reference_brdf(wi, wo, kd, ks, alpha, eta, k):
    """rho(wi, wo) in 1/sr of kd/pi + ks D G F / (4 cos_i cos_o), z-up unit vectors (N, 3)."""
    h = wi + wo
    h = h / np.linalg.norm(h, axis=1, keepdims=True)
    ci, co, ch = wi[:, 2], wo[:, 2], h[:, 2]
    cd = np.sum(wi * h, axis=1)
    a2 = alpha * alpha
    tan2h = (1 - ch * ch) / (ch * ch)
    D = a2 / (np.pi * ch ** 4 * (a2 + tan2h) ** 2)

    def g1(c):
        t2 = (1 - c * c) / (c * c)
        return 2.0 / (1.0 + np.sqrt(1.0 + a2 * t2))

    F = fresnel_complex_amplitudes(cd, eta, k)
    return kd / np.pi + ks * D * g1(ci) * g1(co) * F / (4 * ci * co)


def merl_like_pairs(n, rng):
    """Direction pairs spread as MERL's bins are: theta_h = (pi/2) u^2, theta_d and phi_d uniform."""
    out_i, out_o = [], []
    while sum(len(x) for x in out_i) < n:
        m = 2 * n
        th = (np.pi / 2) * rng.uniform(0, 1, m) ** 2
        td = rng.uniform(0, np.pi / 2, m)
        pd = rng.uniform(0, np.pi, m)
        ph = rng.uniform(0, 2 * np.pi, m)
        h = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], 1)
        # a frame around h: t in the plane of h and z
        t = np.stack([np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph), -np.sin(th)], 1)
        b = np.cross(h, t)
        d = (np.cos(td)[:, None] * h + np.sin(td)[:, None] * (np.cos(pd)[:, None] * t + np.sin(pd)[:, None] * b))
        wi = d
        wo = 2 * np.sum(wi * h, axis=1, keepdims=True) * h - wi
        ok = (wi[:, 2] > 0.05) & (wo[:, 2] > 0.05)
        out_i.append(wi[ok])
        out_o.append(wo[ok])
    return np.concatenate(out_i)[:n], np.concatenate(out_o)[:n]


@dataclass(frozen=True)
class NoiseCase:
    name: str
    b: float  # proportional part
    a_rel: float  # additive part, relative to the median true value
    lost: bool = False
    sigma_column: bool = False


CASES = {
    "proportional": NoiseCase("proportional 3%", 0.03, 0.0),
    "additive": NoiseCase("additive (5% of the median)", 0.0, 0.05),
    "mixed": NoiseCase("mixed 2% + 3% of the median, lost bins", 0.02, 0.03, lost=True),
    "sigma": NoiseCase("proportional 3%, sigma columns", 0.03, 0.0, sigma_column=True),
}


def replicate(case: NoiseCase, seed: int, n: int = 1200):
    """One noisy measurement (fitter.Measurement, one channel) and its truth."""
    from fitter.measurement import Measurement, Meta

    rng = np.random.default_rng(10_000 + seed)
    wi, wo = merl_like_pairs(n, rng)
    rho = reference_brdf(wi, wo, **TRUTH)
    a = case.a_rel * float(np.median(rho))
    sd = np.sqrt(a ** 2 + (case.b * rho) ** 2)
    d = rho + sd * rng.standard_normal(rho.shape)
    keep = np.ones(len(d), bool)
    if case.lost:  # a region never measured (grazing light on one side) and 5% random drop-outs
        keep &= ~((wi[:, 2] < 0.35) & (wi[:, 0] > 0))
        keep &= rng.uniform(size=len(d)) > 0.05
    wi, wo, d, sd = wi[keep], wo[keep], d[keep], sd[keep]
    sigma = sd[:, None] if case.sigma_column else None
    meta = Meta(source=f"calibration {case.name} #{seed}", format="synthetic", colour_space=None)
    return Measurement(wi, wo, d[:, None], ("Y",), np.ones(len(d), bool), meta, sigma=sigma)


def laplace_hits(result):
    """(within 1 SE, within 2 SE, checks) over the five parameters against the truth."""
    h1 = h2 = total = 0
    for name, t in TRUTH.items():
        p = result.parameters[name]
        v, se = float(np.ravel(p.value)[0]), float(np.ravel(p.stderr)[0])
        if not np.isfinite(se):
            total += 1  # no error bar is a miss, never a hit
            continue
        h1 += abs(v - t) <= se
        h2 += abs(v - t) <= 2 * se
        total += 1
    return h1, h2, total


def posterior_hits(result):
    h1 = h2 = total = 0
    for name, t in TRUTH.items():
        q = result.parameters[name].posterior
        lo1, hi1 = float(np.ravel(q["p16"])[0]), float(np.ravel(q["p84"])[0])
        lo2, hi2 = float(np.ravel(q["p2.5"])[0]), float(np.ravel(q["p97.5"])[0])
        h1 += lo1 <= t <= hi1
        h2 += lo2 <= t <= hi2
        total += 1
    return h1, h2, total


def run(case_key: str, replicates: int = 40, posterior: bool = False, steps: int = 700, **fit_kw):
    """Pooled coverage counts ``{"laplace": (h1, h2, n), "posterior": ...}`` for one noise case."""
    from fitter.fit import fit
    from fitter.uncertainty import attach, sample_posterior

    out = {"laplace": np.zeros(3, int), "posterior": np.zeros(3, int)}
    for i in range(replicates):
        m = replicate(CASES[case_key], i)
        r = fit(m, SPEC, **fit_kw)
        out["laplace"] += laplace_hits(r)
        if posterior:
            post = sample_posterior(m, r, walkers=24, steps=steps, seed=i, progress=False)
            out["posterior"] += posterior_hits(attach(r, post))
    return {k: tuple(int(x) for x in v) for k, v in out.items()}
