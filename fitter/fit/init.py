"""Data-driven initial guesses.

The amplitudes ``kd`` and every lobe's ``ks`` enter the model linearly, so for a candidate lobe
width they follow from a non-negative linear least-squares solve per channel.  The guess is:

1. Fresnel terms at neutral values (dielectric eta 1.5, small k; Schlick r0 0.04);
2. a grid search over each lobe's width (``exponent``, ``rough`` or ``alpha``) on a random
   subsample of at most 16,384 samples, with the amplitudes solved at each grid point and the
   candidate scored by the fit's own loss;
3. eta and k (or r0) per channel: a short list of candidates from dielectrics (eta 1.2-2.5) to
   bright metals (normal-incidence reflectance F0 0.3-0.97 with Gulbrandsen edge tints 0.2 and
   0.8, which carry the specular colour) is scored channel by channel with the amplitudes solved
   again, and the best candidate per channel kept; then the width search runs once more.
"""
from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np

from .. import traced
from .._shapes import UP, bucket, pad_rows
from ..measurement import Measurement
from ..models.fresnel import gulbrandsen_to_nk
from ..models.lobes import features
from ..models.model import Model
from .losses import Loss

WIDTH_GRIDS = {"exponent": np.geomspace(1.0, 3e4, 28), "rough": 2.83 / np.geomspace(1.0, 3e4, 28),
               "alpha": np.geomspace(0.004, 1.0, 28)}


def _subsample(m: Measurement, n_max: int, seed: int = 0):
    v = m.subsample(n_max, seed)
    return v.wi, v.wo, v.values, v.solid_angle


def _bases(model: Model, params: dict, f, n: int):
    """Each term's value with its amplitude set to 1: (terms, N, C), at the first ``n`` of the
    (padded) feature rows."""
    return np.asarray(_bases_traced(model, {k: np.asarray(v, float) for k, v in params.items()}, f))[:, :n]


@traced.jit(static_argnums=0)
def _bases_traced(model: Model, params: dict, f):
    out = []
    for t in model.terms:
        p = dict(params)
        amp = t.prefix + ("kd" if not t.lobe.specular else "ks")
        p[amp] = jnp.ones(model.n_channels)
        local = model.term_params(t, p)
        b = t.lobe(local, f)
        if t.fresnel is not None:
            b = b * t.fresnel(local, f.cos_d[:, None])
        out.append(jnp.broadcast_to(b, (f.cos_i.shape[0], model.n_channels)))
    return jnp.stack(out)


def _amplitudes(B, d, w):
    """Non-negative amplitudes per channel: B (T, N, C), d (N, C), w (N, C) -> (T, C)."""
    T, _, C = B.shape
    a = np.zeros((T, C))
    for c in range(C):
        sw = np.sqrt(w[:, c])
        A, b = (B[:, :, c] * sw).T, d[:, c] * sw
        a[:, c] = nnls_small(A.T @ A, A.T @ b) if T <= NNLS_SUPPORTS else _scipy_nnls(A, b, T)
    return a


NNLS_SUPPORTS = 4  # terms up to which every support is tried (at most 15 small solves)


def nnls_small(G, h) -> np.ndarray:
    """``argmin_{a >= 0} |A a - b|^2`` from ``G = A^T A`` and ``h = A^T b``, exactly, for a few
    columns: the optimum is the unconstrained least-squares solution on its own support, so the
    best non-negative solution over every support is it (SciPy's ``nnls``, whose import costs a
    fit 0.2 s, gives the same answer)."""
    T = len(h)
    best, best_val = np.zeros(T), 0.0  # a = 0
    for mask in range(1, 1 << T):
        S = [i for i in range(T) if mask >> i & 1]
        x = np.linalg.lstsq(G[np.ix_(S, S)], h[S], rcond=None)[0]
        if np.any(x < 0) or not np.all(np.isfinite(x)):
            continue
        val = float(x @ G[np.ix_(S, S)] @ x - 2.0 * h[S] @ x)  # |A a - b|^2 - |b|^2
        if val < best_val:
            best, best_val = np.zeros(T), val
            best[S] = x
    return best


def _scipy_nnls(A, b, T):
    from scipy.optimize import nnls

    return nnls(A, b, maxiter=50 * T)[0]


@traced.jit(static_argnums=0)
def _residual(loss: Loss, m, d, cos_i):
    return loss.residual(m, d, cos_i, 1.0)


def _score(B, a, d, cos_i, loss: Loss, sa):
    """The loss per channel for amplitudes ``a``: (C,)."""
    m = np.einsum("tnc,tc->nc", B, a)
    n, t = len(d), bucket(len(d))  # padded: one executable for every table size
    r = np.asarray(_residual(loss, pad_rows(m, t), pad_rows(d, t), pad_rows(cos_i, t)[:, None]))[:n]
    w = np.ones(len(d)) if sa is None or not loss.solid_angle else sa
    return (w[:, None] * r * r).sum(0)


def fresnel_candidates(kind: str):
    """(name -> values) candidates for a Fresnel term, from dielectrics to bright metals."""
    if kind == "schlick":
        return [{"r0": r} for r in (0.02, 0.04, 0.08, 0.2, 0.5, 0.8, 0.95)]
    if kind == "dielectric":
        return [{"eta": e} for e in (1.2, 1.35, 1.5, 1.7, 2.0, 2.5)]
    out = [{"eta": e, "k": 0.05} for e in (1.2, 1.5, 2.0, 2.5)]
    for f0 in (0.3, 0.6, 0.8, 0.9, 0.97):
        for g in (0.2, 0.8):
            eta, k = (float(x) for x in gulbrandsen_to_nk(np.asarray(f0), np.asarray(g)))
            out.append({"eta": float(np.clip(eta, 0.05, 10)), "k": float(np.clip(k, 0.05, 10))})
    return out


def initial_guess(model: Model, m: Measurement, loss: Loss, seed: int = 0, n_max: int = 16384) -> dict:
    wi, wo, d, sa = _subsample(m, n_max, seed)
    n = len(wi)
    f = features(pad_rows(wi, bucket(n), UP), pad_rows(wo, bucket(n), UP))
    cos_i = wi[:, 2]
    C = model.n_channels
    p = model.defaults()
    for t in model.terms:
        if t.fresnel is not None and t.fresnel.name == "fresnel":
            p[t.prefix + "k"] = np.full(C, 0.05)
    # weights for the linear solves: absolute for losses in rho cos, relative otherwise
    if loss.name in ("ngan", "l2"):
        w = (cos_i[:, None] ** 2 if loss.name == "ngan" else 1.0) * np.ones_like(d)
        if sa is not None and loss.solid_angle:
            w = w * sa[:, None]
    else:
        w = 1.0 / (np.abs(d) + 1e-3 * max(np.abs(d).max(), 1e-12)) ** 2
    amp_names = [t.prefix + ("kd" if not t.lobe.specular else "ks") for t in model.terms]
    width_names = [(t.prefix + key, key) for t in model.terms if t.lobe.specular
                   for key in ("exponent", "rough", "alpha") if t.prefix + key in p]
    grids = [WIDTH_GRIDS[key] for _, key in width_names]
    if len(grids) > 1:  # keep the multi-lobe grid small, lobes ordered sharp -> broad
        grids = [g[::2] for g in grids]

    def evaluate(q):
        B = _bases(model, q, f, n)
        a = _amplitudes(B, d, w)
        return a, _score(B, a, d, cos_i, loss, sa)

    def width_search(q0):
        best = None
        for values in itertools.product(*grids) if grids else [()]:
            if any(_sharpness(width_names[i][1], values[i]) < _sharpness(width_names[i + 1][1], values[i + 1])
                   for i in range(len(values) - 1)):
                continue
            q = dict(q0, **{name: np.asarray(v) for (name, _), v in zip(width_names, values, strict=False)})
            a, sc = evaluate(q)
            if best is None or sc.sum() < best[2].sum():
                best = (q, a, sc)
        return best

    searched = width_search(p)
    assert searched is not None  # the grid has at least one point
    q, a, score = searched
    # Fresnel per channel: the candidate with the lowest loss in that channel (channels are
    # independent once the shared width is fixed), then the width once more
    fres_terms = [t for t in model.terms if t.fresnel is not None]
    if fres_terms:
        kinds = {t.fresnel.name for t in fres_terms if t.fresnel is not None}
        cands = fresnel_candidates(sorted(kinds)[0]) if len(kinds) == 1 else [{}]
        best_c = np.full(C, np.inf)
        chosen = {}
        for cand in cands:
            trial = dict(q)
            for t in fres_terms:
                for k, v in cand.items():
                    if t.prefix + k in trial:
                        trial[t.prefix + k] = np.full(C, v)
            _, sc = evaluate(trial)
            for c in np.flatnonzero(sc < best_c):
                best_c[c] = sc[c]
                for name in trial:
                    if any(name == t.prefix + k for t in fres_terms for k in cand):
                        chosen.setdefault(name, np.array(trial[name], float))[c] = trial[name][c]
        q.update(chosen)
        searched = width_search(q)
        assert searched is not None
        q, a, score = searched
    for j, name in enumerate(amp_names):
        spec = model.param(name)
        q[name] = np.clip(a[j], max(spec.lower, 1e-6), spec.upper * 0.999)
    return {k: np.asarray(v, float) for k, v in q.items()}


def _sharpness(key, v):
    return {"exponent": v, "rough": 2.83 / v, "alpha": 2.0 / v ** 2}[key]
