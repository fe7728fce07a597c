"""Batch tasks: the plan (one task per input file and model) and the work each one does.

The work functions are top-level and take plain dicts, so a process pool or a Dask cluster can
run them with nothing but the installed package.  Inputs are read and outputs written by path:
a cluster's workers must see the job's folders (a shared filesystem, as clusters have).  Every
output is written atomically by :mod:`fitter.runtime.atomic`.
"""
from __future__ import annotations

import datetime
import functools
import hashlib
import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import FitterError, InputError
from ..runtime.naming import confined, identifier, safe_name, stem_of
from .schema import Job, expand

TASK_SCHEMA = "fitter.batch.task/1"


@dataclass(frozen=True)
class Task:
    name: str  # output stem, safe and unique within the job
    input: str  # absolute path
    label: str  # the input as the job file names it (for messages)
    group: str  # tasks of one input in a sweep share a group (ranked together)
    out_dir: str
    settings: dict  # fully resolved (every default applied)
    command: str

    @property
    def config_hash(self) -> str:
        blob = json.dumps({"schema": TASK_SCHEMA, "settings": self.settings, "name": self.name},
                          sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    @property
    def result_path(self) -> Path:
        return confined(self.out_dir, self.name + ".fit.json")

    def to_dict(self) -> dict:
        """What a worker gets: plain data only."""
        return {**asdict(self), "result_path": str(self.result_path)}


def model_tag(spec: str) -> str:
    """A model spec as a file-name part: ``+`` becomes ``_``, ``*`` becomes ``-``
    (``lambert+ggx*dielectric`` -> ``lambert_ggx-dielectric``), so the terms stay readable."""
    return safe_name(spec.replace("+", "_").replace("*", "-"))


def _resolve(job: Job, inp) -> tuple[dict, list[str], bool]:
    """The input's complete settings (job defaults, then the input's own), its models and whether
    they form a sweep.  Every default comes from :class:`fitter.settings.FitSettings`."""
    from ..settings import merged

    layers = [layer.model_dump(exclude_none=True, exclude={"path", "name"}) for layer in (job.defaults, inp)]
    sweep = bool(layers[0].get("models"))
    if "models" in layers[1]:
        models, sweep = layers[1]["models"], True
    elif "model" in layers[1]:
        models, sweep = [layers[1]["model"]], False  # an input's own model overrides a default sweep
    else:
        models = layers[0].get("models") or [layers[0].get("model")]
    for layer in layers:
        layer.pop("models", None)
        layer.pop("model", None)
    settings = merged(*layers).model_dump()
    models = [m or settings["model"] for m in models]
    return settings, list(dict.fromkeys(models)), sweep and len(models) > 0


def plan(job: Job, job_path, command: str = "brdf-fit batch") -> list[Task]:
    """Every (input file, model) pair of the job, named by the template, names checked unique."""
    job_path = Path(job_path)
    base = job_path.resolve().parent
    out_dir = Path(job.output.dir).expanduser()
    out_dir = (out_dir if out_dir.is_absolute() else base / out_dir).resolve()
    tasks: list[Task] = []
    seen: dict[tuple[str, str], tuple[str, str]] = {}  # (file, name) or (preset, identifier) -> (input, name)
    index = 0
    for i, inp in enumerate(job.inputs):
        settings, models, sweep = _resolve(job, inp)
        for f in expand(base, inp.path):
            for spec in models:
                stem = inp.name or stem_of(f)
                try:
                    name = job.output.name.format(stem=stem, model=model_tag(spec), index=index)
                except (KeyError, IndexError, ValueError) as e:
                    raise InputError(job_path, f"output.name: bad template '{job.output.name}' ({e}); "
                                               "fields are {stem}, {model}, {index}") from None
                if sweep and "{model}" not in job.output.name:
                    name += "-" + model_tag(spec)
                name = safe_name(name)
                confined(out_dir, name + ".fit.json")  # refuses anything outside the output folder
                # the presets are named by the identifier: 'a-b' and 'a_b' would share fitter_a_b.osl
                for taken in (("file", name), ("preset", identifier(name))):
                    if taken in seen:
                        other, same = seen[taken]
                        what = f"output name '{name}'" + (f" and '{same}' share the preset name '{identifier(name)}'"
                                                          if same != name else " is used twice")
                        raise InputError(job_path, f"inputs[{i}]: {what} ({other} and {f.name}); put {{index}} or "
                                                   "{model} in output.name, or rename one")
                seen["file", name] = seen["preset", identifier(name)] = (f.name, name)
                group = safe_name(stem if sweep else name)
                tasks.append(Task(name, str(f.resolve()), inp.path, group, str(out_dir),
                                  {**settings, "model": spec}, command))
                index += 1
    return tasks


# -- the work -----------------------------------------------------------------------------------
def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")


def _settings(t: dict):
    from ..settings import FitSettings

    return FitSettings.model_validate(t["settings"])


def _entry(t: dict, outcome, started: str, t0: float) -> dict:
    """The manifest record of a finished task."""
    result = outcome.result
    rep = outcome.report
    return {"name": t["name"], "status": "done", "started": started, "finished": _now(),
            "seconds": time.perf_counter() - t0, "outputs": [str(p) for p in outcome.files],
            "metrics": result.metrics, "objective": result.objective,
            "model": result.model, "warnings": list(result.warnings),
            "thumbnail": str(rep.thumbnail) if rep is not None and rep.thumbnail else None,
            "aic": result.aic, "bic": result.bic, "redchi": result.redchi,
            "typical_error": result.typical_error,
            "verdict": (result.verdict or {}).get("grade"),
            "verdict_summary": (result.verdict or {}).get("summary"),
            "verdict_notes": list((result.verdict or {}).get("notes") or []),
            "report": (t["name"] + ".report.html") if rep is not None else None}


def _failed(t: dict, e: BaseException, started: str, t0: float) -> dict:
    msg = str(e) if isinstance(e, FitterError) else f"internal error: {type(e).__name__}: {e}"
    return {"name": t["name"], "status": "failed", "started": started, "finished": _now(),
            "seconds": time.perf_counter() - t0, "message": msg.splitlines()[0] if msg else type(e).__name__,
            "model": t["settings"]["model"]}


def run_task(t: dict) -> dict:
    """Fit one task end to end (:func:`fitter.workflow.run`); never raises for bad input (the
    outcome says ``failed``)."""
    from ..runtime.timing import recording
    from ..workflow import run

    started, t0 = _now(), time.perf_counter()
    try:
        with recording():  # the task's stages go into its fit JSON
            outcome = run(t["input"], _settings(t), t["out_dir"], t["name"], command=t["command"],
                          fit_path=t["result_path"])
        return _entry(t, outcome, started, t0)
    except Exception as e:  # one bad input fails alone
        return _failed(t, e, started, t0)


@functools.cache
def tune_allocator() -> bool:
    """Undo a fixed glibc trim threshold in this worker, once: Dask's nanny starts every worker
    with ``MALLOC_TRIM_THRESHOLD_=65536``, and any fixed trim threshold also fixes glibc's mmap
    threshold at 128 KiB, so every data-sized temporary (26 MB for a MERL table's values) became
    a fresh mapping, faulted in page by page and unmapped again, and a fit ran at less than half
    its speed.  Arrays up to 64 MiB then come from the heap again, which keeps up to 1 GiB free before
    trimming (more resident memory between tasks, for a fit at full speed).  True when it acted."""
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ or not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's mallopt parameters
        return bool(libc.mallopt(m_mmap_threshold, 64 << 20)) and bool(libc.mallopt(m_trim_threshold, 1 << 30))
    except (OSError, AttributeError):  # not glibc
        return False


def run_group(tasks: list[dict]) -> list[dict]:
    """Tasks run one after another in one worker call (each by :func:`run_task`)."""
    tune_allocator()
    return [run_task(t) for t in tasks]


