"""The fit result: one immutable object that reports itself as text (lmfit's layout) and JSON."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import adequacy

if TYPE_CHECKING:
    from ..models.model import Model

SCHEMA = "fitter.fit/1"


def _json_value(v):
    """A value or list of values for JSON; NaN and inf become null (strict JSON)."""
    if v is None:
        return None
    a = np.asarray(v, float)
    if a.ndim == 0:
        return float(a) if np.isfinite(a) else None
    return [float(x) if np.isfinite(x) else None for x in a.ravel()]


def _nan_for_none(v):
    """The inverse on load: null elements (not determined) become NaN floats."""
    if v is None:
        return None
    if isinstance(v, list):
        return [float("nan") if x is None else x for x in v]
    return v


def strict_json(obj):
    """``obj`` with every non-finite float replaced by null, so that strict readers
    (``JSON.parse``, ``json.loads(..., parse_constant=...)``) accept what fitter writes."""
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    return obj


def ranked(items, score) -> list:
    """``items`` best first by ``score(item)`` (lower is better: AIC, BIC, a metric), the one
    ranking of model sweeps (``brdf-fit fit --models``, batch sweeps); an item whose score is
    missing or not finite comes last, in its given order."""
    def key(x):
        s = score(x)
        return (0, float(s)) if isinstance(s, (int, float)) and np.isfinite(s) else (1, 0.0)

    return sorted(items, key=key)


def dumps_strict(obj, indent=2) -> str:
    return json.dumps(strict_json(obj), indent=indent, allow_nan=False)


def _direction_pairs(wi, wo) -> tuple[np.ndarray, np.ndarray]:
    """``wi``, ``wo`` as (N, 3) unit vectors, or FitterError naming what is wrong."""
    from ..errors import FitterError

    out = []
    for name, w in (("wi", wi), ("wo", wo)):
        try:
            a = np.atleast_2d(np.asarray(w, float))
        except (TypeError, ValueError):
            raise FitterError(f"{name} must be an array of direction vectors, shape (N, 3)") from None
        if a.ndim != 2 or a.shape[1] != 3:
            raise FitterError(f"{name} must have shape (N, 3) (or (3,) for one direction), not {np.shape(w)}")
        length = np.linalg.norm(a, axis=1)
        if not np.all(np.isfinite(a)) or np.any(length == 0):
            raise FitterError(f"{name} holds a vector that is not finite or has no length")
        out.append(a if np.all(np.abs(length - 1.0) < 1e-12) else a / length[:, None])  # unit input: as given
    if out[0].shape[0] != out[1].shape[0]:
        raise FitterError(f"wi has {out[0].shape[0]} directions and wo {out[1].shape[0]}: give one wo for each wi")
    return out[0], out[1]


def _unique_keys(pairs):
    """A JSON object's pairs as a dict, refusing a key given twice (a hand edit whose second value
    would silently win)."""
    d = {}
    for k, v in pairs:
        if k in d:
            raise ValueError(f"key '{k}' is given twice in one object")
        d[k] = v
    return d


def _refuse_constant(name):
    """``NaN`` (written by fitter before its JSON was strict, for an error bar it could not give) is
    read as null; ``Infinity`` is refused."""
    if name == "NaN":
        return None
    raise ValueError(f"{name} is not valid JSON (fitter writes null for a value that is not a number)")


def typical_median(typical) -> float | None:
    """The median of a typical error as a result or a batch manifest holds it (``(median, p90)``),
    or None for anything else (none, or an edited manifest's text)."""
    ok = isinstance(typical, (list, tuple)) and len(typical) == 2 and isinstance(typical[0], (int, float)) \
        and not isinstance(typical[0], bool)
    return float(typical[0]) if ok else None


@dataclass(frozen=True)
class ParameterResult:
    name: str
    value: Any  # float or list per channel
    stderr: Any  # same shape or None
    min: float
    max: float
    vary: bool
    per_channel: bool
    units: str = ""
    init: Any = None
    at_bound: Any = None  # list of -1/0/+1 per element
    posterior: dict | None = None
    determined: bool = True  # False: the data fix only a combination with ``tradeoff``
    tradeoff: tuple = ()  # element labels it trades off against
    stderr_model: Any = None  # model-based (Laplace, s^2 (J^T J)^-1)
    stderr_robust: Any = None  # sandwich (HC1): valid whatever the residuals' variances
    # profile-likelihood limits where the curvature's error does not hold (fitter.fit.profile):
    # {"lower_1se", "upper_1se", "lower_2se", "upper_2se"}, each shaped as ``value``, null for an
    # element whose curvature error holds (its interval is value +- k stderr); None if none
    profile: dict | None = None

    def interval(self, k: int = 2) -> tuple[np.ndarray, np.ndarray] | None:
        """``(lower, upper)`` per element at ``k`` (1 or 2) standard errors' level: the profile
        likelihood's limits where they were computed, ``value +- k stderr`` within the bounds
        elsewhere (NaN where the element has no error bar); None without error bars."""
        if self.stderr is None:
            return None
        v = np.atleast_1d(np.asarray(self.value, float))
        e = np.atleast_1d(np.asarray(self.stderr, float))
        lo, hi = np.maximum(v - k * e, self.min), np.minimum(v + k * e, self.max)
        if self.profile:
            for arr, side in ((lo, "lower"), (hi, "upper")):
                got = np.atleast_1d(np.asarray(_nan_for_none(self.profile[f"{side}_{k}se"]), float))
                arr[:] = np.where(np.isfinite(got), got, arr)
        return lo, hi

    def to_json(self) -> dict:
        d = {"value": _json_value(self.value), "stderr": _json_value(self.stderr), "min": self.min,
             "max": self.max, "vary": self.vary, "per_channel": self.per_channel, "units": self.units,
             "init": _json_value(self.init),
             "at_bound": None if self.at_bound is None else [int(x) for x in np.ravel(self.at_bound)]}
        if self.posterior is not None:
            d["posterior"] = self.posterior
        if self.vary:
            d["determined"] = bool(self.determined)
            d["tradeoff"] = list(self.tradeoff)
            d["stderr_model"] = _json_value(self.stderr_model)
            d["stderr_robust"] = _json_value(self.stderr_robust)
            if self.profile:
                d["profile"] = {k: _json_value(v) for k, v in self.profile.items()}
        return d


@dataclass(frozen=True)
class Fitted:
    """A fit result with its model rebuilt and its values as arrays (:meth:`FitResult.fitted`)."""

    result: FitResult
    model: Model
    values: dict
    name: str

    @property
    def n_channels(self) -> int:
        return self.model.n_channels

    def __call__(self, wi, wo) -> np.ndarray:
        return self.model(self.values, wi, wo)


@dataclass(frozen=True)
class FitResult:
    model: str
    formula: str
    channels: tuple[str, ...]
    colour_space: str | None
    parameters: dict  # name -> ParameterResult, in model order
    loss: str
    loss_definition: str
    robust: str | None
    objective: float  # 0.5 sum r^2 of the minimised (normalised) residuals
    metrics: dict
    solver: dict
    data: dict
    provenance: dict
    correlation: dict  # {"names": [...], "matrix": [[...]]}
    warnings: tuple[str, ...] = ()
    plausibility: dict | None = None
    conventions: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    statistics: dict = field(default_factory=dict)  # lmfit's ndata, nvarys, nfree, chisqr, redchi, aic, bic
    noise: dict | None = None  # the noise model and its estimate (see fitter.fit.noise)
    verdict: dict | None = None  # model adequacy (see fitter.fit.adequacy)
    timings: dict | None = None  # wall-clock stages of the run that wrote it (see fitter.runtime.timing)

    # -- lmfit's names --------------------------------------------------------------------------
    @property
    def chisqr(self) -> float:
        return float(self.statistics.get("chisqr", float("nan")))

    @property
    def redchi(self) -> float:
        return float(self.statistics.get("redchi", float("nan")))

    @property
    def aic(self) -> float:
        return float(self.statistics.get("aic", float("nan")))

    @property
    def bic(self) -> float:
        return float(self.statistics.get("bic", float("nan")))

    @property
    def typical_error(self) -> tuple[float, float] | None:
        """The error a user can read: ``(median, 90th percentile)`` of ``|data / fit - 1|`` over
        the samples whose datum clears the noise floor (the verdict's ``|log(data / fit)|``), as
        fractions; None where no sample clears it.  The metrics' RMS values weigh every sample,
        and a relative one is ruled by the darkest bins, which are noise."""
        return adequacy.typical_error((self.verdict or {}).get("checks") or {})

    def typical_error_text(self) -> str | None:
        """:attr:`typical_error` as a user reads it (terminal, presets' headers)."""
        t = self.typical_error
        return None if t is None else f"{100 * t[0]:.3g}% ({adequacy.TYPICAL_MEANING}; 90th percentile {100 * t[1]:.3g}%)"

    @property
    def adequate(self) -> bool:
        return bool((self.verdict or {}).get("grade", "good") != "inadequate")

    # -- access ------------------------------------------------------------------------------
    def values(self) -> dict:
        """{name: np.ndarray} of every parameter's value (per-channel ones have shape (C,))."""
        return {n: np.asarray(p.value, float) for n, p in self.parameters.items()}

    def stderrs(self) -> dict:
        return {n: (None if p.stderr is None else np.asarray(p.stderr, float))
                for n, p in self.parameters.items()}

    def fitted(self, name: str | None = None) -> Fitted:
        """The fitted model itself: the model rebuilt as it was fitted (shape parameters the fit
        untied stay per channel) with its values, what every later stage (evaluation, presets,
        posteriors, reports) works from."""
        from ..models.model import model_of

        model = model_of(self.model, len(self.channels), [n for n, p in self.parameters.items() if p.per_channel])
        return Fitted(self, model, self.values(), name or self.data.get("path") or "material")

    # -- JSON ----------------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {"schema": SCHEMA, "model": self.model, "formula": self.formula,
                "channels": list(self.channels), "colour_space": self.colour_space,
                "parameters": {n: p.to_json() for n, p in self.parameters.items()},
                "loss": self.loss, "loss_definition": self.loss_definition, "robust": self.robust,
                "objective": self.objective, "metrics": self.metrics, "solver": self.solver,
                "data": self.data, "provenance": self.provenance, "correlation": self.correlation,
                "warnings": list(self.warnings), "plausibility": self.plausibility,
                "conventions": self.conventions, **({"extra": self.extra} if self.extra else {}),
                "statistics": self.statistics, "noise": self.noise, "verdict": self.verdict,
                **({"timings": self.timings} if self.timings else {})}

    def dumps(self) -> str:
        """Strict JSON (no NaN or Infinity: values that are not numbers are written as null)."""
        return dumps_strict(self.to_json())

    @classmethod
    def from_json(cls, d, source: str = "<json>") -> FitResult:
        """Build a result from its JSON, after checking it against the schema (:mod:`.schema`):
        an edited or hostile file is refused with one line naming the field, never half-read."""
        from .fitfile import validate_fit_json

        d = validate_fit_json(d, source)
        params = {n: ParameterResult(n, _nan_for_none(p["value"]), _nan_for_none(p.get("stderr")), p["min"],
                                     p["max"], p["vary"], p["per_channel"], p.get("units", ""),
                                     _nan_for_none(p.get("init")), p.get("at_bound"), p.get("posterior"),
                                     p.get("determined", True) is not False, tuple(p.get("tradeoff") or ()),
                                     _nan_for_none(p.get("stderr_model")), _nan_for_none(p.get("stderr_robust")),
                                     p.get("profile"))
                  for n, p in d["parameters"].items()}
        objective = d.get("objective")
        return cls(d["model"], d.get("formula", ""), tuple(d["channels"]), d.get("colour_space"),
                   params, d["loss"], d.get("loss_definition", ""), d.get("robust"),
                   float("nan") if objective is None else float(objective),
                   {k: (float("nan") if v is None else v) for k, v in d["metrics"].items()}, d["solver"],
                   d["data"], d["provenance"], d.get("correlation") or {"names": [], "matrix": []},
                   tuple(d.get("warnings", ())), d.get("plausibility"), d.get("conventions", {}),
                   d.get("extra") or {},
                   {k: (float("nan") if v is None else v) for k, v in (d.get("statistics") or {}).items()},
                   d.get("noise"), d.get("verdict"), d.get("timings"))

    @classmethod
    def load(cls, path) -> FitResult:
        from ..errors import InputError

        try:
            raw = Path(path).read_bytes()
        except FileNotFoundError:
            raise InputError(path, "no such file") from None
        except IsADirectoryError:
            raise InputError(path, "is a directory, not a fit result") from None
        except OSError as e:
            raise InputError(path, f"cannot read: {e.strerror}") from None
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise InputError(path, f"not UTF-8 text (byte {e.start})") from None
        try:
            d = json.loads(text, parse_constant=_refuse_constant, object_pairs_hook=_unique_keys)
        except json.JSONDecodeError as e:
            raise InputError(path, f"invalid JSON: {e.msg}", line=e.lineno) from None
        except RecursionError:
            raise InputError(path, "JSON nested too deeply to be a fit result") from None
        except ValueError as e:
            raise InputError(path, str(e)) from None
        return cls.from_json(d, str(path))

    # -- text ------------------------------------------------------------------------------------
    def report(self, min_correl: float = 0.1) -> str:
        """The result as text, in lmfit's sections (statistics, metrics, variables, correlations,
        posterior, plausibility) and the warnings."""
        s = self.solver
        lines = ["[[Fit Statistics]]",
                 f"    model              = {self.model}",
                 f"    formula            = {self.formula}",
                 f"    data               = {self.data.get('path')} ({self.data.get('format')})",
                 f"    samples            = {self.data.get('samples')} x {len(self.channels)} channels "
                 f"({', '.join(self.channels) if len(self.channels) <= 6 else str(len(self.channels))})",
                 f"    variables          = {sum(np.size(p.value) for p in self.parameters.values() if p.vary)}",
                 f"    loss               = {self.loss}{f' (robust {self.robust})' if self.robust else ''}: "
                 f"{self.loss_definition}",
                 f"    solver             = {s['name']}: {s['message']}",
                 f"    iterations         = {s['iterations']}",
                 f"    time               = {s['seconds']:.3f} s run + {s.get('compile_seconds', 0):.2f} s compile"]
        b = s.get("basins")
        if isinstance(b, dict) and b.get("chosen"):
            lines.append(f"    starts             = {_starts_text(b)} ({b.get('why', '')})")
        st = self.statistics or {}
        if st:
            lines += [f"    data points        = {st.get('ndata')}",
                      f"    off their bounds   = {st.get('nvarys')} variables ({st.get('nfree')} degrees of freedom)",
                      f"    chi-square         = {st.get('chisqr', float('nan')):.6g}",
                      f"    reduced chi-square = {st.get('redchi', float('nan')):.6g}",
                      f"    Akaike info crit   = {st.get('aic', float('nan')):.6g}",
                      f"    Bayesian info crit = {st.get('bic', float('nan')):.6g}"]
        if self.noise:
            lines.append(f"    noise model        = {_noise_text(self.noise, self.channels)}")
        if self.verdict:
            lines.append(f"    verdict            = {self.verdict.get('grade', '?').upper()}"
                         + ("" if self.verdict.get("grade") == "good" else
                            f" ({'; '.join(self.verdict.get('reasons', [])[:2])})"))
            lines.extend(f"    note               = {n}" for n in self.verdict.get("notes") or [])
        lines += self._metric_lines()
        lines += self._variable_lines()
        if self.correlation.get("names"):
            lines.append(f"[[Correlations]] (unreported correlations are < {min_correl:.3f})")
            for a, b, c in self.correlated_pairs(min_correl):
                lines.append(f"    C({a}, {b}) = {c:+.4f}")
        lines += self._posterior_lines()
        if self.plausibility:
            pl = self.plausibility
            lines.append("[[Plausibility]]")
            lines.append(f"    non-negative {pl['non_negative']}, reciprocal {pl['reciprocal']}, "
                         f"energy-conserving {pl['energy_conserving']} (max albedo {pl['max_albedo']:.4f})")
        for w in self.warnings:
            lines.append(f"warning: {w}")
        return "\n".join(lines)

    def _metric_lines(self) -> list[str]:
        """The typical error first, then each loss's RMS residual, the relative one said to be
        ruled by the darkest samples (each residual is divided by its datum, and those are noise)."""
        lines = ["[[Metrics]] (typical error; each loss's RMS residual, all valid samples and channels)"]
        typical = self.typical_error_text()
        if typical is not None:
            lines.append(f"    typical error      = {typical}")
        for k, v in self.metrics.items():
            lines.append(f"    {k:<18} = {v:.6g}" + (" (each residual over its datum: the darkest samples rule it)"
                                                      if k == "relative" else ""))
        return lines

    def _variable_lines(self) -> list[str]:
        """Each element's value with its error bar, or why it has none."""
        lines = ["[[Variables]]"]
        held = self.constrained()
        for n, p in self.parameters.items():
            vals = np.atleast_1d(np.asarray(p.value, float))
            errs = None if p.stderr is None else np.atleast_1d(np.asarray(p.stderr, float))
            labels = [f"{n}[{c}]" for c in self.channels] if p.per_channel else [n]
            for i, lab in enumerate(labels):
                v = vals[i]
                if not p.vary:
                    lines.append(f"    {lab + ':':<16} {v:.6g} (fixed)")
                    continue
                # the parameter's partners in this element's channel (its tradeoff lists every channel's)
                own = [t for t in p.tradeoff if not p.per_channel or t.endswith(f"[{self.channels[i]}]")]
                # an undetermined element's bar (the profile likelihood's, on a small file) says so
                ridge = f"; not determined alone: trades off with {', '.join(own)}" if own else ""
                if lab in held:
                    c = held[lab]
                    side = "at most" if c["one_sided_95"] >= c["bound"] else "at least"
                    how = "one-sided, profile likelihood" if c.get("profile") else "one-sided"
                    txt = f"{v:.6g} (at its bound, which the data favour: {side} {c['one_sided_95']:.4g} at 95%, {how})"
                elif errs is not None and np.isfinite(errs[i]) and (limits := profiled(p, i)) is not None:
                    (_, lo2), (_, hi2) = limits
                    txt = f"{v:.6g} {profile_bar(p, v, limits)} (profile likelihood; {lo2:.4g} to {hi2:.4g} at 2 SE{ridge})"
                elif errs is not None and np.isfinite(errs[i]):  # a channel with a bar beside others without
                    pct = f" ({abs(errs[i] / v) * 100:.2f}%)" if v != 0 else ""
                    txt = f"{v:.6g} +/- {errs[i]:.3g}{pct}" + (f" ({ridge[2:]})" if ridge else "")
                elif not p.determined:
                    txt = f"{v:.6g} (not determined: trades off with {', '.join(own or p.tradeoff) or 'others'})"
                else:
                    txt = f"{v:.6g} +/- (not determined)"
                if p.init is not None:
                    txt += f" (init = {np.atleast_1d(np.asarray(p.init, float))[min(i, np.size(p.init) - 1)]:.4g})"
                lines.append(f"    {lab + ':':<16} {txt}")
        return lines

    def _posterior_lines(self) -> list[str]:
        """The emcee posterior's diagnostics and each element's median and 68% interval."""
        post = self.extra.get("posterior") if self.extra else None
        if not post:
            return []
        d = post["diagnostics"]
        lines = [f"[[Posterior]] (emcee: {d['walkers']} walkers x {d['steps']} steps, burn-in {d['discard']}, "
                 f"thin {d['thin']}; acceptance {d['acceptance_fraction']:.2f}; {d['effective_samples']:.0f} "
                 f"effective samples; {d['reduced_to']} of {d['full_samples']} samples)", f"    {d['meaning']}"]
        for n, p in self.parameters.items():
            if not p.posterior:
                continue
            labels = [f"{n}[{c}]" for c in self.channels] if p.per_channel else [n]
            q = {k: np.atleast_1d(np.asarray(p.posterior[k], float)) for k in ("median", "p16", "p84", "std")}
            for i, lab in enumerate(labels):
                lines.append(f"    {lab + ':':<16} {q['median'][i]:.6g}  68% [{q['p16'][i]:.6g}, {q['p84'][i]:.6g}]"
                             f"  sd {q['std'][i]:.3g}")
        return lines

    def constrained(self) -> dict[str, dict]:
        """``{element label: {"bound", "one_sided_95", "text"}}`` for each element at a bound the
        data favour (a constrained optimum: an answer, not a warning)."""
        rows = (self.extra or {}).get("constrained") or []
        return {r["name"]: r for r in rows if isinstance(r, dict) and "name" in r}

    def eval(self, wi, wo) -> np.ndarray:
        """The fitted BRDF at direction pairs ``wi``, ``wo`` ((N, 3) vectors, z-up; one pair may be
        given as two (3,) vectors; each vector is normalised): (N, C) in 1/sr.  Anything else (other
        shapes, unequal counts, a vector that is not finite or has no length) is a FitterError."""
        wi, wo = _direction_pairs(wi, wo)
        return self.fitted()(wi, wo)

    def correlated_pairs(self, min_correl: float = 0.1, limit: int = 20) -> list[tuple[str, str, float]]:
        """``(a, b, C_ab)`` for the most correlated element pairs, strongest first (lmfit's report)."""
        corr = self.correlation
        if not corr.get("names"):
            return []
        C = np.asarray(corr["matrix"], float)
        names = corr["names"]
        pairs = [(abs(C[i, j]), names[i], names[j], C[i, j])
                 for i in range(len(C)) for j in range(i + 1, len(C)) if abs(C[i, j]) >= min_correl]
        return [(a, b, float(c)) for _, a, b, c in sorted(pairs, reverse=True)[:limit]]

    def __repr__(self) -> str:
        grade = (self.verdict or {}).get("grade", "?")
        return (f"<FitResult {self.model} on {self.data.get('path')}: {self.data.get('samples')} samples x "
                f"{len(self.channels)}, redchi {self.redchi:.4g}, bic {self.bic:.6g}, verdict {grade}>")


def profile_bar(p: ParameterResult, value: float, limits) -> str:
    """``+a/-b`` of element's 1-SE profile limits (``profiled``'s), a side that reaches the
    parameter's bound as ``to its bound``: the profile stays below the level up to it, so the
    distance to the bound is no error size."""
    (lo1, _), (hi1, _) = limits
    up = "+(to its bound)" if hi1 >= p.max else f"+{hi1 - value:.3g}"
    down = "-(to its bound)" if lo1 <= p.min else f"-{value - lo1:.3g}"
    return f"{up}/{down}"


def profiled(p: ParameterResult, i: int):
    """Element ``i``'s profile limits ``((lower_1se, lower_2se), (upper_1se, upper_2se))``, or None."""
    limits = getattr(p, "profile", None)
    if not limits:
        return None
    got = {k: np.atleast_1d(np.asarray(_nan_for_none(v), float))[i] for k, v in limits.items()}
    if not all(np.isfinite(x) for x in got.values()):
        return None
    return (got["lower_1se"], got["lower_2se"]), (got["upper_1se"], got["upper_2se"])


def _starts_text(b: dict) -> str:
    """The basin search's outcome (``solver.basins``): which start won, by how much over the
    runner-up basin, and which starts ended at the winner's own optimum."""
    same = b.get("same_optimum") or []
    margin = b.get("margin", float("nan"))
    if same and "runner_up" not in b:
        return f"{b['chosen']}; {', '.join(same)} ended at the same optimum (-log L within {margin:.2g})"
    text = f"{b['chosen']} won by {margin:.4g} in -log L"
    return text + (f" over {b['runner_up']}" if "runner_up" in b else "") + \
        (f"; {', '.join(same)} ended at the same optimum" if same else "")


def _noise_text(noise: dict, channels) -> str:
    form = noise.get("form")
    if form in ("auto", "proportional", "additive"):
        parts = []
        for c, a, b in zip(channels, noise.get("a", []), noise.get("b", []), strict=False):
            parts.append(f"{c}: {100 * b:.3g}% + {a:.3g}/sr" if form == "auto" else
                         f"{c}: {100 * b:.3g}%" if form == "proportional" else f"{c}: {a:.3g}/sr")
        return f"{form}, sigma^2 = a^2 + (b rho)^2 estimated: " + "; ".join(parts)
    return {"sigma": "the file's sigma columns (errors scaled by the reduced chi-square)",
            "none": "none (unweighted; robust sandwich errors)"}.get(str(form), str(form))
