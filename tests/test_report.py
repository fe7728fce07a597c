"""Reports: every picture exists at its size and is not blank, the lit-sphere EXR is the model's
radiance, the HTML parses and holds what it must, and nothing needs a display or ``corner``."""
from __future__ import annotations

import re
import subprocess
import sys
from html.parser import HTMLParser

import numpy as np
import pytest
from conftest import DATA
from PIL import Image

from fitter.fit import fit
from fitter.io import load
from fitter.models.model import parse_model
from fitter.report import batch_index, build_report
from fitter.synthetic import scattered_measurement
from fitter.uncertainty import attach, sample_posterior

pytestmark = pytest.mark.xdist_group("report")  # its module fixture is computed once

SIZE = 96


@pytest.fixture(scope="module")
def gold():
    """The shipped MERL sample and a fit to a 20,000-bin subsample of it (grid indices kept)."""
    m = load(DATA / "gold-ggx.binary.gz")
    return m, fit(m.subsample(20000, seed=3), "lambert+ggx*fresnel", loss="log")


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs, self.links, self.text = [], [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a["src"])
        if tag == "a":
            self.links.append(a["href"])

    def handle_data(self, data):
        self.text.append(data)


def _not_blank(png, size=None):
    im = np.asarray(Image.open(png).convert("RGB"), float)
    if size is not None:
        assert im.shape[1::-1] == size, (png, im.shape)
    assert im.std() > 10.0, f"{png} looks blank (pixel sd {im.std():.2f})"


def test_report_images_sizes_and_html(gold, tmp_path):
    m, r = gold
    preset = tmp_path / "fitter_gold.mitsuba.xml"
    preset.write_text("<bsdf/>")
    rep = build_report(r, m, tmp_path, "gold", presets=[preset], size=SIZE)
    assert set(rep.images.values()) == {tmp_path / f"gold.{k}.png" for k in ("polar", "halfdiff", "residuals", "sphere")}
    _not_blank(tmp_path / "gold.polar.png", (1600, 560))
    _not_blank(tmp_path / "gold.halfdiff.png", (1400, 460))
    _not_blank(tmp_path / "gold.residuals.png", (1400, 440))
    _not_blank(tmp_path / "gold.sphere.png", (2 * SIZE + 8, SIZE))
    page = _Page()
    page.feed(rep.html.read_text())
    text = " ".join(page.text)
    assert len(page.imgs) == 4 and all(s.startswith("data:image/png;base64,") for s in page.imgs)
    for name in r.parameters:
        assert name in text
    for metric in r.metrics:
        assert metric in text
    assert "fitter_gold.mitsuba.xml" in page.links
    assert "colour_space" in text and "light_units" in text  # the conventions table
    a, b, c = r.correlated_pairs()[0]  # the strongest correlation, as the terminal lists it
    assert "Correlations" in text and f"C({a}, {b}) = {c:+.4f}" in r.report() and f"{c:+.4f}" in text


def test_lit_sphere_exr_is_the_models_radiance(gold, tmp_path):
    """At sampled pixels the EXR's linear value equals pi * rho(wi, wo) * cos(theta_i) for that
    pixel's normal, the documented light and the view +z, computed here in another tangent frame."""
    import OpenEXR

    m, r = gold
    build_report(r, None, tmp_path, "g", size=SIZE)
    with OpenEXR.File(str(tmp_path / "g.sphere-fit.exr"), separate_channels=True) as f:
        ch = f.channels()
        img = np.stack([ch[c].pixels for c in "RGB"], -1).astype(float)
    assert img.shape == (SIZE, SIZE, 3)
    model = parse_model(r.model, 3)
    values = r.values()
    light = np.array([-1.0, 1.0, 1.5]) / np.linalg.norm([-1.0, 1.0, 1.5])
    rng = np.random.default_rng(0)
    checked = 0
    for row, col in rng.integers(0, SIZE, (200, 2)):
        x, y = 2 * (col + 0.5) / SIZE - 1, 1 - 2 * (row + 0.5) / SIZE
        if x * x + y * y >= 0.98:
            assert x * x + y * y < 1 or np.all(img[row, col] == 0)
            continue
        n = np.array([x, y, np.sqrt(1 - x * x - y * y)])
        t = np.cross([0.3, 0.5, 0.8], n)
        t /= np.linalg.norm(t)
        b = np.cross(n, t)
        wi = np.array([light @ t, light @ b, light @ n])
        wo = np.array([t[2], b[2], n[2]])  # the view (0, 0, 1) in the same frame
        expect = np.zeros(3) if wi[2] <= 0 else \
            np.pi * np.asarray(model(values, wi[None], wo[None]))[0] * wi[2]
        np.testing.assert_allclose(img[row, col], expect, rtol=1e-5, atol=1e-7)
        checked += 1
    assert checked > 100


@pytest.mark.slow(seconds=5)
def test_report_with_posterior(tmp_path):
    m = scattered_measurement("lambert+blinn-phong", {"kd": np.array([0.2, 0.3, 0.4]), "ks": np.array([0.1] * 3),
                                                      "rough": 0.2}, n=1500, noise=0.02, seed=4)
    r = fit(m, "lambert+blinn-phong", loss="l2")
    post = sample_posterior(m, r, walkers=16, steps=120, seed=0, progress=False,
                            chain_path=tmp_path / "p.chain.npz")
    r = attach(r, post)
    rep = build_report(r, m, tmp_path, "p", size=64)
    corner = tmp_path / "p.corner.png"
    assert rep.images["posterior corner plot (red: optimum)"] == corner
    _not_blank(corner)
    assert "halfdiff" not in " ".join(str(p) for p in rep.images.values())  # scattered: no map
    page = _Page()
    page.feed(rep.html.read_text())
    assert "posterior median" in " ".join(page.text) and len(page.imgs) == 4  # polar, residuals, sphere, corner


def test_batch_index_sorts_and_embeds(gold, tmp_path):
    m, r = gold
    rep = build_report(r, None, tmp_path, "a", size=48)
    rows = [{"name": "a", "report": "a.report.html", "thumbnail": rep.thumbnail, "model": r.model, "status": "done",
             "metrics": r.metrics, "rank": 1, "best": True},
            {"name": "b<script>", "status": "failed", "message": "bad file", "metrics": {}}]
    page = _Page()
    page.feed(batch_index(rows, tmp_path / "index.html").read_text())
    assert page.links == ["a.report.html"] and page.imgs[0].startswith("data:image/png;base64,")
    html = (tmp_path / "index.html").read_text()
    assert "b&lt;script&gt;" in html and "sortable" in html


@pytest.mark.slow
def test_cli_fit_report_and_report_command(tmp_path):
    src = DATA / "red-plastic.csv"
    run = subprocess.run([sys.executable, "-m", "fitter.cli", "fit", str(src), "-m", "lambert+blinn-phong",
                          "-o", str(tmp_path), "--report", "-e", "json"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "red-plastic.report.html").exists()
    again = subprocess.run([sys.executable, "-m", "fitter.cli", "report", str(tmp_path / "red-plastic.fit.json"),
                            "--data", str(src), "-o", str(tmp_path / "r2"), "--size", "64"],
                           capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    _not_blank(tmp_path / "r2" / "red-plastic.sphere.png", (2 * 64 + 8, 64))
    bad = subprocess.run([sys.executable, "-m", "fitter.cli", "report", str(tmp_path / "red-plastic.fit.json"),
                          "--lights", "disco"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--lights" in bad.stderr and "Traceback" not in bad.stderr
    # an optional dependency that is missing is one line naming the extra, brackets intact
    code = ("import sys; sys.modules['MaterialX'] = None; from fitter.cli import main; "
            "main(['export', sys.argv[1], '-f', 'mtlx', '-o', sys.argv[2]])")
    nomtlx = subprocess.run([sys.executable, "-c", code, str(tmp_path / "red-plastic.fit.json"), str(tmp_path / "x")],
                            capture_output=True, text=True)
    assert nomtlx.returncode == 2 and "brdf-fitter[validate]" in nomtlx.stderr and "Traceback" not in nomtlx.stderr


@pytest.mark.parametrize("floor, top", [(0.09, 0.12), (1e-3, 40.0), (0.2, 0.21), (1e-9, 1e-8)])
def test_log_polar_axes_are_readable(floor, top):
    """Every log panel spans at least a decade and labels at least two ticks inside its range."""
    from fitter.report.figures import log_axis

    lo, hi, ticks, labels = log_axis(floor, top)
    assert hi - lo >= 1.0 and lo <= np.log10(floor) and hi >= np.log10(top)
    assert len(ticks) >= 2 and len(labels) == len(ticks) and all(lo <= t <= hi for t in ticks)
    assert len(set(labels)) == len(labels)


def test_an_empty_share_of_the_data_sphere_is_stated(tmp_path):
    """Scattered data that miss half the directions: the report says what share of the data
    sphere is empty, not only a pixel count."""
    from fitter.fit import fit
    from fitter.report import build_report
    from fitter.synthetic import scattered_measurement

    truth = {"kd": np.array([0.4]), "ks": np.array([0.3]), "exponent": np.array(20.0)}
    m = scattered_measurement("lambert+blinn-phong-normalized", truth, n=600, seed=1, channels=("Y",))
    m = m.subset(np.flatnonzero(m.wo[:, 0] > 0.2))  # nothing seen from the -x half
    r = fit(m, "lambert+blinn-phong-normalized", loss="l2")
    rep = build_report(r, m, tmp_path, "half", size=48)
    (note,) = [n for n in rep.notes if n.startswith("lit sphere:")]
    share = int(note.split("%")[0].split()[-1])
    assert 5 <= share <= 100 and "shown black" in note, note


def test_residual_profiles_are_binned_quantiles():
    """A residual of exactly 0.1 below theta 30 deg and 0 above, with spread: the binned medians
    and bands find both, and bins with too few values are left empty."""
    from fitter.report.figures import binned_quantiles

    rng = np.random.default_rng(0)
    x = rng.uniform(0, 60, 20000)
    y = np.where(x < 30, 0.1, 0.0) + rng.normal(0, 0.01, x.size)
    centres, lo, mid, hi = binned_quantiles(x, y, np.arange(0, 92, 2.0))
    inner = centres < 28
    assert np.allclose(mid[inner], 0.1, atol=0.003) and np.allclose(mid[(centres > 32) & (centres < 60)], 0, atol=0.003)
    assert np.allclose((hi - lo)[centres < 60], 0.02, rtol=0.25)  # 16-84% of N(0, 0.01) is 2 sigma wide
    assert np.isnan(mid[centres > 60]).all()


def test_directional_albedo_of_data_and_fit(gold):
    """The data's albedo through the MERL bin lookup equals a plain midpoint integration of the same
    lookup over (theta_o, phi_o), and a constant rho gives its analytic albedo pi rho; directions
    with no data leave the data albedo out instead of counting them as black."""
    from fitter.report.figures import albedo_curves
    from fitter.report.lookup import DataLookup

    m, _ = gold
    lookup = DataLookup(m)
    const = lambda wi, wo: np.full((len(wi), 3), 0.25 / np.pi)
    a_fit, a_dat, covered = albedo_curves(const, lookup, [10.0, 40.0, 70.0])
    assert np.allclose(a_fit, 0.25, rtol=2e-3)
    n_t, n_p = 180, 360
    t = (np.arange(n_t) + 0.5) * (np.pi / 2 / n_t)
    ph = (np.arange(n_p) + 0.5) * (2 * np.pi / n_p)
    T, P = np.meshgrid(t, ph, indexing="ij")
    wo = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    w = (np.cos(T) * np.sin(T) * (np.pi / 2 / n_t) * (2 * np.pi / n_p)).reshape(-1)
    for k, ti in enumerate((10.0, 40.0, 70.0)):
        wi = np.tile([np.sin(np.radians(ti)), 0.0, np.cos(np.radians(ti))], (len(wo), 1))
        ref = np.nansum(lookup(wi, wo) * w[:, None], axis=0)
        assert covered[k] > 0.98 and np.allclose(a_dat[k], ref, rtol=0.02), (ti, a_dat[k], ref)
    half = lambda wi, wo: np.where(wo[:, :1] > 0, 0.25 / np.pi, np.nan) * np.ones((1, 3))
    _, a_half, cov_half = albedo_curves(const, half, [30.0])
    assert np.isnan(a_half).all() and 0.3 < cov_half[0] < 0.7


def test_parameter_table_has_one_number_per_cell():
    """A narrow window (900 px) must not break numbers: each cell holds one number and does not wrap,
    per-channel parameters get a row per channel, and wide tables scroll instead of squeezing."""
    from types import SimpleNamespace

    from fitter.report.html import CSS, param_table

    p = SimpleNamespace(value=[1.234567e-05, 0.5, 0.25], stderr=[1e-7, 2e-3, 3e-3], posterior=None, at_bound=None,
                        vary=True, determined=True, tradeoff=(), min=0.0, max=1.0, units="1/sr")
    q = SimpleNamespace(value=12.5, stderr=0.5, posterior={"median": 12.4, "p16": 12.0, "p84": 12.9}, at_bound=None,
                        vary=True, determined=True, tradeoff=(), min=1.0, max=1e4, units="")
    r = SimpleNamespace(parameters={"kd": p, "exponent": q}, channels=("R", "G", "B"))
    page = _Page()
    html_text = param_table(r)
    page.feed(html_text)
    assert html_text.count("<tr>") == 1 + 3 + 1 and 'class=scroll' in html_text
    cells = [re.sub(r"\[[^\]]*\]", "", c.split("</td>")[0]) for c in re.split(r"<td class=num[^>]*>", html_text)[1:]]
    assert len(cells) == (3 * 3 + 1) + (3 + 1) and all(", " not in c for c in cells)  # one number (or one interval) per cell
    assert "1.23457e-05" in html_text and "12.4 [12, 12.9]" in html_text
    assert "white-space:nowrap" in CSS.split("td.num{")[1].split("}")[0] and "overflow-x:auto" in CSS


def test_a_preset_that_cannot_be_written_fails_before_the_fit(tmp_path, monkeypatch, capsys):
    """Without MaterialX, ``fit --export openpbr`` is one line naming the extra, at once: nothing
    is read, no fit runs and nothing is written."""
    import fitter.io
    from fitter.cli import main

    monkeypatch.setitem(sys.modules, "MaterialX", None)
    monkeypatch.setattr(fitter.io, "load", lambda *a: pytest.fail("the input was read"))
    with pytest.raises(SystemExit) as e:
        main(["fit", str(DATA / "red-plastic.csv"), "-o", str(tmp_path / "out"), "-e", "json,openpbr"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "openpbr preset needs MaterialX" in err and "brdf-fitter[validate]" in err
    assert len(err.strip().splitlines()) == 1 and not any((tmp_path / "out").rglob("*"))  # no file written


def test_scattered_lookup_is_the_nearest_sample_or_nothing():
    """For scattered data the lookup gives the nearest measured pair of an isotropic BRDF, found
    here by brute force on the angles (theta_i, theta_o, phi_o - phi_i) instead of the lookup's
    own features; a pair rotated about the normal finds its own sample, and a query with no
    sample within ``max_distance`` gives NaN (the search is bounded, so it must still say so)."""
    from fitter.measurement import Measurement, Meta
    from fitter.report.lookup import DataLookup

    rng = np.random.default_rng(3)

    def dirs(theta, phi):
        return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)

    n = 400  # a sparse band: theta_i in 20..40 degrees only
    ti, to = np.radians(rng.uniform(20, 40, n)), np.radians(rng.uniform(0, 80, n))
    pi, po = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
    vals = rng.uniform(0.1, 1.0, (n, 1))
    m = Measurement(dirs(ti, pi), dirs(to, po), vals, ("Y",), np.ones(n, bool), Meta("scattered", "synthetic"))
    lookup = DataLookup(m, max_distance=0.06)
    spin = rng.uniform(0, 2 * np.pi, n)  # the same pairs turned about the normal
    assert np.allclose(lookup(dirs(ti, pi + spin), dirs(to, po + spin)), vals)

    q = 300
    qi, qo = np.radians(rng.uniform(0, 85, q)), np.radians(rng.uniform(0, 85, q))
    qd = rng.uniform(0, 2 * np.pi, q)
    got = lookup(dirs(qi, np.zeros(q)), dirs(qo, qd))[:, 0]

    def chord(a_i, a_o, a_d, b_i, b_o, b_d):  # distance of the pairs, each turned to phi_i = 0
        pa = np.concatenate([dirs(a_i, 0 * a_i), dirs(a_o, a_d)], -1)
        pb = np.concatenate([dirs(b_i, 0 * b_i), dirs(b_o, b_d)], -1)
        return np.linalg.norm(pa[:, None, [0, 2, 3, 4, 5]] - pb[None, :, [0, 2, 3, 4, 5]], axis=-1)

    dist = chord(qi, qo, qd, ti, to, po - pi)
    nearest = dist.argmin(axis=1)
    near = dist.min(axis=1) <= 0.06
    assert 0 < near.sum() < q  # both cases occur
    assert np.allclose(got[near], vals[nearest[near], 0]) and np.isnan(got[~near]).all()
