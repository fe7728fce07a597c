"""Batch jobs: schema errors with YAML paths and lines, confinement, failures that stay alone,
resume and force, sweeps ranked by AIC, the Dask executor equal to the local one, and a run
killed with SIGKILL that loses nothing."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from conftest import DATA

from fitter.batch import load_job, plan, run_job
from fitter.errors import InputError
from fitter.io import save
from fitter.synthetic import scattered_measurement

TRUTH = {"kd": np.array([0.3, 0.2, 0.1]), "ks": np.array([0.4, 0.4, 0.4]), "alpha": 0.2}


def make_inputs(folder: Path, n: int, samples: int = 800) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        p = {**TRUTH, "kd": TRUTH["kd"] * (1 + 0.1 * i)}
        m = scattered_measurement("lambert+ggx", p, n=samples, noise=0.02, seed=i)
        path = folder / f"m{i:02d}.csv"
        save(m, path, "table")
        paths.append(path)
    return paths


def write_job(path: Path, doc: dict) -> Path:
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _job(tmp_path, **extra):
    doc = {"version": 1, "output": {"dir": "out"}, "defaults": {"model": "lambert+ggx", "loss": "log"},
           "inputs": [{"path": "in/*.csv"}]}
    doc.update(extra)
    return doc


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "fitter.cli", *map(str, args)], capture_output=True, text=True,
                          **kw)


# -- schema -----------------------------------------------------------------------------------
BAD = [
    ({"inputs": [{"path": "in/m00.csv", "modle": "lambert"}]}, 3, r"inputs\[0\]\.modle: unknown key 'modle'; did you mean 'model'\?"),
    ({"inputs": [{"path": "in/m00.csv", "starts": "many"}]}, 3, r"inputs\[0\]\.starts: .*integer"),
    ({"inputs": [{"path": "in/m00.csv"}, {"path": "in/m01.csv", "model": "lambert+blin-phong"}]}, 4,
     r"inputs\[1\]\.model: unknown model 'blin-phong'; did you mean 'blinn-phong'\?"),
    ({"inputs": [{"path": "in/m00.csv"}], "defaults": {"loss": "ngann"}}, 4,
     r"defaults\.loss: unknown loss 'ngann'; did you mean 'ngan'\?"),
    ({"inputs": [{"path": "in/m00.csv", "solver": "optx-lmm"}]}, 3, r"inputs\[0\]\.solver: unknown solver 'optx-lmm'"),
    ({"inputs": [{"path": "in/m00.csv", "format": "merll"}]}, 3, r"inputs\[0\]\.format: unknown format 'merll'; did you mean 'merl'\?"),
    ({"inputs": [{"path": "in/m00.csv", "exports": ["mitsuba", "mtlxx"]}]}, 3, r"unknown preset format 'mtlxx'"),
    ({"inputs": [{"path": "in/nothere.csv"}]}, 2, r"inputs\[0\]\.path: no such file: 'in/nothere.csv'"),
    ({"inputs": [{"path": "in/*.exr"}]}, 2, r"inputs\[0\]\.path: glob matches no file"),
    ({"inputs": [{"path": "/proc/**/*.csv"}]}, 2, r"inputs\[0\]\.path: '/proc/\*\*/\*\.csv' walks a system folder"),
    ({"inputs": [{"path": "in/m00.csv"}], "rank_by": "aicc"}, 3, r"rank_by: unknown ranking 'aicc'; did you mean 'aic'\?"),
    ({"inputs": []}, 1, r"inputs: "),
]


@pytest.mark.parametrize("doc,line,pattern", BAD)
def test_schema_errors_name_path_and_line(tmp_path, doc, line, pattern):
    make_inputs(tmp_path / "in", 2, samples=50)
    job = write_job(tmp_path / "job.yaml", doc)
    with pytest.raises(InputError, match=pattern) as e:
        load_job(job)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{job}:{line}:"), msg


def test_schema_cli_is_one_line_and_schema_prints(tmp_path):
    make_inputs(tmp_path / "in", 1, samples=50)
    job = write_job(tmp_path / "job.yaml", {"inputs": [{"path": "in/m00.csv", "model": "lambert+blin-phong"}]})
    r = _cli("batch", job)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) <= 2 and "did you mean 'blinn-phong'" in r.stderr  # rich may wrap
    (tmp_path / "bad.yaml").write_text("inputs: [ {path: a\n")
    r = _cli("batch", tmp_path / "bad.yaml")
    assert r.returncode == 2 and "invalid YAML" in r.stderr
    (tmp_path / "evil.yaml").write_text("inputs: !!python/object/apply:os.system ['echo pwned']\n")
    r = _cli("batch", tmp_path / "evil.yaml")
    assert r.returncode == 2 and "pwned" not in r.stdout
    s = _cli("batch", "--schema")
    assert s.returncode == 0 and "inputs" in json.loads(s.stdout)["properties"]


def test_hostile_names_stay_in_the_output_folder(tmp_path):
    make_inputs(tmp_path / "in", 1, samples=50)
    for template in ("../../escape-{stem}", "/etc/{stem}", "a/b/{stem}", "..", "{stem}/../../x"):
        job = load_job(write_job(tmp_path / "job.yaml", {**_job(tmp_path), "output": {"dir": "out", "name": template}}))
        for t in plan(job, tmp_path / "job.yaml"):
            assert "/" not in t.name and ".." not in t.name and not t.name.startswith(".")
            assert t.result_path.parent == (tmp_path / "out").resolve()
    job = load_job(write_job(tmp_path / "job.yaml", {"inputs": [{"path": "in/m00.csv", "name": "../../../tmp/owned"}]}))
    (t,) = plan(job, tmp_path / "job.yaml")
    assert t.result_path.parent == (tmp_path / "out").resolve()


# -- running ----------------------------------------------------------------------------------
@pytest.mark.slow
def test_bad_input_fails_alone_resume_and_force(tmp_path):
    make_inputs(tmp_path / "in", 3, samples=400)
    (tmp_path / "in" / "m99.csv").write_text("# fitter-table 1\ntheta_i,phi_i,theta_o,phi_o,R\n1,2,3\n")
    job_path = write_job(tmp_path / "job.yaml", _job(tmp_path, workers=1))
    r = _cli("batch", job_path)
    assert r.returncode == 1, r.stderr
    assert "m99" in r.stdout and "failed" in r.stdout and "Traceback" not in r.stderr + r.stdout
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())["tasks"]
    assert {n: e["status"] for n, e in manifest.items()} == {"m00": "done", "m01": "done", "m02": "done",
                                                             "m99": "failed"}
    assert "m99.csv" in manifest["m99"]["message"]
    for n in ("m00", "m01", "m02"):
        d = json.loads((tmp_path / "out" / f"{n}.fit.json").read_text())
        assert d["parameters"]["alpha"]["value"] == pytest.approx(0.2, rel=0.1)
    page = (tmp_path / "out" / "index.html").read_text()
    assert "<title>fitter batch: job.yaml</title>" in page  # the job, not the output folder's name
    failed_row = next(row for row in page.split("<tr>") if ">m99<" in row)
    assert "nan" not in failed_row.replace('data-v="nan"', "") and "m99.csv" in failed_row  # its message, no nans
    # resume: nothing done is recomputed; a changed input is
    job = load_job(job_path)
    make_inputs(tmp_path / "in2", 1, samples=300)
    os.replace(tmp_path / "in2" / "m00.csv", tmp_path / "in" / "m01.csv")
    s = run_job(job, job_path, workers=1)
    assert s.status == {"m00": "cached", "m01": "done", "m02": "cached", "m99": "failed"}
    assert s.entries["m00"]["finished"] == manifest["m00"]["finished"]
    # a cached fit's row shows the earlier run's results, not a blank "skipped"
    cached_row = next(row for row in (tmp_path / "out" / "index.html").read_text().split("<tr>") if ">m00<" in row)
    assert "<td>cached</td>" in cached_row, cached_row
    l2 = manifest["m00"]["metrics"]["l2"]
    assert f"{l2:.17g}" in cached_row and manifest["m00"]["verdict"] in cached_row, cached_row
    s = run_job(job, job_path, workers=1, force=True)
    assert s.status["m00"] == "done" and s.entries["m00"]["finished"] != manifest["m00"]["finished"]
    assert not list((tmp_path / "out").glob(".*.tmp"))


@pytest.mark.slow(seconds=5)
def test_sweep_ranks_the_true_model_first(tmp_path):
    make_inputs(tmp_path / "in", 1, samples=800)
    doc = _job(tmp_path, workers=1, rank_by="aic")
    doc["defaults"] = {"loss": "log", "models": ["lambert", "lambert+ggx", "lambert+blinn-phong"]}
    job_path = write_job(tmp_path / "job.yaml", doc)
    s = run_job(load_job(job_path), job_path)
    assert s.exit_code == 0
    best = [n for n, e in s.entries.items() if e.get("best")]
    assert best == ["m00-lambert_ggx"]
    sweep = json.loads((tmp_path / "out" / "sweep.json").read_text())
    order = [x["model"] for x in sweep["groups"]["m00"]]
    assert order[0] == "lambert+ggx" and order[-1] == "lambert"
    aics = [x["aic"] for x in sweep["groups"]["m00"]]
    assert aics == sorted(aics)


def test_a_vmap_job_is_refused_with_the_line_and_why(tmp_path):
    """``vmap: true`` asked for a second, lock-step pipeline that dropped ``untie`` and ``init``:
    a job asking for it is refused before any work, naming the line."""
    make_inputs(tmp_path / "in", 1, samples=400)
    job_path = write_job(tmp_path / "job.yaml", {**_job(tmp_path, workers=1), "vmap": True})
    with pytest.raises(InputError, match=r"job\.yaml:\d+.*vmap.*one pipeline"):
        load_job(job_path)


def _values(out: Path, names):
    res = {}
    for n in names:
        d = json.loads((out / f"{n}.fit.json").read_text())
        res[n] = np.concatenate([np.atleast_1d(np.asarray(p["value"], float)) for p in d["parameters"].values()])
    return res


@pytest.mark.slow
def test_dask_local_cluster_equals_local_executor(tmp_path):
    pytest.importorskip("distributed")
    make_inputs(tmp_path / "in", 4, samples=400)
    local = write_job(tmp_path / "local.yaml", {**_job(tmp_path), "workers": 1, "output": {"dir": "out-local"}})
    dask = write_job(tmp_path / "dask.yaml", {**_job(tmp_path), "executor": "dask", "workers": 2,
                                              "output": {"dir": "out-dask"}})
    a = run_job(load_job(local), local)
    b = run_job(load_job(dask), dask)
    assert a.exit_code == 0 and b.exit_code == 0
    names = [t.name for t in a.tasks]
    assert len(names) == 4
    va, vb = _values(tmp_path / "out-local", names), _values(tmp_path / "out-dask", names)
    for n in names:
        np.testing.assert_allclose(vb[n], va[n], rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_sigkill_loses_nothing_finished(tmp_path):
    make_inputs(tmp_path / "in", 8, samples=3000)
    job_path = write_job(tmp_path / "job.yaml", _job(tmp_path, workers=1))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "fitter.cli", "batch", str(job_path)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 240
    try:
        while time.time() < deadline:
            if (out / "manifest.json").exists():
                done = [n for n, e in json.loads((out / "manifest.json").read_text())["tasks"].items()
                        if e["status"] == "done"]
                if len(done) >= 2:
                    break
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the batch finished before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    before = json.loads((out / "manifest.json").read_text())["tasks"]
    finished = {n: e["finished"] for n, e in before.items() if e["status"] == "done"}
    assert 2 <= len(finished) < 8
    mtimes = {n: (out / f"{n}.fit.json").stat().st_mtime_ns for n in finished}
    r = _cli("batch", job_path)
    assert r.returncode == 0, r.stderr
    after = json.loads((out / "manifest.json").read_text())["tasks"]
    assert len(after) == 8 and all(e["status"] == "done" for e in after.values())
    for n, t in finished.items():
        assert after[n]["finished"] == t and (out / f"{n}.fit.json").stat().st_mtime_ns == mtimes[n]
    for n in after:
        json.loads((out / f"{n}.fit.json").read_text())
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.slow
def test_ctrl_c_stops_cleanly_and_keeps_finished_fits(tmp_path):
    make_inputs(tmp_path / "in", 6, samples=3000)
    job_path = write_job(tmp_path / "job.yaml", _job(tmp_path, workers=1))
    out = tmp_path / "out"
    # a process started in the background inherits SIGINT ignored, and Python then never raises
    # KeyboardInterrupt; a user's terminal delivers it, so the child restores Python's handler
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from fitter.cli import main; main(['batch', sys.argv[1]])")
    proc = subprocess.Popen([sys.executable, "-c", code, str(job_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if (out / "manifest.json").exists():
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the batch finished before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in stderr and "resume" in stderr
    tasks = json.loads((out / "manifest.json").read_text())["tasks"]
    done = [n for n, e in tasks.items() if e["status"] == "done"]
    assert 1 <= len(done) < 6
    for n in done:
        json.loads((out / f"{n}.fit.json").read_text())
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


def test_one_settings_model_behind_the_cli_and_the_yaml(tmp_path):
    """The batch schema's layer is FitSettings made optional (untie and init included), a task's
    resolved settings are FitSettings' defaults where nothing is set, and the CLI's help text is
    the settings model's own description."""
    from typer.testing import CliRunner

    from fitter.batch.schema import Input, Settings
    from fitter.cli import app
    from fitter.settings import FitSettings

    assert set(Settings.model_fields) == set(FitSettings.model_fields) | {"models"}
    assert {"untie", "init", "noise"} <= set(Input.model_fields)
    (tmp_path / "a.csv").write_text((DATA / "red-plastic.csv").read_text())
    job = tmp_path / "job.yaml"
    job.write_text("inputs:\n  - path: a.csv\n  - path: a.csv\n    name: b\n    untie: [alpha]\n    init: {kd: 0.5}\n")
    tasks = plan(load_job(job), job)
    defaults = FitSettings().model_dump()
    assert tasks[0].settings == defaults
    assert tasks[1].settings["untie"] == ["alpha"] and tasks[1].settings["init"] == {"kd": 0.5}
    help_text = CliRunner().invoke(app, ["fit", "--help"], terminal_width=200).output
    desc = FitSettings.model_fields["noise"].description
    assert desc.split(" (")[0] in " ".join(help_text.split())


# -- data safety: one run per output folder, temporaries of live writers kept, lost Dask workers --
def test_globs_are_bounded_in_files_and_time(tmp_path, monkeypatch):
    from fitter.batch import schema

    make_inputs(tmp_path / "in", 3, samples=50)
    monkeypatch.setattr(schema, "MAX_GLOB_FILES", 2)
    with pytest.raises(schema.GlobError, match="matches more than 2 files"):
        schema.expand(tmp_path, "in/*.csv")
    monkeypatch.setattr(schema, "MAX_GLOB_FILES", 100)
    monkeypatch.setattr(schema, "MAX_GLOB_SECONDS", -1.0)
    with pytest.raises(schema.GlobError, match="still being listed"):
        schema.expand(tmp_path, "**/*.csv")


@pytest.mark.slow(seconds=7)
def test_a_second_run_on_a_locked_folder_is_refused_and_touches_nothing(tmp_path):
    from fitter.batch.runner import folder_lock

    make_inputs(tmp_path / "in", 2, samples=300)
    job_path = write_job(tmp_path / "job.yaml", _job(tmp_path, workers=1))
    out = tmp_path / "out"
    out.mkdir()
    with folder_lock(out):  # what a running batch holds
        r = _cli("batch", job_path)
        assert r.returncode == 2 and "in use by another batch run" in r.stderr and f"-{os.getpid()}" in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
        assert sorted(p.name for p in out.iterdir()) == [".fitter-batch.lock"]
    r = _cli("batch", job_path)  # the holder is gone: the folder is free again
    assert r.returncode == 0, r.stderr


def test_cleanup_removes_only_the_temporaries_of_writers_that_are_gone(tmp_path):
    from fitter.runtime.atomic import owner

    make_inputs(tmp_path / "in", 1, samples=300)
    job_path = write_job(tmp_path / "job.yaml", _job(tmp_path, workers=1))
    out = tmp_path / "out"
    out.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    host = owner().rsplit("-", 1)[0]
    files = {"live": f".m00.fit.json.~{owner()}~a1.tmp",  # another run of this host, still writing
             "dead": f".m00.fit.json.~{host}-{int(dead.stdout)}~b2.tmp",
             "foreign": ".m00.fit.json.~some-other-host-1~c3.tmp",  # a Dask worker elsewhere, recent
             "old-unnamed": ".m00.fit.json.d4.tmp"}
    for name in files.values():
        (out / name).write_text("partial")
    two_hours_ago = time.time() - 7200
    os.utime(out / files["old-unnamed"], (two_hours_ago, two_hours_ago))
    s = run_job(load_job(job_path), job_path)
    assert s.exit_code == 0
    left = {k for k, name in files.items() if (out / name).exists()}
    assert left == {"live", "foreign"}
    assert any("removed 2 temporary" in n for n in s.notes)


@pytest.mark.slow(seconds=5)
def test_a_dask_cluster_without_workers_times_out_cleanly(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    make_inputs(tmp_path / "in", 2, samples=300)
    job_path = write_job(tmp_path / "job.yaml", {**_job(tmp_path), "executor": "dask"})
    monkeypatch.setenv("FITTER_DASK_WORKER_TIMEOUT", "2")
    with distributed.LocalCluster(n_workers=0, dashboard_address=None, host="127.0.0.1") as cluster:
        t = time.perf_counter()
        s = run_job(load_job(job_path), job_path, scheduler=cluster.scheduler_address)
        took = time.perf_counter() - t
    assert s.exit_code == 1 and not s.interrupted and "no worker for 2 s" in s.aborted and "resume" in s.aborted
    assert took < 60 and set(s.status.values()) == {"not run"}
    assert (tmp_path / "out" / "index.html").exists()  # the summary and index are still written


def test_a_full_disk_ends_the_batch_with_its_summary(tmp_path, monkeypatch):
    """ENOSPC on the run's own files (manifest, index): the run still ends with every task's status,
    exit 1, and notes that say which files were not written (a task whose own files fail is a
    failed task: test_safety's full-disk test)."""
    import errno

    from fitter.batch import runner

    make_inputs(tmp_path / "in", 2, samples=300)
    job_path = write_job(tmp_path / "job.yaml", _job(tmp_path, workers=1))

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(runner.Manifest, "save", full)
    monkeypatch.setattr(runner, "write_index", full)
    s = run_job(load_job(job_path), job_path)
    assert s.exit_code == 1 and set(s.status.values()) == {"done"}
    assert s.write_errors == ["manifest.json not written: No space left on device",
                              "index.html not written: No space left on device"]


def test_a_sweeps_models_are_drawn_over_its_data_in_the_index(tmp_path):
    """The sweep overlay: one line per model, best first, labelled with its rank and score, over the
    data, and shown on the batch index page."""
    from fitter.batch.runner import draw_sweeps, write_index
    from fitter.fit.result import FitResult
    from fitter.io import load
    from fitter.report import sweep_figure

    make_inputs(tmp_path / "in", 1, samples=400)
    doc = _job(tmp_path, workers=1, rank_by="bic")
    doc["defaults"] = {"loss": "log", "models": ["lambert", "lambert+ggx"]}
    job_path = write_job(tmp_path / "job.yaml", doc)
    s = run_job(load_job(job_path), job_path)
    order = [x["name"] for x in json.loads((tmp_path / "out" / "sweep.json").read_text())["groups"]["m00"]]
    draw_sweeps(s, {"m00": order}, {t.name: t for t in s.tasks}, "bic")
    png = tmp_path / "out" / "m00.sweep.png"
    assert s.sweeps == {"m00.csv": png} and png.stat().st_size > 10_000
    page = write_index(s).read_text()
    assert "<h2>Sweeps</h2>" in page and page.count("data:image/png;base64,") == 1  # no thumbnails without reports
    fits = [(n, FitResult.load(tmp_path / "out" / f"{n}.fit.json")) for n in order]
    fig = sweep_figure(fits, load(tmp_path / "in" / "m00.csv"), None)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == [*order, "data"] and order[0] == "m00-lambert_ggx"
    lines = [ln for ln in fig.axes[0].get_lines() if ln.get_label() in order]
    assert len(lines) == 2 and all(np.isfinite(ln.get_ydata()).all() for ln in lines)


@pytest.mark.slow(seconds=8)
def test_a_sweep_is_drawn_once_its_fits_are_done_and_again_only_when_missing(tmp_path, monkeypatch):
    """A sweep with reports is drawn during the run, by the executor, as soon as its fits are
    finished (not by the driver after the run); its payload is plain data (it travels to a
    worker).  A rerun with every fit cached draws it in the driver; a sweep whose fits all
    failed is skipped without an error."""
    import pickle

    from fitter.batch import runner

    make_inputs(tmp_path / "in", 1, samples=300)
    doc = _job(tmp_path, workers=1, rank_by="aic")
    doc["defaults"] = {"loss": "log", "models": ["lambert", "lambert+ggx"], "report": True, "exports": []}
    job_path = write_job(tmp_path / "job.yaml", doc)
    at_end, payloads = [], []
    draw, payload = runner.draw_sweeps, runner.sweep_payload
    monkeypatch.setattr(runner, "draw_sweeps", lambda s, rankings, *a: (at_end.append(dict(rankings)), draw(s, rankings, *a)))
    monkeypatch.setattr(runner, "sweep_payload", lambda *a: (payloads.append(payload(*a)), payloads[-1])[1])
    s = run_job(load_job(job_path), job_path)
    png = tmp_path / "out" / "m00.sweep.png"
    assert s.exit_code == 0 and s.sweeps == {"m00.csv": png} and png.stat().st_size > 10_000
    assert at_end == [{}] and len(payloads) == 1 and pickle.loads(pickle.dumps(payloads[0])) == payloads[0]
    assert [label.split(" ")[1] for label, _ in payloads[0]["fits"]] == ["lambert+ggx", "lambert"]
    png.unlink()
    s = run_job(load_job(job_path), job_path)  # all cached: nothing runs, the driver draws it
    assert set(s.status.values()) == {"cached"} and list(at_end[-1]) == ["m00"] and png.exists()
    entries = {"a": {"status": "failed"}, "b": {"status": "failed"}}
    tasks = [SimpleNamespace(name=n, group="g", settings={"report": True}) for n in entries]
    sweeps = runner._Sweeps(tasks, {"a": "failed", "b": "failed"})  # pyright: ignore[reportArgumentType]
    assert list(sweeps.ready(entries, "aic", {t.name: t for t in tasks}, tmp_path)) == []


def _allocator_tuned(env: dict) -> str:
    code = "from fitter.batch.tasks import tune_allocator; print(tune_allocator(), tune_allocator())"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_a_dask_workers_fixed_trim_threshold_is_undone():
    """Dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536, which also pins glibc's mmap
    threshold (a fit ran 2.4x slower); a task undoes it once per worker, and leaves a process
    without that setting alone."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    linux = sys.platform.startswith("linux")
    assert _allocator_tuned({**env, "MALLOC_TRIM_THRESHOLD_": "65536"}) == ("True True" if linux else "False False")
    assert _allocator_tuned(env) == "False False"


def test_an_interrupt_swallowed_by_a_finaliser_prints_no_traceback(capfd):
    """Ctrl-C may land in a finaliser or a GC callback (JAX's), where Python prints "Exception
    ignored ... Traceback" and goes on; the batch's flag has caught it, so nothing is printed."""
    from fitter.batch import runner

    class Finalised:
        def __del__(self):
            raise KeyboardInterrupt

    # a process started in the background inherits SIGINT ignored, and the flag then leaves the
    # signal alone: give this one Python's own handler, as an interactive command has
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with runner._interrupt_flag() as flag:
            flag.set = True
            x = Finalised()
            del x
    finally:
        signal.signal(signal.SIGINT, previous)
    assert "Traceback" not in capfd.readouterr().err


def test_a_sweep_ranks_lowest_first_and_a_fit_without_a_score_last():
    """One ranking for `fit --models` and batch sweeps: lowest score first; a NaN, infinite or
    missing score (a fit whose criterion could not be computed) last, in the given order."""
    from fitter.batch.runner import information_criteria, score_of
    from fitter.fit.result import ranked

    scores = {"a": 3.0, "b": float("nan"), "c": 1.0, "d": None, "e": float("inf"), "f": -2.0}
    assert ranked(list(scores), scores.get) == ["f", "c", "a", "b", "d", "e"]
    assert information_criteria({"aic": 1.0, "bic": float("nan")}) == (float("inf"), float("inf"))
    assert score_of({"bic": 5.0, "metrics": {"ngan": 0.2}}, "ngan") == 0.2
    assert score_of({"metrics": {}}, "bic") is None
