"""fitter's own Levenberg-Marquardt: normal equations from fused forward-mode Jacobians.

Each iteration makes one pass over the data that returns the cost, ``J^T J`` and ``J^T r``
(:meth:`Problem.normal_equations`), then solves the small damped system
``(J^T J + lambda D) delta = -J^T r`` with Marquardt's scaling ``D = diag(J^T J)``.  The damping
follows Nielsen (1999): on an accepted step ``lambda *= max(1/3, 1 - (2 rho - 1)^3)``; on a
rejected one ``lambda *= nu, nu *= 2``.  Stopping rules, as in MINPACK: relative reduction of the
cost below ``ftol`` on an accepted step, or the Gauss-Newton decrement ``g^T A^-1 g / 2`` at the
accepted point below ``ftol`` of its cost (the next step could gain no more; both measured above a
``floor``, 0 but in a profile's held solves), or actual and
predicted reductions both below ``ftol`` (a step at the cost's rounding floor), step below
``xtol (|u| + xtol)`` (``u`` over the elements inside the bounds), scaled gradient below
``gtol``, or ``max_iter`` passes.  A step that carries an element into the unbounded map's flat
tail (:data:`~fitter.fit.transforms.U_SNAP`) pins it on its bound, where it stays unless a
restart releases it (:func:`fitter.fit.engine.solve_releasing_bounds`).  When no step lowers the
cost and the damping has grown past 1e16 without any of those tests passing, the solve has
*stalled*: it says so rather than claiming convergence.  The loop is a ``lax.while_loop``: it compiles once and can be ``vmap``-ed over many
measurements.  Outcomes are :class:`RESULTS` integers, read with ``RESULTS[outcome]`` for the
message (optimistix's ``RESULTS`` reads the same way).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .transforms import U_EDGE, U_PIN, U_SNAP

STALL_DAMPING = 1e16
EXACT_REDUCTION = 1e-20  # a cost reduced 1e20-fold is zero to the precision of float64 residuals
EXACT_COST = 1e-28  # or a cost at float64's rounding floor (exact data from the start)


class _Outcomes(type):
    """``RESULTS[outcome]`` is an outcome's message; ``RESULTS.where`` selects outcomes in JAX."""

    messages: tuple[str, ...]

    def __getitem__(cls, item) -> str:
        return cls.messages[int(np.asarray(item))]

    def where(cls, pred, a, b):
        return jnp.where(pred, a, b).astype(jnp.int32)  # one dtype for the loop's carry


class RESULTS(metaclass=_Outcomes):
    """How a Levenberg-Marquardt solve ended: an integer (a JAX array inside a solve, under
    ``jit`` and ``vmap``), named here and read with ``RESULTS[outcome]`` for the message.  Plain
    integers, not an ``equinox.Enumeration`` (optimistix's form): equinox was fitter's only use of
    it, and importing it would slow every fitting process."""

    running, ftol, xtol, gtol, exact, max_iter, stalled, nonfinite = range(8)
    messages = (
        "running",
        "converged: relative cost reduction below ftol",
        "converged: step below xtol",
        "converged: gradient below gtol",
        "converged: cost is zero to machine precision (exact data)",
        "stopped: max_iter reached before convergence",
        "stalled: no step lowers the cost any more (damping above 1e16) although no convergence "
        "test passed; the point is a minimum only to the precision of the cost",
        "stopped: the cost is not finite at the start",
    )


CONVERGED = frozenset((RESULTS.ftol, RESULTS.xtol, RESULTS.gtol, RESULTS.exact))


def converged(result) -> bool:
    """Whether a (concrete, scalar) outcome passed one of the convergence tests."""
    return int(np.asarray(result)) in CONVERGED


def outcome_at(results, i: int):
    """The ``i``-th outcome of a vmapped solve (read on the host: no device program for an index)."""
    return np.asarray(results)[i]


class LMState(NamedTuple):
    u: jnp.ndarray
    cost: jnp.ndarray
    A: jnp.ndarray
    g: jnp.ndarray
    lam: jnp.ndarray
    nu: jnp.ndarray
    it: jnp.ndarray
    result: jnp.ndarray  # a RESULTS integer
    cost0: jnp.ndarray  # the cost at the start (the exact-data test's reference)
    started: jnp.ndarray  # whether the start's pass is done
    pin: jnp.ndarray  # whether a step may put elements on their bounds (not after such a step failed)
    extra: object = ()  # what the pass returns beside (cost, A, g), at the accepted point (see ``extra0``)


def spd_solve(M, b):
    """``M^-1 b`` for a symmetric positive definite ``M`` (P x P, P the parameter count) by a
    Cholesky factorisation written in JAX: LAPACK's (``jax.scipy.linalg.solve(assume_a="pos")``)
    is a custom call whose kernels a process must load first (by importing SciPy), which an
    executable loaded from :mod:`fitter.runtime.programs` would pay for a 13 x 13 solve.  Where ``M`` is
    not positive definite the result is NaN, as LAPACK's is."""
    n = M.shape[0]
    idx = jnp.arange(n)

    def column(j, L):  # L's columns before j are done; row j of L is zero from column j on
        lj = L[j]
        ljj = jnp.sqrt(M[j, j] - lj @ lj)
        c = (M[:, j] - L @ lj) / ljj
        return L.at[:, j].set(jnp.where(idx > j, c, jnp.where(idx == j, ljj, 0.0)))

    L = jax.lax.fori_loop(0, n, column, jnp.zeros_like(M))
    # L y = b, then L^T x = y; entries not yet solved are zero, so each dot sums the solved ones
    y = jax.lax.fori_loop(0, n, lambda i, y: y.at[i].set((b[i] - L[i] @ y) / L[i, i]), jnp.zeros_like(b))

    def back(k, x):
        i = n - 1 - k
        return x.at[i].set((y[i] - L[:, i] @ x) / L[i, i])

    return jax.lax.fori_loop(0, n, back, jnp.zeros_like(b))


def _scale(A):
    """Marquardt's scaling ``diag(A)``, floored at 1e-12 of its largest entry (a pinned element's
    column is near zero)."""
    return jnp.maximum(jnp.diag(A), 1e-12 * jnp.maximum(jnp.max(jnp.diag(A)), 1e-300))


def holding(normal_equations, keep):
    """``normal_equations`` of the elements where ``keep`` is 1, the others held where the solve
    starts: their rows and columns of ``J^T J`` become the identity's and their gradient zero, so
    each step leaves them as they are.  A solve with some elements held (a profile likelihood's)
    runs the same program as a free one (``keep`` all ones), so it needs no compile of its own."""

    def masked(u):
        cost, A, g, *more = normal_equations(u)  # anything beyond (cost, A, g) passes through
        return cost, A * jnp.outer(keep, keep) + jnp.diag(1.0 - keep), g * keep, *more

    return masked


def propose(s: LMState):
    """The step from ``s``: ``(delta, u_new, pinned)``, the point the next pass evaluates (``u_new``
    is ``s.u`` itself before the start's pass) and whether the step put an element on its bound.

    A step that carries an element into the map's flat tail (|u| > U_SNAP) puts it on the bound:
    each further step there moves it less, and on exact data a diffuse albedo falling to zero
    otherwise walked to the bound in 10-40 passes over the data, each lowering the cost at its
    rounding floor only.  The pass evaluates the pinned point, so the step is kept only if it
    lowers the cost (judged against the unpinned step's predicted reduction: the quadratic model
    means nothing out on the tail); after a pinned step fails, the next is taken as it is, so an
    optimum in the tail is reached."""
    d = _scale(s.A)
    M = s.A + s.lam * jnp.diag(d)
    delta = jnp.where(s.started, -spd_solve(M, s.g), 0.0)
    u_new = s.u + delta
    crossing = (jnp.abs(s.u) <= U_SNAP) & (jnp.abs(u_new) > U_SNAP) & s.pin
    return delta, jnp.where(crossing, jnp.sign(u_new) * U_PIN, u_new), jnp.any(crossing)


def accept(s: LMState, delta, u_new, pinned, pass_out, max_iter, ftol, xtol, gtol, floor=0.0, give_up=None,
           extra=False) -> LMState:
    """The state after the pass ``pass_out`` (``(cost, J^T J, J^T r)``, and the extra output with
    ``extra``) at the point :func:`propose` made from ``s``: the step kept or refused, the damping
    updated and the stopping tests made; on the first turn the start's pass taken as the state."""
    cost_new, A_new, g_new, *more = pass_out
    extra_new = more[0] if extra else ()
    predicted = -(delta @ s.g) - 0.5 * delta @ (s.A @ delta)
    actual = s.cost - cost_new
    rho = actual / jnp.where(predicted > 0, predicted, 1e-300)
    ok = jnp.isfinite(cost_new) & (actual > 0) & (predicted > 0)
    lam = jnp.where(ok, s.lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), s.lam * s.nu)
    nu = jnp.where(ok, 2.0, s.nu * 2.0)
    u = jnp.where(ok, u_new, s.u)
    cost = jnp.where(ok, cost_new, s.cost)
    A = jnp.where(ok, A_new, s.A)
    g = jnp.where(ok, g_new, s.g)
    kept = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), extra_new, s.extra)
    it = s.it + 1
    if give_up is None:
        out_of_time = it >= max_iter
    else:
        out_of_time = (it >= max_iter) | ((it >= give_up[0]) & (cost > give_up[1]))
    # the step against the elements inside the bounds: a pinned one's 40 would make any step small
    small_step = jnp.linalg.norm(delta) <= xtol * (jnp.linalg.norm(jnp.where(jnp.abs(s.u) <= U_EDGE, s.u, 0.0)) + xtol)
    scale = jnp.sqrt(jnp.maximum(jnp.diag(A), 1e-300))
    small_grad = jnp.max(jnp.abs(g) / scale) <= gtol * jnp.sqrt(jnp.maximum(2 * cost, 1e-300))
    # MINPACK's ftol test as well: the actual and the predicted relative reductions both at most
    # ftol (and the step's ratio sane).  At the float64 floor of the cost a step reduces it by
    # exactly 0 and is rejected; without this the damping rose until rounding let a step
    # through, three to eleven wasted passes over the data, or the solve "stalled" at its optimum
    # and the Gauss-Newton decrement at the accepted point, g^T A^-1 g / 2: the reduction the
    # next step could make at most, to the model's order; below ftol of the cost that step
    # would only confirm convergence, one more pass over the data for nothing
    decrement = 0.5 * g @ spd_solve(A + 1e-9 * jnp.diag(_scale(A)), g)
    before, after = ftol * (s.cost - floor), ftol * (cost - floor)
    f_conv = (ok & (actual <= before)) | (ok & (decrement >= 0) & (decrement <= after)) | (
        (jnp.abs(actual) <= before) & (predicted <= before) & (0.5 * rho <= 1.0))
    result = RESULTS.where((cost <= EXACT_REDUCTION * s.cost0) | (cost <= EXACT_COST), RESULTS.exact,
             RESULTS.where(f_conv, RESULTS.ftol,
             RESULTS.where(ok & small_step, RESULTS.xtol,
             RESULTS.where(small_grad, RESULTS.gtol,
             RESULTS.where(out_of_time, RESULTS.max_iter,
             RESULTS.where(lam > STALL_DAMPING, RESULTS.stalled, RESULTS.running))))))
    stepped = LMState(u, cost, A, g, lam, nu, it, result, s.cost0, s.started, ok | ~pinned, kept)
    # the first turn: the start's pass, taken as the state
    start = RESULTS.where(cost_new <= EXACT_COST, RESULTS.exact,
                          RESULTS.where(~jnp.isfinite(cost_new), RESULTS.nonfinite,
                                        RESULTS.where(max_iter <= 0, RESULTS.max_iter, RESULTS.running)))
    first = LMState(s.u, cost_new, A_new, g_new, s.lam, s.nu, s.it, start, cost_new, jnp.asarray(True), s.pin,
                    extra_new)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(s.started, a, b), stepped, first)


def start_state(u0, lam0, extra0=None, xp=jnp) -> LMState:
    """The state before the start's pass (its first turn makes it: :func:`accept`); ``xp`` NumPy
    for a state made on the host (no device operation, so nothing to compile)."""
    P = u0.shape[0]
    dtype = u0.dtype
    return LMState(u0, xp.asarray(xp.inf, dtype), xp.eye(P, dtype=dtype), xp.zeros(P, dtype),
                   xp.asarray(lam0, dtype), xp.asarray(2.0, dtype), xp.asarray(0, xp.int32),
                   xp.asarray(RESULTS.running, xp.int32), xp.asarray(xp.inf, dtype), xp.asarray(False),
                   xp.asarray(True), () if extra0 is None else extra0)


def levenberg_marquardt(normal_equations, u0, max_iter=100, ftol=1e-10, xtol=1e-10, gtol=1e-10,
                        lam0=1e-1, floor=0.0, extra0=None, give_up=None):
    """Minimise 0.5 |r(u)|^2 given ``normal_equations(u) -> (cost, J^T J, J^T r)``.

    Returns ``(u, cost, J^T J, iterations, outcome)`` at the solution (outcome: :class:`RESULTS`).
    With ``extra0`` (an array shaped as the pass's fourth output: ``normal_equations`` then returns
    ``(cost, J^T J, J^T r, extra)``) the value of ``extra`` at the solution follows as a sixth.
    ``max_iter`` 0 makes the start's pass only: the outputs at ``u0``, the same program's pass.
    ``floor``: the ftol tests measure reductions against the cost above it (0: the cost itself); a
    profile's held solve puts it a little below the optimum's cost
    (:func:`fitter.fit.engine.profile_options`), so that its tolerance scales with the rise.
    ``give_up`` ``(after, above)`` (traced scalars) ends the solve as at its iteration limit once it
    has made ``after`` iterations with its cost still above ``above`` (a race between starts:
    :func:`fitter.fit.solvers.starts_args`).

    The loop's first turn makes the pass at ``u0`` itself, so the compiled program holds one copy
    of the pass, not two (one before the loop, one inside it): the pass is nearly all of its code,
    so the program compiles in less time on a fresh machine and loads from the cache in less.
    Each turn is :func:`propose`, the pass, :func:`accept`: a large problem's solve drives the
    same turns from the host, its pass split over threads (:func:`fitter.fit.solvers.lm_solve`)."""

    def body(s: LMState):
        delta, u_new, pinned = propose(s)
        return accept(s, delta, u_new, pinned, normal_equations(u_new), max_iter, ftol, xtol, gtol, floor, give_up,
                      extra0 is not None)

    s = jax.lax.while_loop(lambda s: s.result == RESULTS.running, body, start_state(u0, lam0, extra0))
    return (s.u, s.cost, s.A, s.it, s.result) + (() if extra0 is None else (s.extra,))
