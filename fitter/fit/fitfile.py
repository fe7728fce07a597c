"""The fit JSON schema (``fitter.fit/1``), checked on every load.

A fit file is input like any other: it may be edited by hand, truncated, or written by someone
else.  :func:`validate_fit_json` checks its types (strict: a number is a finite JSON number, a
flag is ``true``/``false``, text is a string), then what the types cannot say (per-channel values
have one entry per channel, the parameters are the model's, the correlation matrix is square),
and refuses anything else with one line naming the field.  Values that are not numbers are
written as ``null`` (see :func:`fitter.fit.result.strict_json`) and read back as NaN.
"""
from __future__ import annotations

from typing import Annotated, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..errors import FitterError

Num = Annotated[float, Field(allow_inf_nan=False)]
NumOrNull = Optional[Num]
Values = Union[Num, Annotated[list[Num], Field(min_length=1, max_length=4096)]]
ValuesOrNull = Optional[Union[Num, Annotated[list[NumOrNull], Field(min_length=1, max_length=4096)]]]
Text = Annotated[str, Field(max_length=100_000)]
MAX_PARAMS = 256


class _Open(BaseModel):
    """Known fields typed strictly; unknown ones are kept (newer writers may add fields)."""

    model_config = ConfigDict(strict=True, extra="allow")


class _Closed(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")


class PosteriorSummary(_Closed):
    median: Values
    p16: Values
    p84: Values
    std: Values
    p2_5: Values = Field(alias="p2.5")
    p97_5: Values = Field(alias="p97.5")


class ProfileLimits(_Closed):
    lower_1se: ValuesOrNull = None
    upper_1se: ValuesOrNull = None
    lower_2se: ValuesOrNull = None
    upper_2se: ValuesOrNull = None


class Parameter(_Closed):
    value: Values
    stderr: ValuesOrNull = None
    min: Num
    max: Num
    vary: bool
    per_channel: bool
    units: Text = ""
    init: ValuesOrNull = None
    at_bound: Optional[Annotated[list[Literal[-1, 0, 1]], Field(max_length=4096)]] = None
    posterior: Optional[PosteriorSummary] = None
    determined: Optional[bool] = None
    tradeoff: Optional[list[Text]] = None
    stderr_model: ValuesOrNull = None
    stderr_robust: ValuesOrNull = None
    profile: Optional[ProfileLimits] = None


class Solver(_Open):
    name: Text
    converged: bool
    iterations: int
    seconds: Num
    message: Text
    compile_seconds: Num = 0.0


class Data(_Open):
    path: Optional[Text] = None
    format: Optional[Text] = None
    samples: Annotated[int, Field(ge=0)]
    sha256: Optional[Text] = None


class Correlation(_Closed):
    names: list[Text]
    matrix: list[list[NumOrNull]]


class Diagnostics(_Open):
    walkers: int
    steps: int
    discard: int
    thin: Annotated[int, Field(ge=1)]
    acceptance_fraction: Num
    tau: list[Num]
    effective_samples: Num
    reduced_to: int
    full_samples: int
    chain: Optional[Text] = None
    meaning: Text = ""


class Posterior(_Open):
    diagnostics: Diagnostics
    correlation: Correlation
    noise_scale_log_sigma: dict[str, Num]


class Colour(_Open):
    """``extra.colour``: the colour settings a spectral fit was reduced with (every preset states them)."""
    space: Text
    illuminant: Text
    observer: Union[Text, int]
    adaptation: Text
    space_description: Text


class Spectral(_Open):
    method: Text
    bands: Optional[Annotated[int, Field(ge=1)]] = None


class Constrained(_Closed):
    name: Text
    bound: Num
    one_sided_95: Num
    text: Text
    profile: Optional[bool] = None  # the limit is the profile likelihood's (else the others held)


class Extra(_Open):
    posterior: Optional[Posterior] = None
    constrained: Optional[Annotated[list[Constrained], Field(max_length=4096)]] = None
    colour: Optional[Colour] = None
    spectral: Optional[Spectral] = None
    preset_fidelity: Optional[list[Text]] = None


class Noise(_Open):
    form: Literal["auto", "proportional", "additive", "sigma", "none"]
    a: Optional[Annotated[list[Num], Field(max_length=4096)]] = None
    b: Optional[Annotated[list[Num], Field(max_length=4096)]] = None
    notes: Optional[list[Text]] = None
    sigma_at: Optional[Text] = None
    reference: Optional[Annotated[dict[Annotated[str, Field(max_length=64)], Values], Field(max_length=256)]] = None


class Verdict(_Open):
    grade: Literal["good", "questionable", "inadequate"]
    reasons: list[Text] = []
    suggestions: list[Text] = []
    summary: Text = ""
    checks: dict[str, Union[NumOrNull, bool, Text]] = {}
    notes: list[Text] = []


class Plausibility(_Open):
    plausible: bool
    non_negative: bool
    reciprocal: bool
    energy_conserving: bool
    max_albedo: NumOrNull = None
    min_value: NumOrNull = None


class Timings(_Closed):
    stages: dict[Annotated[str, Field(max_length=64)], NumOrNull]
    compile: NumOrNull = None
    total: NumOrNull = None


class FitJSON(_Closed):
    schema_: Literal["fitter.fit/1"] = Field(alias="schema")
    model: Annotated[str, Field(min_length=1, max_length=1000)]
    formula: Text = ""
    channels: Annotated[list[Annotated[str, Field(min_length=1, max_length=64)]], Field(min_length=1,
                                                                                        max_length=4096)]
    colour_space: Optional[Text] = None
    parameters: Annotated[dict[str, Parameter], Field(min_length=1, max_length=MAX_PARAMS)]
    loss: Text
    loss_definition: Text = ""
    robust: Optional[Text] = None
    objective: NumOrNull = None
    metrics: dict[str, NumOrNull]
    solver: Solver
    data: Data
    provenance: dict[str, Optional[Text]]
    correlation: Optional[Correlation] = None
    warnings: list[Text] = []
    plausibility: Optional[Plausibility] = None
    conventions: dict[str, Union[Text, bool]] = {}
    extra: Optional[Extra] = None
    statistics: Optional[dict[str, NumOrNull]] = None
    noise: Optional[Noise] = None
    verdict: Optional[Verdict] = None
    timings: Optional[Timings] = None


def _where(loc) -> str:
    s = ""
    for part in loc:
        s += f"[{part}]" if isinstance(part, int) else (("." if s else "") + str(part))
    return s or "(top level)"


def validate_fit_json(d, source: str) -> dict:
    """``d`` if it is a valid fit result, else :class:`FitterError` naming the first bad field."""
    if not isinstance(d, dict):
        raise FitterError(f"{source}: not a fitter fit result (the top level is not a JSON object)")
    if d.get("schema") != "fitter.fit/1":
        raise FitterError(f"{source}: not a fitter fit result (schema {str(d.get('schema'))[:60]!r}, "
                          "expected 'fitter.fit/1')")
    try:
        FitJSON.model_validate(d)
    except ValidationError as e:
        err = e.errors()[0]
        more = f" (and {e.error_count() - 1} more)" if e.error_count() > 1 else ""
        raise FitterError(f"{source}: field {_where(err['loc'])}: {err['msg']}{more}") from None
    _check_meaning(d, source)
    return d


def _check_meaning(d: dict, source: str) -> None:
    from ..models.model import model_of

    C = len(d["channels"])
    params = d["parameters"]
    try:
        model = model_of(d["model"], C, [n for n, p in params.items() if p["per_channel"]])
    except FitterError as e:
        raise FitterError(f"{source}: field model: {e}") from None
    if set(params) != set(model.names):
        missing = sorted(set(model.names) - set(params))
        extra = sorted(set(params) - set(model.names))
        raise FitterError(f"{source}: field parameters: the model '{model.spec}' has parameters "
                          f"{', '.join(model.names)}" + (f"; missing {', '.join(missing)}" if missing else "")
                          + (f"; unknown {', '.join(extra)}" if extra else ""))
    for spec in model.params:
        p = params[spec.name]
        if p["per_channel"] != spec.per_channel:
            raise FitterError(f"{source}: field parameters.{spec.name}.per_channel: must be "
                              f"{'true' if spec.per_channel else 'false'} for this model")
        want = C if spec.per_channel else None
        fields = [(key, p.get(key)) for key in ("value", "stderr", "init", "stderr_model", "stderr_robust")]
        fields += [(f"profile.{key}", v) for key, v in (p.get("profile") or {}).items()]
        for key, v in fields:
            if v is None:
                continue
            n = len(v) if isinstance(v, list) else None
            if n != want:
                raise FitterError(f"{source}: field parameters.{spec.name}.{key}: expected "
                                  + (f"{want} values (one per channel)" if want else "one number")
                                  + f", got {n if n is not None else 'one number'}")
        if p["min"] > p["max"]:
            raise FitterError(f"{source}: field parameters.{spec.name}: min > max")
        # a value outside its bounds (a hand edit: alpha 0 or -0.5, kd 1e308) would reach a preset
        # as a NaN or a black lobe: the file's bounds and the model's own both hold
        lo, hi = max(p["min"], spec.lower), min(p["max"], spec.upper)
        values = p["value"] if isinstance(p["value"], list) else [p["value"]]
        for j, x in enumerate(values):
            if not lo <= x <= hi:
                at = f"[{j}]" if isinstance(p["value"], list) else ""
                raise FitterError(f"{source}: field parameters.{spec.name}.value{at}: {x:g} is outside its bounds "
                                  f"[{lo:g}, {hi:g}]")
    corr = d.get("correlation")
    if corr and (len(corr["matrix"]) != len(corr["names"]) or
                 any(len(row) != len(corr["names"]) for row in corr["matrix"])):
        raise FitterError(f"{source}: field correlation: the matrix is not {len(corr['names'])} x "
                          f"{len(corr['names'])}")
