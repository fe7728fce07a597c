"""A least-squares problem: a model, a loss and one measurement's data, in JAX.

Everything that does not depend on the parameters is computed once here: the direction features,
the transformed data ``T(rho_d)`` and the per-residual multipliers (weights, solid angles,
propagated sigma).  Residuals are ``r = rw (T(rho_m) - T(rho_d))`` per channel and sample.

Two views of the residuals, one definition:

* ``residuals(u)``: the full vector, for the generic solvers (optimistix, jaxopt, scipy);
* ``normal_equations(u)``: ``(cost, J^T J, J^T r)`` built channel by channel and chunk by chunk
  from forward-mode JVPs, for the fast solver and for the standard errors.  A per-channel
  parameter only touches its own channel's residuals, so each channel needs only its *local*
  tangents (e.g. 5 of the 13 for ``lambert+blinn-phong*fresnel``) and the Jacobian is never stored
  whole.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..measurement import Measurement
from ..models.lobes import Features, features
from ..models.model import Model
from ..runtime import programs
from ..runtime.shapes import CHUNK, UP, bucket, fine_bucket, pad_rows
from .layout import Layout
from .losses import REL_FLOOR, Loss, robustify

PASS_CHUNK = 4096  # samples per step of the normal-equation pass: one step's Jacobian fits the cache
# a problem of more than one CHUNK makes its passes in two halves of its rows, on two threads
# (fitter.fit.solvers): XLA runs a pass's loop over the chunks on one core.  Always two, whatever
# the machine's cores, so that every machine sums the same terms in the same order
HALVES = 2


def chunk_size(n: int) -> int:
    """Samples per chunk of the normal-equation pass: :data:`PASS_CHUNK`, or the (power-of-two)
    bucket of small data; every padded length :func:`fitter.runtime.shapes.bucket` is a whole number of
    them.  Steps of 4,096 samples keep a chunk's tangents in the CPU's cache; longer steps made a
    full-table pass slower."""
    return min(PASS_CHUNK, bucket(n))


@dataclass(frozen=True, eq=False)
class Problem:
    model: Model
    model1: Model  # the same model for one channel
    loss: Loss
    layout: Layout
    feats: Features  # arrays (Np,), padded to a bucket length (fitter.runtime.shapes)
    td: Float[Array, "C Np"]  # transformed data
    rw: Float[Array, "C Np"]  # residual multipliers; 0 for padding and masked samples
    fixed_pc: dict  # name -> (C,) values of fixed per-channel parameters
    n: int  # valid samples (before padding)
    robust: str | None = None
    f_scale: float = 1.0
    chunk: int = CHUNK
    sum_scale: float = 1.0  # sum of the unnormalised squared residuals = 2 * sum_scale * cost

    def trace_key(self) -> tuple | None:
        """What the traced code depends on besides the arrays, as plain values (their repr is
        stable across processes), for :mod:`fitter.runtime.programs`; None when the model or the loss
        holds code from outside fitter, which its source digest does not cover."""
        model, loss = self.model.trace_key(), self.loss.trace_key()
        if model is None or loss is None:
            return None
        return (*model, loss, self.layout._key()[1:], self.robust, self.f_scale, self.chunk)

    @property
    def n_residuals(self) -> int:
        return int(self.n) * self.model.n_channels

    # -- per channel ----------------------------------------------------------------------
    def _local_bounds(self):
        idx = self.layout.local_index[0]
        return self.layout.lo[idx], self.layout.hi[idx], self.layout.log[idx]

    def channel_params(self, u_local, fixed_c: dict) -> dict:
        from .transforms import to_physical

        lo, hi, log = self._local_bounds()
        p = to_physical(u_local, lo, hi, log)
        out = {}
        for spec in self.model.params:
            slot = [j for j, (n, _) in enumerate(self.layout.local_names) if n == spec.name]
            if slot:
                v = p[slot[0]]
            elif spec.per_channel:
                v = fixed_c[spec.name]
            else:
                v = jnp.asarray(self.layout.values[spec.name])
            out[spec.name] = v[None] if spec.per_channel else v
        return out

    def _channel_residual(self, u_local, fixed_c, f: Features, td, rw, fresnel=None):
        p = self.channel_params(u_local, fixed_c)
        rho = self.model1.eval_features(p, f, fresnel)[:, 0]
        r = rw * (self.loss.transform(rho, f.cos_i) - td)
        return robustify(r, self.robust, self.f_scale)

    def _half_rows(self, a, half, axis: int):
        """The rows of ``a`` (along ``axis``) of the chunks ``half``, ``half + HALVES``, ...: the
        pass's half (:meth:`_passes`)."""
        n = a.shape[axis]
        shaped = a.reshape(a.shape[:axis] + (n // self.chunk // HALVES, HALVES, self.chunk) + a.shape[axis + 1:])
        picked = jax.lax.dynamic_index_in_dim(shaped, half, axis + 1, keepdims=False)
        return picked.reshape(a.shape[:axis] + (n // HALVES,) + a.shape[axis + 1:])

    def local_u(self, u):
        return u[self.layout.local_index]  # (C, L)

    # -- full residual vector (generic solvers) --------------------------------------------
    def _residuals_by_channel(self, u: Float[Array, " P"]) -> Float[Array, "C Np"]:
        return jax.vmap(self._channel_residual, in_axes=(0, 0, None, 0, 0))(
            self.local_u(u), self.fixed_pc, self.feats, self.td, self.rw)

    def residuals(self, u: Float[Array, " P"]) -> Float[Array, " CNp"]:
        return self._residuals_by_channel(u).reshape(-1)

    def cost(self, u):
        r = self.residuals(u)
        return 0.5 * jnp.dot(r, r)

    def channel_costs(self, u, half=None) -> Float[Array, " C"]:
        """Each channel's part of :meth:`cost`: a per-channel element moves its channel's only;
        ``half`` as :meth:`normal_equations`'s."""
        prob = self
        if half is not None:
            prob = dataclasses.replace(self, feats=self.feats.rows(lambda a: self._half_rows(a, half, 0)),
                                       td=self._half_rows(self.td, half, 1), rw=self._half_rows(self.rw, half, 1))
        r = prob._residuals_by_channel(u)
        return 0.5 * jnp.einsum("cn,cn->c", r, r)

    # -- normal equations (fast solver, standard errors) -----------------------------------
    def normal_equations(self, u: Float[Array, " P"], half=None) -> tuple[Float[Array, ""], Float[Array, "P P"], Float[Array, " P"]]:
        """``(cost, A = J^T J, g = J^T r)`` in the unbounded coordinates ``u``; with ``half`` (0 or
        1, traced) the terms of that half of the chunks only (:data:`HALVES`): the halves' sum is
        the whole."""
        return self._passes(u, False, half)[:3]

    def sandwich_terms(self, u, half=None):
        """``(cost, A = J^T J, B = sum_i r_i^2 J_i J_i^T)`` in one pass: the bread and the meat of the
        robust (sandwich) covariance ``A^-1 B A^-1``, valid whatever the residuals' variances;
        ``half`` as :meth:`normal_equations`'s."""
        cost, A, _, B = self._passes(u, True, half)
        return cost, A, B

    def normal_equations_and_meat(self, u, meat):
        """``(cost, A, g, B)``, ``B`` (the sandwich's meat) summed only where the traced flag
        ``meat`` is true (a ``lax.cond`` in each chunk, zeros otherwise): a solver's pass that can
        also be the standard errors' pass, so that a one-chunk problem compiles no program of its
        own for them (:func:`fitter.fit.solvers.sandwich_call`), and a solve pays nothing for it."""
        return self._passes(u, meat)

    def _passes(self, u, with_meat, half=None):
        """The pass over the data: ``with_meat`` False (no ``B``), True (``B`` summed), or a traced
        boolean (``B`` summed where it is true, else zeros); ``half``: over that half's chunks only,
        every other chunk from chunk ``half`` on, so that padding (zero chunks at the end) leaves
        each half's sum as it is, bit for bit."""
        L = self.layout.local_index.shape[1]
        eye = jnp.eye(L)
        C_ = self.chunk
        nchunk = self.td.shape[1] // C_
        steps = jnp.arange(nchunk) if half is None else half + HALVES * jnp.arange(nchunk // HALVES)
        f_all = self.feats
        tabled = f_all.d_index is not None and f_all.d_table is not None

        def channel(u_l, fixed_c, td, rw):
            if tabled:
                # the Fresnel factors at the distinct cos_d values, and their tangents, once per
                # pass; each chunk gathers its rows' values and tangents from these tables
                def tables(ul):
                    return self.model1.fresnel_tables(self.channel_params(ul, fixed_c), f_all.d_table)

                tabs = tables(u_l)
                tabs_t = jax.vmap(lambda t: jax.jvp(tables, (u_l,), (t,))[1])(eye)
            else:
                tabs, tabs_t = (), ()

            def chunk(carry, k):
                A, g, ss = carry[:3]
                sl = lambda a: jax.lax.dynamic_slice_in_dim(a, k * C_, C_)  # noqa: E731
                f = f_all.rows(sl)

                def fn(ul, tb):
                    fres = tuple(x[f.d_index] for x in tb) if tabled else None
                    return self._channel_residual(ul, fixed_c, f, sl(td), sl(rw), fres)

                r, J = jax.vmap(lambda t, tt: jax.jvp(fn, (u_l, tabs), (t, tt)), out_axes=(None, 0))(eye, tabs_t)
                if with_meat is False:
                    return (A + J @ J.T, g + J @ r, ss + r @ r), None

                def meat_term():
                    Jr = J * r[None, :]
                    return Jr @ Jr.T

                term = meat_term() if with_meat is True else jax.lax.cond(with_meat, meat_term, lambda: jnp.zeros((L, L)))
                return (A + J @ J.T, g + J @ r, ss + r @ r, carry[3] + term), None

            init = (jnp.zeros((L, L)), jnp.zeros(L), jnp.zeros(()))
            if with_meat is not False:
                init = init + (jnp.zeros((L, L)),)
            out, _ = jax.lax.scan(chunk, init, steps)
            return out

        parts = jax.vmap(channel)(self.local_u(u), self.fixed_pc, self.td, self.rw)
        idx = jnp.asarray(self.layout.local_index)
        P = self.layout.size

        def gather(M_c):
            return jnp.zeros((P, P)).at[idx[:, :, None], idx[:, None, :]].add(M_c)

        A = gather(parts[0])
        g = jnp.zeros(P).at[idx].add(parts[1])
        B = None if with_meat is False else gather(parts[3])  # pyright: ignore[reportGeneralTypeIssues]  (4 parts with meat)
        return 0.5 * parts[2].sum(), A, g, B


jax.tree_util.register_dataclass(
    Problem, data_fields=["feats", "td", "rw", "fixed_pc", "n", "sum_scale"],  # n is data: no recompile per size
    meta_fields=["model", "model1", "loss", "layout", "robust", "f_scale", "chunk"])


def padded_features(m: Measurement, total: int | None = None, tangent: bool = False) -> Features:
    """The direction features of ``m``'s valid samples padded to their bucket length (or
    ``total`` rows), on the device, with the table of distinct cos_d values where it pays
    (:func:`cos_d_table`): what every problem and model evaluation of one fit shares
    (:func:`build_problem`'s ``feats``, :func:`eval_padded`), computed once per fit instead of
    once per use.  ``tangent``: with the tangent-frame components an anisotropic model reads."""
    m = m.valid()
    total = bucket(m.n_samples) if total is None else total
    return cos_d_table(features(pad_rows(m.wi, total, UP), pad_rows(m.wo, total, UP), tangent))


TABLE_FRACTION = 4  # a cos_d table is kept when its padded length is at most a quarter of the rows'


def cos_d_table(f: Features) -> Features:
    """``f`` with the distinct values of cos_d (padded with 1, a bucket length) and each row's
    index into them, when those are few (at most a quarter of the rows, after padding): a
    Fresnel factor is then evaluated once per distinct value and gathered, the same formula at
    the same values.  A MERL table's 1.1 M rows hold 3,228 values of cos_d, and the complex
    Fresnel factor with its tangents was two thirds of every normal-equation pass.  Rows of
    scattered directions have as many values as rows, and keep no table."""
    cos_d = np.asarray(f.cos_d)
    values, index = np.unique(cos_d, return_inverse=True)
    size = bucket(len(values))
    if size * TABLE_FRACTION > len(cos_d):
        return f
    # on the device once (device_put compiles nothing), not copied at every call
    return dataclasses.replace(f, d_index=jax.device_put(index.astype(np.int32).reshape(cos_d.shape)),
                               d_table=jax.device_put(pad_rows(values, size, 1.0)))


def eval_padded(model: Model, params: dict, feats: Features, n: int) -> np.ndarray:
    """``(n, C)`` model values at the first ``n`` rows of padded features (NumPy parameters)."""
    return np.asarray(_eval_features(model, {k: np.asarray(v, float) for k, v in params.items()}, feats))[:n]


@programs.jit(static_argnums=0)
def _eval_features(model: Model, params, feats):
    return model.eval_features(params, feats)


@programs.jit(static_argnums=(5, 6))
def _data_arrays(cos_i, d, w, w_sum, sigma, loss: Loss, has_sigma: bool):
    """Transformed data and residual multipliers of padded rows (zero weight), in one compiled
    call per bucket length: no eager operation on data-sized arrays.  ``w_sum`` is the weights'
    sum over the real rows (NumPy's), so that padding cannot even reorder that sum."""
    cos_i = cos_i[:, None]
    # normalise so that the objective is a mean over samples (tolerances are then scale-free)
    rw = jnp.sqrt(w / jnp.maximum(w_sum, 1e-300))[:, None] * jnp.ones_like(d)
    if loss.relative:
        rw = rw / (d + REL_FLOOR)
        td = d
    else:
        td = loss.transform(d, cos_i)
    if has_sigma:
        # the residual's standard deviation in the loss's space: relative residuals are
        # (rho_m - rho_d) / (rho_d + floor), so their sd is sigma / (rho_d + floor)
        scale = sigma / (d + REL_FLOOR) if loss.relative else jnp.abs(loss.derivative(d, cos_i)) * sigma
        rw = rw / jnp.maximum(scale, 1e-300) * jnp.sqrt(w_sum)  # chi-square: undo the mean
    return td.T, rw.T


def _relative(w: np.ndarray) -> np.ndarray:
    """Weights divided by their mean, computed without underflow (by the largest first)."""
    top = float(w.max(initial=0.0))
    if not np.isfinite(top) or top <= 0:
        raise ValueError("weights must be finite, >= 0 and not all zero")
    w = w / top
    return w / w.mean()


def build_problem(measurement: Measurement, model: Model, loss: Loss, layout: Layout,
                  robust=None, f_scale=1.0, fine: bool = False, feats: Features | None = None,
                  shapes_only: bool = False) -> Problem:
    """The problem of ``measurement``'s valid samples, padded to their bucket length (shared
    executables across sizes), or with ``fine`` (at most one chunk of samples) to the finer
    :func:`fitter.runtime.shapes.fine_bucket`: for a posterior, which evaluates the cost thousands of
    times on one size, padding 1,200 samples to 2,048 was 40% of its arithmetic.  ``feats``:
    the same samples' :func:`padded_features`, when the caller has them already.  With
    ``shapes_only`` the data arrays are ``jax.ShapeDtypeStruct`` (nothing computed): a problem to
    compile programs for, not to run."""
    m = measurement.valid()
    n = m.n_samples
    total = fine_bucket(n) if fine else bucket(n)  # padded rows: zero weight, directions along the normal
    if fine and total > CHUNK:
        raise ValueError(f"a finely padded problem holds at most {CHUNK} samples, not {n}")
    if feats is None:
        feats = padded_features(m, total, model.anisotropic)
    elif feats.cos_i.shape[0] != total:
        raise ValueError(f"features of {feats.cos_i.shape[0]} rows for a problem of {total}")
    if shapes_only:
        td = rw = cast(Any, jax.ShapeDtypeStruct((m.values.shape[1], total), jnp.result_type(float)))
    else:
        # weights are relative: scaled to mean 1, so that 1e-200 everywhere is no weight at all
        # (a chi-square scaled by 1e-200 would stop the solver at its first step)
        w = np.ones(n) if m.weight is None else _relative(np.asarray(m.weight, float))
        if loss.solid_angle and m.solid_angle is not None:
            w = w * np.asarray(m.solid_angle) / np.asarray(m.solid_angle).mean()
        # without sigma the array is never read: a (1, C) stand-in, not a data-sized one to pad and copy
        sigma = np.ones((1, m.values.shape[1])) if m.sigma is None else pad_rows(np.asarray(m.sigma, float), total, 1.0)
        td, rw = _data_arrays(feats.cos_i, pad_rows(np.asarray(m.values, float), total), pad_rows(w, total),
                              float(w.sum()), sigma, loss, m.sigma is not None)
    # residuals are divided by sqrt(n) (a mean over samples), unless sigma makes them a chi-square
    sum_scale = float(n) if m.sigma is None else 1.0
    fixed_pc = {p.name: np.asarray(layout.values[p.name], float) for p in model.params
                if p.per_channel and not layout.vary[p.name]}
    return Problem(model, dataclasses.replace(model, n_channels=1), loss, layout, feats, td, rw, fixed_pc, n,
                   robust, f_scale, total if fine else chunk_size(n), sum_scale)
