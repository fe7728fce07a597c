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

from ..measurement import Measurement
from ..models.fresnel import gulbrandsen_to_nk
from ..models.lobes import features
from ..models.model import Model
from ..runtime import programs
from ..runtime.shapes import UP, bucket, pad_rows
from .losses import Loss

WIDTH_GRIDS = {"exponent": np.geomspace(1.0, 3e4, 28), "rough": 2.83 / np.geomspace(1.0, 3e4, 28),
               "alpha": np.geomspace(0.004, 1.0, 28)}
WIDTH_GRIDS["alpha_u"] = WIDTH_GRIDS["alpha"]  # an anisotropic lobe's first width


def _subsample(m: Measurement, n_max: int, seed: int = 0):
    v = m.subsample(n_max, seed)
    return v.wi, v.wo, v.values, v.solid_angle


SCORED = 16  # candidates evaluated per call (a fixed count: one executable per table size)


def padded_rows(d, w, cos_i, sa=None) -> dict:
    """The data a candidate's evaluation reads, padded once to their bucket length (one executable
    for every table size) with zero weight: values ``d`` and linear-solve weights ``w`` (N, C),
    cos_i (N,), and the score's per-sample weight (the solid angle ``sa``, or 1)."""
    n = len(d)
    t = bucket(n)
    return {"n": n, "d": pad_rows(d, t), "w": pad_rows(w, t), "wd": pad_rows(w * d, t), "cos_i": pad_rows(cos_i, t),
            "sw": pad_rows(np.ones(n) if sa is None else sa, t)}


def _evaluate(model: Model, loss: Loss, qs: list[dict], f, rows: dict):
    """Amplitudes ``(K, T, C)`` and loss per channel ``(K, C)`` of ``K <= SCORED`` candidate
    parameter sets (padded to :data:`SCORED` with the last: one executable per model and table
    size), on the :func:`padded_rows` of the guess's subsample: the bases and their normal equations
    in one compiled call, every candidate's and channel's non-negative amplitudes in one NumPy
    solve, the scores in a second call."""
    K, qs = len(qs), list(qs) + [qs[-1]] * (SCORED - len(qs))
    stacked = {k: np.stack([np.asarray(q[k], float) for q in qs]) for k in qs[0]}
    B, G, h = _bases_gram(model, stacked, f, rows["w"], rows["wd"])
    T = len(model.terms)
    if T <= NNLS_SUPPORTS:
        a = nnls_small(np.asarray(G), np.asarray(h)).transpose(0, 2, 1)
    else:
        a = _scipy_amplitudes(np.asarray(B)[:, :, :rows["n"]], rows["d"][:rows["n"]], rows["w"][:rows["n"]])
    score = _scores(loss, B, a, rows["d"], rows["cos_i"], rows["sw"])
    return a[:K], np.asarray(score)[:K]


@programs.jit(static_argnums=0)
def _bases_gram(model: Model, params: dict, f, w, wd):
    """Each candidate's terms' values with their amplitudes set to 1 (K, T, N, C), and per
    candidate and channel the normal equations of the amplitudes, ``B^T W B`` (K, C, T, T) and
    ``B^T W d`` (K, C, T); padded rows have zero weight."""
    B = jax.vmap(lambda p: _terms(model, p, f))(params)
    return B, jnp.einsum("ktnc,kunc,nc->kctu", B, B, w), jnp.einsum("ktnc,nc->kct", B, wd)


@programs.jit(static_argnums=0)
def _scores(loss: Loss, B, a, d, cos_i, sw):
    """Each candidate's loss per channel (K, C): ``sum_n sw_n r_n^2`` of the residuals of the
    amplitudes ``a`` (K, T, C); padded rows (``sw = 0``) add exact zeros."""
    r = loss.residual(jnp.einsum("ktnc,ktc->knc", B, a), d, cos_i[:, None], 1.0)
    return jnp.einsum("n,knc->kc", sw, jnp.where(sw[:, None] > 0, r * r, 0.0))


def _terms(model: Model, params: dict, f):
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


def _scipy_amplitudes(B, d, w):
    """Non-negative amplitudes per candidate and channel with SciPy's ``nnls`` (more terms than
    :data:`NNLS_SUPPORTS`): B (K, T, N, C), d (N, C), w (N, C) -> (K, T, C)."""
    K, T, _, C = B.shape
    a = np.zeros((K, T, C))
    for k in range(K):
        for c in range(C):
            sw = np.sqrt(w[:, c])
            a[k, :, c] = _scipy_nnls((B[k, :, :, c] * sw).T, d[:, c] * sw, T)
    return a


NNLS_SUPPORTS = 4  # terms up to which every support is tried (at most 15 small solves)


def nnls_small(G, h) -> np.ndarray:
    """``argmin_{a >= 0} |A a - b|^2`` from ``G = A^T A`` (..., T, T) and ``h = A^T b`` (..., T),
    exactly, for a few columns and any number of problems at once: the optimum is the
    unconstrained least-squares solution on its own support, so the best non-negative solution
    over every support is it (SciPy's ``nnls``, whose import a fit would otherwise pay, gives the
    same answer).  A problem whose ``G`` or ``h`` is not finite gets ``a = 0``."""
    G, h = np.asarray(G, float), np.asarray(h, float)
    T = h.shape[-1]
    finite = np.asarray(np.all(np.isfinite(G), axis=(-2, -1)) & np.all(np.isfinite(h), axis=-1))
    G, h = np.where(finite[..., None, None], G, 0.0), np.where(finite[..., None], h, 0.0)
    best, best_val = np.zeros(h.shape), np.zeros(h.shape[:-1])  # a = 0
    for mask in range(1, 1 << T):
        S = [i for i in range(T) if mask >> i & 1]
        Gs, hs = G[..., S, :][..., S], h[..., S]
        # the minimum-norm least-squares solution (lstsq's, with its singular-value cutoff)
        x = np.einsum("...ij,...j->...i", np.linalg.pinv(Gs, rcond=np.finfo(float).eps * len(S)), hs)
        val = np.einsum("...i,...ij,...j->...", x, Gs, x) - 2.0 * np.einsum("...i,...i->...", hs, x)
        better = np.all(x >= 0, axis=-1) & np.all(np.isfinite(x), axis=-1) & (val < best_val) & finite
        best_val = np.where(better, val, best_val)
        best = np.where(better[..., None], 0.0, best)
        best[..., S] = np.where(better[..., None], x, best[..., S])
    return best


def _scipy_nnls(A, b, T):
    from scipy.optimize import nnls

    return nnls(A, b, maxiter=50 * T)[0]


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


METAL_KS_MAX = 1.5  # a conductor lobe's weight at most this: a metal's (1) within the width grid's step; the
# scaled dielectric's is 2-4


def initial_guess(model: Model, m: Measurement, loss: Loss, seed: int = 0, n_max: int = 16384,
                  alternatives: list | None = None) -> dict:
    """The guess (module docstring).  With ``alternatives`` (a list), a second guess is appended
    to it where the guess has a conductor lobe weight above :data:`METAL_KS_MAX` in some channel:
    each such channel takes its best Fresnel candidate (at the guess's width) with the weight at
    most that, the metal's basin, where the guess's is a low F scaled up (an absolute
    least-squares score tells them apart by the few grazing samples only), and the width is
    searched again; the coarse solve starts from it too."""
    wi, wo, d, sa = _subsample(m, n_max, seed)
    n = len(wi)
    f = features(pad_rows(wi, bucket(n), UP), pad_rows(wo, bucket(n), UP), model.anisotropic)
    cos_i = wi[:, 2]
    C = model.n_channels
    p = model.defaults()
    for t in model.terms:
        if t.fresnel is not None and t.fresnel.extinction:
            p[t.prefix + "k"] = np.full(C, 0.05)
    # weights for the linear solves: absolute for losses in rho cos, relative otherwise
    if loss.name in ("ngan", "l2"):
        w = (cos_i[:, None] ** 2 if loss.name == "ngan" else 1.0) * np.ones_like(d)
        if sa is not None and loss.solid_angle:
            w = w * sa[:, None]
    else:
        w = 1.0 / (np.abs(d) + 1e-3 * max(np.abs(d).max(), 1e-12)) ** 2
    amp_names = [t.prefix + ("kd" if not t.lobe.specular else "ks") for t in model.terms]
    width_names = [(t.prefix + t.lobe.shape, t.lobe.shape) for t in model.terms if t.lobe.shape is not None]
    grids = [WIDTH_GRIDS[key] for _, key in width_names]
    if len(grids) > 1:  # keep the multi-lobe grid small, lobes ordered sharp -> broad
        grids = [g[::2] for g in grids]

    rows = padded_rows(d, w, cos_i, None if sa is None or not loss.solid_angle else sa)

    def evaluate(qs):  # amplitudes (K, T, C) and scores (K, C) of K candidate parameter sets
        # SCORED at a time: a three-lobe grid has 560 candidates
        out = [_evaluate(model, loss, qs[i:i + SCORED], f, rows) for i in range(0, len(qs), SCORED)]
        return np.concatenate([a for a, _ in out]), np.concatenate([sc for _, sc in out])

    def width_search(q0):
        qs = [dict(q0, **{name: np.asarray(v) for (name, _), v in zip(width_names, values, strict=False)})
              for values in (itertools.product(*grids) if grids else [()])
              if all(_sharpness(width_names[i][1], values[i]) >= _sharpness(width_names[i + 1][1], values[i + 1])
                     for i in range(len(values) - 1))]
        a, sc = evaluate(qs)
        total = sc.sum(1)
        best = int(np.argmin(np.where(np.isnan(total), np.inf, total)))  # the first of equal sums
        return qs[best], a[best], sc[best]

    q, a, score = width_search(p)
    shaped = [t for t in model.terms if t.lobe.start_grid(1.0)]
    for t in shaped:  # a lobe's other shape parameters (an anisotropic lobe's alpha_v and rotation)
        assert t.shape is not None
        trials = [dict(q, **{t.prefix + k: np.asarray(v) for k, v in cand.items()})
                  for cand in t.lobe.start_grid(float(np.mean(q[t.shape])))]
        _, scores = evaluate(trials)
        total = scores.sum(1)
        q = trials[int(np.argmin(np.where(np.isnan(total), np.inf, total)))]
    if shaped:
        q, a, score = width_search(q)
    # Fresnel per channel: the candidate with the lowest loss in that channel (channels are
    # independent once the shared width is fixed), then the width once more
    fres_terms = [t for t in model.terms if t.fresnel is not None]
    if fres_terms:
        kinds = {t.fresnel.name for t in fres_terms if t.fresnel is not None}
        cands = fresnel_candidates(sorted(kinds)[0]) if len(kinds) == 1 else [{}]

        def fresnel_trials(base):
            trials = []
            for cand in cands:
                trial = dict(base)
                for t in fres_terms:
                    for k, v in cand.items():
                        if t.prefix + k in trial:
                            trial[t.prefix + k] = np.full(C, v)
                trials.append(trial)
            return trials

        trials = fresnel_trials(q)
        _, scores = evaluate(trials)
        finite = np.where(np.isnan(scores), np.inf, scores)
        # the first of equal scores; -1 (the neutral value kept) where no candidate scored
        best = np.where(np.isfinite(finite).any(axis=0), np.argmin(finite, axis=0), -1)
        q.update(_per_channel(q, trials, best, fres_terms, cands))
        q, a, score = width_search(q)
        if alternatives is not None and _scaled_up(model, a).any():  # at the guess's own width: a
            # width off by a grid step moves ks
            trials = fresnel_trials(q)
            amps, scores = evaluate(trials)
            metal = _metal_basin(model, amps, scores, a)
            if metal is not None:
                alt, alt_a, _ = width_search(dict(q, **_per_channel(q, trials, metal, fres_terms, cands)))
                _set_amplitudes(model, alt, amp_names, alt_a)
                alternatives.append({k: np.asarray(v, float) for k, v in alt.items()})
    _set_amplitudes(model, q, amp_names, a)
    return {k: np.asarray(v, float) for k, v in q.items()}


def _set_amplitudes(model: Model, q: dict, amp_names: list[str], a) -> None:
    """``q``'s amplitudes from the solved ``a`` (T, C), kept inside their bounds."""
    for j, name in enumerate(amp_names):
        spec = model.param(name)
        q[name] = np.clip(a[j], max(spec.lower, 1e-6), spec.upper * 0.999)


def _per_channel(base: dict, trials: list[dict], pick, fres_terms, cands) -> dict:
    """The Fresnel parameters of candidate ``pick[c]`` in each channel ``c``, ``base``'s where
    ``pick[c]`` is -1."""
    out: dict = {}
    for c, k in enumerate(pick):
        for name in trials[k] if k >= 0 else ():
            if any(name == t.prefix + key for t in fres_terms for key in cands[k]):
                out.setdefault(name, np.array(base[name], float))[c] = trials[k][name][c]
    return out


def _scaled_up(model: Model, a) -> np.ndarray:
    """``(C,)``: the channels whose conductor lobe weight in the amplitudes ``a`` (T, C) is above
    :data:`METAL_KS_MAX` (none for a model without a conductor lobe)."""
    conductor = _conductor_rows(model)
    a = np.asarray(a)
    return np.any(a[conductor, :] > METAL_KS_MAX, axis=0) if conductor else np.zeros(a.shape[-1], bool)


def _conductor_rows(model: Model) -> list[int]:
    return [j for j, t in enumerate(model.terms) if t.lobe.specular and t.fresnel is not None and t.fresnel.extinction]


def _metal_basin(model: Model, amps, scores, a):
    """Per channel whose conductor lobe weight in the guess's amplitudes ``a`` (T, C) is above
    :data:`METAL_KS_MAX`, the best candidate (``amps`` (K, T, C), ``scores`` (K, C)) whose weights
    are all at most that; -1 for the other channels (they keep the guess's values).  None where no
    channel needs one or none has one."""
    conductor = _conductor_rows(model)
    if not conductor:
        return None
    metal = np.all(amps[:, conductor, :] <= METAL_KS_MAX, axis=1)  # (K, C)
    masked = np.where(metal & ~np.isnan(scores), scores, np.inf)
    pick = np.argmin(masked, axis=0)
    need = _scaled_up(model, a) & np.isfinite(masked.min(axis=0))
    return np.where(need, pick, -1) if need.any() else None


def _sharpness(key, v):
    return {"exponent": v, "rough": 2.83 / v, "alpha": 2.0 / v ** 2, "alpha_u": 2.0 / v ** 2}[key]
