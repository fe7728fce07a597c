"""What a notebook user and a shell user meet first: short reprs, an HTML view, ``result.eval``,
``fitter.fit`` callable, one naming rule, help without stray type tags, the file's own hash."""
import hashlib
import json

import numpy as np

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
    page = r._repr_html_()
    assert "<table>" in page and "<b>bold</b>" not in page and "&lt;b&gt;bold" in page
    assert page.count("<tr>") == 1 + len(r.parameters)


def test_result_eval_is_the_fitted_model():
    m = scattered_measurement(SPEC, TRUTH, n=400, seed=2)
    r = fitter.fit(m, SPEC, noise="none")
    model = fitter.parse_model(SPEC, 3)
    np.testing.assert_array_equal(r.eval(m.wi, m.wo), model(r.values(), m.wi, m.wo))
    np.testing.assert_allclose(r.eval(m.wi, m.wo), m.values, rtol=1e-6, atol=1e-9)  # exact data: the truth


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
