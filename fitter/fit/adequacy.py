"""Can I trust this fit?  Identifiability of each parameter and a verdict on the model's adequacy.

**Identifiability.**  A parameter whose value the data cannot fix on its own (a pairwise
correlation above 0.999, or a variance inflation factor ``(R^-1)_jj`` above 100,000, i.e. more
than 99.999% of its variation predicted by the others together: a near-singular direction of
``J^T J``) is
reported as *not determined*, with the parameters it trades off against, and no error bar from
the curvature: a linearised error along a ridge is small and wrong.  Where the file is small
enough to profile (:mod:`.engine`), its error bar is the profile likelihood's, which follows the
ridge.

**Adequacy.**  The residuals are compared with the estimated noise:

* how many samples the fit misses by more than a factor of 2 (where the datum stands clear of
  the noise floor: ``rho_d > 3 a``, the additive part of the noise, or ``3 sigma`` with a file's
  own sigma), and the typical error there: the median and 90th percentile of
  ``|log(rho_d / rho_m)|`` (a median beyond 41%, half of log 2, is a misfit);
* systematic structure: the standardised residuals averaged over 8 x 8 cells of
  ``(sqrt(theta_h), theta_d)`` (MERL's spacing); the share of the residual variance those cell
  means explain, beyond what noise alone gives, says whether a lobe is missing (noise alone
  gives about 0); structure whose largest cell mean of ``|log(rho_d / rho_m)|`` is below 1% is
  a note, not a reason: a rendered table fitted to 1e-7 is structured and exact;
* the noise it takes to explain the residuals: a proportional noise above 15% of the value, or a
  reduced chi-square far above 1 with the file's own sigma, is a misfit, not a measurement;
* named regions: retro-reflection (``theta_d < 10``, ``theta_h > 20`` degrees: the view near the
  light), grazing (``theta_d > 70`` or ``theta_i, theta_o > 75``) and the specular peak (the 1% of
  samples with the largest values), each as the median ratio of data to fit.

The verdict is ``good``, ``questionable`` or ``inadequate``, with the reasons and what to try:
a grade of the model (does it match the data within the noise) and of the solve (converged, no
trapping bound, enough residuals).  Parameters the data do not determine do not lower it: that
is the layout's doing, said in the verdict's ``notes`` and beside each such parameter.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import geometry
from ..runtime.shapes import by_column

CORR_LIMIT = 0.999
VIF_LIMIT = 1e5
OFF_BY = 2.0
STRUCTURE_QUESTIONABLE, STRUCTURE_INADEQUATE = 0.10, 0.30
STRUCTURE_NEGLIGIBLE = 0.01  # a region's mean |log(data / fit)| below 1%: structure too small to matter
NOISE_B_LIMIT = 0.15
REGION_RATIO = 1.5


@dataclass(frozen=True)
class Identifiability:
    determined: np.ndarray  # (P,) bool
    partners: list  # (P,) tuples of labels
    messages: list


AMBIGUOUS_NLL = 1.92  # half the chi-square(1) 95% point: a basin within it is not rejected by the data


def _undetermined(ident: Identifiability, names, why: dict[int, tuple], message: str) -> Identifiability:
    """``ident`` with each element of ``why`` (index -> the labels it trades off with) not
    determined, and ``message`` among its messages."""
    determined = ident.determined.copy()
    partners = list(ident.partners)
    for j, labels in why.items():
        determined[j] = False
        partners[j] = tuple(partners[j]) + labels
    return Identifiability(determined, partners, [*ident.messages, message])


def other_basin(ident: Identifiability, names, p, p_other, err, margin: float, profiled: bool = False) -> Identifiability:
    """``ident`` with the elements that differ between this optimum ``p`` and another basin's
    ``p_other`` (by more than two standard errors, or with none) marked not determined, when that
    basin's negative log-likelihood is within :data:`AMBIGUOUS_NLL` of this one's (``margin``): the
    data do not tell the two apart, and an error bar from one mode's curvature would describe
    only that mode.  ``profiled``: their intervals are the profile likelihood's (a file small
    enough to profile, :mod:`.engine`), reaching that basin where its likelihood is within their
    level; else they get none."""
    if not margin < AMBIGUOUS_NLL:
        return ident
    p, p_other, err = (np.asarray(x, float) for x in (p, p_other, err))
    gap = np.abs(p - p_other)
    differ = (gap > 1e-6 * np.maximum(np.abs(p), 1e-12)) & (~np.isfinite(err) | (gap > 2 * err))
    if not differ.any():
        return ident
    idx = np.flatnonzero(differ)
    return _undetermined(ident, names, {int(j): ("another basin",) for j in idx},
                         f"{', '.join(names[j] for j in idx)}: not determined by these data: another basin of the "
                         f"likelihood fits them about as well (negative log-likelihood within {margin:.3g} of this "
                         "one's), with other values for these; "
                         + ("their intervals reach that basin's values where its likelihood is within their level"
                            if profiled else "they get no error bar") + " (measure more angles, or fix one with --fix)")


def conditional_on_a_bound(ident: Identifiability, names, groups: list[list[int]], held: set[int],
                           profiled: bool = False) -> Identifiability:
    """``ident`` with the other elements of each group (one conductor Fresnel channel: its ks, eta
    and k) marked not determined where an element of the group sits at a bound the data favour
    (``held``): their curvature-based error bars hold only with that element at its bound, and
    the data may favour it only locally (a high-index dielectric, k at 0, beside the metal that
    fits as well; the sparse in-plane scan's eta and ks were 30-55 of those errors from the
    truth).  ``profiled``: their error bars are the profile likelihood's, with the bound's
    element free to leave it; else they get none."""
    for group in groups:
        at = [j for j in group if j in held]
        others = [j for j in group if j not in held and ident.determined[j]]
        if at and others:
            labels = tuple(names[i] for i in at)
            ident = _undetermined(ident, names, dict.fromkeys(others, labels),
                                  f"{', '.join(names[j] for j in others)}: not determined by these data: "
                                  f"{', '.join(labels)} sits at its bound, and their curvature's error bars "
                                  "would hold only with it there (a conductor's Fresnel channel at a bound often "
                                  "has another basin that fits about as well: a high-index dielectric beside the "
                                  "metal); " + ("their error bars are the profile likelihood's, with it free to "
                                               "leave the bound" if profiled else "they get no error bar"))
    return ident


def identifiability(corr, names, ok, profiled: bool = False) -> Identifiability:
    """Which free elements the data determine, from their correlation matrix (``ok``: the
    elements with a finite standard error, not at a bound); ``profiled``: the undetermined ones'
    error bars are the profile likelihood's, which follows the ridge, else they get none."""
    P = len(names)
    corr = np.asarray(corr, float)
    determined = np.ones(P, bool)
    partners: list = [()] * P
    messages: list = []
    idx = np.flatnonzero(ok)
    if len(idx) >= 2:
        C = corr[np.ix_(idx, idx)]
        vif = np.diag(np.linalg.pinv(C))
        off = np.abs(C - np.diag(np.diag(C)))
        bad = (vif > VIF_LIMIT) | (off.max(axis=1) > CORR_LIMIT)
        w, V = np.linalg.eigh(C)
        for a in np.flatnonzero(bad):
            j = idx[a]
            determined[j] = False
            close = [b for b in np.argsort(-off[a]) if off[a, b] > 0.9][:3]
            if not close:  # a many-way degeneracy: the loadings of the flattest direction
                v = V[:, int(np.argmin(w))]
                close = [b for b in np.argsort(-np.abs(v)) if b != a and abs(v[b]) > 0.2][:3]
            partners[j] = tuple(names[idx[b]] for b in close)
        seen: set = set()
        for a in np.flatnonzero(bad):
            j = idx[a]
            if names[j] in seen:
                continue
            group = [names[j]] + [names[idx[b]] for b in np.flatnonzero(bad) if b != a and names[idx[b]]
                                  in partners[j] and names[idx[b]] not in seen]
            seen.update(group)
            others = [p for p in partners[j] if p not in group]
            b = int(np.argmax(off[a]))
            rho = f" (corr {C[a, b]:+.4f} with {names[idx[b]]})" if off[a, b] > 0.9 else ""
            messages.append(f"{', '.join(group)}: not determined by these data{rho}"
                            + (f", trading off against {', '.join(others)}" if others else "")
                            + "; only a combination is, so the values are one point on a ridge"
                            + (", and their error bars are the profile likelihood's, which follows it" if profiled
                               else " and get no error bar") + " (fix one with --fix, or measure more angles)")
    return Identifiability(determined, partners, messages)


def _angles(v, feats=None):
    """``(theta_h, theta_d, theta_i, theta_o)`` of every valid sample: from the fit's padded
    direction features when given (``N.H``, ``wi.H``, ``N.wi``, ``N.wo``: the same angles without
    rotating 3.3 M vectors again), else from the directions."""
    if feats is not None:
        n = v.n_samples
        return tuple(np.arccos(np.clip(np.asarray(c)[:n], -1.0, 1.0))
                     for c in (feats.cos_h, feats.cos_d, feats.cos_i, feats.cos_o))
    th, _, td, _ = geometry.directions_to_rusinkiewicz(v.wi, v.wo)
    ti = np.arccos(np.clip(v.wi[:, 2], -1, 1))
    to = np.arccos(np.clip(v.wo[:, 2], -1, 1))
    return th, td, ti, to


def _other_distribution(model) -> str | None:
    """The model with its first specular lobe that has a sibling (``Lobe.siblings``) swapped for it."""
    sibling = next(((t.lobe.name, t.lobe.siblings[0]) for t in model.terms if t.lobe.specular and t.lobe.siblings),
                   None)
    return None if sibling is None else model.spec.replace(*sibling)


def _one_per_model(suggestions: list[str]) -> list[str]:
    """The first suggestion of each model (the text before its note in brackets): a region's advice
    and the general list can name the same model with different reasons."""
    first: dict[str, str] = {}
    for s in suggestions:
        first.setdefault(s.split(" (")[0], s)
    return list(first.values())


def _suggest(model) -> list[str]:
    lobes = [t.lobe for t in model.terms if t.lobe.specular]
    diffuse = any(not t.lobe.specular for t in model.terms)
    out = []
    if len(lobes) <= 1:
        out.append("lambert+ggx*fresnel+ggx*fresnel (a second specular lobe)")
    other = _other_distribution(model)
    if other is not None:
        out.append(other + " (the other distribution)")
    elif lobes:
        out.append("lambert+ggx*fresnel (a microfacet lobe)")
    if not diffuse:
        out.append("lambert+" + model.spec + " (a diffuse term)")
    return list(dict.fromkeys(out))


def measure(v, rho_m, feats=None, floor=None) -> dict:
    """The verdict's numbers from the data and the fit (every pass over the samples, in NumPy, no
    decision): the fraction of clearly measured samples off by more than 2x, the share of the
    residual variance that follows (theta_h, theta_d) and its worst cell, and the data/fit ratio
    in three regions.  ``feats``: the fit's padded direction features of ``v``'s valid samples, if at
    hand.  Samples are compared where the datum stands clear of the noise floor
    (``rho_d > 3 floor``).  ``floor``: (C,) or like the values, an estimated noise model's
    additive part ``a``; without it, ``v``'s sigma (a file's own) or, where ``v`` has none, the
    additive part of a noise estimated here.  Never the proportional part: it scales with the
    fit's value, so ``rho_d > 3 b rho_m`` kept only samples at least ``3 b`` times the fit, and
    with ``b >= 2/3`` every sample compared was one the fit missed by 2x, by construction.
    Separate from :func:`assess` so that a fit can run it beside its other last passes."""
    from . import noise as noise_model

    d = np.asarray(v.values, float)
    m = np.asarray(rho_m, float)
    est = noise_model.estimate_at(d, m, "auto") if v.sigma is None else None
    sigma = v.sigma if est is None else est.sigma(m)
    sigma = np.maximum(np.asarray(sigma, float), 1e-300)
    z = (d - m) / sigma
    if floor is None:
        floor = sigma if est is None else est.a
    clear = d > 3 * np.broadcast_to(np.asarray(floor, float), d.shape)
    tiny = 1e-300
    ratio = np.maximum(d, tiny) / np.maximum(m, tiny)  # data / fit
    n_clear = int(clear.sum())
    off = (ratio > OFF_BY) | (ratio < 1.0 / OFF_BY)  # |log ratio| > log 2
    out: dict = {"n_clear": n_clear, "off_by": float(np.count_nonzero(off & clear) / n_clear) if n_clear else 0.0}
    # the error a user can read: |log(data / fit)| where the datum clears the noise floor (a
    # relative RMS over every sample is ruled by the darkest bins, which are noise: 1.29e+03)
    log_ratio = np.log(ratio)  # once: the typical error, the structure's size, the regions, the azimuth read it
    picked = log_ratio[clear]
    logs = np.abs(picked[_strided(picked.size)])  # quantiles to about 0.3%
    out["log_error"] = (float(np.median(logs)), float(np.quantile(logs, 0.9))) if logs.size else (np.nan, np.nan)

    th, td, ti, to = _angles(v, feats)
    ih = np.clip((np.sqrt(th / (np.pi / 2)) * 8).astype(int), 0, 7)
    jd = np.clip((td / (np.pi / 2) * 8).astype(int), 0, 7)
    cell = ih * 8 + jd
    s2 = float(np.einsum("ij,ij->", z, z)) / z.size  # no z * z temporary (26 MB for one number)
    num, cells, worst = 0.0, 0, None
    counts = np.bincount(cell, minlength=64)
    use = counts >= 10
    for c in range(d.shape[1]):
        sums = np.bincount(cell, weights=z[:, c], minlength=64)
        mean = np.where(use, sums / np.maximum(counts, 1), 0.0)
        contrib = counts * mean ** 2
        num += float(contrib[use].sum())
        cells += int(use.sum())
        k = int(np.argmax(np.where(use, contrib, -1)))
        if worst is None or contrib[k] > worst[0]:
            worst = (float(contrib[k]), k, float(mean[k]), v.channels[c])
    out["structure"] = max(0.0, (num - cells * s2) / max(z.size * s2, 1e-300)) if cells else 0.0
    out["worst"] = worst
    # the structure's practical size: the largest cell mean of log(data / fit) over the samples
    # clear of the noise (a share of the variance says nothing of its size where the noise is tiny)
    size = 0.0
    for c in range(d.shape[1]):
        keep = clear[:, c]
        n = np.bincount(cell[keep], minlength=64)
        total = np.bincount(cell[keep], weights=log_ratio[keep, c], minlength=64)
        if (n >= 10).any():
            size = max(size, float(np.max(np.abs(total[n >= 10] / n[n >= 10]))))
    out["structure_size"] = size

    top = m >= by_column(lambda x: np.quantile(x, 0.99), m)[None, :]
    regions = {"retro-reflection": ((td < np.radians(10)) & (th > np.radians(20)))[:, None] & clear,
               "grazing": ((td > np.radians(70)) | (np.maximum(ti, to) > np.radians(75)))[:, None] & clear,
               "specular peak": top & clear}
    out["regions"] = {name: float(np.exp(np.median(log_ratio[sel]))) for name, sel in regions.items()
                      if sel.sum() >= 5}
    # the amplitude's standard error on LOG_SAMPLES rows is at most 0.3% of the log ratio's spread,
    # and a full table's 1.1 M rows cost five times as much
    every = _strided(d.shape[0])
    out["azimuth"] = _azimuth_harmonic(v.wi[every], v.wo[every], log_ratio[every], clear[every])
    return out


def _azimuth_harmonic(wi, wo, log_ratio, clear) -> tuple[float, float, float] | None:
    """How much of log(data / fit) follows the half vector's azimuth as an anisotropic lobe does
    (``a cos 2 phi_h + b sin 2 phi_h`` beside a constant, least squares over the samples clear of
    the noise): ``(amplitude, share of the variance, axis in degrees)``; None where the layout has
    no spread of phi_h to tell (a MERL table's bins all sit at phi_h = 0; an in-plane scan at 0 or
    180 deg).  The rows are samples' directions, their log(data / fit) and whether each channel
    clears the noise.  ``cos 2 phi_h`` and ``sin 2 phi_h`` come from the half vector's components
    (no angle), and the spread is checked before any logarithm is read: a full table has none."""
    h = wi + wo
    hx, hy = h[:, 0], h[:, 1]
    r2 = hx * hx + hy * hy
    sel = clear.all(axis=1) & (r2 > 1e-12 * (r2 + h[:, 2] * h[:, 2]))  # off the normal: phi_h defined
    n = int(sel.sum())
    if n < 50:
        return None
    hx, hy, r2 = hx[sel], hy[sel], r2[sel]
    x = np.column_stack([np.ones(n), (hx * hx - hy * hy) / r2, 2.0 * hx * hy / r2])  # 1, cos 2 phi, sin 2 phi
    xtx = x.T @ x / n
    if np.linalg.eigvalsh(xtx)[0] < 0.05:  # the azimuths do not spread: cos 2 phi is nearly constant
        return None
    y = log_ratio[sel].mean(axis=1)
    coef = np.linalg.solve(xtx, x.T @ y / n)
    var = float(np.var(y))
    share = float(np.var(x[:, 1:] @ coef[1:]) / var) if var > 0 else 0.0
    return float(np.hypot(coef[1], coef[2])), share, float(np.degrees(0.5 * np.arctan2(coef[2], coef[1])))


LOG_SAMPLES = 200_000  # samples the typical error and the azimuth harmonic are computed from


def _strided(n: int) -> slice:
    """Every k-th of ``n`` rows, ``k = n // LOG_SAMPLES``: evenly spread, at least
    :data:`LOG_SAMPLES` of them (all of a smaller set)."""
    return slice(None, None, max(1, n // LOG_SAMPLES))
MIN_DOF = 10  # residuals beyond the parameters below which no check here means anything
NO_INFORMATION = 10.0  # median sigma over the channel's peak: the data say nothing


TYPICAL_MEANING = "median |data/fit - 1| where the data clear the noise"


def typical_error(checks: dict) -> tuple[float, float] | None:
    """``(median, 90th percentile)`` of ``|data/fit - 1|`` as fractions, from a verdict's checks
    (its ``|log(data / fit)|`` where the data clear the noise floor); None without them."""
    med, p90 = checks.get("log_error_median"), checks.get("log_error_p90")
    if med is None or p90 is None or not (np.isfinite(med) and np.isfinite(p90)):
        return None
    return float(np.expm1(med)), float(np.expm1(p90))


def assess(v, rho_m, model, noise_form, noise_est, stats, metrics, converged, at_bound, undetermined,
           measured: dict | None = None, profiled: bool = False) -> dict:
    """The verdict on one fit (see the module docstring); JSON-ready.  ``measured``: what
    :func:`measure` returns for ``v`` and ``rho_m`` (computed here when not given); ``profiled``:
    the undetermined parameters' error bars are the profile likelihood's."""
    mz = measure(v, rho_m) if measured is None else measured
    checks: dict = {}
    notes: list[str] = []
    reasons, extra_advice = _misfit(mz, model, noise_form, noise_est, stats, checks, notes)
    misfit = bool(reasons)  # the reasons so far are about the model; those below about the solve
    reasons += _solve_doubts(v, noise_form, stats, converged, at_bound, checks)
    # which parameters the data fix is a property of the layout, not of the model or the solve:
    # each such parameter is printed "not determined", with no error bar, and the verdict says so
    # beside its grade
    if undetermined:
        notes.append("some parameters are not determined by these data, only a combination of them is: their "
                     "values are one point on a ridge, " + ("and their error bars are the profile likelihood's, "
                                                            "which follows it" if profiled else "with no error bar"))
    levels = {lvl for lvl, _ in reasons}
    grade = "inadequate" if "inadequate" in levels else "questionable" if levels else "good"
    aniso = _anisotropy(mz, model, checks)
    if aniso is not None:
        reasons.append(aniso[0])
        extra_advice = aniso[1] + extra_advice
        misfit = True
    suggestions = _one_per_model(extra_advice + (_suggest(model) if misfit else []))
    texts = [t for _, t in sorted(reasons, key=lambda r: r[0] != "inadequate")]
    readable = typical_error(checks)
    typical = (f" (typical error {100 * readable[0]:.1f}%, 90th percentile {100 * readable[1]:.1f}%, where "
               "the data clear the noise)") if readable is not None else ""
    if grade == "good":
        summary = "the fit matches the data to within the estimated noise" + typical
    else:
        summary = (f"fit is {grade.upper() if grade == 'inadequate' else grade}: " + "; ".join(texts)
                   + (f"; try: {'; '.join(suggestions)}" if suggestions else ""))
    summary += "".join(f"; {n}" for n in notes)
    return {"grade": grade, "adequate": grade != "inadequate", "reasons": texts, "suggestions": suggestions,
            "summary": summary, "checks": checks, "notes": notes,
            "typical_error": None if readable is None else {
                "median": readable[0], "p90": readable[1],
                "of": "|data/fit - 1| over the samples whose datum clears 3x the noise floor; the metrics' "
                      "relative RMS weighs every sample, so the darkest, which are noise, rule it"}}


AZIMUTH_AMPLITUDE = 0.08  # log(data / fit) swinging by +-8% with 2 phi_h, and ...
AZIMUTH_SHARE = 0.2  # ... a fifth of its variance: the fit is isotropic, the material is not


def _anisotropy(mz: dict, model, checks: dict):
    """A reason and advice where an isotropic model's residuals follow the half vector's azimuth."""
    harmonic = mz.get("azimuth")
    if harmonic is None or model.anisotropic:
        return None
    amplitude, share, axis = harmonic
    checks["azimuth_amplitude"], checks["azimuth_share"] = amplitude, share
    if amplitude < AZIMUTH_AMPLITUDE or share < AZIMUTH_SHARE:
        return None
    text = (f"the residuals follow the half vector's azimuth: log(data / fit) swings by +-{100 * amplitude:.0f}% "
            f"with 2 phi_h ({100 * share:.0f}% of its variance; the data are highest along {axis:.0f} deg): "
            "the material is anisotropic")
    spec = model.spec
    for t in model.terms:
        if t.lobe.anisotropic_sibling:
            spec = spec.replace(t.lobe.name, t.lobe.anisotropic_sibling, 1)
    advice = [f"{spec} (an anisotropic lobe)"] if spec != model.spec else \
        ["lambert+ggx-aniso*fresnel (an anisotropic lobe)"]
    return ("inadequate" if amplitude > 2 * AZIMUTH_AMPLITUDE else "questionable", text), advice


REGION_ADVICE = {"retro-reflection": "no lobe in fitter models retro-reflection (light sent back towards the "
                                     "source): the fit describes the forward-scattering part only",
                 "specular peak": "a sharper lobe, or a second one (+ggx*fresnel)"}


def _region_advice(name: str, model) -> str:
    """What to change where a region's data depart from the fit, for this model: at grazing
    angles a Fresnel term where a specular lobe has none, else the other distribution (its
    shadowing differs most there) or a microfacet lobe.  Each is a noun phrase: the verdict
    lists them after "try:"."""
    if name != "grazing":
        return REGION_ADVICE[name]
    if any(t.lobe.specular and t.fresnel is None for t in model.terms):
        return "a Fresnel term on the specular lobe (*fresnel)"
    other = _other_distribution(model)
    if other is not None:
        return other + " (the other distribution: its shadowing differs at grazing angles)"
    return "lambert+ggx*fresnel (a microfacet lobe, with its shadowing at grazing angles)"


def _misfit(mz: dict, model, noise_form, noise_est, stats, checks: dict, notes: list) -> tuple[list, list]:
    """What says the model misses the data: ``([(level, text)], advice)``; fills ``checks`` and
    adds a note where structure is too small to matter."""
    reasons: list[tuple[str, str]] = []
    n_clear, frac = mz["n_clear"], mz["off_by"]
    checks["off_by_2x_fraction"] = frac
    checks["samples_compared"] = n_clear
    if n_clear and frac > 0.10:
        reasons.append(("inadequate", f"{100 * frac:.0f}% of the samples are off by more than {OFF_BY:g}x"))
    elif n_clear and frac > 0.03:
        reasons.append(("questionable", f"{100 * frac:.1f}% of the samples are off by more than {OFF_BY:g}x"))
    med, p90 = mz.get("log_error", (np.nan, np.nan))
    checks["log_error_median"], checks["log_error_p90"] = med, p90
    if np.isfinite(med) and med > np.log(OFF_BY) / 2:
        reasons.append(("inadequate", f"the fit is off by {100 * np.expm1(med):.0f}% for the median sample clear "
                                      f"of the noise ({100 * np.expm1(p90):.0f}% at the 90th percentile)"))
    structure, worst = mz["structure"], mz["worst"]
    checks["structure_fraction"] = structure
    size = mz.get("structure_size", np.inf)
    checks["structure_size"] = size
    if worst is not None and structure > STRUCTURE_QUESTIONABLE and size < STRUCTURE_NEGLIGIBLE:
        notes.append(f"the residuals follow (theta_h, theta_d) ({100 * structure:.0f}% of their variance), but "
                     f"by at most {100 * size:.2g}% in any region: below what a rendering shows")
    elif worst is not None and structure > STRUCTURE_QUESTIONABLE:
        _, k, mean_k, ch = worst
        th_c = ((k // 8 + 0.5) / 8) ** 2 * 90
        td_c = (k % 8 + 0.5) / 8 * 90
        text = (f"systematic residuals: {100 * structure:.0f}% of the residual variance follows (theta_h, "
                f"theta_d), most near theta_h {th_c:.0f}, theta_d {td_c:.0f} deg, where the fit is "
                f"{'too low' if mean_k > 0 else 'too high'} in {ch} (a lobe the model lacks)")
        reasons.append(("inadequate" if structure > STRUCTURE_INADEQUATE else "questionable", text))
    if noise_est is not None:
        b = float(np.max(noise_est.b))
        checks["proportional_noise"] = b
        if b > NOISE_B_LIMIT:
            reasons.append(("inadequate" if b > 2 * NOISE_B_LIMIT else "questionable",
                            f"the residuals need a noise of {100 * b:.0f}% of the value to be explained (a "
                            "measurement is rarely above 5-10%): the model misses structure"))
    if noise_form == "sigma":
        redchi = float(stats.get("redchi", np.nan))
        nfree = max(int(stats.get("nfree", 1)), 1)
        checks["redchi"] = redchi
        zscore = (redchi - 1.0) * np.sqrt(nfree / 2.0)
        if np.isfinite(redchi) and redchi > 1.5 and zscore > 5:
            reasons.append(("inadequate" if redchi > 4 else "questionable",
                            f"the residuals are {np.sqrt(redchi):.2g}x the file's sigma (reduced chi-square "
                            f"{redchi:.3g})"))
    advice = []
    for name, ratio in mz["regions"].items():
        checks[f"{name.replace(' ', '_').replace('-', '_')}_ratio"] = ratio
        if not 1 / REGION_RATIO <= ratio <= REGION_RATIO:
            level = "inadequate" if not 1 / 3 <= ratio <= 3 else "questionable"
            reasons.append((level, f"{name}: the data are {ratio:.2g}x the fit there"))
            advice.append(_region_advice(name, model))
    return reasons, advice


def _solve_doubts(v, noise_form, stats, converged, at_bound, checks: dict) -> list[tuple[str, str]]:
    """What says the solve or the data cannot be judged: too few degrees of freedom, a sigma that
    swamps the data, no convergence, a trapped bound."""
    reasons = []
    nfree = stats.get("nfree")
    if nfree is None or not np.isfinite(float(nfree)) or int(nfree) <= 0:
        reasons.append(("questionable", "no degrees of freedom are left: the fit interpolates the data, so "
                                        "nothing here can judge it"))
    elif int(nfree) < MIN_DOF:
        reasons.append(("questionable", f"only {int(nfree)} residuals more than parameters: too few to judge "
                                        "the fit or its error bars"))
    if noise_form == "sigma" and v.sigma is not None and v.n_samples:
        top = np.max(np.abs(v.values), axis=0)
        ratio = float(np.median(v.sigma / np.where(top > 0, top, 1.0)))
        checks["sigma_to_peak"] = ratio
        if ratio > NO_INFORMATION:
            reasons.append(("questionable", f"the file's sigma is {ratio:.3g}x the largest value: the data carry "
                                            "almost no information, so any parameters fit them"))
    if not converged:
        reasons.append(("questionable", "the solver did not converge"))
    if at_bound:
        reasons.append(("questionable", "parameters ended at a bound the cost falls away from (a trap)"))
    return reasons


