"""The batch job file: a pydantic schema (unknown keys forbidden) and a YAML loader that turns
every validation error into one line naming the file, line and YAML path, with the nearest valid
name where there is one::

    configs/job.yaml:14: inputs[3].model: unknown lobe 'blin-phong'; did you mean 'blinn-phong'? ...

Paths in a job file are relative to the job file's folder.  YAML is read with the safe loader only.
"""
from __future__ import annotations

import glob as globmod
from pathlib import Path
from typing import Literal, Optional, Union

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..errors import FitterError, InputError, suggest

Observer = Literal["2", "10"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _check_model(spec: str) -> str:
    from ..models.model import parse_model

    try:
        parse_model(spec, 3)
    except FitterError as e:
        raise ValueError(str(e)) from None
    return spec


def _check_in(kind: str, registry):
    def check(name):
        if name is not None and name not in registry:
            close = suggest(name, list(registry))
            raise ValueError(f"unknown {kind} '{name}'" + (f"; did you mean '{close}'?" if close else "") +
                             f" (known: {', '.join(sorted(registry))})")
        return name
    return check


class Spectral(_Strict):
    """How spectral inputs become RGB (see `brdf-fit fit --help`)."""

    method: Literal["reduce-first", "per-band"] = "reduce-first"
    space: str = "sRGB"
    illuminant: str = "D65"
    observer: Observer = "2"
    adaptation: str = "Bradford"

    @model_validator(mode="after")
    def _valid(self):
        from ..colour import ColourSettings

        try:
            ColourSettings(self.space, self.illuminant, self.observer, self.adaptation)
        except FitterError as e:
            raise ValueError(str(e)) from None
        return self


class Mcmc(_Strict):
    walkers: int = Field(32, ge=4)
    steps: int = Field(2000, ge=10)
    seed: int = 0


class Settings(_Strict):
    """What one fit does.  Every key may be set in ``defaults`` and overridden per input."""

    model: Optional[str] = Field(None, description="model spec, e.g. lambert+ggx*fresnel")
    models: Optional[list[str]] = Field(None, description="a model sweep: fit each, rank them")
    loss: Optional[str] = None
    noise: Optional[Literal["auto", "proportional", "additive", "sigma", "none"]] = Field(
        None, description="noise model: auto (estimate sigma^2 = a^2 + (b rho)^2, or the file's sigma), "
                          "proportional, additive, sigma, none")
    solver: Optional[str] = None
    robust: Optional[Literal["huber", "cauchy"]] = None
    f_scale: Optional[float] = Field(None, gt=0)
    fix: Optional[dict[str, Union[float, list[float]]]] = None
    starts: Optional[int] = Field(None, ge=1)
    uncertainty: Optional[Literal["none", "laplace", "mcmc"]] = None
    mcmc: Optional[Mcmc] = None
    exports: Optional[list[str]] = Field(None, description="preset formats: vex, rsl, osl, mtlx, mitsuba, json, merl")
    report: Optional[bool] = None
    spectral: Optional[Spectral] = None
    format: Optional[str] = Field(None, description="force the input format (see `brdf-fit formats`)")
    options: Optional[dict[str, str]] = Field(None, description="reader options, as -O KEY=VALUE")

    @field_validator("model")
    @classmethod
    def _model(cls, v):
        return None if v is None else _check_model(v)

    @field_validator("models")
    @classmethod
    def _models(cls, v):
        if v is not None:
            if not v:
                raise ValueError("a sweep needs at least one model")
            for spec in v:
                _check_model(spec)
        return v

    @field_validator("loss", "solver", "format")
    @classmethod
    def _registered(cls, v, info):
        from ..fit.losses import LOSSES
        from ..fit.solvers import SOLVERS
        from ..io import FORMATS

        registry = {"loss": LOSSES, "solver": SOLVERS, "format": FORMATS}[info.field_name]
        return _check_in(info.field_name, registry)(v)

    @field_validator("exports")
    @classmethod
    def _exports(cls, v):
        from ..presets import PRESETS

        for name in v or ():
            _check_in("preset format", PRESETS)(name)
        return v


class Input(Settings):
    path: str = Field(..., description="a file or a glob (relative to the job file)")
    name: Optional[str] = Field(None, description="output name (one file only; default from the template)")


class Output(_Strict):
    dir: str = Field("out", description="output folder (relative to the job file)")
    name: str = Field("{stem}", description="name template: {stem}, {model}, {index}; a sweep appends "
                                            "-{model} unless {model} is used")


class Job(_Strict):
    """A batch job: defaults, inputs, output, execution."""

    version: Literal[1] = 1
    description: str = ""
    defaults: Settings = Settings()
    inputs: list[Input] = Field(..., min_length=1)
    output: Output = Output()
    rank_by: str = Field("aic", description="sweep ranking: aic, bic or a metric (ngan, log, cuberoot, "
                                            "relative, l2); lower is better")
    executor: Literal["local", "dask"] = "local"
    workers: Optional[int] = Field(None, ge=1, description="default: the machine's cores")
    scheduler: Optional[str] = Field(None, description="Dask scheduler address, e.g. tcp://host:8786")
    vmap: bool = Field(False, description="fit inputs that share every setting in one vmapped solve (lm)")
    vmap_group: int = Field(8, ge=2)

    @field_validator("rank_by")
    @classmethod
    def _rank(cls, v):
        from ..fit.losses import METRICS

        return _check_in("ranking", ("aic", "bic", *METRICS))(v)


# -- YAML with line numbers -------------------------------------------------------------------
def _lines(node, path=(), out=None):
    """{yaml path tuple: 1-based line} for every node, keys included."""
    out = {} if out is None else out
    out[path] = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            key = k.value
            out[path + (key,)] = k.start_mark.line + 1
            _lines(v, path + (key,), out)
            out[path + (key,)] = k.start_mark.line + 1
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            _lines(v, path + (i,), out)
    return out


def _dotted(loc) -> str:
    s = ""
    for part in loc:
        s += f"[{part}]" if isinstance(part, int) else (("." if s else "") + str(part))
    return s or "(top level)"


def _message(err, model_cls) -> str:
    msg = err["msg"]
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
    if err["type"] == "extra_forbidden":
        key = str(err["loc"][-1])
        known = _fields_at(model_cls, err["loc"][:-1])
        close = suggest(key, known) if known else None
        msg = f"unknown key '{key}'" + (f"; did you mean '{close}'?" if close else "") + \
              (f" (known: {', '.join(known)})" if known else "")
    elif err["type"] == "missing":
        msg = "required key is missing"
    elif "input" in err and err["type"] not in ("value_error",) and not isinstance(err["input"], (dict, list)):
        msg += f" (got {err['input']!r})"
    return msg


def _fields_at(model_cls, loc):
    """Field names of the pydantic model at ``loc`` (for suggestions)."""
    cls = model_cls
    for part in loc:
        if isinstance(part, int):
            continue
        f = getattr(cls, "model_fields", {}).get(part)
        if f is None:
            return []
        ann = f.annotation
        for cand in (ann, *getattr(ann, "__args__", ())):
            for sub in (cand, *getattr(cand, "__args__", ())):
                if isinstance(sub, type) and issubclass(sub, BaseModel):
                    cls = sub
                    break
    return sorted(getattr(cls, "model_fields", {}))


def load_job(path) -> Job:
    """Read and validate a job file; any problem is one :class:`InputError` line."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such job file")
    text = path.read_text(encoding="utf-8")
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        raise InputError(path, f"invalid YAML: {getattr(e, 'problem', None) or e}",
                         line=mark.line + 1 if mark else None) from None
    if not isinstance(data, dict):
        raise InputError(path, "a job file is a mapping with at least 'inputs'", line=1)
    lines = _lines(node) if node is not None else {}
    try:
        job = Job.model_validate(data)
    except ValidationError as e:
        errs = e.errors()
        first = errs[0]
        loc = tuple(first["loc"])
        line = next((lines[loc[:i]] for i in range(len(loc), -1, -1) if loc[:i] in lines), None)
        more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
        raise InputError(path, f"{_dotted(loc)}: {_message(first, Job)}{more}", line=line) from None
    base = path.resolve().parent
    for i, inp in enumerate(job.inputs):
        matches = expand(base, inp.path)
        if not matches:
            what = "glob matches no file" if globmod.has_magic(inp.path) else "no such file"
            raise InputError(path, f"inputs[{i}].path: {what}: '{inp.path}' (relative to {base})",
                             line=lines.get(("inputs", i, "path")))
        if inp.name is not None and len(matches) > 1:
            raise InputError(path, f"inputs[{i}].name: a name is for one file, but '{inp.path}' matches "
                                   f"{len(matches)}; use output.name instead", line=lines.get(("inputs", i, "name")))
    return job


def expand(base: Path, pattern: str) -> list[Path]:
    p = Path(pattern).expanduser()
    full = p if p.is_absolute() else base / p
    if globmod.has_magic(pattern):
        return sorted(Path(x) for x in globmod.glob(str(full), recursive=True) if Path(x).is_file())
    return [full] if full.is_file() else []


def json_schema() -> dict:
    return Job.model_json_schema()
