"""What one fit does: the one settings model that the CLI's options and the batch YAML schema both
come from (names, defaults, bounds and help text are written once, here).

``FitSettings`` is complete (every field has its default); the batch schema's per-input layer is
the same fields made optional (:func:`layer_model`), so a job's ``defaults`` and each input's
overrides are merged into one ``FitSettings`` per task.  Importing this module costs only
pydantic: no JAX, no matplotlib.
"""
from __future__ import annotations

from typing import Annotated, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator, model_validator

from .errors import FitterError, suggest
from .fit.defaults import DEFAULT_LOSS, DEFAULT_MODEL, DEFAULT_NOISE, DEFAULT_SOLVER

UNCERTAINTY = ("none", "laplace", "mcmc")
Finite = Annotated[float, Field(allow_inf_nan=False)]
Values = dict[str, Union[Finite, list[Finite]]]  # a job's `fix: {kd: .nan}` is refused with its line


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def check_model(spec: str) -> str:
    from .models.model import parse_model

    try:
        parse_model(spec, 3)
    except FitterError as e:
        raise ValueError(str(e)) from None
    return spec


def check_in(kind: str, registry):
    def check(name):
        if name is not None and name not in registry:
            close = suggest(name, list(registry))
            raise ValueError(f"unknown {kind} '{name}'" + (f"; did you mean '{close}'?" if close else "") +
                             f" (known: {', '.join(sorted(registry))})")
        return name
    return check


class Spectral(Strict):
    """How spectral inputs become RGB."""

    method: Literal["reduce-first", "per-band"] = Field(
        "reduce-first", description="reduce-first (reduce to RGB, then fit) or per-band (fit each band, then "
                                    "reduce the parameters)")
    space: str = Field("sRGB", description="working space: sRGB (linear Rec.709), ACEScg, display-p3; linear, "
                                           "never gamma-encoded")
    illuminant: str = Field("D65", description="CIE illuminant the spectra are seen under (D65, D50, A, E ...)")
    observer: Literal["2", "10"] = Field("2", description="CIE standard observer: 2 (1931) or 10 (1964) degrees")
    adaptation: str = Field("Bradford", description="chromatic adaptation to the space's white: Bradford, CAT02, "
                                                    "CAT16, Von Kries, XYZ Scaling, none")

    @model_validator(mode="after")
    def _valid(self):
        from .colour import ColourSettings

        try:
            ColourSettings(self.space, self.illuminant, self.observer, self.adaptation)
        except FitterError as e:
            raise ValueError(str(e)) from None
        return self

    def colour(self):
        from .colour import ColourSettings

        return ColourSettings(self.space, self.illuminant, self.observer, self.adaptation)


MAX_DRAWS = 10_000_000  # walkers x steps: about 1 GB of chain for 14 parameters, hours of sampling


class Mcmc(Strict):
    walkers: int = Field(32, ge=4, le=1024, description="emcee walkers (mcmc)")
    steps: int = Field(2000, ge=10, le=1_000_000, description="emcee steps per walker (mcmc)")
    seed: int = Field(0, description="random seed: the same seed gives the same chain")

    @model_validator(mode="after")
    def _bounded(self):
        if self.walkers * self.steps > MAX_DRAWS:
            raise ValueError(f"{self.walkers} walkers x {self.steps} steps = {self.walkers * self.steps:,} draws, more "
                             f"than {MAX_DRAWS:,} (the chain alone would be {self.walkers * self.steps * 14 * 8 / 1e9:.0f} "
                             "GB for 14 parameters): use fewer steps, or fewer walkers")
        return self


class FitSettings(Strict):
    """Everything one fit of one file does, with its default."""

    model: str = Field(DEFAULT_MODEL, description="model spec, e.g. lambert+ggx*fresnel, "
                                                  "lambert+blinn-phong*fresnel, lambert+ggx*fresnel+ggx*fresnel")
    loss: str = Field(DEFAULT_LOSS, description="l2 (default: unbiased with the noise model) | ngan | log | "
                                                "cuberoot | relative")
    noise: Literal["auto", "proportional", "additive", "sigma", "none"] = Field(
        DEFAULT_NOISE, description="auto (estimate sigma^2 = a^2 + (b rho)^2 from the residuals, or use the "
                                   "file's sigma columns) | proportional | additive | sigma | none (unweighted, "
                                   "robust errors)")
    solver: str = Field(DEFAULT_SOLVER, description="lm (default, fastest) | optx-lm | optx-dogleg | optx-bfgs | "
                                                    "jaxopt-lm | jaxopt-lbfgsb | scipy-trf")
    robust: Optional[Literal["huber", "cauchy"]] = Field(None, description="huber | cauchy: down-weight outliers")
    f_scale: float = Field(1.0, ge=1e-10, le=1e10, allow_inf_nan=False,
                           description="residual scale of the robust loss")
    fix: Values = Field(default_factory=dict, description="parameters held at a value, e.g. k=0 or eta=1.5,1.5,1.5")
    init: Values = Field(default_factory=dict, description="starting values instead of the data-driven guess")
    untie: list[str] = Field(default_factory=list, description="shape parameters (exponent, rough, alpha) fitted "
                                                              "per channel")
    starts: int = Field(1, ge=1, description="random restarts around the guess; the best wins")
    uncertainty: Literal["none", "laplace", "mcmc"] = Field(
        "laplace", description="none | laplace (standard errors, default) | mcmc (emcee posterior, corner plot, "
                               "chain saved for resuming)")
    mcmc: Mcmc = Field(default_factory=lambda: Mcmc(),  # pyright: ignore[reportCallIssue]
                       description="posterior sampling (uncertainty mcmc)")
    exports: list[str] = Field(default_factory=list, description="preset formats: vex, rsl, osl, mtlx, mitsuba, "
                                                                "json, merl, openpbr, stdsurface, usd, gltf, "
                                                                "mitsuba-principled (brdf-fit formats --presets)")
    report: bool = Field(False, description="also write NAME.report.html with polar plots, theta_h x theta_d "
                                            "maps, lit spheres (PNG + EXR) and the corner plot")
    spectral: Spectral = Field(default_factory=lambda: Spectral(),  # pyright: ignore[reportCallIssue]
                               description="how spectral inputs become RGB")
    format: Optional[str] = Field(None, description="force the input format (see `brdf-fit formats`)")
    options: dict[str, str] = Field(default_factory=dict, description="reader options, as -O KEY=VALUE")

    @field_validator("model")
    @classmethod
    def _model(cls, v):
        return check_model(v)

    @field_validator("loss", "solver", "format")
    @classmethod
    def _registered(cls, v, info):
        return _registered(v, info.field_name)

    @field_validator("exports")
    @classmethod
    def _exports(cls, v):
        return _exports(v)


def _registered(v, field_name):
    from .fit.losses import LOSSES
    from .fit.solvers import SOLVERS
    from .io import FORMATS

    registry = {"loss": LOSSES, "solver": SOLVERS, "format": FORMATS}[field_name]
    return check_in(field_name, registry)(v)


def _exports(v):
    if not v:
        return v  # no presets: nothing to import (the writers pull in the approximation fits)
    from .presets import PRESETS

    for name in v:
        check_in("preset format", PRESETS)(name)
    return v


def _layer_validators():
    def model(cls, v):
        return None if v is None else check_model(v)

    def models(cls, v):
        if v is not None:
            if not v:
                raise ValueError("a sweep needs at least one model")
            for spec in v:
                check_model(spec)
        return v

    def registered(cls, v, info):
        return _registered(v, info.field_name)

    def exports(cls, v):
        return _exports(v)

    return {"_model": field_validator("model")(model), "_models": field_validator("models")(models),
            "_registered": field_validator("loss", "solver", "format")(registered),
            "_exports": field_validator("exports")(exports)}


def layer_model(name: str = "Settings"):
    """``FitSettings`` with every field optional (None: not set here), plus ``models`` for a sweep:
    what a batch job's ``defaults`` and each input may set."""
    fields = {n: (Optional[f.annotation], Field(None, description=f.description))
              for n, f in FitSettings.model_fields.items()}
    fields["models"] = (Optional[list[str]], Field(None, description="a model sweep: fit each, rank them"))
    doc = "What one fit does.  Every key may be set in ``defaults`` and overridden per input."
    return create_model(name, __base__=Strict, __validators__=_layer_validators(), __doc__=doc,  # pyright: ignore
                        **fields)  # pyright: ignore


def merged(*layers: dict) -> FitSettings:
    """Later layers override earlier ones; nested ``mcmc`` and ``spectral`` merge key by key."""
    out: dict = {}
    for layer in layers:
        for k, v in layer.items():
            if v is None:
                continue
            if k in ("mcmc", "spectral") and isinstance(v, dict):
                out[k] = {**out.get(k, {}), **v}
            else:
                out[k] = v
    return FitSettings.model_validate(out)


def validated(values: Optional[dict] = None, /, *, names: Optional[dict[str, str]] = None, **more) -> FitSettings:
    """``FitSettings`` from the CLI's values (None: not given), every problem one line naming the
    option: ``names`` maps a field's dotted path to its option (``mcmc.steps`` -> ``--steps``)."""
    from pydantic import ValidationError

    given = {**(values or {}), **more}
    try:
        return FitSettings.model_validate({k: v for k, v in given.items() if v is not None})
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(x) for x in err["loc"])
        option = (names or {}).get(loc) or "--" + loc.rpartition(".")[2].replace("_", "-")
        msg = err["msg"].removeprefix("Value error, ")
        got = err.get("input")
        shown = f" (got {got!r})" if isinstance(got, (str, int, float)) and err["type"] != "value_error" else ""
        raise FitterError(f"{option}: {msg}{shown}") from None
