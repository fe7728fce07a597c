"""Parameter declarations: name, shape, default, bounds, scale and units."""
from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class ParamSpec:
    """One model parameter.

    ``per_channel`` parameters have one value per colour channel (shape ``(C,)``); the others are
    shared across channels (shape ``()``; "tied").  ``scale`` says how the fitting engine maps the
    bounded parameter to an unbounded one (``linear``: logistic in ``[lower, upper]``; ``log``:
    logistic in ``[log lower, log upper]``), see :mod:`fitter.fit.transforms`.
    """

    name: str
    per_channel: bool
    default: float
    lower: float
    upper: float
    scale: str = "linear"
    units: str = ""
    doc: str = ""

    def prefixed(self, prefix: str) -> ParamSpec:
        return replace(self, name=f"{prefix}{self.name}") if prefix else self

    def with_default(self, value: float) -> ParamSpec:
        return replace(self, default=float(value))


def kd():
    return ParamSpec("kd", True, 0.5, 0.0, 1.0, "linear", "albedo (0-1)",
                     "diffuse albedo; rho_d = kd / pi")


def ks(upper=100.0):
    return ParamSpec("ks", True, 1.0, 1e-8, upper, "log", "1/sr or unitless (see lobe)",
                     "specular amplitude")
