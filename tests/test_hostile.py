"""Hostile and careless input, round two: a compile store that is not the user's own, damaged or
swapped stored programs, `cache clear` beside a user's folders, a manifest that names files outside
its folder, outputs that would collide, a fit JSON emptied by hand, a full disk during the exports,
and pool workers whose driver was killed.  Each class has the issue's example and one more."""
from __future__ import annotations

import errno
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from conftest import DATA

from fitter import cache, traced
from fitter.batch import load_job, plan
from fitter.batch.runner import Manifest, Summary, write_index
from fitter.errors import InputError
from fitter.fit import FitResult, fit
from fitter.io import save
from fitter.synthetic import scattered_measurement

pytestmark = pytest.mark.xdist_group("hostile")


class Canary:
    """A pickle that, when loaded, creates ``path``: proof that a planted entry ran code."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return (Path.touch, (self.path,))


def _release(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv(cache.ENV, str(tmp_path / "store"))
    return cache.location()  # pyright: ignore[reportReturnType]


# -- the compile store -------------------------------------------------------------------------
def test_a_release_folder_open_to_others_or_owned_by_another_is_not_used(tmp_path, monkeypatch):
    path = _release(tmp_path, monkeypatch)
    assert cache.prepare(path) is None and (path / cache.MARKER).is_file()
    assert (os.stat(path).st_mode & 0o777) == 0o700
    os.chmod(path, 0o777)  # the example: a pre-existing folder anyone may write
    assert "open to others (mode 0777)" in cache.prepare(path)
    os.chmod(path, 0o750)  # a second example: group may read (and so learn what to forge)
    assert "open to others" in cache.prepare(path)
    os.chmod(path, 0o700)
    os.chmod(path.parent, 0o777)  # whoever may rename in the root may swap the release folder
    assert "open to others to write" in cache.prepare(path)
    os.chmod(path.parent, 0o755)
    if os.geteuid() == 0:  # another owner can only be made by root (CI runs as root)
        os.chown(path, 65534, 65534)
        assert "belongs to another user (uid 65534)" in cache.prepare(path)
        os.chown(path, 0, 0)
    link = path.parent / "fitter-link"
    link.symlink_to(path)
    assert "is not a folder" in cache.untrusted(link)


def test_a_process_meeting_an_open_store_compiles_without_it_and_says_so(tmp_path):
    env = {**os.environ, cache.ENV: str(tmp_path / "store")}
    code = "from fitter import cache; print(cache.location())"
    where = Path(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                check=True).stdout.strip())
    (where / traced.FOLDER).mkdir(parents=True)
    os.chmod(where, 0o777)
    canary = tmp_path / "ran"
    planted = where / traced.FOLDER / ("0" * 64 + traced.SUFFIX)
    payload = pickle.dumps(Canary(canary))
    planted.write_bytes(traced.MAGIC + traced.seal("0" * 64, payload) + payload)  # even a valid seal
    run = subprocess.run([sys.executable, "-c", "from fitter import cache, traced; print(cache.enable()); "
                          f"print(traced.load(cache.location() / traced.FOLDER, {'0' * 64!r}))"],
                         env=env, capture_output=True, text=True, check=True)
    assert run.stdout.split() == ["None", "None"] and not canary.exists()
    lines = [ln for ln in run.stderr.splitlines() if ln.startswith("fitter:")]
    assert "not used" in lines[0] and "mode 0777" in lines[0] and len(lines) <= 2  # the store's own folder too


def _stored_pair(where: Path):
    """Two real stored programs (doubling and tripling a vector) and their names."""
    out = []
    for factor in (2.0, 3.0):
        fn = (lambda x: x * 2.0) if factor == 2.0 else (lambda x: x * 3.0)
        fn.__qualname__ = f"hostile_times_{factor:g}_{os.getpid()}_{time.time_ns()}"
        call, blob, storable = traced.compile_flat(fn, (jnp.arange(4.0),), traced.STORE_OPTIONS)
        assert storable and blob is not None
        name = f"{int(factor)}" * 64
        traced.store(where, name, blob)
        out.append(name)
    return out


def test_damaged_swapped_and_planted_entries_are_refused_before_unpickling(tmp_path, capfd):
    where = tmp_path / "traced"
    two, three = _stored_pair(where)
    x = jnp.arange(4.0)
    assert np.array_equal(traced.load(where, two)(x), 2 * np.arange(4.0))
    assert (os.stat(where / (two + traced.SUFFIX)).st_mode & 0o777) == 0o600
    # garbled inside the executable (the SIGILL): the seal fails, the entry goes
    p = where / (two + traced.SUFFIX)
    b = bytearray(p.read_bytes())
    mid = len(b) // 2
    b[mid:mid + 64] = bytes(v ^ 0xFF for v in b[mid:mid + 64])
    p.write_bytes(bytes(b))
    assert traced.load(where, two) is None and not p.exists()
    # swapped between keys: the seal names its key
    two, three = _stored_pair(where)
    a, c = where / (two + traced.SUFFIX), where / (three + traced.SUFFIX)
    blob_a, blob_c = a.read_bytes(), c.read_bytes()
    a.write_bytes(blob_c)
    c.write_bytes(blob_a)
    assert traced.load(where, two) is None and traced.load(where, three) is None
    # planted by hand without a seal (an entry of an older release, or forged): never unpickled
    canary = tmp_path / "ran"
    (where / ("4" * 64 + traced.SUFFIX)).write_bytes(pickle.dumps(Canary(canary)))
    assert traced.load(where, "4" * 64) is None and not canary.exists()
    # a sealed entry that others may write: not loaded either
    payload = pickle.dumps(Canary(canary))
    planted = where / ("5" * 64 + traced.SUFFIX)
    planted.write_bytes(traced.MAGIC + traced.seal("5" * 64, payload) + payload)
    os.chmod(planted, 0o666)
    assert traced.load(where, "5" * 64) is None and not canary.exists()
    err = capfd.readouterr().err
    assert err.count("failed its integrity check") == 1  # one line however many entries failed
    assert "may be written by others" in err


def test_a_read_only_store_is_not_used_and_a_loaded_entry_survives_a_failed_touch(tmp_path, monkeypatch):
    path = _release(tmp_path, monkeypatch)
    assert cache.prepare(path) is None

    def read_only(self, *a, **k):
        raise OSError(errno.EROFS, "Read-only file system", str(self))

    with monkeypatch.context() as m:
        m.setattr(Path, "touch", read_only)
        assert "cannot be written (Read-only file system)" in cache.prepare(path)
    where = path / traced.FOLDER
    (name, _) = _stored_pair(where)

    def no_utime(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(os, "utime", no_utime)
    monkeypatch.setattr(Path, "unlink", read_only)
    assert traced.load(where, name) is not None  # loading needs no write


def _main(args, capsys) -> tuple[int, str]:
    """The CLI's exit code (0 when it returns) and what it wrote on standard error."""
    from fitter.cli import main

    try:
        main(args)
        code = 0
    except SystemExit as e:
        code = int(e.code or 0)
    return code, capsys.readouterr().err


def test_cache_clear_removes_only_the_folders_fitter_made(tmp_path, monkeypatch, capsys):
    path = _release(tmp_path, monkeypatch)
    assert cache.prepare(path) is None
    base = path.parent
    mine = base / "fitter-my-notes"  # the example: a user's own fitter-* folder
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    lookalike = base / "fitter-1.0-jax-0.4-jaxlib-0.4"  # a second: a release's name, a user's files
    lookalike.mkdir()
    (lookalike / "thesis.tex").write_text("keep me too")
    legacy = base / "fitter-0.0.9-jax-0.4.30-jaxlib-0.4.30"  # an older release's, before markers
    (legacy / "traced").mkdir(parents=True)
    (legacy / "jit_f-abc-cache").write_bytes(b"x")
    code, err = _main(["cache", "clear"], capsys)
    assert code == 0 and "removed 2 release folders" in err
    assert sorted(p.name for p in base.iterdir()) == sorted([mine.name, lookalike.name])
    assert (mine / "notes.txt").read_text() == "keep me"


def test_cache_clear_that_cannot_remove_says_so_and_fails(tmp_path, monkeypatch, capsys):
    path = _release(tmp_path, monkeypatch)
    assert cache.prepare(path) is None

    def read_only_rmtree(d, onerror=None, **k):
        assert onerror is not None
        onerror(os.unlink, str(Path(d) / cache.MARKER), (OSError, OSError(errno.EROFS, "Read-only file system"), None))

    monkeypatch.setattr(shutil, "rmtree", read_only_rmtree)
    code, err = _main(["cache", "clear"], capsys)
    assert code != 0 and "removed 0 release folders" in err and "Read-only file system" in err
    assert len(err.strip().splitlines()) == 2 and "Traceback" not in err


# -- the batch folder --------------------------------------------------------------------------
def _summary(tmp_path, entries: dict) -> Summary:
    out = tmp_path / "out"
    out.mkdir(exist_ok=True)
    tasks = [type("T", (), {"name": n, "settings": {"model": "lambert"}})() for n in entries]
    return Summary(tasks, {n: "done" for n in entries}, entries, out)  # pyright: ignore[reportArgumentType]


def _png(path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1))
    fig.add_subplot().plot([0, 1])
    fig.savefig(path)
    return path


def test_the_index_embeds_only_pictures_inside_the_output_folder(tmp_path):
    import base64

    secret = tmp_path / "id_rsa"
    secret.write_bytes(b"\x89PNG\r\n\x1a\n-----BEGIN PRIVATE KEY----- hostile")  # even PNG-looking
    s = _summary(tmp_path, {"a": {}, "b": {}, "c": {}, "d": {}, "e": {}})
    own = _png(s.out_dir / "own.png")
    (s.out_dir / "inside-link.png").symlink_to(secret)  # a second example: a link out of the folder
    (s.out_dir / "text.png").write_text("not a picture")
    s.entries.update(a={"thumbnail": str(secret)}, b={"thumbnail": "/dev/zero"}, c={"thumbnail": str(own)},
                     d={"thumbnail": "inside-link.png", "report": "../id_rsa"}, e={"thumbnail": "text.png"})
    t0 = time.perf_counter()
    page = write_index(s).read_text()
    assert time.perf_counter() - t0 < 10
    assert base64.b64encode(secret.read_bytes())[:40].decode() not in page
    assert "hostile" not in page and "../id_rsa" not in page
    assert page.count("data:image/png;base64,") == 1  # only the run's own picture


def _job_file(tmp_path, doc) -> Path:
    path = tmp_path / "job.yaml"
    path.write_text(yaml.safe_dump({"version": 1, "output": {"dir": "out"}, **doc}, sort_keys=False))
    return path


def _inputs(tmp_path, names, n=300, folder="in") -> None:
    (tmp_path / folder).mkdir(exist_ok=True)
    m = scattered_measurement("lambert", {"kd": np.array([0.3, 0.2, 0.1])}, n=n, noise=0.02, seed=3)
    for name in names:
        save(m, tmp_path / folder / name, "table")


def test_outputs_that_would_share_a_preset_name_are_refused(tmp_path):
    _inputs(tmp_path, ["a-b.csv", "a_b.csv"])
    job = _job_file(tmp_path, {"defaults": {"model": "lambert"}, "inputs": [{"path": "in/*.csv"}]})
    with pytest.raises(InputError, match=r"'a_b' and 'a-b' share the preset name 'fitter_a_b'"):
        plan(load_job(job), job)
    # a second example: names equal in their first 57 characters share the cut identifier
    long = "x" * 70
    _inputs(tmp_path, [f"{long}1.csv", f"{long}2.csv"], folder="long")
    job = _job_file(tmp_path, {"defaults": {"model": "lambert"}, "inputs": [{"path": "long/*.csv"}]})
    with pytest.raises(InputError, match="share the preset name"):
        plan(load_job(job), job)
    # with {index} in the template the first pair is told apart
    job = _job_file(tmp_path, {"defaults": {"model": "lambert"}, "inputs": [{"path": "in/*.csv"}],
                               "output": {"dir": "out", "name": "{index}-{stem}"}})
    assert len({t.name for t in plan(load_job(job), job)}) == 2


def test_a_task_counts_as_done_only_while_its_files_validate(tmp_path):
    from fitter.atomic import file_sha256

    _inputs(tmp_path, ["m.csv"])
    job = _job_file(tmp_path, {"defaults": {"model": "lambert", "exports": ["json"]}, "inputs": [{"path": "in/m.csv"}]})
    (task,) = plan(load_job(job), job)
    out = Path(task.out_dir)
    out.mkdir()
    m = scattered_measurement("lambert", {"kd": np.array([0.3, 0.2, 0.1])}, n=300, noise=0.02, seed=3)
    good = fit(m, "lambert").dumps()
    task.result_path.write_text(good)
    preset = out / "fitter_m.json"
    preset.write_text("{}")
    sha = file_sha256(task.input)
    man = Manifest(out)
    man.record(task, sha, {"status": "done", "outputs": [str(task.result_path), str(preset)]})
    assert man.up_to_date(task, sha)
    task.result_path.write_text("{}")  # the example
    assert not man.up_to_date(task, sha)
    d = json.loads(good)
    del d["parameters"]["kd"]  # a second: a fit JSON missing its parameter
    task.result_path.write_text(json.dumps(d))
    assert not man.up_to_date(task, sha)
    task.result_path.write_text(good)
    preset.unlink()  # a third: a preset the record lists is gone
    assert not man.up_to_date(task, sha)
    preset.write_text("{}")
    man.tasks[task.name]["outputs"] = ["/etc/passwd"]  # an output outside the folder never vouches
    assert not man.up_to_date(task, sha)


@pytest.mark.parametrize("text", ["[1, 2, 3]", '{"tasks": [1, 2]}', '{"tasks": {"a": 5, "b": "x"}}'])
def test_a_manifest_of_the_wrong_shape_means_recompute_not_crash(tmp_path, text):
    (tmp_path / "manifest.json").write_text(text)
    man = Manifest(tmp_path)
    assert man.tasks == {} and (man.notes or text.startswith('{"tasks": {'))


def test_a_full_disk_during_the_exports_keeps_the_fit(tmp_path, capsys, monkeypatch):
    from fitter import presets

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(presets, "export", full)
    out = tmp_path / "fits"
    code, err = _main(["fit", str(DATA / "grey-felt.alta"), "-m", "lambert", "-o", str(out), "--export", "json"],
                      capsys)
    assert code == 1 and "No space left on device" in err and "internal error" not in err
    r = FitResult.load(out / "grey-felt.fit.json")  # the fit is there, whole
    assert r.model == "lambert" and np.all(np.asarray(r.parameters["kd"].value) > 0)


def test_a_full_disk_during_the_report_keeps_the_fit_too(tmp_path, capsys, monkeypatch):
    import fitter.report as report

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(report, "build_report", full)
    out = tmp_path / "fits"
    code, err = _main(["fit", str(DATA / "grey-felt.alta"), "-m", "lambert", "-o", str(out), "--report"], capsys)
    assert code == 1 and "No space left on device" in err
    assert FitResult.load(out / "grey-felt.fit.json").model == "lambert"


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended
    except FileNotFoundError:
        return False


DRIVER = """
import os, time
from fitter.batch.runner import _Pool
pool = _Pool(2)
futs = [pool.submit(time.sleep, 0.3) for _ in range(2)]
[f.result() for f in futs]
print(" ".join(str(p.pid) for p in pool.ex._processes.values()), flush=True)
pool.submit(time.sleep, 300)  # one worker busy, one idle
time.sleep(300)
"""


@pytest.mark.slow(seconds=8)
def test_pool_workers_end_when_their_driver_is_killed(tmp_path):
    driver = subprocess.Popen([sys.executable, "-c", DRIVER], stdout=subprocess.PIPE, text=True)
    try:
        line = driver.stdout.readline()  # pyright: ignore[reportOptionalMemberAccess]
        workers = [int(p) for p in line.split()]
        assert len(workers) == 2 and all(_alive(p) for p in workers)
        os.kill(driver.pid, signal.SIGKILL)  # the driver alone, as `kill -9 PID` does
        driver.wait()
        deadline = time.time() + 10
        while any(_alive(p) for p in workers) and time.time() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers)
    finally:
        driver.kill()
        driver.wait()
        driver.stdout.close()  # pyright: ignore[reportOptionalMemberAccess]
