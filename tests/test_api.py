"""What a notebook user and a shell user meet first: short reprs, an HTML view, ``result.eval``,
``fitter.fit`` callable, one naming rule, help without stray type tags, the file's own hash."""
import hashlib
import json
import re

import numpy as np
import pytest

import fitter
from fitter.batch.tasks import model_tag
from fitter.synthetic import scattered_measurement

SPEC = "lambert+ggx*fresnel"
TRUTH = {"kd": np.array([0.3, 0.2, 0.1]), "ks": np.array([0.8, 0.7, 0.5]), "alpha": np.array(0.2),
         "eta": np.array([0.2, 0.4, 1.4]), "k": np.array([3.5, 2.6, 1.9])}


def test_reprs_are_short_and_the_html_view_escapes():
    m = scattered_measurement(SPEC, TRUTH, n=500, noise=0.02, seed=1, source="<b>bold</b>")
    assert len(repr(m)) < 200 and f"{m.n_samples:,} samples" in repr(m)
    r = fitter.fit(m, SPEC)  # the package is callable as its entry point
    assert len(repr(r)) < 300 and "verdict" in repr(r)
    shown = {}

    class Formatter:  # IPython's HTML formatter, as much of it as fitter uses
        def for_type_by_name(self, module, name, fn):
            shown[module, name] = fn

    shell = type("Shell", (), {"display_formatter": type("D", (), {"formatters": {"text/html": Formatter()}})()})()
    assert not fitter.show_results_as_html(type("IPython", (), {"get_ipython": staticmethod(lambda: None)}))
    assert fitter.show_results_as_html(type("IPython", (), {"get_ipython": staticmethod(lambda: shell)}))
    view = shown["fitter.fit.result", "FitResult"]  # the name IPython looks the type up by
    assert type(r).__module__ == "fitter.fit.result" and type(r).__name__ == "FitResult"
    page = view(r)
    assert "<table>" in page and "<b>bold</b>" not in page and "&lt;b&gt;bold" in page
    rows = sum(int(np.size(p.value)) for p in r.parameters.values())  # a row per value: per channel for kd, ks
    assert page.count("<tr>") == 1 + rows and rows > len(r.parameters)


@pytest.mark.slow(seconds=6)
def test_result_eval_is_the_fitted_model_with_its_untied_widths_after_a_reload():
    """Each channel's data made by a one-channel model of its own width (no untie machinery); the
    fit unties alpha, and its result, and the result read back from JSON, evaluate as the data."""
    import dataclasses

    alphas = (0.12, 0.2, 0.35)
    base = scattered_measurement(SPEC, TRUTH, n=600, seed=2)
    one = fitter.parse_model(SPEC, 1)
    columns = [one({k: (np.asarray(v)[c] if np.ndim(v) else v) for k, v in {**TRUTH, "alpha": alphas[c]}.items()},
                   base.wi, base.wo)[:, 0] for c in range(3)]
    m = dataclasses.replace(base, values=np.stack(columns, axis=1))
    r = fitter.fit(m, SPEC, noise="none", untie=("alpha",))
    np.testing.assert_allclose(r.values()["alpha"], alphas, rtol=1e-5)
    np.testing.assert_allclose(r.eval(m.wi, m.wo), m.values, rtol=1e-6, atol=1e-9)  # exact data: the truth
    again = fitter.FitResult.from_json(json.loads(r.dumps()))
    assert again.fitted().model.untied == ("alpha",)
    np.testing.assert_allclose(again.eval(m.wi, m.wo), m.values, rtol=1e-6, atol=1e-9)


def test_model_tags_keep_terms_readable():
    assert model_tag("lambert+ggx*dielectric") == "lambert_ggx-dielectric"
    assert model_tag("lambert+beckmann*fresnel") != model_tag("lambert+blinn-phong*fresnel")


def test_help_has_no_stray_type_tags_and_fits_80_columns(capsys):
    from fitter.cli import main

    for args in (["--help"], ["fit", "--help"], ["batch", "--help"], ["cache", "--help"]):
        try:
            main(args)
        except SystemExit as e:
            assert e.code in (0, None)
        out = capsys.readouterr().out
        assert "Usage: " in out
        assert "<bool>" not in out and max(len(line) for line in out.splitlines()) <= 80, args


def test_every_fit_setting_has_an_option_that_reaches_it():
    """A value given on the command line arrives in the settings the command runs with, for every
    field of FitSettings (one flag each), and nothing else changes."""
    import typer
    from typer.testing import CliRunner

    from fitter.cli import FIT_FLAGS, takes_settings
    from fitter.settings import FitSettings

    seen = {}
    app = typer.Typer()

    @app.command()
    @takes_settings(*FIT_FLAGS)
    def probe(path: str, settings=None, tail: int = typer.Option(0, "--tail")):
        seen.update(settings=settings, path=path, tail=tail)

    args = ["x.csv", "-m", "lambert+beckmann*fresnel", "-l", "ngan", "--noise", "proportional", "-s", "optx-lm",
            "--fix", "k=0", "--init", "eta=0.2,0.4,1.4", "--untie", "alpha", "--robust", "huber",
            "--f-scale", "0.5", "--starts", "3", "-u", "mcmc", "--walkers", "8", "--steps", "50", "--seed", "7",
            "-e", "json,osl", "--spectral", "per-band", "--space", "ACEScg", "--illuminant", "D50",
            "--observer", "10", "--adaptation", "CAT16", "-r", "-f", "table", "-O", "a=b", "--tail", "4"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    expected = FitSettings.model_validate({
        "model": "lambert+beckmann*fresnel", "loss": "ngan", "noise": "proportional", "solver": "optx-lm",
        "fix": {"k": 0.0}, "init": {"eta": [0.2, 0.4, 1.4]}, "untie": ["alpha"], "robust": "huber",
        "f_scale": 0.5, "starts": 3, "uncertainty": "mcmc", "mcmc": {"walkers": 8, "steps": 50, "seed": 7},
        "exports": ["json", "osl"], "report": True, "format": "table", "options": {"a": "b"},
        "spectral": {"method": "per-band", "space": "ACEScg", "illuminant": "D50", "observer": "10",
                     "adaptation": "CAT16"}})
    assert seen == {"settings": expected, "path": "x.csv", "tail": 4}
    defaults = FitSettings()
    assert all(getattr(seen["settings"], f) != getattr(defaults, f) for f in FitSettings.model_fields)
    r = CliRunner().invoke(app, ["x.csv"])
    assert r.exit_code == 0 and seen["settings"] == defaults
    assert "model" not in seen["settings"].model_fields_set  # what `--models` checks: no --model given


@pytest.mark.parametrize("args,option", [(["--spectral", "bogus"], "--spectral:"), (["--observer", "5"], "--observer:"),
                                         (["--noise", "loud"], "--noise:"), (["-u", "maybe"], "--uncertainty:")])
def test_a_bad_setting_names_the_option_that_was_typed(args, option, capsys):
    from fitter.cli import main

    with pytest.raises(SystemExit) as e:
        main(["fit", "data/grey-felt.alta", *args])
    err = capsys.readouterr().err
    assert e.value.code == 2 and option in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("width", [80, 120, 200])
def test_the_batch_summary_fits_the_terminal_and_never_cuts_a_name(width):
    """80, 120 and 200 columns: no line is wider than the terminal, every part of a model name
    (``lambert+``, ``beckmann*``, ``dielectric``) is on one line, a failed fit's message is there
    in full, and each fit's typical error is shown."""
    import io
    from types import SimpleNamespace

    from rich.console import Console

    from fitter.cli import batch_table

    models = ["lambert+beckmann*dielectric", "lambert+blinn-phong-normalized", "lambert+ggx*fresnel"]
    names = [f"red-plastic-{model_tag(x)}" for x in models]
    msg = "data.csv:12: field 'theta_i': expected a number, found 'abc'"
    tasks = [SimpleNamespace(name=n, settings={"model": x}) for n, x in zip(names, models, strict=True)]
    entries = {names[0]: {"aic": -29308.0, "rank": 1, "best": True, "verdict": "questionable", "seconds": 8.8,
                          "typical_error": [0.0337, 0.091]},
               names[1]: {"aic": -20843.5, "rank": 2, "verdict": "inadequate", "seconds": 9.1,
                          "typical_error": "an edited manifest's text"},
               names[2]: {"message": msg, "seconds": 0.1}}
    summary = SimpleNamespace(tasks=tasks, entries=entries,
                              status={names[0]: "done", names[1]: "cached", names[2]: "failed"})
    console = Console(width=width, file=io.StringIO(), record=True)
    console.print(batch_table(summary, SimpleNamespace(rank_by="aic"), "job.yaml", width))
    text = console.export_text()
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= width
    for x in [*models, *names]:
        for part in re.split(r"(?<=[+*_-])", x):
            assert any(part in line for line in lines), (part, text)
    assert msg in " ".join(" ".join(line.split()) for line in lines) or msg in " ".join(text.split())
    assert "1 *best*" in text and "questionable" in text and "-29308" in text
    assert "3.37%" in text and "edited" not in text  # the typical error, and nothing for what is not one


def test_the_fit_records_the_files_own_hash(tmp_path):
    from conftest import DATA

    from fitter.cli import main

    src = DATA / "red-plastic.csv"
    try:
        main(["fit", str(src), "-m", "lambert", "-o", str(tmp_path)])
    except SystemExit as e:
        assert e.code in (0, None)
    d = json.loads((tmp_path / "red-plastic.fit.json").read_text())
    assert d["data"]["file_sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()


@pytest.mark.slow(seconds=11)
def test_the_terminal_says_how_faithful_each_preset_is(tmp_path, capsys):
    """An exact GGX conductor fit: the Mitsuba closure is exact, the classic Phong shader is an
    approximation, and the error printed is the one the preset files carry."""
    from fitter.cli import main
    from fitter.presets import fidelity
    from fitter.presets.seed import seed_presets

    m = scattered_measurement(SPEC, TRUTH, n=800, seed=3)
    r = fitter.fit(m, SPEC, noise="none")
    lines = dict(line.split(": ", 1) for line in fidelity(r, "mitsuba,vex,merl"))
    assert lines["mitsuba"] == "exact" and lines["merl"].startswith("exact")
    phong = next(s for s in seed_presets(r.fitted()) if s.shader == "Phong")
    assert not phong.exact and f"Phong approximate, error {phong.error:.3g}" in lines["vex"]
    path = tmp_path / "x.fit.json"
    path.write_text(r.dumps())
    try:
        main(["export", str(path), "--format", "vex", "-o", str(tmp_path / "p")])
    except SystemExit as e:
        assert e.code in (0, None)
    assert f"Phong approximate, error {phong.error:.3g}" in capsys.readouterr().err


def test_presets_write_negligible_values_as_zero():
    from fitter.presets._text import fmt

    assert fmt(2.6e-210) == "0" and fmt(-1e-13) == "0" and fmt(0.5) == "0.5" and fmt(1.5e-9) == "1.5e-09"


@pytest.mark.slow(seconds=5)
def test_plot_returns_the_report_figures():
    from conftest import DATA

    from fitter.fit import fit

    m = fitter.load(DATA / "blue-paint-slice.exr")
    r = fit(m, "lambert+blinn-phong-normalized")
    figs = fitter.plot(r, m)
    assert set(figs) == {"polar", "halfdiff", "residuals"}
    assert len(figs["residuals"].axes) == 3
    assert type(figs["polar"]).__name__ == "Figure"
    titles = [t.get_text() for ax in figs["polar"].axes for t in ax.texts if t.get_text().startswith("theta_i =")]
    assert len(titles) == 10 and sum("log" in t for t in titles) == 5  # five incidences, linear and log
    assert len(figs["halfdiff"].axes) >= 3  # data, fit, ratio (and colour bars)
    assert set(fitter.plot(r)) == {"polar"}  # without data: the fit only


def _run(args, capsys):
    from fitter.cli import main

    try:
        main([str(a) for a in args])
        code = 0
    except SystemExit as e:
        code = e.code or 0
    return code, capsys.readouterr().err


def test_convert_round_trips_samples_through_alta_and_the_table(tmp_path, capsys):
    from conftest import DATA

    from fitter import geometry

    src = fitter.load(DATA / "red-plastic.csv")
    assert _run(["convert", DATA / "red-plastic.csv", tmp_path / "rp.alta"], capsys)[0] == 0
    assert _run(["convert", tmp_path / "rp.alta", tmp_path / "back.csv"], capsys)[0] == 0
    back = fitter.load(tmp_path / "back.csv")
    np.testing.assert_allclose(back.values, src.values, rtol=1e-15)
    a = geometry.directions_to_rusinkiewicz(src.wi, src.wo)
    b = geometry.directions_to_rusinkiewicz(back.wi, back.wo)
    for k in (0, 2):  # theta_h, theta_d: isotropic ALTA keeps them; phi_h is not stored
        np.testing.assert_allclose(b[k], a[k], atol=1e-9)
    np.testing.assert_allclose(np.cos(b[3]), np.cos(a[3]), atol=1e-9)  # phi_d, up to its sign convention


def test_convert_tabulates_a_fit_in_merl_and_exr(tmp_path, capsys):
    m = scattered_measurement(SPEC, TRUTH, n=600, seed=5)
    r = fitter.fit(m, SPEC, noise="none")
    fit_json = tmp_path / "x.fit.json"
    fit_json.write_text(r.dumps())
    for out in ("x.binary", "x.exr"):
        code, err = _run(["convert", fit_json, tmp_path / out], capsys)
        assert code == 0, err
        t = fitter.load(tmp_path / out)
        want = r.eval(t.wi, t.wo)
        np.testing.assert_allclose(t.values, want, rtol=1e-6 if out.endswith("exr") else 1e-12, atol=1e-12)
    assert fitter.load(tmp_path / "x.binary").n_valid > 1_000_000


def test_convert_refuses_cleanly(tmp_path, capsys):
    from conftest import DATA

    code, err = _run(["convert", DATA / "grey-felt.alta", tmp_path / "x.foo"], capsys)
    assert code == 2 and "no writable format has this suffix" in err
    code, err = _run(["convert", DATA / "grey-felt.alta", tmp_path / "x.binary"], capsys)
    assert code == 2 and "only MERL-gridded measurements" in err
    assert not list(tmp_path.iterdir())
