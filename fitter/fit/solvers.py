"""Solvers behind one interface: ``solve(problem, u0, opts) -> SolverOutput``.

==============  ============================================================================
lm              fitter's Levenberg-Marquardt on fused normal equations (:mod:`.lm`); default
optx-lm         optimistix.LevenbergMarquardt on the residual vector
optx-dogleg     optimistix.Dogleg on the residual vector
optx-bfgs       optimistix.BFGS on the cost 0.5 |r|^2
jaxopt-lm       jaxopt.LevenbergMarquardt (jaxopt is unmaintained upstream: pinned to 0.8.5)
jaxopt-lbfgsb   jaxopt.LBFGSB on the cost, on the physical box scaled to [0, 1]
scipy-trf       scipy.optimize.least_squares(method="trf") with the JAX Jacobian
==============  ============================================================================

All work in the unbounded coordinates of :mod:`.transforms` except ``jaxopt-lbfgsb``, which takes
the same bounds natively (the physical box, each parameter scaled to [0, 1]); ``scipy-trf`` gets
none, since the coordinates are already unbounded.  Tolerances and iteration limits are explicit (``SolverOptions``): the
libraries' defaults stop far too early for BRDF fits.  Each solver reports its own library's
outcome: fitter's :class:`.lm.RESULTS`, optimistix's ``optx.RESULTS[...]``, jaxopt's convergence
test on its own state (``state.error <= tol``), scipy's ``status`` (and its iteration count is the
number of Jacobian evaluations, one per iteration, not of function evaluations).
"""
from __future__ import annotations

import functools
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..runtime import programs
from ..runtime.registry import Registry
from ..runtime.shapes import CHUNK
from ..runtime.timing import add_compile
from ..runtime.x64 import x64
from .lm import RESULTS, accept, converged, holding, levenberg_marquardt, propose, start_state
from .problem import HALVES
from .transforms import sigmoid_host


@dataclass(frozen=True)
class SolverOptions:
    max_iter: int = 200
    ftol: float = 1e-10
    xtol: float = 1e-10
    gtol: float = 1e-10
    lam0: float = 1e-4  # initial LM damping (relative to diag J^T J); the start is a coarse solve
    floor: float = 0.0  # fitter's LM: ftol relative to the cost above this (levenberg_marquardt)


@dataclass(frozen=True)
class SolverOutput:
    u: np.ndarray
    iterations: int
    converged: bool
    message: str
    seconds: float
    compile_seconds: float
    normal: tuple | None = None  # (cost, J^T J) at u, where the solver has them


@dataclass(frozen=True)
class Solver:
    name: str
    description: str
    run: Callable


SOLVERS: Registry[Solver] = Registry("solver")


def _signature(key, fn, args) -> tuple:
    """What an executable of ``compiled_call`` is found by in memory: the site key, the program's
    function and static values (:func:`fitter.runtime.programs.program`), the arguments' tree
    structure and their leaves."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    inner, static = programs.program(fn)
    return ("call", key, inner.__module__, inner.__qualname__, static, tree, *programs.signature(leaves))


def compile_ahead(entries) -> None:
    """Start making the executables of ``entries`` (``[(key, fn, args)]``, ``args`` the arrays or
    ``jax.ShapeDtypeStruct`` of the later call) on a thread (:meth:`fitter.runtime.programs.Memory.compile_ahead`);
    a later :func:`compiled_call` with the same key and shapes waits for its executable instead of
    compiling it."""
    programs.MEMORY.compile_ahead([(_signature(key, fn, args), functools.partial(programs.load_or_compile, key, fn, args))
                                   for key, fn, args in entries])


def compiled_call(key, fn, *args):
    """Run ``fn(*args)`` compiled ahead of time, reporting compile and run time separately.

    Executables are held in memory (:data:`fitter.runtime.programs.MEMORY`) by ``key``, the
    arguments' tree structure (which holds the model, loss and layout as static data) and their
    shapes, so a second fit of the same kind is warm.  A new process loads them from disk
    (:mod:`fitter.runtime.programs`: no tracing, no lowering) where an earlier one stored them; one
    being made on a thread (:func:`compile_ahead`) is waited for."""
    compiled, tc = _executable(key, fn, args)
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, tc, time.perf_counter() - t1


def _executable(key, fn, args):
    """``fn``'s executable for ``args`` (:func:`compiled_call`'s) and the seconds it took to get."""
    t0 = time.perf_counter()
    compiled, made = programs.MEMORY.get(_signature(key, fn, args), lambda: programs.load_or_compile(key, fn, args))
    if made:
        add_compile(time.perf_counter() - t0)
    return compiled, time.perf_counter() - t0


@functools.cache
def _threads() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=HALVES, thread_name_prefix="fitter pass")


def halves_call(key, fn, problem, *args):
    """``fn(problem, *args, half)`` for each half of ``problem``'s rows (:data:`fitter.fit.problem.HALVES`),
    the halves on threads of their own, and their outputs summed: as :func:`compiled_call`
    returns.  A pass's loop over the chunks runs on one core, and XLA runs a program's
    independent loops one after another; the halves' calls of one executable run side by side
    (a full table's pass in 0.05-0.06 s instead of 0.07 s on two cores).  The sum is the same on every
    machine: the halves are fixed, only where they run depends on the cores."""
    compiled, tc = _executable(key, fn, (problem, *args, np.int32(0)))
    t1 = time.perf_counter()
    # a thread has JAX's defaults: 64-bit is the caller's context (fitter.runtime.x64), not the process's
    half = x64(lambda h: jax.block_until_ready(compiled(problem, *args, np.int32(h))))
    outs = list(_threads().map(half, range(HALVES)))
    total = functools.reduce(lambda a, b: jax.tree_util.tree_map(lambda x, y: np.asarray(x) + np.asarray(y), a, b),
                             outs)
    return total, tc, time.perf_counter() - t1


def lm_options(o: SolverOptions):
    return (o.max_iter, o.ftol, o.xtol, o.gtol, o.lam0, o.floor)


# the multi-start program's settings: lm_options' entries, then its own two flags (starts_args)
MEAT_FLAG = len(lm_options(SolverOptions()))
RACE_FLAG = MEAT_FLAG + 1


def run_lm(normal_equations, u, o: SolverOptions):
    """fitter's Levenberg-Marquardt with the options ``o``: the one place its arguments are spelled."""
    return levenberg_marquardt(normal_equations, u, *lm_options(o))


def lm_output(u, cost, A, it, result, seconds, compile_seconds) -> SolverOutput:
    return SolverOutput(np.asarray(u), int(it), converged(result), RESULTS[result], seconds, compile_seconds,
                        (float(cost), np.asarray(A)))


def _solver(prob, keep, settings, meat=None, give_up=None):
    """The LM from one start on ``prob`` with ``keep`` (1 where an element is solved for, 0 where
    it is held at the start) and ``settings`` (:func:`lm_options`, as an array); with ``meat`` (a
    traced flag) each pass also sums the sandwich's meat where it is true, and the solve returns
    it sixth; ``give_up``: :func:`fitter.fit.lm.levenberg_marquardt`'s."""
    max_iter, ftol, xtol, gtol, lam0, floor = (settings[i] for i in range(MEAT_FLAG))
    passes = prob.normal_equations if meat is None else (lambda x: prob.normal_equations_and_meat(x, meat))
    normal_equations = holding(passes, keep)
    return lambda u: levenberg_marquardt(normal_equations, u, max_iter, ftol, xtol, gtol, lam0, floor,
                                         extra0=None if meat is None else jnp.zeros((u.size, u.size)), give_up=give_up)


def _half_pass(prob, u, half):
    return prob.normal_equations(u, half)


def _lm_turn(s, delta, u_new, pinned, cost, A, g, keep, settings):
    """One turn of fitter's LM after its pass (``cost, A, g`` at ``u_new``, the halves summed),
    then the next step: ``(state, delta, u_new, pinned)``.  The elements where ``keep`` is 0 are
    held as :func:`fitter.fit.lm.holding` holds them; the options are arrays, as the multi-start
    program's are (one executable serves every tolerance)."""
    max_iter, ftol, xtol, gtol, _, floor = (settings[i] for i in range(MEAT_FLAG))
    held = holding(lambda _: (cost, A, g), keep)(u_new)
    s = accept(s, delta, u_new, pinned, held, max_iter, ftol, xtol, gtol, floor)
    return (s, *propose(s))


def _turn_args(u0, o: SolverOptions, keep=None) -> tuple:
    """:func:`_lm_turn`'s arguments before the start's pass (that pass's outputs zeros)."""
    u = np.asarray(u0, float)
    P = u.size
    return (start_state(u, o.lam0, xp=np), np.zeros(P), u, np.asarray(False), np.zeros(()), np.zeros((P, P)),
            np.zeros(P), np.ones(P) if keep is None else np.asarray(keep, float), np.asarray(lm_options(o), float))


def _halved_lm(problem, u0, o: SolverOptions, keep=None) -> SolverOutput:
    """fitter's LM on a problem of several chunks: the turns of :func:`fitter.fit.lm.levenberg_marquardt`
    driven from the host, each pass in halves on two threads (:func:`halves_call`); the same
    arithmetic as the compiled loop's but for the order of the pass's sum."""
    s, delta, u, pinned, *_, keep_, settings = _turn_args(u0, o, keep)
    tc = tr = 0.0
    while True:
        (cost, A, g), c1, r1 = halves_call(("pass",), _half_pass, problem, u)
        (s, delta, u, pinned), c2, r2 = compiled_call(("lm turn",), _lm_turn, s, delta, u, pinned, cost, A, g,
                                                      keep_, settings)
        tc, tr = tc + c1 + c2, tr + r1 + r2
        if int(s.result) != RESULTS.running:
            return lm_output(s.u, s.cost, s.A, s.it, s.result, tr, tc)


RACE_FACTOR, RACE_MIN = 3.0, 30  # a racing start's allowance: starts_args
STARTS = 4  # rows of the multi-start program: the coarse solve's starts (``fit(coarse_starts=...)``)


def _lm_starts(prob, us, active, keep, settings):
    # the starts one after another (lax.map): each stops when it converges, where vmapped starts
    # would all run as many passes as the slowest; an inactive row makes no pass at all.  Each
    # row holds its own elements (``keep`` is one row per start): a profile's solves for
    # different held elements share one call.  Its pass sums the sandwich's meat where
    # ``settings[MEAT_FLAG]`` says so (the standard errors' pass: :func:`sandwich_call`), and each
    # row returns it sixth.  With ``settings[RACE_FLAG]`` (a race: :func:`starts_args`) a start
    # gives up once it has made that many times the iterations of the cheapest start before it
    # (at least RACE_MIN) with its cost still above that start's
    def skip(u, _, give_up):
        P = u.size
        return (u, jnp.asarray(jnp.inf, u.dtype), jnp.zeros((P, P), u.dtype), jnp.zeros((), jnp.int32),
                jnp.asarray(RESULTS.nonfinite, jnp.int32), jnp.zeros((P, P), u.dtype))

    def solve(u, k, give_up):
        return _solver(prob, k, settings, settings[MEAT_FLAG] > 0, give_up)(u)

    def row(best, x):
        u, on, k = x
        race = settings[RACE_FLAG] > 0
        give_up = (jnp.where(race, jnp.maximum(RACE_MIN, settings[RACE_FLAG] * best[1]), jnp.iinfo(jnp.int32).max).astype(jnp.int32),
                   jnp.where(race, best[0], jnp.inf))
        out = jax.lax.cond(on, solve, skip, u, k, give_up)
        lower = out[1] < best[0]
        return (jnp.where(lower, out[1], best[0]), jnp.where(lower, out[3], best[1])), out

    best0 = (jnp.asarray(jnp.inf, us.dtype), jnp.zeros((), jnp.int32))
    return jax.lax.scan(row, best0, (us, active, keep))[1]


def starts_program():
    """``(key, fn)`` of fitter's LM from several starts in one call (:func:`starts_args`): the
    coarse solve's, and every single solve of a problem of at most one chunk
    (:func:`lm_solve`), so that a fit of a goniophotometer file or a coarse subsample compiles
    one LM program, not two.  Its options are arrays: one executable serves every tolerance,
    and no solve can run with another's (a tolerance compiled in as a constant would be part of
    the program's key)."""
    return ("starts",), _lm_starts


def starts_args(problem, us, o: SolverOptions, keep=None, active=None, meat=False, race=False) -> tuple:
    """The multi-start program's arguments: every row of ``us`` solved unless ``active`` says
    otherwise, the elements where ``keep`` is 0 held (as :func:`_solver`; one row for every
    start, or one row per start), and the sandwich's meat summed in each pass with ``meat``.
    Fewer than :data:`STARTS` rows are padded with skipped ones (they make no pass, and their
    cost is infinite), so that every call of a problem runs one program.

    ``race``: the rows are starts of one problem, only the cheapest of which is wanted (the coarse
    solve's), so a row gives up once it has made :data:`RACE_FACTOR` times the iterations of the
    cheapest row before it (at least :data:`RACE_MIN`) with its cost still above that row's.
    Such a row cannot be the cheapest at that point; what is lost is a start that would have
    crawled down a valley past the leader, and each start that ran to the iteration limit while
    another had converged cost as much as all the others together (a noise-free table's slowest
    coarse solves: one start 200 iterations, the winner 9).  Never for rows of different problems
    (a profile's held elements): their costs are not comparable."""
    us = np.asarray(us, float)
    keep = np.ones(us.shape) if keep is None else np.broadcast_to(np.asarray(keep, float), us.shape).copy()
    active = np.ones(us.shape[0], bool) if active is None else np.asarray(active, bool)
    extra = STARTS - us.shape[0]
    if extra > 0:
        us, keep = np.concatenate([us, np.zeros((extra, us.shape[1]))]), np.concatenate([keep, np.ones((extra, us.shape[1]))])
        active = np.concatenate([active, np.zeros(extra, bool)])
    return (problem, us, active, keep, np.asarray((*lm_options(o), float(meat), RACE_FACTOR if race else 0.0), float))


def one_chunk(problem) -> bool:
    """Whether ``problem`` is padded to at most one chunk (:data:`fitter.runtime.shapes.CHUNK`):
    its single solves then run in :func:`starts_program`."""
    return problem.td.shape[1] <= CHUNK


def solve_programs(problem, u0, o: SolverOptions) -> list[tuple]:
    """``[(key, fn, args)]``: the programs one LM solve of ``problem`` from ``u0`` runs (for
    :func:`compile_ahead`): on a problem of one chunk the multi-start program, ``u0`` its first
    row and the others skipped; on a larger one the half pass and the turn (:func:`_halved_lm`)."""
    if one_chunk(problem):
        return [(*starts_program(), _rows(problem, [(u0, np.ones(np.size(u0)))], o))]
    return [(("pass",), _half_pass, (problem, np.asarray(u0, float), np.int32(0))),
            (("lm turn",), _lm_turn, _turn_args(u0, o))]


def _rows(problem, requests, o: SolverOptions, meat=False) -> tuple:
    """The multi-start program's arguments for at most :data:`STARTS` ``(start, keep)`` requests,
    one to a row, the rows beyond them skipped."""
    us, keeps = (np.stack(x) for x in zip(*requests, strict=True))
    return starts_args(problem, us, o, keeps, meat=meat)


def lm_solves(problem, requests, o: SolverOptions) -> list[tuple[np.ndarray, float]]:
    """``(u, cost)`` of fitter's LM from each ``(start, keep)`` of ``requests`` (the elements where
    ``keep`` is 0 held at the start): on a problem of one chunk :data:`STARTS` of them to a call
    of the multi-start program, each row with its own held elements; else one solve at a time."""
    if not one_chunk(problem):
        outs = [lm_solve(problem, start, o, keep) for start, keep in requests]
        return [(np.asarray(x.u), x.normal[0] if x.normal is not None else np.inf) for x in outs]
    got = []
    for i in range(0, len(requests), STARTS):
        part = requests[i:i + STARTS]
        (u, cost, *_), _, _ = compiled_call(*starts_program(), *_rows(problem, part, o))
        u, cost = np.asarray(u), np.asarray(cost, float)
        got += [(u[r], float(cost[r])) for r in range(len(part))]
    return got


def lm_solve(problem, u0, o: SolverOptions, keep=None) -> SolverOutput:
    """fitter's LM from ``u0``, the elements where ``keep`` is 0 held there: on a problem of one
    chunk in the multi-start program (``u0`` its first row, the others skipped), on a larger one
    in halves (:func:`_halved_lm`)."""
    if not one_chunk(problem):
        return _halved_lm(problem, u0, o, keep)
    out, tc, tr = compiled_call(*starts_program(), *_rows(problem, [(u0, np.ones(np.size(u0)) if keep is None else keep)], o))
    u, cost, A, it, result, *_ = _first_row(starts_program()[0], out)
    return lm_output(u, cost, A, it, result, tr, tc)


def _first_row(key, out) -> tuple:
    """A call's outputs for its one request: the first row where ``key`` is the multi-start
    program's (:func:`_rows` put the request there), else the outputs as they are."""
    return tuple(np.asarray(x)[0] for x in out) if key == starts_program()[0] else tuple(out)


def _optx_solve(kind: str, o: SolverOptions, prob, u):
    import optimistix as optx

    if kind == "bfgs":
        sol = optx.minimise(lambda y, p: p.cost(y), optx.BFGS(rtol=o.ftol, atol=o.ftol * 1e-3), u, args=prob,
                            max_steps=o.max_iter * 20, throw=False)
    else:
        cls = optx.LevenbergMarquardt if kind == "lm" else optx.Dogleg
        sol = optx.least_squares(lambda y, p: p.residuals(y), cls(rtol=o.xtol, atol=o.xtol * 1e-3), u, args=prob,
                                 max_steps=o.max_iter, throw=False)
    return sol.value, sol.result, sol.stats["num_steps"]


def _optx(kind):
    def run(problem, u0, o: SolverOptions):
        import optimistix as optx

        (u, result, steps), tc, tr = compiled_call(("optx", kind, o), functools.partial(_optx_solve, kind, o),
                                                   problem, np.asarray(u0, float))
        ok = bool(result == optx.RESULTS.successful)
        msg = "converged (optimistix RESULTS.successful)" if ok else \
            f"stopped: {optx.RESULTS[result].splitlines()[0]}"
        return SolverOutput(np.asarray(u), int(steps), ok, msg, tr, tc)
    return run


def _jaxopt():
    """jaxopt, pinned at 0.8.5; its import-time notice that upstream is unmaintained is known and
    is why it stays behind this interface (optimistix is the main backend)."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="JAXopt is no longer maintained", category=DeprecationWarning)
        import jaxopt
    return jaxopt


def _grad_scale(problem, u0) -> float:
    """jaxopt's tolerances are absolute gradient norms: scale them by the cost at the start, so
    that a chi-square objective (large) and a mean one (small) stop at the same relative point."""
    return max(1.0, 2.0 * float(cost_jit(problem, np.asarray(u0, float))))


def _jaxopt_lm_solve(o: SolverOptions, prob, u, tol):
    """jaxopt's LM with its gradient tolerance ``tol`` an argument of the program (each problem
    has its own: :func:`_grad_scale`), not a constant compiled into it."""
    solver = _jaxopt().LevenbergMarquardt(residual_fun=lambda y, p: p.residuals(y), maxiter=o.max_iter,
                                          tol=tol, xtol=o.xtol, gtol=tol, jit=True)
    return solver.run(u, prob)


def _jaxopt_lm(problem, u0, o: SolverOptions):
    g = o.gtol * _grad_scale(problem, u0)
    (u, state), tc, tr = compiled_call(("jaxopt-lm", o), functools.partial(_jaxopt_lm_solve, o), problem,
                                       np.asarray(u0, float), np.float64(g))
    it = int(state.iter_num)
    ok = float(state.error) <= g  # jaxopt's own stopping test (grad-l2-norm)
    return SolverOutput(np.asarray(u), it, ok, f"converged (gradient norm {float(state.error):.3g} <= tol)" if ok
                        else f"stopped after {it} iterations: gradient norm {float(state.error):.3g} > tol "
                             f"{g:.3g}", tr, tc)


LBFGSB_EPS = 1e-9  # L-BFGS-B stays this far inside the bounds, where the logit is finite


def _lbfgsb_cost(s, prob):
    return prob.cost(jnp.log(s) - jnp.log1p(-s))  # u = logit s


def _jaxopt_lbfgsb_solve(o: SolverOptions, prob, s, tol):
    """jaxopt's L-BFGS-B, its tolerance ``tol`` an argument of the program as in :func:`_jaxopt_lm_solve`.
    A failed line search ends the run (at the optimum of exact data the cost cannot drop further
    in float64, and jaxopt otherwise repeats the failed step until maxiter)."""
    solver = _jaxopt().LBFGSB(fun=_lbfgsb_cost, maxiter=o.max_iter * 20, tol=tol, history_size=20, jit=True,
                              stop_if_linesearch_fails=True)
    return solver.run(s, (LBFGSB_EPS, 1 - LBFGSB_EPS), prob)


def _jaxopt_lbfgsb(problem, u0, o: SolverOptions):
    """L-BFGS-B on the physical box with each parameter scaled to [0, 1] (log-scaled ones in log):
    the same bounds, with every coordinate of the same size (s = sigmoid(u), the solver's own
    unbounded coordinate)."""
    tol = 1e2 * o.gtol * _grad_scale(problem, u0)
    s0 = np.clip(sigmoid_host(np.asarray(u0, float)), LBFGSB_EPS, 1 - LBFGSB_EPS)
    (p, state), tc, tr = compiled_call(("jaxopt-lbfgsb", o), functools.partial(_jaxopt_lbfgsb_solve, o),
                                       problem, s0, np.float64(tol))
    it = int(state.iter_num)
    ok = float(state.error) <= tol  # jaxopt's own test: projected gradient norm
    sc = np.asarray(p, float)
    u = np.log(sc) - np.log1p(-sc)
    why = "its line search found no lower cost" if bool(state.failed_linesearch) else "the iteration limit"
    return SolverOutput(u, it, ok, f"converged (projected gradient {float(state.error):.3g} <= tol)" if ok else
                        f"stopped after {it} iterations ({why}): projected gradient {float(state.error):.3g} > tol "
                        f"{tol:.3g}", tr, tc)


def _scipy_trf(problem, u0, o: SolverOptions):
    from scipy.optimize import least_squares

    t0 = time.perf_counter()
    u0 = np.asarray(u0, float)
    jax.block_until_ready((_residuals_jit(problem, u0), _jacobian_jit(problem, u0)))
    t1 = time.perf_counter()
    r = least_squares(lambda u: np.asarray(_residuals_jit(problem, u)), np.asarray(u0),
                      jac=lambda u: np.asarray(_jacobian_jit(problem, u)),  # pyright: ignore[reportArgumentType]
                      method="trf",
                      x_scale="jac",
                      ftol=o.ftol, xtol=o.xtol, gtol=o.gtol, max_nfev=o.max_iter * 5)
    # trf evaluates the Jacobian once per iteration: njev counts iterations (nfev counts evaluations)
    return SolverOutput(r.x, int(r.njev if r.njev is not None else r.nfev), bool(r.status > 0),
                        f"scipy status {r.status}: {r.message} ({r.nfev} function evaluations)",
                        time.perf_counter() - t1, t1 - t0)


_residuals_jit = jax.jit(lambda prob, u: prob.residuals(u))
_jacobian_jit = jax.jit(lambda prob, u: jax.jacfwd(prob.residuals)(u))
normal_equations_jit = jax.jit(lambda prob, u: prob.normal_equations(u))


def _half_sandwich(prob, u, half):
    return prob.sandwich_terms(u, half)


def _cost(prob, u):
    return prob.cost(u)


THE_START = SolverOptions(max_iter=0)  # the LM's pass at its start, and no step


def sandwich_call(problem, u) -> tuple:
    """``(key, fn, args)`` of the standard errors' pass, ``(cost, A, B)`` at ``u``: on a problem
    of one chunk the multi-start program's own pass (:data:`THE_START`, the meat summed), so that
    a small fit compiles no program for it; on a larger one a program of its own (the full
    table's LM pass stays free of the meat's branch), run in halves (its ``args`` the first's)."""
    u = np.asarray(u, float)
    if one_chunk(problem):
        return (*starts_program(), _rows(problem, [(u, np.ones(u.size))], THE_START, meat=True))
    return ("sandwich",), _half_sandwich, (problem, u, np.int32(0))


def sandwich_jit(problem, u):
    """``problem.sandwich_terms(u)`` compiled (and stored: :func:`compiled_call`)."""
    key, fn, args = sandwich_call(problem, u)
    if key != starts_program()[0]:
        return halves_call(key, fn, *args[:-1])[0]
    out = _first_row(key, compiled_call(key, fn, *args)[0])
    return out[1], out[2], out[5]  # (cost, A, B) of the LM's outputs


def cost_jit(problem, u):
    """``problem.cost(u)`` compiled (and stored)."""
    return compiled_call(("cost",), _cost, problem, np.asarray(u, float))[0]


def _channel_costs(prob, u, half=None):
    return prob.channel_costs(u, half)


def channel_costs_jit(problem, u) -> np.ndarray:
    """``problem.channel_costs(u)`` compiled (and stored), on the host; on a problem of several
    chunks in halves (:func:`halves_call`)."""
    u = np.asarray(u, float)
    if one_chunk(problem):
        return np.asarray(compiled_call(("channel costs",), _channel_costs, problem, u)[0])
    return np.asarray(halves_call(("channel costs",), _channel_costs, problem, u)[0])


for _s in (Solver("lm", "fitter Levenberg-Marquardt on fused normal equations (fast)", lm_solve),
           Solver("optx-lm", "optimistix.LevenbergMarquardt", _optx("lm")),
           Solver("optx-dogleg", "optimistix.Dogleg", _optx("dogleg")),
           Solver("optx-bfgs", "optimistix.BFGS on 0.5 |r|^2", _optx("bfgs")),
           Solver("jaxopt-lm", "jaxopt.LevenbergMarquardt (pinned 0.8.5)", _jaxopt_lm),
           Solver("jaxopt-lbfgsb", "jaxopt.LBFGSB with physical bounds (pinned 0.8.5)", _jaxopt_lbfgsb),
           Solver("scipy-trf", "scipy.optimize.least_squares(method='trf')", _scipy_trf)):
    SOLVERS.register(_s.name, _s)
