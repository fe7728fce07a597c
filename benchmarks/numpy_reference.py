"""A plain NumPy implementation of ``lambert+blinn-phong*fresnel``: the baseline the benchmarks
time fitter against, written from the seed's formulas without any of fitter's code.

rho = kd/pi + ks max(N.H,0)^(2.83/rough) / cos(theta_i) * F(wi.H; eta + i k)
"""
from __future__ import annotations

import numpy as np

N_PARAMS = 13  # kd(3) ks(3) rough eta(3) k(3)


def unpack(theta):
    theta = np.asarray(theta, float)
    return theta[0:3], theta[3:6], theta[6], theta[7:10], theta[10:13]


def fresnel(c, eta, k):
    """The seed's fresnel_kr for a complex index, vectorised (c: (N, 1), eta, k: (3,))."""
    c = np.clip(c, 1e-12, 1.0)
    c2 = c * c
    re = eta * eta - k * k - 1.0 + c2
    im = 2.0 * eta * k
    ag2 = np.sqrt(re * re + im * im)
    a = np.sqrt(np.maximum(0.5 * (ag2 + re), 0.0))
    b2 = np.maximum(0.5 * (ag2 - re), 0.0)
    s = (1.0 - c2) / c
    rs = ((a - c) ** 2 + b2) / ((a + c) ** 2 + b2)
    return 0.5 * rs * (1.0 + ((a - s) ** 2 + b2) / ((a + s) ** 2 + b2))


def rho(theta, wi, wo):
    kd, ks, rough, eta, k = unpack(theta)
    h = wi + wo
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    nh = np.maximum(h[:, 2:3], 0.0)
    cos_i = wi[:, 2:3]
    cos_d = np.sum(wi * h, axis=1, keepdims=True)
    lobe = nh ** (2.83 / max(rough, 1e-4)) / cos_i
    return kd / np.pi + ks * lobe * fresnel(cos_d, eta, k)


def ngan_residuals(theta, wi, wo, data, sqrt_w):
    """Ngan et al.'s residual: sqrt(w) (rho_m - rho_d) cos(theta_i), flattened (N*3,)."""
    return (sqrt_w[:, None] * (rho(theta, wi, wo) - data) * wi[:, 2:3]).ravel()


def jacobian_fd(theta, wi, wo, eps=1e-7):
    """Forward-difference Jacobian of rho, (N*3, 13): what a NumPy user would write."""
    base = rho(theta, wi, wo).ravel()
    J = np.empty((base.size, len(theta)))
    for j in range(len(theta)):
        t = np.array(theta, float)
        step = eps * max(1.0, abs(t[j]))
        t[j] += step
        J[:, j] = (rho(t, wi, wo).ravel() - base) / step
    return base, J
