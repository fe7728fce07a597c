"""Batch jobs: a YAML job file (:mod:`.schema`), its tasks (:mod:`.tasks`) and the runner
(:mod:`.runner`: manifest and resume, process pool or Dask, sweeps ranked by AIC/BIC)."""
from typing import TYPE_CHECKING

from ..runtime.lazy import attributes

if TYPE_CHECKING:  # what the lazy names are, for type checkers and editors
    from .runner import Summary, run_job
    from .schema import Job, json_schema, load_job
    from .tasks import Task, plan

__getattr__ = attributes(__name__, {"Summary": "runner", "run_job": "runner", "Job": "schema",
                                    "json_schema": "schema", "load_job": "schema", "Task": "tasks", "plan": "tasks"})

__all__ = ["Job", "Summary", "Task", "json_schema", "load_job", "plan", "run_job"]
