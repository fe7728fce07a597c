"""Running a job: the manifest (resume), the executors (in-process, process pool, Dask), progress,
sweep ranking (AIC/BIC or a metric) and the batch index page.

Nothing finished is lost: every output is written atomically by the worker; the manifest
(``OUT/manifest.json``, written atomically by the driver after each task) records for each task
the input's sha256, the task's configuration hash, its status, start and finish times and its
outputs.  A rerun skips every task whose record says done with matching hashes and whose fit JSON
is still there and parses; ``force`` recomputes all.  Stale temporary files (``.NAME.*.tmp``, left
by a killed run) are removed on start.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import FitterError
from ..fit.result import dumps_strict, ranked
from ..runtime.atomic import file_sha256, write_text
from ..runtime.naming import inside
from .schema import Job
from .tasks import Task, plan, run_group

MANIFEST = "manifest.json"
MANIFEST_SCHEMA = "fitter.batch.manifest/1"


class Manifest:
    def __init__(self, out_dir: Path):
        self.path = Path(out_dir) / MANIFEST
        self.tasks: dict[str, dict] = {}
        self.notes: list[str] = []
        if self.path.exists():
            try:
                d = json.loads(self.path.read_text())
                tasks = d.get("tasks") if isinstance(d, dict) else None
                if not isinstance(tasks, dict):
                    raise ValueError("it holds no table of tasks")
                # an entry that is not a record (an edit) is a task to compute again, not a crash
                self.tasks = {str(k): v for k, v in tasks.items() if isinstance(v, dict)}
            except (OSError, ValueError, RecursionError) as e:
                self.notes.append(f"manifest {self.path} unreadable ({e}); every task will be recomputed")

    def up_to_date(self, task: Task, input_sha: str) -> bool:
        """Whether the task's recorded result still stands: done with this input and configuration,
        its fit JSON loads and validates as a fit of the task's model, and every other file it
        wrote is still there (a fit JSON replaced by ``{}``, or a deleted preset, is computed again)."""
        from ..fit.result import FitResult

        e = self.tasks.get(task.name)
        if not e or e.get("status") != "done" or e.get("input_sha256") != input_sha or \
                e.get("config_sha256") != task.config_hash:
            return False
        try:
            FitResult.load(task.result_path)
        except FitterError:
            return False
        outputs = e.get("outputs")
        return isinstance(outputs, list) and all(_present(Path(task.out_dir), p) for p in outputs)

    def record(self, task: Task, input_sha: str, outcome: dict) -> None:
        self.tasks[task.name] = {"input": task.input, "input_sha256": input_sha, "config_sha256": task.config_hash,
                                 "model": task.settings["model"], "group": task.group, **outcome}

    def save(self, job_path) -> None:
        write_text(self.path, dumps_strict({"schema": MANIFEST_SCHEMA, "job": str(job_path), "tasks": self.tasks},
                                           indent=1))


def _present(out_dir: Path, path) -> bool:
    """Whether ``path`` (an output a manifest records) is a non-empty file inside ``out_dir``."""
    found = inside(out_dir, path) if isinstance(path, str) else None
    try:
        return found is not None and found.stat().st_size > 0
    except OSError:
        return False


def _keep_going(summary, what: str, fn, *args) -> None:
    """``fn(*args)``; a filesystem error (a full disk) becomes a note in the summary, so the run still
    ends with its table and exit code; the previous file stays whole (writes are atomic)."""
    try:
        fn(*args)
    except OSError as e:
        note = f"{what} not written: {e.strerror or e}"
        if note not in summary.write_errors:
            summary.write_errors.append(note)
            summary.notes.append(note)


@dataclass
class Summary:
    tasks: list[Task]
    status: dict  # name -> "done" | "cached" | "failed" | "would run" | "up to date" | "not run"
    entries: dict  # name -> manifest entry
    out_dir: Path
    interrupted: bool = False
    seconds: float = 0.0
    notes: list = field(default_factory=list)
    aborted: str | None = None  # why the run stopped early without an interrupt (no Dask worker left)
    write_errors: list = field(default_factory=list)  # the run's own files it could not write (a full disk)
    title: str = ""  # the job's description (or its file name), for the index page
    sweeps: dict = field(default_factory=dict)  # input file name -> its sweep overlay (png), for the index page

    @property
    def failures(self) -> list[tuple[str, str]]:
        return [(n, self.entries.get(n, {}).get("message", "")) for n, s in self.status.items() if s == "failed"]

    @property
    def exit_code(self) -> int:
        return 130 if self.interrupted else (1 if self.failures or self.aborted or self.write_errors else 0)


# -- ranking ------------------------------------------------------------------------------------
def information_criteria(entry: dict) -> tuple[float, float]:
    """AIC and BIC: the fit's own (``FitResult.statistics``, the one formula, from the Gaussian
    log-likelihood with each model's noise estimate); an entry without finite ones ranks last."""
    aic, bic = entry.get("aic"), entry.get("bic")
    if isinstance(aic, (int, float)) and isinstance(bic, (int, float)) and math.isfinite(aic) and math.isfinite(bic):
        return float(aic), float(bic)
    return math.inf, math.inf


def score_of(entry: dict, rank_by: str):
    """An entry's ranking score: its AIC or BIC, or its metric ``rank_by``; None where it has none."""
    return entry.get(rank_by) if rank_by in ("aic", "bic") else (entry.get("metrics") or {}).get(rank_by)


def rank(entries: dict, tasks: list[Task], rank_by: str) -> dict:
    """``{group: [names best first]}`` for groups with more than one model; marks entries."""
    groups: dict[str, list[Task]] = {}
    for t in tasks:
        groups.setdefault(t.group, []).append(t)
    out = {}
    for g, ts in groups.items():
        if len(ts) < 2:
            continue
        done = [t.name for t in ts if entries.get(t.name, {}).get("status") == "done"]
        for n in done:
            aic, bic = information_criteria(entries[n])
            entries[n].update(aic=aic, bic=bic)

        order = ranked(done, lambda n: score_of(entries[n], rank_by))
        for i, n in enumerate(order):
            entries[n].update(rank=i + 1, best=i == 0, ranked_by=rank_by)
        out[g] = order
    return out


# -- executors ----------------------------------------------------------------------------------
def worker_env(workers: int) -> dict:
    """The environment a worker process needs: XLA's Eigen thread pool (its matrix products)
    single-threaded when a worker has one core of its own, so that the workers do not each spread
    over every core.  Passed to the workers only; the driver's own environment is left alone, and
    a user's own setting of that flag is kept.  (It used to add ``intra_op_parallelism_threads=N``
    as well: XLA reads no such flag, and without the leading ``--`` it ignored the word.)"""
    per = max(1, (os.cpu_count() or 1) // workers)
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" in flags:
        return {"XLA_FLAGS": flags}
    return {"XLA_FLAGS": (flags + f" --xla_cpu_multi_thread_eigen={'true' if per > 1 else 'false'}").strip()}


def _init_worker(env: dict) -> None:
    """Runs in each spawned worker before any task (and before JAX starts its backend)."""
    os.environ.update(env)
    import atexit

    from ..runtime import cache

    cache.own_process()
    atexit.register(_exit_quickly)  # registered first, so it runs after every other exit handler
    _end_with(os.getppid())


def _end_with(parent: int, every: float = 0.5) -> threading.Thread:
    """End this process when ``parent`` does: a driver killed with -9 runs no cleanup, and its pool
    workers would go on fitting and writing into a folder whose lock is gone (an idle worker
    waits on its queue forever).  A daemon thread notices within ``every`` seconds that the
    process was handed to another parent, and leaves at once: whatever the worker was writing is
    a temporary file, removed as stale by the next run (:mod:`fitter.runtime.atomic`)."""
    def watch():
        while os.getppid() == parent:
            time.sleep(every)
        os._exit(1)

    t = threading.Thread(target=watch, name="fitter-end-with-driver", daemon=True)
    t.start()
    return t


def _exit_quickly() -> None:
    """A pool worker's last exit handler: once the others have run, leave without the interpreter's
    teardown (:mod:`fitter.runtime.teardown`), which the driver's pool shutdown would wait for."""
    from ..runtime.teardown import leave, others_running

    if not others_running():
        leave(0)


class _Local:
    def wait(self, futures):
        return wait(futures, return_when=FIRST_COMPLETED)[0]


class _InProcess(_Local):
    """workers = 1: run in this process (no start-up, one compile cache)."""

    def submit(self, fn, arg):
        from concurrent.futures import Future

        f = Future()
        try:
            f.set_result(fn(arg))
        except BaseException as e:  # KeyboardInterrupt propagates from fn itself
            if isinstance(e, KeyboardInterrupt):
                raise
            f.set_exception(e)
        return f

    def close(self, cancel=False):
        pass


class _Pool(_Local):
    def __init__(self, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                      initializer=_init_worker, initargs=(worker_env(workers),))

    def submit(self, fn, arg):
        return self.ex.submit(fn, arg)

    def close(self, cancel=False):
        if cancel:
            procs = list(getattr(self.ex, "_processes", {}).values())
            self.ex.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                p.terminate()
        else:
            self.ex.shutdown(wait=True)


class WorkersLost(FitterError):
    pass


class _Dask:
    def __init__(self, workers: int, scheduler: str | None):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise FitterError("executor dask needs the dask extra: pip install 'brdf-fitter[dask]'") from None
        self.cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as e:
                raise FitterError(f"cannot reach the Dask scheduler at {scheduler}: {e}") from None
        else:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, host="127.0.0.1",  # pyright: ignore[reportArgumentType]
                                        env=worker_env(workers))
            self.client = Client(self.cluster)

    def submit(self, fn, arg):
        return self.client.submit(fn, arg, pure=False)

    def wait(self, futures):
        """The futures done next; ``WorkersLost`` when the cluster has had no worker for
        ``FITTER_DASK_WORKER_TIMEOUT`` seconds (default 120): a scheduler whose workers all vanished
        would otherwise be waited on forever."""
        from distributed import wait as dask_wait

        limit = float(os.environ.get("FITTER_DASK_WORKER_TIMEOUT", "120"))
        alone_since = None
        while True:
            try:
                done = dask_wait(futures, timeout=min(5.0, limit), return_when="FIRST_COMPLETED")
                return done.done  # pyright: ignore[reportAttributeAccessIssue]  (a sync client returns the named tuple)
            except TimeoutError:
                pass
            info = self.client.scheduler_info()
            if info.get("workers"):
                alone_since = None
                continue
            alone_since = alone_since or time.monotonic()
            if time.monotonic() - alone_since >= limit:
                raise WorkersLost(f"the Dask cluster has had no worker for {limit:g} s ({info.get('address', '?')}); "
                                  "finished fits are kept: run the job again to resume")

    def close(self, cancel=False):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _clean_temporaries(out_dir: Path) -> int:
    """Remove the temporary files of writers that are gone (never a live run's: :func:`stale`)."""
    from ..runtime.atomic import stale

    n = 0
    for p in out_dir.glob(".*.tmp"):
        if stale(p):
            with contextlib.suppress(OSError):
                p.unlink()
                n += 1
    return n


LOCK = ".fitter-batch.lock"


@contextlib.contextmanager
def folder_lock(out_dir: Path):
    """Hold ``OUT/.fitter-batch.lock`` (an advisory ``flock`` with the holder's host and pid in it)
    for the run: a second batch on the same output folder is refused with one line naming the
    holder, instead of interleaving its manifest writes with ours.  The operating system drops
    the lock when its holder exits, however it exits, so a killed run never leaves it stuck."""
    import fcntl

    from ..runtime.atomic import owner

    path = out_dir / LOCK
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "unknown"
        os.close(fd)
        raise FitterError(f"{out_dir} is in use by another batch run ({holder}); wait for it to finish, "
                          "or give this job another output folder (output.dir)") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {owner()}\n".encode(), 0)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _notes(entry: dict) -> str:
    """A done task's verdict notes for its index row (a manifest read back may hold anything)."""
    notes = entry.get("verdict_notes")
    return "; ".join(n for n in notes if isinstance(n, str)) if isinstance(notes, list) else ""


def _groups(todo: list[Task], job: Job) -> list[list[Task]]:
    """One task per worker call: each input is fitted by the one pipeline on its own."""
    return [[t] for t in todo]


class _Flag:
    def __init__(self):
        self.set = False

    def __bool__(self):
        return self.set


@contextlib.contextmanager
def _interrupt_flag():
    """A flag that Ctrl-C sets, besides raising KeyboardInterrupt as usual.  Python raises it at the
    next bytecode, which may be inside a finaliser or a callback that swallows it ("Exception
    ignored in ..."), and the batch would then run to the end; the driver checks the flag after
    each task, so the interrupt is never lost."""
    flag = _Flag()
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield flag  # not ours to change (a worker thread, or SIGINT ignored or handled by the caller)
        return

    def handler(signum, frame):
        flag.set = True
        signal.default_int_handler(signum, frame)

    previous = sys.unraisablehook

    def quiet(unraisable):  # the swallowed interrupt is the flag's: no "Exception ignored" traceback
        if not (flag.set and issubclass(unraisable.exc_type, KeyboardInterrupt)):
            previous(unraisable)

    signal.signal(signal.SIGINT, handler)
    sys.unraisablehook = quiet
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        sys.unraisablehook = previous


def run_job(job: Job, job_path, *, workers: int | None = None, scheduler: str | None = None,
            force: bool = False, dry_run: bool = False, executor: str | None = None, progress=None,
            command: str = "brdf-fit batch") -> Summary:
    """Run (or with ``dry_run`` only plan) a job.  ``progress`` is a :class:`Progress`-like object
    with ``start(total, done)``, ``begin(name)``, ``end(name, outcome)`` and ``stop()``.  A run
    holds the output folder's lock (:func:`folder_lock`) from reading the manifest to writing the
    index, so two runs on one folder cannot lose each other's entries."""
    t_start = time.perf_counter()
    tasks = plan(job, job_path, command)
    out_dir = Path(tasks[0].out_dir)
    if dry_run:
        return _run_job(job, job_path, tasks, out_dir, t_start, workers, scheduler, force, True, executor, progress)
    from ..runtime.naming import writable_folder

    writable_folder(out_dir, "output.dir")  # a file there, or no right to write: one line, before any work
    with folder_lock(out_dir):
        return _run_job(job, job_path, tasks, out_dir, t_start, workers, scheduler, force, False, executor, progress)


def _run_job(job, job_path, tasks, out_dir, t_start, workers, scheduler, force, dry_run, executor, progress):
    executor = "dask" if scheduler else (executor or job.executor)
    workers = workers or job.workers or os.cpu_count() or 1
    scheduler = scheduler or job.scheduler
    manifest = Manifest(out_dir)
    sha, status, todo = _plan(manifest, tasks, force, dry_run)
    summary = Summary(tasks, status, manifest.tasks, out_dir, notes=list(manifest.notes),
                      title=job.description or Path(job_path).name)
    if dry_run:
        summary.seconds = time.perf_counter() - t_start
        return summary
    removed = _clean_temporaries(out_dir)
    if removed:
        summary.notes.append(f"removed {removed} temporary file(s) left by an interrupted run")
    by_name = {t.name: t for t in tasks}
    if progress is not None:
        progress.start(len(tasks), len(tasks) - len(todo))
    sweeps = _Sweeps(tasks, status)
    groups = _groups(todo, job)
    ex = None
    try:
        if groups:
            ex = (_InProcess() if executor == "local" and workers == 1 else
                  _Pool(min(workers, len(groups))) if executor == "local" else _Dask(workers, scheduler))
            _execute(ex, groups, max(1, workers) * (2 if executor == "dask" else 1), job, job_path, manifest, sha,
                     status, summary, sweeps, by_name, progress)
    except (KeyboardInterrupt, WorkersLost) as e:
        summary.interrupted = isinstance(e, KeyboardInterrupt)
        summary.aborted = None if summary.interrupted else str(e)
        if ex is not None:
            ex.close(cancel=True)
            ex = None
    finally:
        if ex is not None:
            ex.close()
        if progress is not None:
            progress.stop()
    _keep_going(summary, "manifest.json", manifest.save, job_path)
    _write_sweeps(summary, manifest, tasks, job.rank_by, by_name, sweeps, out_dir)
    _keep_going(summary, "index.html", write_index, summary)
    summary.seconds = time.perf_counter() - t_start
    return summary


def _plan(manifest, tasks, force: bool, dry_run: bool):
    """``(input hashes, {task: status}, tasks to run)``: a task the manifest holds for the same input
    and settings is cached (an earlier run's fit, still valid, stays in the summary and index)."""
    sha = {}
    for t in tasks:
        if t.input not in sha:
            sha[t.input] = file_sha256(t.input)
    status, todo = {}, []
    for t in tasks:
        if not force and manifest.up_to_date(t, sha[t.input]):
            status[t.name] = "up to date" if dry_run else "cached"
        else:
            status[t.name] = "would run" if dry_run else "not run"
            todo.append(t)
    return sha, status, todo


def _execute(ex, groups, window: int, job, job_path, manifest, sha, status, summary, sweeps, by_name, progress):
    """Run the groups, ``window`` at a time, recording each outcome in the manifest as it arrives
    (the driver alone writes it) and drawing each finished sweep on a worker."""
    with _interrupt_flag() as stop:
        pending: dict = {}  # future -> its tasks, or the name of the sweep group it draws
        queue = list(groups)
        while queue or pending:
            while queue and len(pending) < window:
                g = queue.pop(0)
                for t in g:
                    if progress is not None:
                        progress.begin(t.name)
                pending[ex.submit(run_group, [t.to_dict() for t in g])] = g
            for f in ex.wait(list(pending)):
                g = pending.pop(f)
                if isinstance(g, str):  # a sweep plot drawn on a worker
                    sweeps.drawn(summary, g, f)
                    continue
                try:
                    outcomes = f.result()
                except Exception as e:  # a worker died (killed, out of memory): those tasks fail alone
                    outcomes = [{"name": t.name, "status": "failed", "model": t.settings["model"],
                                 "message": f"worker lost: {type(e).__name__}: {e}"} for t in g]
                for o in outcomes:
                    t = by_name[o["name"]]
                    manifest.record(t, sha[t.input], o)
                    status[t.name] = o["status"]
                    if progress is not None:
                        progress.end(t.name, o)
                _keep_going(summary, "manifest.json", manifest.save, job_path)
                # a sweep whose fits are all finished is drawn now, on a worker (which has
                # matplotlib and the models loaded), beside the fits still running
                for group, payload in sweeps.ready(manifest.tasks, job.rank_by, by_name, summary.out_dir):
                    pending[ex.submit(draw_sweep, payload)] = group
            if stop:  # Ctrl-C arrived where Python could not raise it (a finaliser swallows it)
                raise KeyboardInterrupt


def _write_sweeps(summary, manifest, tasks, rank_by: str, by_name: dict, sweeps, out_dir: Path) -> None:
    """``sweep.json`` (each group ranked) and the overlays no worker drew."""
    rankings = rank(manifest.tasks, tasks, rank_by)
    if not rankings:
        return
    entries = manifest.tasks
    _keep_going(summary, "sweep.json", write_text, out_dir / "sweep.json", dumps_strict(
        {"rank_by": rank_by, "groups": {g: [{"name": n, "model": entries[n]["model"], "aic": entries[n]["aic"],
                                             "bic": entries[n]["bic"], "metrics": entries[n]["metrics"]}
                                            for n in order] for g, order in rankings.items()}}, indent=1))
    reported = {g: order for g, order in rankings.items() if order and by_name[order[0]].settings.get("report")
                and g not in sweeps.finished}  # not drawn by a worker
    _keep_going(summary, "sweep plots", draw_sweeps, summary, reported, by_name, rank_by)


def sweep_payload(order: list, entries: dict, by_name: dict, rank_by: str, out_dir: Path) -> dict:
    """What :func:`draw_sweep` needs for one ranked group (``order``: names best first); plain data,
    so that it can travel to a worker."""
    fits = []
    for i, n in enumerate(order):
        e = entries[n]
        score = score_of(e, rank_by)
        fits.append((f"{i + 1}. {e['model']} ({rank_by} {score:.6g})", str(by_name[n].result_path)))
    first = by_name[order[0]]
    return {"fits": fits, "input": str(first.input), "settings": first.settings, "out_dir": str(out_dir),
            "group": first.group}


def draw_sweep(payload: dict) -> tuple[str, str]:
    """``GROUP.sweep.png`` of one group's models over its data: ``("png", path)``, or ``("note", why
    not)`` when the fits or the data cannot be read.  Runs on a worker or in the driver."""
    from ..fit.result import FitResult
    from ..report import sweep_figure
    from ..runtime.naming import confined
    from ..settings import FitSettings
    from ..workflow import load_input

    name = Path(payload["input"]).name
    try:
        fits = [(label, FitResult.load(path)) for label, path in payload["fits"]]
        m = load_input(payload["input"], FitSettings.model_validate(payload["settings"]))
        png = sweep_figure(fits, m, confined(payload["out_dir"], payload["group"] + ".sweep.png"), title=name)
    except FitterError as e:
        return "note", f"sweep plot of {name} not drawn: {e}"
    return "png", str(png)


class _Sweeps:
    """The sweep groups of a run, each drawn once as soon as all its tasks have finished."""

    def __init__(self, tasks: list[Task], status: dict):
        self.status = status
        self.groups: dict[str, list[Task]] = {}
        for t in tasks:
            self.groups.setdefault(t.group, []).append(t)
        self.groups = {g: ts for g, ts in self.groups.items() if len(ts) > 1}
        self.sent: set = set()
        self.finished: set = set()  # drawn, or given up with a note

    def ready(self, entries: dict, rank_by: str, by_name: dict, out_dir: Path):
        """``(group, payload)`` for each group not yet sent whose tasks have all finished."""
        for g, ts in self.groups.items():
            if g in self.sent or any(self.status[t.name] in ("not run", "would run") for t in ts):
                continue
            self.sent.add(g)
            order = rank(entries, ts, rank_by).get(g)
            if order and by_name[order[0]].settings.get("report"):
                yield g, sweep_payload(order, entries, by_name, rank_by, out_dir)

    def drawn(self, summary: Summary, group: str, future) -> None:
        try:
            kind, value = future.result()
        except Exception as e:  # the worker died: the driver draws it at the end
            summary.notes.append(f"sweep plot of group {group} not drawn on a worker ({type(e).__name__}: {e}); "
                                 "tried again at the end")
            return
        self.finished.add(group)
        _record_sweep(summary, self.groups[group][0].input, kind, value)


def _record_sweep(summary: Summary, input_path, kind: str, value: str) -> None:
    """:func:`draw_sweep`'s answer in the summary: the png for the index page, or the note."""
    if kind == "png":
        summary.sweeps[Path(input_path).name] = Path(value)
    else:
        summary.notes.append(value)


def draw_sweeps(summary: Summary, rankings: dict, by_name: dict, rank_by: str) -> None:
    """``GROUP.sweep.png`` for each ranked group (``{group: names best first}``) not drawn during
    the run (every fit cached, or the run interrupted), in this process."""
    for order in rankings.values():
        payload = sweep_payload(order, summary.entries, by_name, rank_by, summary.out_dir)
        _record_sweep(summary, payload["input"], *draw_sweep(payload))


def write_index(summary: Summary) -> Path:
    """``OUT/index.html``.  The manifest's paths are the run's own outputs only: a thumbnail or a
    report link that names anything outside the output folder (an edited manifest) is left out."""
    from ..report import batch_index

    rows = []
    for t in summary.tasks:
        e = summary.entries.get(t.name, {})
        thumb, report = e.get("thumbnail"), e.get("report")
        thumb = inside(summary.out_dir, thumb) if isinstance(thumb, str) and thumb else None
        report = report if isinstance(report, str) and report and inside(summary.out_dir, report) else None
        rows.append({"name": t.name, "model": t.settings["model"], "status": summary.status.get(t.name),
                     "metrics": e.get("metrics") or {}, "message": e.get("message") or _notes(e),
                     "report": report, "thumbnail": thumb,
                     "rank": e.get("rank"), "best": e.get("best", False), "verdict": e.get("verdict"),
                     "typical_error": e.get("typical_error"),
                     "aic": e.get("aic"), "bic": e.get("bic")})
    return batch_index(rows, summary.out_dir / "index.html",
                       title=f"fitter batch: {summary.title or summary.out_dir.name}", sweeps=summary.sweeps)
