"""Batch jobs: a YAML job file (:mod:`.schema`), its tasks (:mod:`.tasks`) and the runner
(:mod:`.runner`: manifest and resume, process pool or Dask, sweeps ranked by AIC/BIC)."""
from .runner import Summary, run_job
from .schema import Job, json_schema, load_job
from .tasks import Task, plan

__all__ = ["Job", "Summary", "Task", "json_schema", "load_job", "plan", "run_job"]
