"""The fit result: one immutable object that reports itself as text (lmfit's layout) and JSON."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SCHEMA = "fitter.fit/1"


def _json_value(v):
    if v is None:
        return None
    a = np.asarray(v, float)
    return float(a) if a.ndim == 0 else [float(x) for x in a.ravel()]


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

    def to_json(self) -> dict:
        d = {"value": _json_value(self.value), "stderr": _json_value(self.stderr), "min": self.min,
             "max": self.max, "vary": self.vary, "per_channel": self.per_channel, "units": self.units,
             "init": _json_value(self.init)}
        if self.posterior is not None:
            d["posterior"] = self.posterior
        return d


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

    # -- access ------------------------------------------------------------------------------
    def values(self) -> dict:
        """{name: np.ndarray} of every parameter's value (per-channel ones have shape (C,))."""
        return {n: np.asarray(p.value, float) for n, p in self.parameters.items()}

    def stderrs(self) -> dict:
        return {n: (None if p.stderr is None else np.asarray(p.stderr, float))
                for n, p in self.parameters.items()}

    # -- JSON ----------------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {"schema": SCHEMA, "model": self.model, "formula": self.formula,
                "channels": list(self.channels), "colour_space": self.colour_space,
                "parameters": {n: p.to_json() for n, p in self.parameters.items()},
                "loss": self.loss, "loss_definition": self.loss_definition, "robust": self.robust,
                "objective": self.objective, "metrics": self.metrics, "solver": self.solver,
                "data": self.data, "provenance": self.provenance, "correlation": self.correlation,
                "warnings": list(self.warnings), "plausibility": self.plausibility,
                "conventions": self.conventions, **({"extra": self.extra} if self.extra else {})}

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=2)

    @classmethod
    def from_json(cls, d: dict, source: str = "<json>") -> "FitResult":
        from ..errors import FitterError

        if d.get("schema") != SCHEMA:
            raise FitterError(f"{source}: not a fitter fit result (schema '{d.get('schema')}', "
                              f"expected '{SCHEMA}')")
        try:
            params = {n: ParameterResult(n, p["value"], p.get("stderr"), p["min"], p["max"], p["vary"],
                                         p.get("per_channel", isinstance(p["value"], list)),
                                         p.get("units", ""), p.get("init"), None, p.get("posterior"))
                      for n, p in d["parameters"].items()}
            return cls(d["model"], d.get("formula", ""), tuple(d["channels"]), d.get("colour_space"),
                       params, d["loss"], d.get("loss_definition", ""), d.get("robust"),
                       float(d.get("objective", float("nan"))), d["metrics"], d["solver"], d["data"],
                       d["provenance"], d.get("correlation", {"names": [], "matrix": []}),
                       tuple(d.get("warnings", ())), d.get("plausibility"), d.get("conventions", {}),
                       d.get("extra", {}))
        except (KeyError, TypeError) as e:
            raise FitterError(f"{source}: fit result is missing field {e}") from None

    @classmethod
    def load(cls, path) -> "FitResult":
        from ..errors import InputError

        try:
            d = json.loads(open(path, encoding="utf-8").read())
        except FileNotFoundError:
            raise InputError(path, "no such file") from None
        except json.JSONDecodeError as e:
            raise InputError(path, f"invalid JSON: {e.msg}", line=e.lineno) from None
        return cls.from_json(d, str(path))

    # -- text ------------------------------------------------------------------------------------
    def report(self, min_correl: float = 0.1) -> str:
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
                 f"    time               = {s['seconds']:.3f} s run + {s.get('compile_seconds', 0):.2f} s compile",
                 "[[Metrics]] (root mean square, all valid samples and channels)"]
        for k, v in self.metrics.items():
            lines.append(f"    {k:<18} = {v:.6g}")
        lines.append("[[Variables]]")
        for n, p in self.parameters.items():
            vals = np.atleast_1d(np.asarray(p.value, float))
            errs = None if p.stderr is None else np.atleast_1d(np.asarray(p.stderr, float))
            labels = [f"{n}[{c}]" for c in self.channels] if p.per_channel else [n]
            for i, lab in enumerate(labels):
                v = vals[i]
                if not p.vary:
                    lines.append(f"    {lab + ':':<16} {v:.6g} (fixed)")
                    continue
                if errs is not None and np.isfinite(errs[i]):
                    pct = f" ({abs(errs[i] / v) * 100:.2f}%)" if v != 0 else ""
                    txt = f"{v:.6g} +/- {errs[i]:.3g}{pct}"
                else:
                    txt = f"{v:.6g} +/- (not determined)"
                if p.init is not None:
                    txt += f" (init = {np.atleast_1d(np.asarray(p.init, float))[min(i, np.size(p.init) - 1)]:.4g})"
                lines.append(f"    {lab + ':':<16} {txt}")
        corr = self.correlation
        if corr.get("names"):
            C = np.asarray(corr["matrix"], float)
            pairs = [(abs(C[i, j]), corr["names"][i], corr["names"][j], C[i, j])
                     for i in range(len(C)) for j in range(i + 1, len(C)) if abs(C[i, j]) >= min_correl]
            lines.append(f"[[Correlations]] (unreported correlations are < {min_correl:.3f})")
            for _, a, b, c in sorted(pairs, reverse=True)[:20]:
                lines.append(f"    C({a}, {b}) = {c:+.4f}")
        post = self.extra.get("posterior") if self.extra else None
        if post:
            d = post["diagnostics"]
            lines.append(f"[[Posterior]] (emcee: {d['walkers']} walkers x {d['steps']} steps, burn-in {d['discard']}, "
                         f"thin {d['thin']}; acceptance {d['acceptance_fraction']:.2f}; {d['effective_samples']:.0f} "
                         f"effective samples; {d['reduced_to']} of {d['full_samples']} samples)")
            lines.append(f"    {d['meaning']}")
            for n, p in self.parameters.items():
                if not p.posterior:
                    continue
                labels = [f"{n}[{c}]" for c in self.channels] if p.per_channel else [n]
                q = {k: np.atleast_1d(np.asarray(p.posterior[k], float)) for k in ("median", "p16", "p84", "std")}
                for i, lab in enumerate(labels):
                    lines.append(f"    {lab + ':':<16} {q['median'][i]:.6g}  68% [{q['p16'][i]:.6g}, {q['p84'][i]:.6g}]"
                                 f"  sd {q['std'][i]:.3g}")
        if self.plausibility:
            pl = self.plausibility
            lines.append("[[Plausibility]]")
            lines.append(f"    non-negative {pl['non_negative']}, reciprocal {pl['reciprocal']}, "
                         f"energy-conserving {pl['energy_conserving']} (max albedo {pl['max_albedo']:.4f})")
        for w in self.warnings:
            lines.append(f"warning: {w}")
        return "\n".join(lines)
