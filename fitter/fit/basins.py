"""Other basins of a conductor's Fresnel term, and the one criterion that chooses between them.

``ks F(eta, k)`` has near-degenerate basins per channel: a scaled perfect mirror (eta at its lower
bound, k at its upper: F = 1 everywhere, ``ks`` = the reflectivity) and a high-index dielectric (k
at 0) both match a metal's normal-incidence colour and miss only its edge tint towards grazing
angles.  Under noise weights estimated from the residuals such a misfit excuses itself: the
channel's proportional noise grows and its grazing samples lose their weight, so its own weighted
cost is lower than the truth's (on the issue's metal 8,801 against 8,949), while its chi-square
under the true noise is 2.5 times the truth's.

So where a fit ends with a conductor channel's eta or k at a bound (:func:`cornered`), the fit is
started again from another basin (:func:`scan_start`: the cornered channels take the best
(reflectivity, edge tint) of a grid, Gulbrandsen 2014, scored channel by channel on a
subsample), solved under the same likelihood as the default start, and the two are compared by
the one number that likelihood gives: :func:`fitter.fit.noise.profiled_nll`, the Gaussian
likelihood with the noise parameters at their maximum for each candidate's residuals and sigma
at the fit's one reference.  The result's ``solver.basins`` says which won and by how
much.
"""
from __future__ import annotations

import numpy as np

from .. import geometry
from ..models.fresnel import fresnel_complex, gulbrandsen_to_nk
from ..models.model import Model
from ..runtime import programs
from ..runtime.shapes import bucket, pad_rows
from . import noise as noise_model
from . import transforms

GRID_R = np.linspace(0.05, 0.97, 12)  # reflectivity (normal-incidence F)
GRID_G = np.linspace(0.02, 0.98, 9)  # edge tint
SCAN_SAMPLES = 16384
SHORTLIST = 4  # grid points (closest by relative least squares) whose likelihood is computed
KS_METAL = 1.0  # the lobe weight of the metal's basin: its F carries the reflectivity (scan_start)
WHY = "the default start ended with a conductor channel's eta or k at a bound"
SCREEN_SAMPLES = 16384  # a table over twice this screens its starts on a subsample of it (engine)
SCREEN_NLL = 10.0  # a start within this of the best on that subsample is solved on the full table
DIELECTRIC_K = 0.02  # k below this with ks above KS_METAL: the scaled dielectric's basin (cornered)


def _conductor_terms(model: Model) -> dict:
    """``{prefix: term}`` of the model's specular lobes with a conductor Fresnel term."""
    return {t.prefix: t for t in model.terms
            if t.lobe.specular and t.fresnel is not None and t.fresnel.extinction}


def fresnel_channels(model: Model, layout) -> list[list[int]]:
    """The flat indices of each conductor lobe's (ks, eta, k) per channel, the free ones."""
    groups = []
    for pre in _conductor_terms(model):
        spans = [layout.slices[pre + n] for n in ("ks", "eta", "k") if pre + n in layout.slices]
        width = max((b - a for a, b in spans), default=0)
        groups += [[a + c for a, b in spans if b - a == width] for c in range(width)]
    return groups


def cornered(model: Model, layout, u) -> list[tuple[str, int]]:
    """``(term prefix, channel)`` of each conductor Fresnel channel that ended with eta or k at a
    bound (either end), or in the scaled dielectric's basin: k near 0 (:data:`DIELECTRIC_K`) under a
    lobe weight above :data:`KS_METAL`, where k has not reached its bound (on a full-hemisphere
    grid of 6 elevations a channel ended at k = 0.0013, ks 2.15: chi-square 87 above the metal's
    basin under the true noise)."""
    at = transforms.at_bound(np.asarray(u))
    values = layout.unpack(np.asarray(u, float))
    out: set[tuple[str, int]] = set()
    for pre in _conductor_terms(model):
        for name in (pre + "eta", pre + "k"):
            if name in layout.slices:
                a, b = layout.slices[name]
                out |= {(pre, j) for j in range(b - a) if at[a + j] != 0}
        if pre + "k" in layout.slices:
            k = np.atleast_1d(values[pre + "k"])
            ks = np.broadcast_to(values[pre + "ks"], k.shape)
            out |= {(pre, int(j)) for j in np.flatnonzero((k < DIELECTRIC_K) & (ks > KS_METAL))}
    return sorted(out)


def scan_start(v, model: Model, layout, u, corner: list[tuple[str, int]], seed: int = 0, ks_max: float | None = None,
               shortlist: int = SHORTLIST, samples: int = SCAN_SAMPLES):
    """``u`` with each cornered (lobe, channel) given the best (eta, k) of the (reflectivity, edge
    tint) grid and its kd, ks solved for it (non-negative least squares, relative weights), the
    closest few by those weights scored by the channel's profiled likelihood on a subsample, one
    lobe after another (each with the others at their current values); None when nothing is
    cornered.  A lobe's shape stays the fit's: ``S = rho_lobe / F`` is its Fresnel-free part.

    With ``ks_max`` only grid points whose solved ks is at most that are shortlisted (all of them
    where none is): ``ks F`` trades a metal's F with ks near 1 against a low, dielectric-like F
    scaled up (ks 2.2-2.4), which a sparse scan near the plane of incidence tells apart by a few
    units of log-likelihood only.  The relative least squares prefer the scaled one, so a start in
    the metal's basin must be asked for (:data:`KS_METAL`).

    ``shortlist`` is how many of the closest the likelihood scores; with 1 the closest is the
    start, for a caller that compares its starts by its own cost (the coarse solve); ``samples``:
    the seeded subsample's size."""
    terms = _conductor_terms(model)
    if not corner or not terms:
        return None
    sub = v.subsample(samples, seed)
    values = layout.unpack(np.asarray(u, float))
    new = {n: np.array(x, float, copy=True) for n, x in values.items()}
    h = geometry.half_vector(sub.wi, sub.wo)
    # padded to a bucket's length, so that a new sample count (a table with lost bins) reuses the
    # Fresnel terms' compiled program
    cos_d = pad_rows(np.clip(np.sum(sub.wi * h, axis=1), 1e-6, 1.0), bucket(sub.n_samples), 1.0)
    r, g = (x.ravel() for x in np.meshgrid(GRID_R, GRID_G))
    eta_c, k_c = gulbrandsen_to_nk(r, g)
    for pre in dict.fromkeys(p for p, _ in corner):
        channels = [c for p, c in corner if p == pre]
        _scan_lobe(sub, model, new, pre, channels, cos_d, eta_c, k_c, seed, ks_max, shortlist)
    for spec_ in model.params:  # kept inside the bounds, off them
        if spec_.name in layout.slices:
            new[spec_.name] = np.clip(new[spec_.name], spec_.lower, spec_.upper)
    return transforms.to_unbounded(np.concatenate([np.ravel(new[n]) for n in layout.slices]),
                                   layout.lo, layout.hi, layout.log).clip(-6.0, 6.0)


# one compiled program per shape, kept in the store: run op by op, the first scan of a process
# compiled each of the formula's operations apart (1.9 s against 0.24 s for the program, then 12 ms
# a call against 1), and a plain jit compiles the program again in every process (0.12 s)
_fresnel = programs.jit(fresnel_complex)


def _scan_lobe(sub, model: Model, values: dict, pre: str, channels: list[int], cos_d, eta_c, k_c, seed: int,
               ks_max: float | None = None, shortlist: int = SHORTLIST):
    """:func:`scan_start` for one lobe (``values`` updated in place)."""
    diffuse = "kd" in values
    spec_only = {**values, **({"kd": np.zeros_like(values["kd"])} if diffuse else {}), pre + "ks": np.ones_like(values[pre + "ks"])}
    others = {**spec_only, pre + "ks": np.zeros_like(values[pre + "ks"])}
    rest = np.asarray(model(others, sub.wi, sub.wo))  # every other term but the diffuse one
    spec = np.asarray(model(spec_only, sub.wi, sub.wo)) - rest
    n = sub.n_samples  # cos_d's rows beyond it are padding
    for c in channels:
        f_fit = np.asarray(_fresnel(cos_d, values[pre + "eta"][c], values[pre + "k"][c]))[:n]
        shape = spec[:, c] / np.maximum(f_fit, 1e-12)
        y = sub.values[:, c] - rest[:, c]
        w = 1.0 / (0.05 * np.abs(sub.values[:, c]) + 0.01 * np.median(np.abs(sub.values[:, c])) + 1e-300)
        basis = shape[:, None] * np.asarray(_fresnel(cos_d[:, None], eta_c[None, :], k_c[None, :]))[:n]
        amps = [_nonnegative(y, basis[:, m], w, diffuse) for m in range(basis.shape[1])]
        kd_m, ks_m = (np.array(x) for x in zip(*amps, strict=True))
        fitted = kd_m[None, :] / np.pi + ks_m[None, :] * basis
        sse = np.einsum("n,nm->m", w * w, (y[:, None] - fitted) ** 2)  # relative weights: the shortlist
        if ks_max is not None and np.any(ks_m <= ks_max):
            sse = np.where(ks_m <= ks_max, sse, np.inf)
        best = (np.inf, int(np.argmin(sse)))
        for m in np.argsort(sse)[:shortlist] if shortlist > 1 else ():  # the likelihood decides among the closest few
            score = noise_model.profiled_nll(sub.values[:, c:c + 1], (fitted[:, m] + rest[:, c])[:, None], "auto", seed)
            if score < best[0]:
                best = (score, int(m))
        m = best[1]
        values[pre + "eta"][c], values[pre + "k"][c] = eta_c[m], k_c[m]
        values[pre + "ks"][c] = float(ks_m[m])
        if diffuse:
            values["kd"][c] = float(kd_m[m])


def _nonnegative(y, b, w, diffuse: bool) -> tuple[float, float]:
    """``(kd, ks) >= 0`` minimising ``sum w^2 (y - kd/pi - ks b)^2`` (kd = 0 without a diffuse term)."""
    wb, wy = w * b, w * y
    if not diffuse:
        return 0.0, max(float(wb @ wy) / max(float(wb @ wb), 1e-300), 1e-8)
    wd = w / np.pi
    A = np.array([[wd @ wd, wd @ wb], [wd @ wb, wb @ wb]])
    rhs = np.array([wd @ wy, wb @ wy])
    try:
        kd, ks = np.linalg.solve(A, rhs)
    except np.linalg.LinAlgError:
        kd, ks = -1.0, -1.0
    if kd >= 0 and ks > 0:
        return float(kd), float(ks)
    ks_only = max(float(rhs[1]) / max(float(A[1, 1]), 1e-300), 1e-8)  # kd at 0
    return 0.0, ks_only


def choose(candidates: list[tuple[str, tuple]], v, rho_of, form: str, seed: int, reference=None):
    """The state of the candidate (``(name, fit state)``, the state's 4th element the solver output)
    with the lowest profiled negative log-likelihood, sigma at ``reference`` (the fit's), the
    ``solver.basins`` record, and the runner-up's unbounded parameters (None where every other
    candidate ended at the winner's optimum, :func:`one_optimum`).

    The record's ``margin`` is the runner-up's -log L above the winner's (``runner_up``: its
    name); where there is none, the nearest twin's.  ``same_optimum`` names the candidates that
    ended at the winner's optimum."""
    us = [np.asarray(state[3].u, float) for _, state in candidates]
    nll, ests = zip(*(noise_model.profiled(v.values, rho_of(u), form, seed, reference) for u in us), strict=True)
    won = int(np.argmin(nll))
    others = [i for i in range(len(nll)) if i != won]

    def held_noise(u):  # the path's -log L under the winner's noise: at least the profiled one
        return noise_model.nll_given(ests[won], v.values, rho_of(u), seed, reference)

    twins = [i for i in others if one_optimum(held_noise, us[won], us[i], nll[won], nll[i])]
    rivals = [i for i in others if i not in twins]
    second = min(rivals, key=lambda i: nll[i], default=None)
    nearest = second if second is not None else min(others, key=lambda i: nll[i], default=None)
    record = {"tried": [n for n, _ in candidates], "negative_log_likelihood": [float(x) for x in nll],
              "chosen": candidates[won][0], "margin": float(nll[nearest] - nll[won]) if nearest is not None else 0.0,
              "why": WHY}
    if second is not None:
        record["runner_up"] = candidates[second][0]
    if twins:
        record["same_optimum"] = [candidates[i][0] for i in twins]
    return candidates[won][1], record, None if second is None else us[second]


ONE_OPTIMUM_NLL = 0.05  # a straight path between two optima that rises less than this is within one basin
PATH_POINTS = 7  # interior points of that path


def one_optimum(nll_at, u_a, u_b, nll_a: float, nll_b: float) -> bool:
    """Whether two solves' optima ``u_a`` and ``u_b`` (unbounded parameters, their -log L
    ``nll_a`` and ``nll_b``) are one: the -log L ``nll_at(u)`` on the straight path between them
    (or a bound above it: :func:`choose` holds the noise at the winner's estimate, so the test
    can only err towards two) never rises :data:`ONE_OPTIMUM_NLL` above the higher end.

    Two starts that stop apart along a flat valley or in a bound's tail (k at 0.0006 and 0.001,
    or at 2e-5 and 0) are one optimum, and their differences are the solver's tolerance, not the
    data's ambiguity; two basins have a ridge between them (on the corpus's in-plane metals, about
    1,000-1,800 in -log L on the path, against under 0.01 for one optimum).  A path that cuts
    through a ridge between two points of one curved valley calls them two, as a fit without
    this test would."""
    top = max(nll_a, nll_b) + ONE_OPTIMUM_NLL
    for t in np.arange(1, PATH_POINTS + 1) / (PATH_POINTS + 1):
        if not nll_at(u_a + t * (u_b - u_a)) < top:
            return False
    return True
