"""Batch tasks: the plan (one task per input file and model) and the work each one does.

The work functions are top-level and take plain dicts, so a process pool or a Dask cluster can
run them with nothing but the installed package.  Inputs are read and outputs written by path:
a cluster's workers must see the job's folders (a shared filesystem, as clusters have).  Every
output is written atomically by :mod:`fitter.atomic`.
"""
from __future__ import annotations

import datetime
import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import FitterError, InputError
from ..naming import confined, safe_name, stem_of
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
    return safe_name(spec.replace("+", "_").replace("*", "x"))


DEFAULTS = {"loss": None, "noise": "auto", "solver": None, "robust": None, "f_scale": 1.0, "fix": {}, "starts": 1,
            "uncertainty": "laplace", "mcmc": {"walkers": 32, "steps": 2000, "seed": 0}, "exports": [],
            "report": False, "spectral": {"method": "reduce-first", "space": "sRGB", "illuminant": "D65",
                                          "observer": "2", "adaptation": "Bradford"},
            "format": None, "options": {}}


def _resolve(job: Job, inp) -> tuple[dict, list[str], bool]:
    from ..fit import DEFAULT_LOSS, DEFAULT_MODEL, DEFAULT_SOLVER

    s = dict(DEFAULTS)
    for layer in (job.defaults, inp):
        for k, v in layer.model_dump(exclude_none=True, exclude={"path", "name"}).items():
            s[k] = v
    s["loss"] = s["loss"] or DEFAULT_LOSS
    s["solver"] = s["solver"] or DEFAULT_SOLVER
    sweep = "models" in s and bool(s["models"])
    if "models" in inp.model_dump(exclude_none=True):
        models = inp.models
    elif inp.model is not None:
        models, sweep = [inp.model], False  # an input's own model overrides a default sweep
    else:
        models = s.get("models") or [s.get("model") or DEFAULT_MODEL]
    s.pop("models", None)
    s.pop("model", None)
    return s, list(dict.fromkeys(models)), sweep


def plan(job: Job, job_path, command: str = "brdf-fit batch") -> list[Task]:
    """Every (input file, model) pair of the job, named by the template, names checked unique."""
    job_path = Path(job_path)
    base = job_path.resolve().parent
    out_dir = Path(job.output.dir).expanduser()
    out_dir = (out_dir if out_dir.is_absolute() else base / out_dir).resolve()
    tasks: list[Task] = []
    seen: dict[str, str] = {}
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
                if name in seen:
                    raise InputError(job_path, f"inputs[{i}]: output name '{name}' is used twice ({seen[name]} "
                                               f"and {f.name}); put {{index}} or {{model}} in output.name")
                seen[name] = f.name
                group = safe_name(stem if sweep else name)
                tasks.append(Task(name, str(f.resolve()), inp.path, group, str(out_dir),
                                  {**settings, "model": spec}, command))
                index += 1
    return tasks


def file_sha256(path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


# -- the work -----------------------------------------------------------------------------------
def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")


def _load(t: dict):
    from ..io import load

    s = t["settings"]
    return load(t["input"], s["format"], s["options"])


def _fit_kwargs(t: dict) -> dict:
    s = t["settings"]
    return dict(model=s["model"], loss=s["loss"], solver=s["solver"], noise=s.get("noise", "auto"),
                fix=s["fix"] or None,
                robust=s["robust"], f_scale=s["f_scale"], starts=s["starts"], command=t["command"])


def _spectral_fit(t: dict, m):
    """``(result, measurement the result describes)`` for a spectral input, else ``(None, m)``."""
    from ..colour import ColourSettings
    from ..spectral import fit_spectral_with_data, is_spectral

    if not is_spectral(m):
        return None, m
    sp = t["settings"]["spectral"]
    cs = ColourSettings(sp["space"], sp["illuminant"], sp["observer"], sp["adaptation"])
    return fit_spectral_with_data(m, sp["method"], cs, **_fit_kwargs(t))


def check_posterior_data(result, m) -> None:
    """A posterior needs the data the parameters were fitted to: not so after a per-band fit."""
    if tuple(m.channels) != tuple(result.channels):
        raise FitterError("uncertainty mcmc needs the data the parameters were fitted to; a per-band "
                          "spectral fit's RGB parameters are reduced, not fitted: use spectral method "
                          "reduce-first for a posterior")


def _finish_task(t: dict, m, result, started: str, t0: float) -> dict:
    """Uncertainty, the fit JSON, presets and the report for one fitted task."""
    import dataclasses

    from ..atomic import write_text

    s = t["settings"]
    out_dir = Path(t["out_dir"])
    name = t["name"]
    if s["uncertainty"] == "none":
        result = dataclasses.replace(result, correlation={"names": [], "matrix": []},
                                     parameters={n: dataclasses.replace(p, stderr=None)
                                                 for n, p in result.parameters.items()})
    elif s["uncertainty"] == "mcmc":
        check_posterior_data(result, m)
        from ..uncertainty import attach, sample_posterior
        from ..uncertainty.plots import corner_plot

        mc = s["mcmc"]
        post = sample_posterior(m, result, walkers=mc["walkers"], steps=mc["steps"], seed=mc["seed"],
                                chain_path=confined(out_dir, name + ".chain.npz"), progress=False)
        corner_plot(post, confined(out_dir, name + ".corner.png"))
        result = attach(result, post)
    outputs = []
    presets = []
    if s["exports"]:
        from ..presets import export

        presets = export(result, s["exports"], out_dir, name)
    thumb = None
    if s["report"]:
        from ..report import build_report

        rep = build_report(result, m, out_dir, name, presets=presets)
        outputs += [str(rep.html)]
        thumb = str(rep.thumbnail) if rep.thumbnail else None
    # the fit JSON last: its presence (with the manifest) is what marks the task done
    write_text(t["result_path"], result.dumps())
    outputs = [t["result_path"]] + [str(p) for p in presets] + outputs
    k = sum(int(np.size(p.value)) for p in result.parameters.values() if p.vary)
    return {"name": name, "status": "done", "started": started, "finished": _now(),
            "seconds": time.perf_counter() - t0, "outputs": outputs, "metrics": result.metrics,
            "objective": result.objective, "n_residuals": int(result.data["samples"]) * len(result.channels),
            "n_params": k, "model": result.model, "warnings": list(result.warnings), "thumbnail": thumb,
            "aic": result.aic, "bic": result.bic, "redchi": result.redchi,
            "verdict": (result.verdict or {}).get("grade"),
            "verdict_summary": (result.verdict or {}).get("summary"),
            "report": (name + ".report.html") if s["report"] else None}


def _failed(t: dict, e: BaseException, started: str, t0: float) -> dict:
    msg = str(e) if isinstance(e, FitterError) else f"internal error: {type(e).__name__}: {e}"
    return {"name": t["name"], "status": "failed", "started": started, "finished": _now(),
            "seconds": time.perf_counter() - t0, "message": msg.splitlines()[0] if msg else type(e).__name__,
            "model": t["settings"]["model"]}


def run_task(t: dict) -> dict:
    """Fit one task end to end; never raises for bad input (the outcome says ``failed``)."""
    from ..fit import fit

    started, t0 = _now(), time.perf_counter()
    try:
        m = _load(t)
        result, m = _spectral_fit(t, m)
        if result is None:
            result = fit(m, **_fit_kwargs(t))
        return _finish_task(t, m, result, started, t0)
    except Exception as e:  # one bad input fails alone
        return _failed(t, e, started, t0)


def run_group(tasks: list[dict]) -> list[dict]:
    """Several tasks with identical settings: one vmapped solve where possible (``vmap: true``)."""
    if len(tasks) == 1:
        return [run_task(tasks[0])]
    from ..fit import fit_batch
    from ..spectral import is_spectral

    started, t0 = _now(), time.perf_counter()
    loaded, outcomes = [], {}
    for t in tasks:
        try:
            m = _load(t)
            if is_spectral(m):
                outcomes[t["name"]] = run_task(t)
            else:
                loaded.append((t, m))
        except Exception as e:
            outcomes[t["name"]] = _failed(t, e, started, t0)
    if loaded:
        kw = _fit_kwargs(loaded[0][0])
        try:
            results = fit_batch([m for _, m in loaded], kw["model"], kw["loss"], noise=kw["noise"], fix=kw["fix"],
                                robust=kw["robust"], f_scale=kw["f_scale"], command=kw["command"])
        except Exception:  # the batched solve failed as a whole: fit one by one, so each fails alone
            results = [None] * len(loaded)
        for (t, m), r in zip(loaded, results, strict=False):
            if r is None:
                outcomes[t["name"]] = run_task(t)
                continue
            try:
                outcomes[t["name"]] = _finish_task(t, m, r, started, t0)
            except Exception as e:
                outcomes[t["name"]] = _failed(t, e, started, t0)
    return [outcomes[t["name"]] for t in tasks]
