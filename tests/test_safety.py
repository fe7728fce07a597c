"""Hostile input: no code runs from a file beside a fit, no markup from a fit or a manifest reaches a
page raw, and every file fitter writes parses with a strict parser of its language."""
import html
import json
import os
import pickle
import time
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fitter.errors import FitterError
from fitter.fit import FitResult, fit
from fitter.presets import export
from fitter.presets._text import comment_safe
from fitter.report.html import fit_page, index_page
from fitter.synthetic import scattered_measurement
from fitter.uncertainty import sample_posterior
from fitter.uncertainty.posterior import load_chain

pytestmark = pytest.mark.xdist_group("safety")  # its module fixture is computed once

MARKUP = '<script>alert("x")</script><img src=x onerror=alert(1)>'


@pytest.fixture(scope="module")
def small_fit():
    spec = "lambert+ggx*fresnel"
    truth = {"kd": np.array([0.1, 0.2, 0.3]), "ks": np.array([1.0, 0.9, 0.8]), "alpha": np.array(0.2),
             "eta": np.array([1.5, 1.3, 0.9]), "k": np.array([0.3, 1.5, 2.5])}
    m = scattered_measurement(spec, truth, n=600, noise=0.02, seed=1)
    return m, fit(m, spec, loss="l2")


# -- 1. no code execution from a chain file ------------------------------------------------------
class _Payload:
    """Unpickling this object creates the marker file: proof that code ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def _planted_chain(path: Path, marker: Path, walkers=16, ndim=14):
    """An .npz laid out like an old chain file whose random_state is a pickled object array."""
    obj = np.empty(1, dtype=object)
    obj[0] = _Payload(marker)
    with zipfile.ZipFile(path, "w") as z:
        for name, arr in (("chain", np.zeros((10, walkers, ndim))), ("log_prob", np.zeros((10, walkers))),
                          ("seed", np.asarray(0))):
            with z.open(name + ".npy", "w") as f:
                np.lib.format.write_array(f, arr)
        with z.open("random_state.npy", "w") as f:
            np.lib.format.write_array(f, obj, allow_pickle=True)
    # and a raw pickle under an .npz name, for good measure
    return path


@pytest.mark.slow(seconds=5)
def test_a_planted_chain_file_runs_no_code_and_is_refused(tmp_path, small_fit):
    m, r = small_fit
    marker = tmp_path / "pwned"
    chain = _planted_chain(tmp_path / "material.chain.npz", marker)
    with pytest.raises(FitterError, match="not a fitter chain file"):
        sample_posterior(m, r, walkers=16, steps=20, chain_path=chain, progress=False)
    assert not marker.exists()
    raw = tmp_path / "raw.chain.npz"
    raw.write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(FitterError, match="not a fitter chain file"):
        load_chain(raw)
    assert not marker.exists()
    assert chain.read_bytes()[:2] == b"PK"  # the refused file is left as it was, not overwritten


@pytest.mark.slow(seconds=8)
def test_chain_files_hold_plain_arrays_and_resume_exactly(tmp_path, small_fit):
    m, r = small_fit
    path = tmp_path / "c.chain.npz"
    a = sample_posterior(m, r, walkers=16, steps=60, seed=3, progress=False, chain_path=path)
    with np.load(path, allow_pickle=False) as z:  # loads without pickle: no object arrays inside
        assert all(z[k].dtype != object for k in z.files)
    b = sample_posterior(m, r, walkers=16, steps=60, seed=3, progress=False)
    np.testing.assert_array_equal(a.samples, b.samples)
    again = sample_posterior(m, r, walkers=16, steps=60, seed=3, progress=False, chain_path=path)
    np.testing.assert_array_equal(again.samples, a.samples)  # resumed from the file: same chain
    shorter = sample_posterior(m, r, walkers=16, steps=40, seed=3, progress=False, chain_path=path)
    assert shorter.n_steps == 40
    other = sample_posterior(m, r, walkers=16, steps=40, seed=4, progress=False, chain_path=path)
    assert any("new chain" in w for w in other.warnings)


# -- 2. no raw markup in pages -------------------------------------------------------------------
def _poison_strings(obj):
    """Every string in a JSON tree replaced by markup (keys kept, so the structure stays valid)."""
    if isinstance(obj, dict):
        return {k: _poison_strings(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_poison_strings(v) for v in obj]
    if isinstance(obj, str):
        return MARKUP
    return obj


def _raw(page: str) -> bool:
    """Any unescaped piece of the markup: a tag opening or an attribute outside a tag's text."""
    return "<script>alert" in page or "<img src=x" in page or MARKUP in page


def test_markup_in_every_string_field_of_a_fit_reaches_no_page_raw(small_fit, tmp_path):
    _, r = small_fit
    d = json.loads(r.dumps())
    keep = {k: d[k] for k in ("schema", "model", "channels")}  # what decides the structure
    poisoned = {**_poison_strings(d), **keep}
    poisoned["parameters"] = {n: {**p, "units": MARKUP} for n, p in d["parameters"].items()}
    poisoned["correlation"]["names"] = [MARKUP] * len(d["correlation"]["names"])
    poisoned["warnings"] = [MARKUP, MARKUP]
    with pytest.raises(FitterError, match="noise.form"):  # an enumerated field takes its names only
        FitResult.from_json(poisoned)
    poisoned["noise"]["form"], poisoned["verdict"]["grade"] = d["noise"]["form"], d["verdict"]["grade"]
    result = FitResult.from_json(poisoned)
    page = fit_page(result, {}, [tmp_path / (MARKUP.replace("/", "_") + ".mtlx")], tmp_path, MARKUP, [MARKUP])
    assert not _raw(page)
    assert html.escape(MARKUP) in page  # shown, inert


@pytest.mark.parametrize("field,value", [
    (("data", "samples"), MARKUP), (("solver", "iterations"), MARKUP), (("objective",), MARKUP),
    (("metrics", "l2"), MARKUP), (("parameters", "kd", "min"), MARKUP), (("parameters", "kd", "vary"), "yes"),
    (("parameters", "kd", "value"), [0.1, 0.2]), (("parameters", "alpha", "value"), [0.1, 0.2, 0.3]),
    (("parameters", "kd", "value"), [0.1, None, 0.3]), (("metrics", "l2"), float("inf")),
    (("channels",), []), (("parameters",), {}), (("correlation", "matrix"), [[1.0]]),
])
def test_fit_json_is_validated_on_load(small_fit, field, value):
    _, r = small_fit
    d = json.loads(r.dumps())
    node = d
    for key in field[:-1]:
        node = node[key]
    node[field[-1]] = value
    with pytest.raises(FitterError, match="field"):
        FitResult.from_json(d, "edited.fit.json")


def test_fit_json_missing_parameter_and_extra_posterior_markup(small_fit):
    _, r = small_fit
    d = json.loads(r.dumps())
    del d["parameters"]["alpha"]
    with pytest.raises(FitterError, match="missing alpha"):
        FitResult.from_json(d, "x")
    d = json.loads(r.dumps())
    d["extra"] = {"posterior": {"diagnostics": {"walkers": MARKUP}}}
    with pytest.raises(FitterError, match="walkers"):
        FitResult.from_json(d, "x")


def test_older_fit_files_with_nan_error_bars_still_load_and_infinity_does_not(small_fit, tmp_path):
    _, r = small_fit
    d = json.loads(r.dumps())
    d["parameters"]["kd"]["stderr"] = [float("nan"), 0.1, 0.2]
    old = tmp_path / "old.fit.json"
    old.write_text(json.dumps(d))  # Python's json writes NaN, as fitter did before
    assert "NaN" in old.read_text()
    assert np.isnan(FitResult.load(old).parameters["kd"].stderr[0])
    d["parameters"]["kd"]["value"] = [float("inf"), 0.2, 0.3]
    old.write_text(json.dumps(d))
    with pytest.raises(FitterError, match="Infinity is not valid JSON"):
        FitResult.load(old)


def test_fitter_writes_strict_json(small_fit, tmp_path):
    _, r = small_fit
    d = json.loads(r.dumps())
    d["parameters"]["kd"]["stderr"] = [None, 0.1, 0.2]  # a value that is not a number: null
    again = FitResult.from_json(d)
    assert np.isnan(again.parameters["kd"].stderr[0])
    text = again.dumps()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert again.parameters["kd"].at_bound == r.parameters["kd"].at_bound  # at_bound survives the trip


def test_markup_in_every_manifest_field_reaches_the_index_raw_nowhere(tmp_path):
    rows = [{"name": MARKUP, "model": MARKUP, "status": MARKUP, "message": MARKUP, "rank": MARKUP,
             "best": MARKUP, "report": MARKUP, "thumbnail": None,
             "metrics": {MARKUP: MARKUP, "l2": MARKUP, "log": 0.5}},
            {"name": "ok", "model": "lambert", "status": "done", "metrics": "not a dict", "rank": 2}]
    page = index_page(rows, title=MARKUP)
    assert not _raw(page)
    assert page.count(html.escape(MARKUP)) >= 6


# -- 3. every file fitter writes parses strictly, whatever the names -------------------------------
def _check_xml_comments(text: str):
    for body in text.split("<!--")[1:]:
        comment = body.split("-->")[0]
        assert "--" not in comment and not comment.endswith("-"), comment


def _check_shader(text: str, line_comment: str):
    for line in text.splitlines():
        s = line.strip()
        if s.startswith(line_comment):
            assert "*/" not in s
        for lit in s.split('"')[1::2]:  # string literals stay on one line and hold no quote
            assert "\n" not in lit


def _parse_all(paths):
    for p in paths:
        p = Path(p)
        data = p.read_bytes()
        if p.suffix in (".xml", ".mtlx"):
            ET.fromstring(data)  # expat: strict about '--' in comments
            _check_xml_comments(data.decode("utf-8"))
        if p.suffix == ".mtlx":
            import MaterialX as mx

            doc = mx.createDocument()
            mx.readFromXmlString(doc, data.decode("utf-8"))
        if p.suffix == ".json":
            json.loads(data, parse_constant=lambda c, p=p: pytest.fail(f"{p.name}: JSON constant {c}"))
        if p.suffix in (".vfl", ".sl", ".osl"):
            _check_shader(data.decode("ascii"), "//")
        if p.suffix in (".cmd", ".rib"):
            _check_shader(data.decode("ascii"), "#")


names = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), min_size=0, max_size=60) | \
    st.sampled_from(["---", "a--b", "-", "--->", "x*/y", "<!-- -->", "\n\r", "]]>", '"quoted"', "a\x00b"])


@pytest.mark.slow(seconds=5)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=names, meta=names)
def test_every_preset_parses_for_any_name_and_metadata(small_fit, tmp_path_factory, name, meta):
    import dataclasses

    pytest.importorskip("MaterialX", reason="the test extra installs MaterialX")
    _, r = small_fit
    r = dataclasses.replace(r, data={**r.data, "path": meta}, warnings=(meta,),
                            provenance={**r.provenance, "command": meta})
    out = tmp_path_factory.mktemp("presets")
    written = export(r, "vex,rsl,osl,mtlx,mitsuba,json", out, name)
    assert written
    _parse_all(written)


@given(st.text(max_size=200))
def test_comment_safe_leaves_nothing_that_ends_a_comment(text):
    s = comment_safe(text, 120)
    assert "--" not in s and "*/" not in s and "\n" not in s and len(s) <= 120
    assert not s.startswith("-") and not s.endswith("-")
    assert all(32 <= ord(c) < 127 for c in s)


@pytest.mark.slow(seconds=7)
def test_ior_presets_parse_for_hostile_names(tmp_path):
    from fitter.io.optical import OpticalConstants, _Block
    from fitter.ior import reduce_optical_constants
    from fitter.presets.smooth import export_ior

    t = np.array([[0.35, 0.2, 3.0], [0.85, 0.3, 5.0]])
    oc = OpticalConstants("a--b--->.yml", (_Block("nk", ("n", "k"), 0.35, 0.85, table=t),))
    res = reduce_optical_constants(oc)
    for name in ("---", "x*/y", "<!--"):
        _parse_all(export_ior(res, "json,mitsuba,mtlx,osl,vex,rsl", tmp_path, name))


# -- refusals: exit 2, one line, naming what is wrong ------------------------------------------
def _main(args, capsys):
    from fitter.cli import main

    with pytest.raises(SystemExit) as e:
        main(args)
    err = capsys.readouterr().err
    return e.value.code, err


@pytest.mark.parametrize("args,needle", [
    (["fit", "--bogus", "x"], "No such option: --bogus"),
    (["nosuch"], "No such command 'nosuch'"),
    (["fit"], "Missing argument 'path'"),
    (["fit", "data/grey-felt.alta", "--starts", "abc"], "Invalid value for '--starts'"),
    (["fit", "data/grey-felt.alta", "--fix", "kd=nan"], "--fix kd: 'nan' is not a finite number"),
    (["fit", "data/grey-felt.alta", "--f-scale", "-1"], "--f-scale"),
    (["fit", "data/grey-felt.alta", "--spectral", "bogus"], "--spectral: "),
    (["fit", "data/grey-felt.alta", "-m", "lambert", "--models", "auto"], "give --model or --models"),
    (["fit", "data/grey-felt.alta", "-m", ""], "empty model spec"),
    (["fit", "data/grey-felt.alta", "--export", ""], "--export takes a comma-separated list"),
    (["fit", "data/grey-felt.alta", "--init", "kd=3"], "initial value of 'kd' = 3.0 is outside its bounds"),
    (["fit", "data/grey-felt.alta", "--init", "kd=0.3", "--fix", "kd=0.3"], "both to --init and to --fix"),
])
def test_careless_command_lines_are_one_line_refusals(args, needle, capsys, tmp_path, monkeypatch):
    from conftest import ROOT

    monkeypatch.chdir(ROOT)
    code, err = _main(args + (["-o", str(tmp_path)] if args[0] == "fit" and len(args) > 1 else []), capsys)
    assert code == 2, err
    assert needle in err and "internal error" not in err and "Traceback" not in err
    assert len(err.strip().splitlines()) <= 3  # one message (rich may wrap it on a narrow terminal)
    assert not list(tmp_path.glob("*.json"))  # nothing written before the refusal


def test_export_with_no_format_is_refused(small_fit, tmp_path, capsys):
    _, r = small_fit
    fj = tmp_path / "m.fit.json"
    fj.write_text(r.dumps())
    code, err = _main(["export", str(fj), "--format", "", "-o", str(tmp_path / "p")], capsys)
    assert code == 2 and "no preset format given" in err and not (tmp_path / "p").exists()


@pytest.mark.parametrize("yaml_text,needle", [
    ("inputs:\n  - path: a.csv\n    model: lambert\n    model: lambert+ggx*fresnel\n", "key 'model' appears twice"),
    ("inputs:\n  - path: a.csv\noutput:\n  name: '{stem.__class__}'\n", "{stem.__class__} is not allowed"),
    ("inputs:\n  - path: a.csv\noutput:\n  name: '{stem:>3500000000}'\n", "is not allowed"),
    ("inputs:\n  - path: a.csv\noutput:\n  name: '{nope}'\n", "{nope} is not allowed"),
])
def test_job_files_that_are_not_what_they_claim(tmp_path, yaml_text, needle):
    from conftest import DATA

    from fitter.batch import load_job
    from fitter.errors import InputError

    (tmp_path / "a.csv").write_text((DATA / "red-plastic.csv").read_text())
    job = tmp_path / "job.yaml"
    job.write_text(yaml_text)
    with pytest.raises(InputError, match="job.yaml:[0-9]+: ") as e:
        load_job(job)
    assert needle in str(e.value)


def test_outputs_respect_the_umask(tmp_path):
    import os

    from fitter.runtime.atomic import write_text

    old = os.umask(0o022)
    try:
        p = write_text(tmp_path / "x.json", "{}")
    finally:
        os.umask(old)
    assert (p.stat().st_mode & 0o777) == 0o644  # not mkstemp's 0600


def test_damaged_files_and_bad_options_are_one_line_refusals(tmp_path, capsys):
    from conftest import DATA

    trunc = tmp_path / "t.binary.gz"
    trunc.write_bytes((DATA / "gold-ggx.binary.gz").read_bytes()[:5000])
    bad_yaml = tmp_path / "s.yml"
    bad_yaml.write_text('DATA:\n  - "just a string"\n')
    not_utf8 = tmp_path / "u.yml"
    not_utf8.write_bytes(b"\xff\xfe DATA:\n")
    bomb = tmp_path / "bomb.yml"
    lines = ['a0: &a0 ["x","x","x","x","x","x","x","x","x","x"]']
    lines += [f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 8)]
    bomb.write_text("\n".join(lines) + "\nDATA: [*a7]\n")  # 10^8 nodes once expanded
    cases = [(["info", str(trunc)], "damaged or truncated gzip"),
             (["info", str(bad_yaml)], "DATA[0] is a str"),
             (["info", str(not_utf8)], "not UTF-8 text"),
             (["info", str(bomb)], "expands to more than"),
             (["info", str(DATA / "grey-felt.alta"), "-O", "theta_d=abc"], "option theta_d must be a number")]
    for args, needle in cases:
        code, err = _main(args, capsys)
        assert code == 2 and needle in err and "internal error" not in err, (args, err)


# -- wrong acceptances: each refused with its file, line or field --------------------------------
TABLE_HEAD = "# fitter-table 1\n# quantity: brdf\n# angles: degrees\n"


def _table(header="theta_i,phi_i,theta_o,phi_o,R,G,B", rows=None):
    rows = rows or [f"{10 + i},0,{20 + i},180,0.{i + 1},0.2,0.3" for i in range(6)]
    return TABLE_HEAD + header + "\n" + "\n".join(rows) + "\n"


ALTA_HEAD = "#DIM 3 1\n#PARAM_IN RUSIN_TH_TD_PD\n#PARAM_OUT INV_STERADIAN\n"
WRONG = {
    "digit separator": ("t.csv", _table(rows=["10,0,20,180,1_000,0.2,0.3"]), "'1_000' is not a plain number"),
    "unnamed column": ("t.csv", _table("theta_i,phi_i,theta_o,phi_o,R,,B"), "column 6 has no name"),
    "misspelt weight": ("t.csv", _table("theta_i,phi_i,theta_o,phi_o,R,G,B,wieght",
                                        [f"{10 + i},0,{20 + i},180,0.1,0.2,0.3,1" for i in range(4)]),
                        "did you mean 'weight'"),
    "all weights zero": ("t.csv", _table("theta_i,phi_i,theta_o,phi_o,R,G,B,weight",
                                         [f"{10 + i},0,{20 + i},180,0.1,0.2,0.3,0" for i in range(4)]),
                         "every weight is 0"),
    "not a wavelength": ("t.csv", _table("theta_i,phi_i,theta_o,phi_o,1e9nm", ["10,0,20,180,0.2"]),
                         "looks like a wavelength"),
    "negative wavelength column": ("t.csv", _table("theta_i,phi_i,theta_o,phi_o,-500nm", ["10,0,20,180,0.2"]),
                                   "looks like a wavelength"),
    "azimuth of 1e300": ("t.csv", _table(rows=["10,1e300,20,180,0.1,0.2,0.3"]), "not an azimuth"),
    "BRDF of 1e300": ("t.csv", _table(rows=["10,0,20,180,1e300,0.2,0.3", "12,0,22,180,0.1,0.2,0.3"]),
                      "not a plausible BRDF"),
    "all negative": ("t.csv", _table(rows=[f"{10 + i},0,20,180,-0.1,-0.2,-0.3" for i in range(3)]),
                     "is zero or negative: nothing to fit"),
    "all zero": ("t.csv", _table(rows=[f"{10 + i},0,20,180,0,0,0" for i in range(3)]), "is zero: nothing to fit"),
    "ALTA zero outputs": ("a.alta", "#DIM 3 0\n#PARAM_IN RUSIN_TH_TD_PD\n#PARAM_OUT INV_STERADIAN\n0.1 0.2 0.3\n",
                          "#DIM says 0 outputs"),
    "ALTA negative outputs": ("a.alta", "#DIM 3 -2\n#PARAM_IN RUSIN_TH_TD_PD\n#PARAM_OUT INV_STERADIAN\n0.1 0.2 0.3\n",
                              "#DIM says -2 outputs"),
    "ALTA theta_h of 10 rad": ("a.alta", ALTA_HEAD + "0.1 0.2 0.3 0.5\n10 0.2 0.3 0.5\n", "theta_h = 10 outside"),
    "optical n < 0": ("o.yml", "DATA:\n  - type: tabulated nk\n    data: |\n      0.4 -1.5 3.0\n      0.7 1.2 3.0\n",
                      "n = -1.5 must be positive"),
    "optical k < 0": ("o.yml", "DATA:\n  - type: tabulated nk\n    data: |\n      0.4 1.5 -3\n      0.7 1.2 3.0\n",
                      "k = -3 must be >= 0"),
    "one spectral cell of 500": ("s.spd", "wavelength,reflectance\n" + "".join(f"{w},0.4\n" for w in range(400, 700, 10))
                                 + "700,500\n", "reflectance 500 (the scan's other values are fractions)"),
    "negative wavelengths": ("s.spd", "wavelength,reflectance\n" + "".join(f"{w},0.4\n" for w in range(-300, 0, 30)),
                             "are not where reflectance is measured"),
}


@pytest.mark.parametrize("case", sorted(WRONG))
def test_wrong_acceptances_are_refused_with_a_reason(case, tmp_path, capsys):
    name, text, needle = WRONG[case]
    path = tmp_path / name
    path.write_text(text)
    code, err = _main(["info", str(path)], capsys)
    assert code == 2 and needle in err and "internal error" not in err, err
    assert len(err.strip().splitlines()) == 1 and str(path) in err


def test_one_percent_scan_with_a_true_value_above_one_hundred_is_still_percent(tmp_path):
    """A scan in percent (median above 1.5) with one fluorescent reading of 120% is read, not refused."""
    from fitter import load

    path = tmp_path / "p.spd"
    path.write_text("wavelength,reflectance\n" + "".join(f"{w},40\n" for w in range(400, 700, 10)) + "700,120\n")
    m = load(path)
    assert np.isclose(m.values.max() * np.pi, 1.2) and any("percent" in n for n in m.meta.notes)


def test_output_folder_problems_are_found_before_any_work(tmp_path, capsys):
    from conftest import DATA

    afile = tmp_path / "afile"
    afile.write_text("")
    t = time.perf_counter()
    code, err = _main(["fit", str(DATA / "grey-felt.alta"), "-m", "lambert", "-o", str(afile)], capsys)
    assert code == 2 and "is a file, not a folder" in err and time.perf_counter() - t < 5
    locked = tmp_path / "ro"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):  # root writes anywhere: /proc refuses everyone
            locked = Path("/proc/fitter-out")
        code, err = _main(["fit", str(DATA / "grey-felt.alta"), "-m", "lambert", "-o", str(locked)], capsys)
        assert code == 2 and "cannot write there" in err, err
    finally:
        (tmp_path / "ro").chmod(0o700)


def test_a_fit_without_values_is_refused_by_every_reader(small_fit, tmp_path, capsys):
    d = json.loads(small_fit[1].dumps())
    d["parameters"]["kd"]["value"] = [None, 0.2, 0.1] if isinstance(d["parameters"]["kd"]["value"], list) else None
    path = tmp_path / "nan.fit.json"
    path.write_text(json.dumps(d))
    for cmd in (["report", str(path)], ["export", str(path), "--format", "json"], ["posterior", str(path)]):
        code, err = _main(cmd, capsys)
        assert code == 2 and "field parameters.kd.value" in err and "valid number" in err, (cmd, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nan.fit.json"]  # nothing written


def test_filesystem_errors_are_one_line(tmp_path, capsys, monkeypatch):
    """A full disk (ENOSPC) while writing: one line, exit 1, and no partial file left behind."""
    import errno

    from conftest import DATA

    from fitter.runtime import atomic

    real = atomic.atomic_path

    class Full:
        def __init__(self, path, suffix=""):
            self.cm = real(path, suffix)

        def __enter__(self):
            return self.cm.__enter__()

        def __exit__(self, *exc):
            err = OSError(errno.ENOSPC, "No space left on device", "fits/x.fit.json")
            self.cm.__exit__(OSError, err, None)
            raise err

    monkeypatch.setattr(atomic, "atomic_path", Full)
    out = tmp_path / "fits"
    code, err = _main(["fit", str(DATA / "grey-felt.alta"), "-m", "lambert", "-o", str(out)], capsys)
    assert code == 1 and "No space left on device" in err and "internal error" not in err
    assert list(out.iterdir()) == []


# -- fuzzing the text readers: any text is a Measurement or one clean refusal, never a traceback --
_CELL = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-10**400, 10**400).map(str),
                  st.sampled_from(["", " ", "nan", "-inf", "1_000", "1e309", "0x10", "١٢", "1,5", "--", "#", "\x00"]),
                  st.text(max_size=6))
@st.composite
def _mutated(draw, lines):
    """``lines`` (a valid file) with 0-3 mutations: a cell replaced by a hostile one, a cell dropped
    or added, a line removed or duplicated.  About a third of the examples stay valid."""
    lines = list(lines)
    for _ in range(draw(st.integers(0, 3))):
        k = draw(st.integers(0, len(lines) - 1))
        cells = lines[k].split(",") if "," in lines[k] else lines[k].split(" ")
        sep = "," if "," in lines[k] else " "
        op = draw(st.sampled_from(["cell", "cell", "drop", "add", "remove line", "duplicate line"]))
        j = draw(st.integers(0, len(cells) - 1))
        if op == "cell":
            cells[j] = draw(_CELL)
        elif op == "drop" and len(cells) > 1:
            del cells[j]
        elif op == "add":
            cells.insert(j, draw(_CELL))
        if op in ("cell", "drop", "add"):
            lines[k] = sep.join(cells)
        elif op == "remove line" and len(lines) > 2:
            del lines[k]
        elif op == "duplicate line":
            lines.insert(k, lines[k])
    return "\n".join(lines) + "\n"


@st.composite
def _table_text(draw):
    rows = draw(st.lists(st.tuples(st.floats(0, 89), st.floats(-180, 180), st.floats(0, 89), st.floats(-180, 180),
                                   st.floats(0, 5), st.floats(0.01, 5)), min_size=1, max_size=6))
    head = ["# fitter-table 1", "# quantity: brdf", "# angles: degrees", "theta_i,phi_i,theta_o,phi_o,R,G,B"]
    return draw(_mutated(head + [",".join(f"{x:.6g}" for x in r[:5]) + f",{r[5]:.6g},{r[4]:.6g}" for r in rows]))


@st.composite
def _alta_text(draw):
    rows = draw(st.lists(st.tuples(st.floats(0, 1.5), st.floats(0, 1.5), st.floats(0, 3.1), st.floats(0.01, 9)),
                         min_size=1, max_size=6))
    head = ["#DIM 3 1", "#PARAM_IN RUSIN_TH_TD_PD", "#PARAM_OUT INV_STERADIAN"]
    return draw(_mutated(head + [" ".join(f"{x:.6g}" for x in r) for r in rows]))


def _read_or_refuse(tmp_path, name, text):
    from fitter import load
    from fitter.errors import FitterError

    path = tmp_path / name
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        m = load(path)
    except FitterError as e:
        assert "\n" not in str(e).strip(), str(e)
        return
    assert np.isfinite(m.values[m.mask]).all() and np.isfinite(m.wi).all() and np.isfinite(m.wo).all()
    assert (m.wi[m.mask, 2] > 0).all() and (m.wo[m.mask, 2] > 0).all()


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=_table_text())
def test_fuzzed_tables_load_or_are_refused_cleanly(tmp_path, text):
    _read_or_refuse(tmp_path, "fuzz.csv", text)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=_alta_text())
def test_fuzzed_alta_files_load_or_are_refused_cleanly(tmp_path, text):
    _read_or_refuse(tmp_path, "fuzz.alta", text)


def test_exr_ranges_beyond_their_axis_are_refused_not_wrapped(capsys):
    from conftest import DATA

    exr = str(DATA / "blue-paint-slice.exr")
    for opt, needle in (("x_range=0,3.5", "x_range 0,3.5 lies outside [0, 1.5708]"),
                        ("y_range=0,90", "y_range 0,90 lies outside"), ("phi_d=100", "phi_d 100 is more than a turn"),
                        ("x_range=0,inf", "lies outside")):
        code, err = _main(["info", exr, "-O", opt], capsys)
        assert code == 2 and needle in err, (opt, err)
