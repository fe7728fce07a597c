"""Profile-likelihood limits where the curvature's error bar does not describe the likelihood.

A standard error from the curvature at the optimum (``s^2 (J^T J)^-1``) is the width of a
quadratic approximation of the cost.  Where the cost is not quadratic on the scale of that width
(a conductor's eta and k along their long curved valley on a sparse scan, where the truth was
found 7 to 12.5 such errors from the fit with ``-2 delta log L`` under 3.84), the interval it
implies misses the truth far more often than it says.  The profile likelihood does not assume the
quadratic: the limit of element ``j`` at level ``z`` is where the cost, minimised over every other
element with ``j`` held, has risen by ``z^2 s^2 / 2`` (Wilks: the +-1 and +-2 standard-error
intervals' levels, 68.3% and 95.4%), with the noise weights held as the fit ended.

Each element with an error bar is checked in two steps.  First, at one pass over the data per
side, along the line the quadratic predicts for the profile (``u + t cov[:, j] / sd_j``): the cost
at ``t = +-2`` must have risen by ``4 s^2 / 2`` to within :data:`LINE_TOLERANCE`.  Where the
valley curves the line leaves it, so an element that fails is checked on the profile itself:
one solve of fitter's LM per side with ``j`` held at +-2 SE (:func:`fitter.fit.lm.holding`: the
fit's own compiled program), started from the cheaper of the line's point and the optimum with
``j`` alone moved, whose ``z`` must be within :data:`QUADRATIC` of 2 (the line's point moves
an element whose curvature error spans its range at most :data:`MARCH_UNIT` per SE,
:func:`_tamed`).  An element that passes either check keeps its curvature error; one that fails
both is profiled, marched outward from the optimum on each side (:func:`_march`).  Its limits
are found to :data:`LEVEL_TOLERANCE` of their level, and where the profile stays below the level
up to the element's bound, the bound is the limit.  A profile point whose cost is below the fit's means the solve stopped short of the
optimum: that is reported, not hidden.

An element whose conductor channel has a partner at a bound (k at 20 beside the eta profiled) is
always marched, and each step's solve starts with that partner released (:func:`released`): the
curvature holds the partner there, and a solve from the bound cannot leave it, so both would state
the profile conditional on the bound.  Where another basin fits about as well, :func:`reaching`
widens a level to that basin's value.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from .transforms import U_EDGE, to_physical_host

LEVELS = (1.0, 2.0)  # in standard errors: -2 delta log L = 1 and 4 (68.3% and 95.4%)
LINE_TOLERANCE = 0.2  # the line's rise at +-2 SE within 20% of the quadratic's (3.2 to 4.8)
LEVEL_TOLERANCE = 0.02  # a limit's sqrt(2 delta cost / s^2) within 2% of its level
LOWER = 0.02  # a profile point this far below the optimum (in -2 delta log L / s^2) is a lower cost
Z_STEP = 0.4  # the rise of z a march step aims at
MARCH = 24  # march steps per side at most
JUMP = 1.2  # a step's rise of z beyond which its solve is doubted (three times Z_STEP)
HALVINGS = 4  # halvings of a step whose rise is doubted
QUADRATIC = 0.2  # the profile's z at +-2 SE within 20% of 2: the curvature's error bar holds
MARCH_UNIT = 2.0  # a march's unit of u at most (its steps' scale): the curvature's error of an element near
# an end of its logistic range runs to hundreds or thousands of u (k at 0.03 of [0, 20]); the range is 28
RELEASED = 3.0  # where a solve's start puts an element released from its bound (engine._release_bounds)


@dataclasses.dataclass(frozen=True)
class Limits:
    """One element's profile-likelihood limits in physical units: ``lower[i]`` and ``upper[i]``
    at ``LEVELS[i]`` standard errors' level; ``to_bound``: which of them are the element's bound
    (the profile stays below the level up to it)."""

    lower: tuple[float, float]
    upper: tuple[float, float]
    to_bound: tuple[bool, bool, bool, bool]

    @property
    def stderr(self) -> float:
        """The half-width of the 1-SE limits: the symmetric error bar closest to what they say."""
        return 0.5 * (self.upper[0] - self.lower[0])


@dataclasses.dataclass(frozen=True)
class Profiles:
    """What the check and the profiles found: ``limits`` of the profiled elements; ``lower``: the
    lowest cost a profile point reached below the fit's, with its point (None if none did)."""

    limits: dict[int, Limits]
    lower: tuple[float, np.ndarray] | None = None


def _physical(layout, j: int, uj: float) -> float:
    return float(to_physical_host(np.array([uj]), layout.lo[j:j + 1], layout.hi[j:j + 1], layout.log[j:j + 1])[0])


def needs_profile(cost_at: Callable, u, cost: float, cov_u, s2: float, elements) -> list[int]:
    """The elements of ``elements`` whose cost along the quadratic's profile line, at +-2 standard
    errors, has not risen by ``4 s^2 / 2`` to within :data:`LINE_TOLERANCE`; ``cost_at(points)``
    gives the cost at each row of ``points``."""
    elements = [j for j in elements if cov_u[j, j] > 0]
    if not elements:
        return []
    points = []
    for j in elements:
        d = cov_u[:, j] / np.sqrt(cov_u[j, j])
        points += [u + 2.0 * d, u - 2.0 * d]
    rise = 2.0 * (np.asarray(cost_at(np.array(points)), float) - cost) / s2
    ok = np.isfinite(rise) & (np.abs(rise / 4.0 - 1.0) <= LINE_TOLERANCE)
    return [j for i, j in enumerate(elements) if not (ok[2 * i] and ok[2 * i + 1])]


def profile(solve: Callable, layout, u, cost: float, cov_u, s2: float, elements, partners=None,
            stop_lower: bool = False, cost_at: Callable | None = None) -> Profiles:
    """The profile-likelihood limits of ``elements`` (indices into the unbounded ``u``, the
    optimum at ``cost``; ``cov_u``: the curvature's covariance there, in the same coordinates).
    ``solve(requests)`` returns ``(u, cost)`` for each ``(start, keep)`` of ``requests``: the solve
    from ``start`` with the elements where ``keep`` is 0 held.

    Each side is marched outward from the optimum (:func:`_march`), each solve started from the
    path so far, so that the profile follows one valley instead of jumping between basins.  The
    elements' checks, and then every side's march, advance together, one step each per round, so
    that one ``solve`` takes every request of a round (a few compiled calls, not one per solve).

    ``partners[j]``: the elements that share a valley with ``j`` (its conductor Fresnel channel's
    ks, eta and k).  Where one of them sits at a bound, the curvature, which holds it there, cannot
    confirm ``j``'s error bar, so ``j`` is marched, and each step's solve starts with that
    partner released (:func:`released`): the logistic map is flat at its ends, so a solve cannot
    pull it back by itself, and the profile would stay conditional on the bound (on a sparse
    in-plane scan, eta[G] held at the truth's 0.88 with k[G] left at its bound 20 rose by 22 in
    -2 log L; released, by 2.6).  Where the profile keeps the partner at its bound, the solve
    takes it back there.

    With ``stop_lower`` the profile ends at the first round that reaches a cost below the fit's,
    with no limits: its caller goes on solving from that point and profiles again there, so the
    rest of these marches would be thrown away.  ``cost_at(points)``, where given, is the cost at
    each row of ``points``: it picks each check's start (:func:`_check_start`)."""
    u = np.asarray(u, float)
    partners = partners or {}
    pinned = {j: beside_a_bound(u, j, partners) for j in elements}
    limits: dict[int, Limits] = {}
    lowest: list = [None]
    sds = {j: float(np.sqrt(cov_u[j, j])) for j in elements}
    column = _tamed(cov_u)
    solved = _held(solve, u, cost, s2, elements, lowest)

    # the profile at +-2 SE, each solved from the cheaper of the quadratic's point and the optimum
    # with only j moved (:func:`_check_start`): where both are within QUADRATIC of the
    # quadratic's z = 2, its error bar holds and the element is not marched
    got = solved([(_check_start(cost_at, u, column(j) / sds[j], j, 2.0 * side), j)
                  for j in elements for side in (-1.0, 1.0)])
    marches, units = {}, {}
    for i, j in enumerate(elements):
        if not pinned[j] and all(abs(z / 2.0 - 1.0) <= QUADRATIC for _, z in got[2 * i:2 * i + 2]):
            continue
        units[j] = unit = min(sds[j], MARCH_UNIT)
        firsts = [(2.0 * sds[j] / unit, z, u_t) for u_t, z in got[2 * i:2 * i + 2]]
        for side, first in zip((-1.0, 1.0), firsts, strict=True):
            edge = max(float((side * U_EDGE - u[j]) * side / unit), 0.0)
            marches[j, side] = _march(u, j, side * unit, column(j) / sds[j] * (unit / sds[j]) * side, edge,
                                      first if first[1] <= 2.0 + JUMP and not pinned[j] else None,
                                      partners.get(j, ()))
    ends = _lockstep(marches, solved, (lambda: lowest[0] is not None) if stop_lower else None)
    if stop_lower and lowest[0] is not None:
        return Profiles({}, lowest[0])
    for j in dict.fromkeys(j for j, _ in marches):
        at = [(float(u[j] + side * tau * units[j]), at_edge) for side in (-1.0, 1.0) for tau, at_edge in ends[j, side]]
        bounds = (float(layout.lo[j]),) * 2 + (float(layout.hi[j]),) * 2  # (lower 1, 2 SE, upper 1, 2 SE)
        lo1, lo2, hi1, hi2 = (b if e else _physical(layout, j, x) for (x, e), b in zip(at, bounds, strict=True))
        limits[j] = Limits((lo1, lo2), (hi1, hi2), (at[0][1], at[1][1], at[2][1], at[3][1]))
    return Profiles(limits, lowest[0])


def _tamed(cov_u) -> Callable:
    """``column(j)``: the covariance's column of ``j`` with each other element's part scaled as if
    its error were at most :data:`MARCH_UNIT` (``cov_ij min(sd_i, MARCH_UNIT) / sd_i``): the
    direction in which the quadratic moves the others as ``j`` moves.  An element whose curvature
    error is many times its range is flat there (k at 0.03 of [0, 20]), and the quadratic's
    move of it, to its bound and beyond, starts a solve far from the profile."""
    sd = np.sqrt(np.clip(np.diag(cov_u), 0.0, None))
    scale = np.where(sd > MARCH_UNIT, MARCH_UNIT / np.where(sd > 0, sd, 1.0), 1.0)

    def column(j: int) -> np.ndarray:
        c = cov_u[:, j] * scale
        c[j] = cov_u[j, j]
        return c

    return column


def _check_start(cost_at: Callable | None, u, d, j: int, t: float) -> np.ndarray:
    """The start of the check's solve at ``t`` standard errors: the quadratic's point ``u + t d``
    (``d``: the covariance's column of ``j`` over its standard error), or, where ``cost_at`` says
    it costs more, the optimum with element ``j`` alone moved there.  Where the valley curves the
    quadratic's point lies off it (on a noisy in-plane scan, up to hundreds in ``z`` above the
    profile), and a solve that its iterations do not bring down calls a quadratic element curved
    and has it marched.  The march's own steps keep their starts: one that releases a partner
    from a bound costs more and ends lower, and two passes per step cost about what the cheaper
    start saves there."""
    line = u + t * d
    if cost_at is None:
        return line
    moved = u.copy()
    moved[j] = line[j]
    c_line, c_moved = cost_at(np.array([line, moved]))
    return moved if c_moved < c_line else line


def inward(solve: Callable, u, cost: float, s2: float, elements, level: float, partners=None) -> dict[int, float]:
    """``{j: t}``: for each of ``elements`` (at a bound in ``u``, the optimum at ``cost``), how far
    inward from its bound (``t`` of its range, as :func:`fitter.fit.engine.bound_checks` measures
    it) the profile likelihood, the other elements free, first reaches ``z = level``; 1 where it
    stays below up to the other end.  Each element's path doubles ``t`` from 1e-3, every solve
    started from the path's last point with element ``j`` moved there and its ``partners`` at a
    bound released (a profile that follows one valley, as :func:`_march`'s), then halves the
    bracket of the crossing :data:`HALVINGS` times (in ``log t``) and interpolates.  ``solve`` as
    for :func:`profile`; the elements' paths advance together (:func:`_lockstep`)."""
    u = np.asarray(u, float)
    partners = partners or {}
    ends = _lockstep({(j, 0): _inward_path(u, j, level, partners.get(j, ())) for j in elements},
                     _held(solve, u, cost, s2, elements))
    return {j: t for (j, _), t in ends.items()}


def _held(solve: Callable, u, cost: float, s2: float, elements, lowest=None) -> Callable:
    """``solved([(start, j)]) -> [(u, z)]``: ``solve``'s held solves of each element ``j`` of
    ``elements``, ``z`` the square root of ``2 delta cost / s^2`` above the optimum's ``cost``
    (0 below it); ``lowest[0]``, where given, keeps the lowest cost more than :data:`LOWER` below
    the optimum, with its point."""
    keeps = {}
    for j in elements:
        keeps[j] = np.ones_like(u)
        keeps[j][j] = 0.0

    def solved(requests):
        out = []
        for u_t, c_t in solve([(start, keeps[j]) for start, j in requests]):
            rise = 2.0 * (float(c_t) - cost) / s2
            if lowest is not None and rise < -LOWER and (lowest[0] is None or c_t < lowest[0][0]):
                lowest[0] = (float(c_t), np.asarray(u_t, float))
            out.append((np.asarray(u_t, float), float(np.sqrt(max(rise, 0.0))) if np.isfinite(rise) else np.inf))
        return out

    return solved


def at_fraction(u, j: int, t: float) -> float:
    """Element ``j``'s unbounded coordinate ``t`` of its range inward from the bound it sits at."""
    t = min(t, 1.0 - 1e-12)  # to_unbounded stops 1e-9 short of an end
    return float(np.sign(u[j]) * (np.log1p(-t) - np.log(t)))


def _inward_path(u, j: int, level: float, partners):
    """The generator of :func:`inward`'s solves for element ``j`` (answered by ``(u, z)``); it
    returns ``t``."""
    def start_at(u_from, t):
        start = released(u_from.copy(), j, partners)
        start[j] = at_fraction(u, j, t)
        return start

    (t0, z0, u0), t = (0.0, 0.0, u), 1e-3
    while True:
        u_t, z = yield start_at(u0, t)
        if z >= level:
            break
        if t >= 1.0:
            return 1.0
        (t0, z0, u0), t = (t, z, u_t), min(2.0 * t, 1.0)
    for _ in range(HALVINGS):
        mid = float(np.sqrt(t0 * t)) if t0 > 0 else 0.5 * t
        u_m, z_m = yield start_at(u0, mid)
        if z_m >= level:
            t, z = mid, z_m
        else:
            (t0, z0, u0) = (mid, z_m, u_m)
    return t0 + (level - z0) * (t - t0) / (z - z0) if np.isfinite(z) and z > z0 else t


def reaching(limits: dict, elements, x, x_other, rise: float, stderr, lo, hi) -> dict:
    """``limits`` with each of ``elements`` (indices into the physical values ``x``) reaching
    another basin's value ``x_other`` at each level that basin's ``-2 delta log L`` (``rise``,
    in units of ``s^2``) is within: the profile at that value is lower still, so the
    likelihood-ratio set is two intervals, and their hull states it.  An element without limits
    (its curvature's error ``stderr`` confirmed) starts from ``x +- k stderr`` within ``lo``,
    ``hi``."""
    one, two = (rise <= level ** 2 for level in LEVELS)
    if not two:
        return limits
    out = dict(limits)
    for j in elements:
        a, b, e, bottom, top = (float(y[j]) for y in (x, x_other, stderr, lo, hi))
        lim = out.get(j) or Limits((max(a - e, bottom), max(a - 2 * e, bottom)), (min(a + e, top), min(a + 2 * e, top)),
                                   (False, False, False, False))
        (lo1, lo2), (hi1, hi2) = lim.lower, lim.upper
        out[j] = Limits((min(lo1, b) if one else lo1, min(lo2, b)), (max(hi1, b) if one else hi1, max(hi2, b)),
                        lim.to_bound)
    return out


def _lockstep(marches: dict, solved: Callable, stop: Callable | None = None) -> dict:
    """Each generator of ``marches`` run to its end (its return value, by key): every round,
    the start each one asks for is solved with the others' in one ``solved([(start, j)])``
    (``j`` the held element, the key's first part) and sent back as its ``(u, z)``.  Where
    ``stop()`` is true before a round, the ends so far (the others unfinished)."""
    ends, asked = {}, {}
    for key, g in marches.items():
        try:
            asked[key] = next(g)
        except StopIteration as done:
            ends[key] = done.value
    while asked:
        if stop is not None and stop():
            return ends
        keys = list(asked)
        answers = solved([(asked[k], k[0]) for k in keys])
        asked = {}
        for key, answer in zip(keys, answers, strict=True):
            try:
                asked[key] = marches[key].send(answer)
            except StopIteration as done:
                ends[key] = done.value
    return ends


def _march(u, j: int, step_j: float, d, edge: float, first=None, partners=()):
    """A generator of the solves one side's march asks for (each start it yields is answered by
    the ``(u, z)`` of its solve with element ``j`` held there, ``z`` the square root of
    ``2 delta cost / s^2``); it returns ``[(tau, at_edge)]`` for each of :data:`LEVELS`: where the
    profile's ``z`` first reaches the level on this side, ``tau`` in standard errors from the
    optimum (``u[j] + tau * step_j``); ``at_edge`` where it stays below up to ``edge``.

    Steps grow while ``z`` is small (a flat profile runs far) and are aimed at ``z`` rising by
    :data:`Z_STEP`; each start continues the path of its last two points (the quadratic's
    direction ``d`` from the optimum).  A step whose ``z`` jumps by more than :data:`JUMP` (a
    solve that left the valley for a worse basin) is solved again from the last point with only
    ``j`` moved, and halved while it still jumps.  A level's crossing between two points is found
    by interpolation and one more solve there.  ``first``: a point ``(tau, z, u)`` solved already,
    the path's first beyond the optimum; ``partners``: the elements a step's start releases
    from a bound (:func:`_best_of`)."""
    path = [(0.0, 0.0, u)] + ([first] if first is not None and first[0] <= edge else [])  # (tau, z, u)
    top = max(LEVELS)
    while path[-1][1] < top * (1 + LEVEL_TOLERANCE) and path[-1][0] < edge and len(path) <= MARCH:
        tau, z, u_t = path[-1]
        slope = (z - path[-2][1]) / (tau - path[-2][0]) if len(path) > 1 else 1.0
        step = Z_STEP / slope if slope > 0 else 2.0 * max(tau, Z_STEP)
        step = min(max(step, 0.1), max(tau, 1.0), edge - tau)
        for _ in range(HALVINGS):
            u_new, z_new = yield from _best_of(path, d, j, u[j] + (tau + step) * step_j, step, z + JUMP, partners)
            if z_new <= z + JUMP:
                break
            step *= 0.5
        path.append((tau + step, z_new, u_new))
    out = []
    for level in LEVELS:
        above = [i for i, (_, z, _) in enumerate(path) if z >= level]
        if not above:
            out.append((path[-1][0], path[-1][0] >= edge))
            continue
        i = above[0]
        (t0, z0, _), (t1, z1, _) = path[i - 1], path[i]
        if abs(z1 - level) <= LEVEL_TOLERANCE * level or not np.isfinite(z1):
            out.append((t1, False))
            continue
        t = t0 + (level - z0) * (t1 - t0) / (z1 - z0)
        _, z_t = yield from _best_of(path[:i], d, j, u[j] + t * step_j, t - t0, z1, partners)
        out.append((crossing((t0, z0), (t, z_t), (t1, z1), level), False))
    # the 1-SE limit lies within the 2-SE one (a profile is nondecreasing away from its optimum)
    return [(min(out[0][0], out[1][0]), out[0][1] and out[1][1]), out[1]]


def crossing(below, at, above, level: float) -> float:
    """Where z reaches ``level`` between the path's points ``below`` and ``above`` (``(tau, z)``,
    z below and above the level), given the solve ``at`` their interpolation: interpolated between
    it and the neighbour on the level's other side.  A z below the level there puts the limit
    beyond it, even where it is below ``below``'s (the profile dips: a held solve's z is at least
    the profile's, so the profile is below the level there); one above ``above``'s is a solve
    astray, and the interpolation stands."""
    (t0, z0), (t, z_t), (t1, z1) = below, at, above
    if z0 < level < z_t <= z1:
        return t0 + (level - z0) * (t - t0) / (z_t - z0)
    if z_t < level < z1:
        return t + (level - z_t) * (t1 - t) / (z1 - z_t)
    return t


def _best_of(path, d, j: int, held: float, step: float, within: float, partners=()):
    """The solve from the path's continuation, with the ``partners`` at a bound released (``|u| =
    3``, as the fit's own release: a solve whose profile keeps one there takes it back, while one
    left there cannot leave); a generator of the starts, as :func:`_march`, returning ``(u, z)``.
    Where its ``z`` exceeds ``within``, also from the path's last point with only element ``j``
    moved, the lower of the two: where the path has pushed a partner onto its bound (pink felt's
    ks rising while k falls to 0), its release is a start far from the path."""
    u_a, z_a = yield released(_start(path, path[-1][2], d, j, held, step), j, partners)
    if z_a <= within:
        return u_a, z_a
    start = path[-1][2].copy()
    start[j] = held
    u_b, z_b = yield start
    return (u_b, z_b) if z_b < z_a else (u_a, z_a)


def beside_a_bound(u, j: int, partners: dict) -> bool:
    """Whether one of ``partners[j]`` but ``j`` itself sits at a bound in ``u``."""
    return any(i != j and abs(u[i]) > U_EDGE for i in partners.get(j, ()))


def released(start, j: int, partners) -> np.ndarray:
    """``start`` with each of ``partners`` but ``j`` that sits at a bound moved inside to ``|u| =``
    :data:`RELEASED`."""
    for i in partners:
        if i != j and abs(start[i]) > U_EDGE:
            start[i] = np.sign(start[i]) * RELEASED
    return start


def _start(path, u_t, d, j: int, held: float, step: float) -> np.ndarray:
    """A solve's start ``step`` beyond the path's last point ``u_t``: along the path's own direction
    (its last two points) where it has two, else along ``d``; element ``j`` at ``held``."""
    if len(path) >= 2 and path[-1][0] > path[-2][0]:
        (t_a, _, u_a), (t_b, _, u_b) = path[-2], path[-1]
        start = u_t + (u_b - u_a) * (step / (t_b - t_a))
    else:
        start = u_t + step * d
    start = start.copy()
    start[j] = held
    return start
