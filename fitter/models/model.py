"""Composite models built from a spec string: ``lambert+blinn-phong*fresnel``, ``lambert+ggx*fresnel+ggx*fresnel``.

Grammar: terms joined by ``+``; a term is a lobe name optionally followed by ``*`` and a Fresnel
term name.  Lobes: ``lambert``, ``phong``, ``phong-modified``, ``blinn-phong``,
``blinn-phong-normalized``, ``ggx``, ``beckmann``, ``ward``.  Fresnel terms: ``fresnel`` (complex eta + i k),
``dielectric`` (eta, k = 0), ``schlick`` (r0).  ``lambert`` appears at most once and takes no
Fresnel term.

Parameter names: with one specular lobe, the canonical names ``kd``, ``ks``, ``exponent``,
``rough``, ``alpha``, ``eta``, ``k``, ``r0``; with several, each specular lobe's parameters
(its Fresnel term's included) are prefixed ``spec1.``, ``spec2.``, ...  Per-channel parameters
have shape ``(C,)``; shape parameters (exponent, rough, alpha) are shared across channels unless
``untie`` names them.
"""
from __future__ import annotations

import functools
import re
from dataclasses import dataclass, replace
from typing import Any

import jax.numpy as jnp
import numpy as np
from jax.core import Tracer
from jaxtyping import Array, ArrayLike, Float

from ..errors import FitterError, UnknownNameError
from ..runtime import programs
from ..runtime.registry import Registry
from ..runtime.shapes import CHUNK, UP, pad_rows
from ..runtime.x64 import x64
from .fresnel import FRESNEL, FresnelTerm
from .lobes import LOBES, Features, Lobe, features
from .params import ParamSpec

LOBE_REGISTRY: Registry = Registry("model")
for _name, _factory in LOBES.items():
    LOBE_REGISTRY.register(_name, _factory)


@dataclass(frozen=True, eq=False)
class Term:
    lobe: Lobe
    fresnel: FresnelTerm | None
    prefix: str

    @property
    def label(self) -> str:
        return self.lobe.name + (f"*{self.fresnel.name}" if self.fresnel else "")

    @property
    def shape(self) -> str | None:
        """The term's shape parameter, prefixed as the model names it (None for lambert)."""
        return None if self.lobe.shape is None else self.prefix + self.lobe.shape

    def own_params(self) -> tuple[ParamSpec, ...]:
        ps = self.lobe.params() + (self.fresnel.params() if self.fresnel else ())
        return tuple(p.prefixed(self.prefix) for p in ps)


@dataclass(frozen=True, eq=False)
class Model:
    """A BRDF model: a sum of terms, evaluated in JAX (jit, vmap and jacfwd safe)."""

    spec: str
    terms: tuple[Term, ...]
    n_channels: int
    params: tuple[ParamSpec, ...]

    # -- identity ----------------------------------------------------------------------------
    def __hash__(self):
        return hash((self.spec, self.n_channels, tuple((p.name, p.per_channel) for p in self.params)))

    def __eq__(self, other):
        return isinstance(other, Model) and hash(self) == hash(other)

    def trace_key(self) -> tuple | None:
        """What traced code depends on, as plain values (for :mod:`fitter.runtime.programs`); None when a
        term holds code from outside fitter, which the source digest does not cover."""
        parts = [t.lobe for t in self.terms] + [t.fresnel for t in self.terms if t.fresnel]
        if not all(type(x).__module__.startswith("fitter.") for x in parts):
            return None
        return (self.spec, self.n_channels, tuple((p.name, p.per_channel, p.lower, p.upper) for p in self.params))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    def param(self, name: str) -> ParamSpec:
        for p in self.params:
            if p.name == name:
                return p
        raise UnknownNameError(f"parameter of model '{self.spec}'", name, self.names)

    @property
    def untied(self) -> tuple[str, ...]:
        """The shape parameters this model fits per channel (``parse_model``'s ``untie``)."""
        return tuple(s for t in self.terms if (s := t.shape) is not None and self.param(s).per_channel)

    @property
    def reciprocal(self) -> bool:
        return all(t.lobe.reciprocal for t in self.terms)

    @property
    def anisotropic(self) -> bool:
        """Whether a lobe reads the tangent-frame components of the features (``features(..., tangent=True)``)."""
        return any(t.lobe.anisotropic for t in self.terms)

    def formula(self) -> str:
        parts = []
        for t in self.terms:
            s = t.lobe.formula
            if t.fresnel:
                s = f"[{s}] x {t.fresnel.formula}"
            if t.prefix:
                s = f"{t.prefix.rstrip('.')}: {s}"
            parts.append(s)
        return "rho = " + "  +  ".join(parts)

    # -- values ------------------------------------------------------------------------------
    def shape_of(self, p: ParamSpec) -> tuple[int, ...]:
        return (self.n_channels,) if p.per_channel else ()

    def defaults(self) -> dict[str, np.ndarray]:
        return {p.name: np.full(self.shape_of(p), p.default) for p in self.params}

    def check_values(self, values: dict) -> dict:
        """Broadcast user values to each parameter's shape; unknown names are errors."""
        out = self.defaults()
        for name, v in values.items():
            spec = self.param(name)
            a = np.asarray(v, float)
            try:
                out[name] = np.broadcast_to(a, self.shape_of(spec)).copy()
            except ValueError:
                raise FitterError(f"parameter '{name}' takes {'one value per channel' if spec.per_channel else 'one value'}"
                                  f" ({self.n_channels} channels), got {a.size}") from None
        return out

    @staticmethod
    def term_params(t: Term, p: dict) -> dict:
        """A term's parameters under their unprefixed names."""
        return {name[len(t.prefix):]: p[name] for name in p if name.startswith(t.prefix)} if t.prefix else p

    def fresnel_tables(self, p: dict, cos_d) -> tuple:
        """Each Fresnel term's reflectance (in term order) at the values ``cos_d`` (U,): arrays
        broadcasting to ``(U, C)``."""
        return tuple(t.fresnel(self.term_params(t, p), cos_d[..., None]) for t in self.terms if t.fresnel is not None)

    def eval_features(self, p: dict, f: Features, fresnel: tuple | None = None) -> Float[Array, "N C"]:
        """rho (1/sr), shape (N, C), from precomputed direction features.

        ``fresnel``: the Fresnel factors at the rows, one per Fresnel term, when the caller has
        them (the normal-equation pass gathers them from tables it differentiates once per pass);
        otherwise they come from ``f``'s table of distinct cos_d values when it has one (the
        same formula at the same values: one evaluation per distinct value, not per row), or are
        computed row by row."""
        if fresnel is None and f.d_index is not None and f.d_table is not None:
            fresnel = tuple(tab[f.d_index] for tab in self.fresnel_tables(p, f.d_table))
        total: Any = 0.0
        factors = iter(fresnel or ())
        for t in self.terms:
            local = self.term_params(t, p)
            v = t.lobe(local, f)
            if t.fresnel is not None:
                v = v * (next(factors) if fresnel is not None else t.fresnel(local, f.cos_d[..., None]))
            total = total + v
        n = f.cos_i.shape[0]
        return jnp.broadcast_to(total, (n, self.n_channels))

    @x64
    def __call__(self, p: dict, wi: Float[ArrayLike, "N 3"], wo: Float[ArrayLike, "N 3"]) -> Float[np.ndarray, "N C"]:
        """rho(wi, wo) in 1/sr, shape (N, C); wi, wo are (N, 3) unit vectors, z-up (jitted, float64).

        Parameter values may be anything array-like (numbers, lists, arrays).  Concrete directions
        are evaluated in blocks of :data:`fitter.runtime.shapes.CHUNK` rows (the last one padded) and the
        result, a NumPy array, cut back, so every size shares one executable: a report's dozen
        sizes (a polar slice, a map, a sphere) would cost a compiled program each; traced
        directions are evaluated as they are."""
        if any(isinstance(x, Tracer) for x in (wi, wo, *p.values())):
            p = {k: jnp.asarray(v, dtype=float) for k, v in p.items()}
            return _jitted(self)(p, jnp.asarray(wi, dtype=float), jnp.asarray(wo, dtype=float))
        wi, wo = np.asarray(wi, float), np.asarray(wo, float)
        if wi.ndim != 2 or wi.shape != wo.shape:
            return np.asarray(_jitted(self)({k: np.asarray(v, float) for k, v in p.items()}, wi, wo))
        n = wi.shape[0]
        fn, params = _jitted(self), {k: np.asarray(v, float) for k, v in p.items()}
        blocks = [fn(params, pad_rows(wi[i:i + CHUNK], CHUNK, UP), pad_rows(wo[i:i + CHUNK], CHUNK, UP))
                  for i in range(0, max(n, 1), CHUNK)]  # all dispatched before the first is read
        return np.concatenate([np.asarray(b) for b in blocks])[:n]


def _jitted(model: Model):
    return functools.partial(_eval_directions, model)


@programs.jit(static_argnums=0)
def _eval_directions(model: Model, p, wi, wo):
    return model.eval_features(p, features(wi, wo, model.anisotropic))


def _normalise(spec: str) -> str:
    return re.sub(r"\s+", "", spec.strip().lower())


MAX_TERMS = 6


def parse_model(spec: str, n_channels: int = 3, untie: tuple[str, ...] = ()) -> Model:
    """Build a :class:`Model` from its spec string (see the module docstring)."""
    s = _normalise(spec)
    if not s:
        raise FitterError("empty model spec")
    terms_src = s.split("+")
    if len(terms_src) > MAX_TERMS:
        raise FitterError(f"model '{spec[:80]}': {len(terms_src)} terms; fitter fits at most {MAX_TERMS} "
                          "(each lobe adds parameters, and the solve grows with their square)")
    n_spec = 0
    parsed = []
    for src in terms_src:
        parts = src.split("*")
        if len(parts) > 2 or not parts[0]:
            raise FitterError(f"model '{spec}': term '{src}' must be LOBE or LOBE*FRESNEL")
        lobe = LOBE_REGISTRY[parts[0]]()
        fres = None
        if len(parts) == 2:
            if parts[1] in LOBE_REGISTRY and parts[1] not in FRESNEL:
                raise FitterError(f"model '{spec}': '{src}' multiplies two lobes; write FRESNEL "
                                  f"terms ({', '.join(FRESNEL.names())}) after '*'")
            fres = FRESNEL[parts[1]]()
        if not lobe.specular and fres is not None:
            raise FitterError(f"model '{spec}': lambert takes no Fresnel term")
        n_spec += lobe.specular
        parsed.append((lobe, fres))
    if sum(not lb.specular for lb, _ in parsed) > 1:
        raise FitterError(f"model '{spec}': lambert appears more than once")
    terms, k = [], 0
    for lobe, fres in parsed:
        prefix = ""
        if lobe.specular and n_spec > 1:
            k += 1
            prefix = f"spec{k}."
        terms.append(Term(lobe, fres, prefix))
    params = [p for t in terms for p in t.own_params()]
    names = [p.name for p in params]
    for u in untie:
        if u not in names:
            raise UnknownNameError(f"parameter of model '{s}' (for untie)", u, names)
        if next(p for p in params if p.name == u).per_channel:
            shared = [p.name for p in params if not p.per_channel]
            raise FitterError(f"'{u}' has one value per channel already; untie takes a shared shape parameter"
                              f" ({', '.join(shared) or 'this model has none'})")
    params = tuple(replace(p, per_channel=True) if p.name in untie else p for p in params)
    return Model(s, tuple(terms), int(n_channels), params)


def model_of(spec: str, n_channels: int, per_channel) -> Model:
    """The model a fit result describes: ``spec`` with each shape parameter named in
    ``per_channel`` (the parameters the result stores per channel) untied."""
    per_channel = set(per_channel)
    base = parse_model(spec, n_channels)
    return parse_model(spec, n_channels, tuple(s for t in base.terms if (s := t.shape) in per_channel and s))
