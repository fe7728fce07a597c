"""The batch job file: a pydantic schema (unknown keys forbidden) and a YAML loader that turns
every validation error into one line naming the file, line and YAML path, with the nearest valid
name where there is one::

    configs/job.yaml:14: inputs[3].model: unknown lobe 'blin-phong'; did you mean 'blinn-phong'? ...

Paths in a job file are relative to the job file's folder.  YAML is read with the safe loader only.
"""
from __future__ import annotations

import glob as globmod
import os
from pathlib import Path
from typing import Literal, Optional

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ..errors import InputError, suggest
from ..settings import Mcmc, Spectral, check_in, layer_model  # noqa: F401  (re-exported for the schema)

Settings = layer_model("Settings")


class Input(Settings):
    path: str = Field(..., description="a file or a glob (relative to the job file)")
    name: Optional[str] = Field(None, description="output name (one file only; default from the template)")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Output(_Strict):
    dir: str = Field("out", description="output folder (relative to the job file)")
    name: str = Field("{stem}", description="name template: {stem}, {model}, {index}; a sweep appends "
                                            "-{model} unless {model} is used")

    @field_validator("name")
    @classmethod
    def _template(cls, v):
        """Only the documented fields, plain: no format spec, conversion or attribute access (a width
        of 3.5e9 would allocate 3.5 GB; ``{stem.__class__}`` would reach into objects)."""
        import string

        try:
            parts = list(string.Formatter().parse(v))
        except ValueError as e:
            raise ValueError(f"bad template: {e}") from None
        for _, field_name, spec, conversion in parts:
            if field_name is None:
                continue
            if field_name not in ("stem", "model", "index") or spec or conversion:
                shown = "{" + field_name + (f"!{conversion}" if conversion else "") + (f":{spec}" if spec else "") + "}"
                raise ValueError(f"template field {shown} is not allowed: use {{stem}}, {{model}} or {{index}}, "
                                 "without format specs")
        return v


class Job(_Strict):
    """A batch job: defaults, inputs, output, execution."""

    version: Literal[1] = 1
    description: str = ""
    defaults: Settings = Field(default_factory=lambda: Settings())  # pyright: ignore[reportInvalidTypeForm]  (built by layer_model)
    inputs: list[Input] = Field(..., min_length=1, description="input files: `- a.csv` (a path or a glob) or "
                                                               "`- {path: a.csv, model: ...}`")
    output: Output = Field(default_factory=lambda: Output())  # pyright: ignore[reportCallIssue]
    rank_by: str = Field("aic", description="sweep ranking: aic, bic or a metric (ngan, log, cuberoot, "
                                            "relative, l2); lower is better")
    executor: Literal["local", "dask"] = "local"
    workers: Optional[int] = Field(None, ge=1, description="default: the machine's cores")
    scheduler: Optional[str] = Field(None, description="Dask scheduler address, e.g. tcp://host:8786")
    vmap: bool = Field(False, description="refused when true: every input is fitted by the one pipeline")

    @field_validator("inputs", mode="before")
    @classmethod
    def _plain_paths(cls, v):
        """``inputs: [a.csv, "in/*.csv"]``: a plain string is the entry's path."""
        return [{"path": x} if isinstance(x, str) else x for x in v] if isinstance(v, list) else v

    @field_validator("vmap")
    @classmethod
    def _one_pipeline(cls, v):
        if v:
            raise ValueError("vmap: true is not offered: every input is fitted by fitter's one pipeline, which "
                             "honours untie, init and the noise model's rounds (a lock-step vmapped solve skipped "
                             "them); remove the key")
        return v

    @field_validator("rank_by")
    @classmethod
    def _rank(cls, v):
        from ..fit.losses import METRICS

        return check_in("ranking", ("aic", "bic", *METRICS))(v)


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


def _duplicate_key(node, path=()):
    """``(yaml path, key, line)`` of the first key repeated in a mapping, or None."""
    if isinstance(node, yaml.MappingNode):
        seen = set()
        for k, v in node.value:
            if k.value in seen:
                return path, k.value, k.start_mark.line + 1
            seen.add(k.value)
            found = _duplicate_key(v, path + (k.value,))
            if found:
                return found
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            found = _duplicate_key(v, path + (i,))
            if found:
                return found
    return None


_UNION_TAGS = ("float", "int", "str", "bool")  # pydantic names the branch of a Union it tried


def _dotted(loc) -> str:
    s = ""
    for part in loc:
        if isinstance(part, str) and (part in _UNION_TAGS or part.startswith(("list[", "function-"))):
            continue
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
    from ..io._parsing import safe_yaml

    data, node = safe_yaml(path)
    if not isinstance(data, dict):
        raise InputError(path, "a job file is a mapping with at least 'inputs'", line=1)
    lines = _lines(node) if node is not None else {}
    dup = _duplicate_key(node) if node is not None else None
    if dup is not None:
        raise InputError(path, f"{_dotted(dup[0])}: key '{dup[1]}' appears twice (YAML would silently keep the "
                               "last one)", line=dup[2])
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
        try:
            matches = expand(base, inp.path)
        except GlobError as e:
            raise InputError(path, f"inputs[{i}].path: {e}", line=lines.get(("inputs", i, "path"))) from None
        if not matches:
            what = "glob matches no file" if globmod.has_magic(inp.path) else "no such file"
            raise InputError(path, f"inputs[{i}].path: {what}: '{inp.path}' (relative to {base})",
                             line=lines.get(("inputs", i, "path")))
        if inp.name is not None and len(matches) > 1:
            raise InputError(path, f"inputs[{i}].name: a name is for one file, but '{inp.path}' matches "
                                   f"{len(matches)}; use output.name instead", line=lines.get(("inputs", i, "name")))
    return job


MAX_GLOB_FILES = 100_000  # files one input's glob may match
MAX_GLOB_SECONDS = 20.0  # and the time it may take to list them
SYSTEM_FOLDERS = ("/proc", "/sys", "/dev")


class GlobError(ValueError):
    pass


def expand(base: Path, pattern: str) -> list[Path]:
    """The files ``pattern`` names (a path or a glob, relative to ``base``), bounded: a glob that
    walks a system folder, matches more than ``MAX_GLOB_FILES`` files or takes more than
    ``MAX_GLOB_SECONDS`` to list raises :class:`GlobError` instead of running on (a recursive
    glob over /proc never ends)."""
    import time

    p = Path(pattern).expanduser()
    full = p if p.is_absolute() else base / p
    if not globmod.has_magic(pattern):
        return [full] if full.is_file() else []
    root = Path(os.path.abspath(str(full).split("*")[0].split("?")[0].split("[")[0] or "/"))
    if any(root == Path(d) or Path(d) in root.parents for d in SYSTEM_FOLDERS):
        raise GlobError(f"'{pattern}' walks a system folder ({root}): not measurement data")
    out, t0 = [], time.monotonic()
    for i, x in enumerate(globmod.iglob(str(full), recursive=True)):
        if i % 256 == 0 and time.monotonic() - t0 > MAX_GLOB_SECONDS:
            raise GlobError(f"'{pattern}' was still being listed after {MAX_GLOB_SECONDS:g} s: narrow it")
        if Path(x).is_file():
            out.append(Path(x))
            if len(out) > MAX_GLOB_FILES:
                raise GlobError(f"'{pattern}' matches more than {MAX_GLOB_FILES:,} files: narrow it")
    return sorted(out)


def json_schema() -> dict:
    return Job.model_json_schema()
