"""Hostile and careless input, round two: a compile store that is not the user's own, damaged or
swapped stored programs, `cache clear` beside a user's folders, a manifest that names files outside
its folder, outputs that would collide, a fit JSON emptied by hand, a full disk during the exports,
and pool workers whose driver was killed.  Each class has the issue's example and one more."""
from __future__ import annotations

import errno
import json
import os
import pickle
import re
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

from fitter.batch import load_job, plan
from fitter.batch.runner import Manifest, Summary, write_index
from fitter.errors import FitterError, InputError
from fitter.fit import FitResult, fit
from fitter.io import save
from fitter.runtime import cache, programs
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
    code = "from fitter.runtime import cache; print(cache.location())"
    where = Path(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                check=True).stdout.strip())
    (where / programs.FOLDER).mkdir(parents=True)
    os.chmod(where, 0o777)
    canary = tmp_path / "ran"
    planted = where / programs.FOLDER / ("0" * 64 + programs.SUFFIX)
    payload = pickle.dumps(Canary(canary))
    planted.write_bytes(programs.MAGIC + programs.seal("0" * 64, payload) + payload)  # even a valid seal
    run = subprocess.run([sys.executable, "-c", "from fitter.runtime import cache, programs; print(cache.enable()); "
                          f"print(programs.load(cache.location() / programs.FOLDER, {'0' * 64!r}))"],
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
        call, blob, storable = programs.compile_flat(fn, (jnp.arange(4.0),), programs.STORE_OPTIONS)
        assert storable and blob is not None
        name = f"{int(factor)}" * 64
        programs.store(where, name, blob)
        out.append(name)
    return out


def test_damaged_swapped_and_planted_entries_are_refused_before_unpickling(tmp_path, capfd, monkeypatch):
    monkeypatch.setattr(cache, "_SAID", set())  # as a new process: its first line of each kind is said
    where = tmp_path / "traced"
    two, three = _stored_pair(where)
    x = jnp.arange(4.0)
    assert np.array_equal(programs.load(where, two)(x), 2 * np.arange(4.0))
    assert (os.stat(where / (two + programs.SUFFIX)).st_mode & 0o777) == 0o600
    # garbled inside the executable (the SIGILL): the seal fails, the entry goes
    p = where / (two + programs.SUFFIX)
    b = bytearray(p.read_bytes())
    mid = len(b) // 2
    b[mid:mid + 64] = bytes(v ^ 0xFF for v in b[mid:mid + 64])
    p.write_bytes(bytes(b))
    assert programs.load(where, two) is None and not p.exists()
    # swapped between keys: the seal names its key
    two, three = _stored_pair(where)
    a, c = where / (two + programs.SUFFIX), where / (three + programs.SUFFIX)
    blob_a, blob_c = a.read_bytes(), c.read_bytes()
    a.write_bytes(blob_c)
    c.write_bytes(blob_a)
    assert programs.load(where, two) is None and programs.load(where, three) is None
    # planted by hand without a seal (an entry of an older release, or forged): never unpickled
    canary = tmp_path / "ran"
    (where / ("4" * 64 + programs.SUFFIX)).write_bytes(pickle.dumps(Canary(canary)))
    assert programs.load(where, "4" * 64) is None and not canary.exists()
    # a sealed entry that others may write: not loaded either
    payload = pickle.dumps(Canary(canary))
    planted = where / ("5" * 64 + programs.SUFFIX)
    planted.write_bytes(programs.MAGIC + programs.seal("5" * 64, payload) + payload)
    os.chmod(planted, 0o666)
    assert programs.load(where, "5" * 64) is None and not canary.exists()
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
    where = path / programs.FOLDER
    (name, _) = _stored_pair(where)

    def no_utime(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(os, "utime", no_utime)
    monkeypatch.setattr(Path, "unlink", read_only)
    assert programs.load(where, name) is not None  # loading needs no write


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
    assert code == 1 and "removed 0 release folders" in err and "Read-only file system" in err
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
    from fitter.runtime.atomic import file_sha256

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


# -- wrong answers -------------------------------------------------------------------------------
METAL = "lambert+ggx*fresnel"
METAL_TRUTH = {"kd": np.array([0.08, 0.06, 0.03]), "ks": np.array([1.0, 1.0, 1.0]), "alpha": 0.25,
               "eta": np.array([0.27, 0.68, 1.32]), "k": np.array([3.61, 2.62, 2.29])}


@pytest.fixture(scope="module")
def metal():
    import dataclasses

    m = scattered_measurement(METAL, METAL_TRUTH, n=1200, noise=0.03, seed=21)
    return dataclasses.replace(m, sigma=None)  # the noise is estimated: the reweighted path


def _same_fit(a, b, rtol=1e-9):
    for n in a.parameters:
        np.testing.assert_allclose(a.parameters[n].value, b.parameters[n].value, rtol=rtol, err_msg=n)


@pytest.mark.slow(seconds=10)
def test_weights_are_relative_however_small_or_large(metal):
    import dataclasses

    plain = fit(metal, METAL)
    for w in (1e-200, 7.5e150):  # the example, and a second: uniform and huge
        weighted = fit(dataclasses.replace(metal, weight=np.full(metal.n_samples, w)), METAL)
        _same_fit(weighted, plain)
        assert weighted.objective == pytest.approx(plain.objective, rel=1e-9)


def _angle_table(path: Path, m, shift: float) -> Path:
    """``m`` written with its angles on a half-degree grid (exact in binary), azimuths shifted."""
    th = lambda w: np.round(np.degrees(np.arccos(w[:, 2])) * 2) / 2  # noqa: E731
    ph = lambda w: np.round(np.degrees(np.arctan2(w[:, 1], w[:, 0])) * 2) / 2  # noqa: E731
    rows = np.column_stack([th(m.wi), ph(m.wi) + shift, th(m.wo), ph(m.wo) + shift, m.values])
    rows = rows[(rows[:, 0] < 90) & (rows[:, 2] < 90)]
    body = "\n".join(",".join(repr(float(x)) for x in r) for r in rows)
    path.write_text("# angles: degrees\ntheta_i,phi_i,theta_o,phi_o,R,G,B\n" + body + "\n")
    return path


@pytest.mark.slow(seconds=5)
def test_azimuths_a_turn_apart_give_the_same_fit(tmp_path, metal):
    from fitter.io import load

    base = load(_angle_table(tmp_path / "a.csv", metal, 0.0))
    for shift in (360.0, -360.0):
        shifted = load(_angle_table(tmp_path / f"s{shift:g}.csv", metal, shift))
        assert np.array_equal(shifted.wi, base.wi) and np.array_equal(shifted.wo, base.wo)
    assert fit(base, "lambert+ggx").objective == fit(shifted, "lambert+ggx").objective


def test_rows_on_the_horizon_are_masked_not_fitted(tmp_path):
    from fitter.io import load

    good = "10,0,20,180,0.1\n30,0,40,180,0.2\n50,0,60,180,0.3\n"
    for horizon in ("10,0,90,180,0.5\n", "90,0,10,180,0.5\n"):  # at the view's horizon, and the light's
        for quantity in ("brdf", "brdf*cos_o"):
            p = tmp_path / f"h-{quantity}.csv"
            p.write_text(f"# angles: degrees\n# quantity: {quantity}\ntheta_i,phi_i,theta_o,phi_o,Y\n{good}{horizon}")
            m = load(p)
            assert m.n_valid == 3 and not m.mask[3], (quantity, horizon)


def test_a_fit_with_too_few_residuals_or_no_information_says_so():
    import dataclasses

    two = scattered_measurement("lambert", {"kd": np.array([0.3, 0.2, 0.1])}, n=2, noise=0.02, seed=1)
    r = fit(two, "lambert")
    assert r.verdict["grade"] != "good" and "too few to judge" in r.verdict["summary"]
    m = scattered_measurement("lambert", {"kd": np.array([0.3, 0.2, 0.1])}, n=300, noise=0.02, seed=1)
    vague = fit(dataclasses.replace(m, sigma=np.full_like(m.values, 1e3)), "lambert")  # a second example
    assert vague.verdict["grade"] != "good" and "no information" in vague.verdict["summary"]
    with pytest.raises(FitterError, match=r"sigma 1e\+300 .*must be a finite number"):
        fit(dataclasses.replace(m, sigma=np.full_like(m.values, 1e300)), "lambert")


@pytest.fixture(scope="module")
def small_fit_json():
    m = scattered_measurement("lambert+ggx", {"kd": np.array([0.3, 0.2, 0.1]), "ks": np.array([0.5, 0.5, 0.5]),
                                              "alpha": 0.2}, n=400, noise=0.02, seed=2)
    return json.loads(fit(m, "lambert+ggx").dumps())


def _edited(d: dict, path: tuple, value) -> str:
    import copy

    d = copy.deepcopy(d)
    target = d
    for k in path[:-1]:
        target = target.setdefault(k, {}) if isinstance(target, dict) else target[k]
    target[path[-1]] = value
    return json.dumps(d)


@pytest.mark.parametrize("path,value,needle", [
    (("parameters", "alpha", "value"), -0.5, "alpha.value: -0.5 is outside its bounds"),
    (("parameters", "alpha", "value"), 0.0, "alpha.value: 0 is outside its bounds"),
    (("parameters", "alpha", "value"), 1e300, r"alpha.value: 1e\+300 is outside"),
    (("parameters", "kd", "value"), [0.3, 1e308, 0.1], r"kd.value\[1\]: 1e\+308 is outside"),
    (("parameters", "alpha", "min"), -1.0, None),  # a widened min does not widen the model's bound
    (("extra", "colour"), {}, "extra.colour"),
    (("extra", "spectral"), 5, "extra.spectral"),
    (("noise", "a"), "x", "noise"),
    (("verdict",), [1, 2], "verdict"),
    (("verdict", "grade"), "great", "verdict.grade"),
])
def test_hand_edited_fit_json_is_refused_naming_the_field(tmp_path, capsys, small_fit_json, path, value, needle):
    import copy

    d = copy.deepcopy(small_fit_json)
    if path == ("parameters", "alpha", "min"):
        d["parameters"]["alpha"]["value"] = -0.5
    text = _edited(d, path, value) if path != ("noise", "a") else json.dumps({**d, "noise": {"form": "auto", "a": "x"}})
    fj = tmp_path / "x.fit.json"
    fj.write_text(text)
    with pytest.raises(FitterError) as e:
        FitResult.load(fj)
    assert needle is None or re.search(needle, str(e.value)), str(e.value)
    for cmd in (["export", str(fj), "--format", "gltf,json", "-o", str(tmp_path / "p")], ["report", str(fj)],
                ["convert", str(fj), str(tmp_path / "t.binary")]):
        code, err = _main(cmd, capsys)
        assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, (cmd, err)
    assert not (tmp_path / "p").exists() or not list((tmp_path / "p").iterdir())


def test_a_duplicated_key_in_a_fit_json_is_refused(tmp_path, small_fit_json):
    text = json.dumps(small_fit_json)
    fj = tmp_path / "dup.fit.json"
    fj.write_text(text[:-1] + ', "model": "lambert"}')  # the example: a second top-level key
    with pytest.raises(FitterError, match="key 'model' is given twice"):
        FitResult.load(fj)
    fj.write_text(text.replace('"vary": true', '"vary": true, "vary": false', 1))  # and one nested
    with pytest.raises(FitterError, match="key 'vary' is given twice"):
        FitResult.load(fj)


def test_no_table_is_written_that_its_reader_refuses(tmp_path):
    import dataclasses

    from fitter.io import save

    m = scattered_measurement("lambert", {"kd": np.array([0.3, 0.2, 0.1])}, n=50, noise=0.0, seed=1)
    for values in (m.values * 1e15, np.where(np.arange(m.n_samples)[:, None] == 3, np.inf, m.values)):
        bad = dataclasses.replace(m, values=values)
        for fmt, name in (("merl", "t.binary"), ("table", "t.csv")):
            with pytest.raises(FitterError, match="no reader"):
                save(bad, tmp_path / name, fmt)
            assert not (tmp_path / name).exists()


# -- one line and exit 2 -----------------------------------------------------------------------
FELT = str(DATA / "grey-felt.alta")


@pytest.mark.parametrize("args,needle", [
    (["--f-scale", "1e-300"], "--f-scale"),
    (["--f-scale", "5e-324"], "--f-scale"),
    (["--fix", "kd=0.5", "--fix", "ks=1", "--fix", "alpha=0.2"], "every parameter of 'lambert+ggx' is fixed"),
    (["--untie", "alpha", "--untie", "alpha"], "--untie names 'alpha' twice"),
    (["--untie", "alpha", "--fix", "alpha=0.2"], "both to --untie and to --fix"),
    (["--untie", "alpha", "--init", "alpha=0.2"], "both to --untie and to --init"),
    (["--untie", "kd"], "'kd' has one value per channel already"),
    (["--fix", "kd=0.5", "--fix", "kd=0.4"], "--fix kd is given twice, with different values"),
    (["-u", "mcmc", "--steps", "1000000000"], "--steps"),
    (["-u", "mcmc", "--walkers", "1000000"], "--walkers"),
    (["-u", "mcmc", "--walkers", "1000", "--steps", "100000"], "draws, more than"),
    (["-m", "+".join(["lambert"] + ["ggx"] * 29)], "30 terms; fitter fits at most"),
])
def test_impossible_requests_are_one_line_before_any_work(args, needle, capsys, tmp_path):
    t0 = time.perf_counter()
    full = ["fit", FELT, "-o", str(tmp_path / "o")] + (["-m", "lambert+ggx"] if "-m" not in args else []) + args
    code, err = _main(full, capsys)
    assert code == 2 and needle in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and time.perf_counter() - t0 < 30


def _table(tmp_path, name, m) -> str:
    save(m, tmp_path / name, "table")
    return str(tmp_path / name)


def test_a_posterior_with_nothing_to_sample_is_one_line_and_keeps_the_fit(tmp_path, capsys):
    one = scattered_measurement("lambert", {"kd": np.array([0.3, 0.2, 0.1])}, n=3, noise=0.02, seed=4).subset([0])
    exact = scattered_measurement("lambert", {"kd": np.array([0.3, 0.2, 0.1])}, n=300, noise=0.0, seed=4)
    for name, m, needle in (("one.csv", one, "no degrees of freedom"), ("exact.csv", exact, "reproduces the data exactly")):
        code, err = _main(["fit", _table(tmp_path, name, m), "-m", "lambert", "-u", "mcmc", "--steps", "100",
                           "-o", str(tmp_path / "o")], capsys)
        assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err
        assert FitResult.load(tmp_path / "o" / name.replace(".csv", ".fit.json")).model == "lambert"


@pytest.mark.slow(seconds=6)
def test_a_corner_plot_that_cannot_be_drawn_is_a_warning(tmp_path, capsys, monkeypatch):
    import fitter.uncertainty.plots as plots

    def fails(*a, **k):
        raise ValueError("It looks like the parameter(s) in column(s) 0 have no dynamic range.")

    monkeypatch.setattr(plots, "corner_plot", fails)
    m = scattered_measurement("lambert", {"kd": np.array([0.3, 0.2, 0.1])}, n=300, noise=0.02, seed=4)
    code, err = _main(["fit", _table(tmp_path, "m.csv", m), "-m", "lambert", "-u", "mcmc", "--steps", "300",
                       "--walkers", "8", "-o", str(tmp_path / "o")], capsys)
    assert code == 0, err
    r = FitResult.load(tmp_path / "o" / "m.fit.json")
    assert any("corner plot not drawn" in w for w in r.warnings) and r.extra and r.extra.get("posterior")
    assert not (tmp_path / "o" / "m.corner.png").exists()


def test_a_table_of_thousands_of_channels_is_refused_before_allocating(tmp_path, capsys):
    rows = "\n".join(" ".join([f"{0.02 * i:.3f}", f"{0.03 * i:.3f}", "1.0"] + ["0.1"] * 4096) for i in range(1, 40))
    p = tmp_path / "wide.alta"
    p.write_text("#DIM 3 4096\n#PARAM_IN RUSIN_TH_TD_PD\n#PARAM_OUT INV_STERADIAN\n" + rows + "\n")
    t0 = time.perf_counter()
    code, err = _main(["fit", str(p), "-m", "lambert", "-o", str(tmp_path / "o")], capsys)
    assert code == 2 and "4096 channels in one fit" in err and time.perf_counter() - t0 < 30


def test_convert_takes_long_names_and_names_a_folder_in_the_way(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    src = str(DATA / "grey-felt.alta")
    name = "a" * 245 + ".alta"  # 250 characters: a valid name whose temporary name was too long
    code, err = _main(["convert", src, name], capsys)
    assert code == 0 and (tmp_path / name).is_file(), err
    (tmp_path / "d.alta").mkdir()
    code, err = _main(["convert", src, "d.alta"], capsys)
    assert code == 2 and "d.alta is a folder" in err and ".tmp" not in err


def test_a_job_whose_output_folder_is_a_file_gets_the_readme_refusal(tmp_path, capsys):
    _inputs(tmp_path, ["m.csv"])
    (tmp_path / "afile").write_text("")
    job = _job_file(tmp_path, {"defaults": {"model": "lambert"}, "inputs": ["in/m.csv"], "output": {"dir": "afile"}})
    code, err = _main(["batch", str(job)], capsys)
    assert code == 2 and "is a file, not a folder" in err and "File exists" not in err


def test_a_jobs_plain_path_entries_and_non_finite_values(tmp_path):
    _inputs(tmp_path, ["a.csv", "b.csv", "c.csv"])
    job = _job_file(tmp_path, {"defaults": {"model": "lambert"}, "inputs": ["in/a.csv", "in/[bc].csv"]})
    assert [t.label for t in plan(load_job(job), job)] == ["in/a.csv", "in/[bc].csv", "in/[bc].csv"]
    for defaults, line in (({"fix": {"kd": float("nan")}}, "fix.kd"), ({"init": {"kd": float("inf")}}, "init.kd")):
        job = _job_file(tmp_path, {"defaults": {"model": "lambert", **defaults}, "inputs": ["in/a.csv"]})
        with pytest.raises(InputError, match=rf"job.yaml:\d+: defaults\.{line}: Input should be a finite number"):
            load_job(job)


# -- the Python API ------------------------------------------------------------------------------
def test_an_api_error_while_programs_compile_leaves_the_interpreter_whole():
    code = """
import numpy as np
from fitter import synthetic
from fitter.errors import FitterError
from fitter.fit import fit
m = synthetic.scattered_measurement("lambert+ggx", {"kd": np.array([.3, .2, .1]), "ks": np.array([.5, .5, .5]),
                                    "alpha": .2}, n=300, noise=.02, seed=1)
for init in ({"alpha": float("nan")}, {"alpha": [0.1, 0.2, 0.3]}):
    try:
        fit(m, "lambert+ggx", init=init)
    except FitterError as e:
        print("refused:", e)
"""
    for _ in range(2):  # the issue saw 3 aborts in 3 runs
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and r.stdout.count("refused:") == 2, r.stderr[-2000:]


def test_a_hand_built_measurement_is_checked_as_a_file_is(metal):
    import dataclasses

    n = metal.n_samples
    nan_values = metal.values.copy()
    nan_values[5, 1] = np.nan
    cases = [(dict(values=nan_values), "values holds a value that is not a finite number"),
             (dict(sigma=np.zeros_like(metal.values)), "sigma 0 "),
             (dict(sigma=np.full_like(metal.values, 1e-305)), "sigma 1e-305"),
             (dict(sigma=np.full_like(metal.values, 5e-324)), "sigma 4.94066e-324"),
             (dict(weight=-np.ones(n)), "weight must be finite and >= 0"),
             (dict(weight=np.zeros(n)), "every weight is 0"),
             (dict(wi=metal.wi * 2.0), "wi must hold unit vectors")]
    for change, needle in cases:
        with pytest.raises(FitterError, match=re.escape(needle)):
            fit(dataclasses.replace(metal, **change), METAL)
    with pytest.raises(FitterError, match="fixed value of 'kd' = nan is not a finite number"):
        fit(metal, METAL, fix={"kd": float("nan")})
    for f_scale in (0.0, 1e-300, float("inf")):
        with pytest.raises(FitterError, match="f_scale"):
            fit(metal, METAL, robust="huber", f_scale=f_scale)


def test_eval_takes_direction_pairs_and_refuses_anything_else(small_fit_json):
    r = FitResult.from_json(small_fit_json)
    wi = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    wo = np.array([[0.6, 0.0, 0.8], [-0.6, 0.0, 0.8]])
    both = r.eval(wi, wo)
    assert both.shape == (2, 3)
    np.testing.assert_allclose(r.eval(wi[1], wo[1]), both[1:], rtol=1e-12)  # one pair as (3,) vectors
    np.testing.assert_allclose(r.eval(wi * 3.0, wo * 0.5), both, rtol=1e-12)  # normalised
    for a, b, needle in ((wi[:, :2], wo[:, :2], r"shape \(N, 3\)"), (np.ones((5, 3)), np.ones((4, 3)), "5 directions"),
                         (np.ones((2, 3, 3)), np.ones((2, 3, 3)), r"shape \(N, 3\)"),
                         (np.zeros((1, 3)), wo[:1], "no length"), (np.full((1, 3), np.nan), wo[:1], "not finite")):
        with pytest.raises(FitterError, match=needle):
            r.eval(a, b)
