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

import jax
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


GRID_BATCH = 32  # parameter sets per compiled call (a grid is cut or padded to it: one program)


def _subsample(m: Measurement, n_max: int, seed: int = 0):
    v = m.subsample(n_max, seed)
    return v.wi, v.wo, v.values, v.solid_angle


def _bases(model: Model, params: dict, f):
    """Each term's value with its amplitude set to 1: (terms, Np, C), at the (padded) feature rows."""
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


@traced.jit(static_argnums=0)
def _normal_equations(model: Model, varying: dict, fixed: dict, f, d, w):
    """For a batch of parameter sets (``varying``'s leading axis; ``fixed`` shared by all): the
    amplitudes' weighted normal equations per channel, ``G`` (B, C, T, T) and ``h`` (B, C, T);
    padding rows have weight 0.  What depends on ``fixed`` only (the Fresnel factors in a width
    search, the lobes among Fresnel candidates) is computed once, not per set."""
    def one(v):
        b = _bases(model, {**fixed, **v}, f)
        bw = b * w[None]
        return jnp.einsum("tnc,snc->cts", bw, b), jnp.einsum("tnc,nc->ct", bw, d)

    return jax.vmap(one)(varying)


@traced.jit(static_argnums=(0, 1))
def _scores(model: Model, loss: Loss, varying: dict, fixed: dict, a, f, d, cos_i, sw):
    """The loss per channel (B, C) of each parameter set with amplitudes ``a`` (B, T, C); ``sw``
    weighs the squared residuals (0 on padding rows)."""
    def one(v, amp):
        m = jnp.einsum("tnc,tc->nc", _bases(model, {**fixed, **v}, f), amp)
        r = loss.residual(m, d, cos_i[:, None], 1.0)
        return (sw[:, None] * r * r).sum(0)

    return jax.vmap(one)(varying, a)


NNLS_SUPPORTS = 4  # terms up to which every support is tried (at most 15 small solves)


def nnls_small(G, h) -> np.ndarray:
    """``argmin_{a >= 0} |A a - b|^2`` from ``G = A^T A`` and ``h = A^T b``, exactly, for a few
    columns, on the last two axes of ``G`` and the last of ``h`` (any leading batch axes): the
    optimum is the unconstrained least-squares solution on its own support, so the best
    non-negative solution over every support is it (SciPy's ``nnls``, whose import costs a fit
    0.2 s, gives the same answer).  Each support is one batched pseudo-inverse (the minimum-norm
    solution where columns are collinear, as ``lstsq``'s)."""
    G, h = np.asarray(G, float), np.asarray(h, float)
    T = h.shape[-1]
    best, best_val = np.zeros(h.shape), np.zeros(h.shape[:-1])  # a = 0
    for mask in range(1, 1 << T):
        S = [i for i in range(T) if mask >> i & 1]
        g, k = G[..., S, :][..., :, S], h[..., S]
        with np.errstate(invalid="ignore", over="ignore"):
            x = np.einsum("...ij,...j->...i", np.linalg.pinv(g), k) if np.isfinite(g).all() else np.full(k.shape, np.nan)
            val = np.einsum("...i,...ij,...j->...", x, g, x) - 2.0 * np.einsum("...i,...i->...", k, x)
        ok = np.all(x >= 0, -1) & np.all(np.isfinite(x), -1) & (val < best_val)  # |A a - b|^2 - |b|^2
        full = np.zeros(h.shape)
        full[..., S] = x
        best, best_val = np.where(ok[..., None], full, best), np.where(ok, val, best_val)
    return best


def _nnls_gram(G, h) -> np.ndarray:
    """``nnls_small`` for more terms: SciPy's active-set ``nnls`` on the Cholesky factor of ``G``
    (``|A a - b|^2 = |R a - R^-T h|^2 + const`` for ``G = R^T R``), per batch element."""
    from scipy.optimize import nnls

    G, h = np.asarray(G, float), np.asarray(h, float)
    out = np.zeros(h.shape)
    for i in np.ndindex(h.shape[:-1]):
        g = G[i] + np.eye(h.shape[-1]) * 1e-14 * max(np.trace(G[i]), 1e-300)  # collinear columns
        if not (np.isfinite(g).all() and np.isfinite(h[i]).all()):
            continue
        R = np.linalg.cholesky(g).T
        out[i] = nnls(R, np.linalg.solve(R.T, h[i]), maxiter=50 * h.shape[-1])[0]
    return out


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
    rows = bucket(n)  # padded: one executable for every table size
    f = features(pad_rows(wi, rows, UP), pad_rows(wo, rows, UP))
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
    sw = sa if sa is not None and loss.solid_angle else np.ones(n)  # the score's weights
    dp, wp, cp, swp = pad_rows(d, rows), pad_rows(w, rows), pad_rows(cos_i, rows, 1.0), pad_rows(sw, rows)
    amp_names = [t.prefix + ("kd" if not t.lobe.specular else "ks") for t in model.terms]
    width_names = [(t.prefix + key, key) for t in model.terms if t.lobe.specular
                   for key in ("exponent", "rough", "alpha") if t.prefix + key in p]
    grids = [WIDTH_GRIDS[key] for _, key in width_names]
    if len(grids) > 1:  # keep the multi-lobe grid small, lobes ordered sharp -> broad
        grids = [g[::2] for g in grids]
    shapes = {spec.name: model.shape_of(spec) for spec in model.params}
    solve = nnls_small if len(model.terms) <= NNLS_SUPPORTS else _nnls_gram

    def evaluate(qs):
        """Amplitudes (K, T, C) and loss per channel (K, C) of parameter sets ``qs``, in batches of
        GRID_BATCH (the last padded with its own last set)."""
        amps, scores = [], []
        for i in range(0, len(qs), GRID_BATCH):
            batch = qs[i:i + GRID_BATCH]
            batch = batch + [batch[-1]] * (GRID_BATCH - len(batch))
            params = {k: np.stack([np.broadcast_to(np.asarray(q[k], float), shapes[k]) for q in batch]) for k in shapes}
            same = {k for k, v in params.items() if (v == v[:1]).all()} - {next(iter(params))}  # vmap needs one
            varying = {k: v for k, v in params.items() if k not in same}
            fixed = {k: v[0] for k, v in params.items() if k in same}
            G, h = _normal_equations(model, varying, fixed, f, dp, wp)
            a = np.swapaxes(solve(np.asarray(G), np.asarray(h)), 1, 2)  # (B, T, C)
            amps.append(a)
            scores.append(np.asarray(_scores(model, loss, varying, fixed, a, f, dp, cp, swp)))
        k = len(qs)
        return np.concatenate(amps)[:k], np.concatenate(scores)[:k]

    def width_search(q0):
        qs = [dict(q0, **{name: np.asarray(v) for (name, _), v in zip(width_names, values, strict=False)})
              for values in (itertools.product(*grids) if grids else [()])
              if not any(_sharpness(width_names[i][1], values[i]) < _sharpness(width_names[i + 1][1], values[i + 1])
                         for i in range(len(values) - 1))]
        a, sc = evaluate(qs)
        total = np.where(np.isfinite(sc.sum(1)), sc.sum(1), np.inf)
        i = int(np.argmin(total))  # the first of equal scores, as a scan in grid order keeps
        return qs[i], a[i], sc[i]

    q, a, score = width_search(p)
    # Fresnel per channel: the candidate with the lowest loss in that channel (channels are
    # independent once the shared width is fixed), then the width once more
    fres_terms = [t for t in model.terms if t.fresnel is not None]
    if fres_terms:
        kinds = {t.fresnel.name for t in fres_terms if t.fresnel is not None}
        cands = fresnel_candidates(sorted(kinds)[0]) if len(kinds) == 1 else [{}]
        trials = []
        for cand in cands:
            trial = dict(q)
            for t in fres_terms:
                for k, v in cand.items():
                    if t.prefix + k in trial:
                        trial[t.prefix + k] = np.full(C, v)
            trials.append(trial)
        _, sc = evaluate(trials)
        sc = np.where(np.isfinite(sc), sc, np.inf)
        names = [name for name in q if any(name == t.prefix + k for t in fres_terms for cand in cands for k in cand)]
        for c in range(C):
            if np.isfinite(sc[:, c]).any():
                j = int(np.argmin(sc[:, c]))  # the first best candidate in this channel
                for name in names:
                    q[name] = np.array(np.broadcast_to(q[name], (C,)), float)
                    q[name][c] = trials[j][name][c]
        q, a, score = width_search(q)
    for j, name in enumerate(amp_names):
        spec = model.param(name)
        q[name] = np.clip(a[j], max(spec.lower, 1e-6), spec.upper * 0.999)
    return {k: np.asarray(v, float) for k, v in q.items()}


def _sharpness(key, v):
    return {"exponent": v, "rough": 2.83 / v, "alpha": 2.0 / v ** 2}[key]
