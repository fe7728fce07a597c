"""Spectra and optical constants -> RGB: checked against third-party numbers.

* the Nix spectrophotometer's own XYZ for each of its scans (device colorimetry);
* colour-science's dominant wavelengths of the working spaces' primaries and the glasses' own
  dispersion formulas (refractiveindex.info);
* the issue's reference values for Johnson & Christy gold (linear sRGB red F0 ~1.04, ACEScg ~0.90).
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from fitter.colour import ColourSettings, delta_e2000, dominant_wavelengths, reducer, rgb_to_xyz, xyz_to_lab
from fitter.errors import FitterError
from fitter.io import load, load_optical_constants
from fitter.ior import reduce_optical_constants
from fitter.spectral import fit_spectral, reduce_measurement
from fitter.synthetic import scattered_measurement

SPACES = ("sRGB", "ACEScg", "Display P3")
GLASSES = ("SiO2_Malitson", "Al2O3_Malitson", "N-BK7_Schott", "polycarbonate_Sultanova")  # Sellmeier files
DISPERSIVE = ("TiO2_Devore-o", "H2O_Hale")


def _metals(shared):
    out = []
    for f in sorted((shared / "refractiveindex_info").glob("*.yml")):
        oc = load_optical_constants(f)
        lo, hi = oc.range_um
        if lo > 0.4 or hi < 0.7:
            continue  # not a visible-range file (BK7_Lane is infrared)
        if np.max(oc.nk(np.linspace(max(lo, 0.36), min(hi, 0.83), 50))[1]) > 1e-3:
            out.append(f)
    return out


def test_flat_spectrum_is_grey_in_every_space():
    wl = np.arange(380.0, 781.0, 5.0)
    for space in SPACES:
        for adaptation in ("Bradford", "CAT02"):
            red = reducer(wl, ColourSettings(space=space, adaptation=adaptation))
            np.testing.assert_allclose(red.rgb(np.full(len(wl), 0.37)), 0.37, atol=1e-9)
            assert red.xyz(np.ones(len(wl)))[1] == pytest.approx(1.0, abs=1e-12)


def test_nix_scans_match_the_device_xyz(shared):
    """Our XYZ from R400-R700 against the device's own XYZ, under its illuminant and observer.

    The device reports 10 nm data; we interpolate linearly to 1 nm and hold the ends constant to
    360-830 nm (ASTM E308's extrapolation).  The issue asks for Delta E 2000 < 1; we get < 0.2 on
    all 18 scans, so the test holds 0.5 to leave room for the device's unknown interpolation."""
    files = sorted((shared / "spectral_reflectance").glob("*__nix_export.csv"))
    assert len(files) >= 10
    worst = 0.0
    for f in files:
        m = load(f)
        for row, dev in enumerate(m.meta.extra["device"]):
            s = ColourSettings(illuminant=dev["Illuminant"], observer=dev["Observer"])
            xyz = reducer(m.meta.wavelengths_nm, s).xyz(np.pi * m.values[row])
            ref = np.array([float(dev[c]) for c in "XYZ"])
            de = float(delta_e2000(xyz_to_lab(xyz, s), xyz_to_lab(ref, s)))
            assert de < 0.5, (f.name, de)
            worst = max(worst, de)
    assert worst > 0  # the comparison really compared two computations


def test_gold_is_out_of_gamut_in_srgb_and_in_gamut_in_acescg(shared):
    oc = load_optical_constants(shared / "refractiveindex_info" / "Au_Johnson.yml")
    srgb = reduce_optical_constants(oc, ColourSettings("sRGB"), gamut="map")
    assert srgb.reduced[0, 0] == pytest.approx(1.04, abs=0.01)  # the reference value
    assert not srgb.in_gamut and "desaturated" in srgb.remedy and srgb.gamut_delta_e > 0.5
    assert np.all(srgb.target < 1) and np.all(srgb.fitted[0] < 1)
    assert srgb.to_json()["in_gamut"] is False and "gamut_remedy" in srgb.to_json()
    with pytest.raises(FitterError, match="out of gamut"):
        reduce_optical_constants(oc, ColourSettings("sRGB"), gamut="error")
    clip = reduce_optical_constants(oc, ColourSettings("sRGB"))  # the default remedy
    assert not clip.in_gamut and "clipped" in clip.remedy and clip.remedy.startswith("channel(s) R ")
    # in-gamut channels are left exactly as they are (map moved gold's blue F0 0.365 -> 0.456)
    np.testing.assert_array_equal(clip.target[:, 1:], clip.reduced[:, 1:])
    assert abs(srgb.target[0, 2] - srgb.reduced[0, 2]) > 0.05
    # each remedy's colour cost is reported, and clip costs less here
    costs = clip.to_json()["gamut_remedies_delta_e2000_normal"]
    assert set(costs) == {"clip", "map"} and costs["clip"] < costs["map"]
    assert costs["map"] == pytest.approx(srgb.gamut_delta_e) and costs["clip"] == pytest.approx(clip.gamut_delta_e)
    aces = reduce_optical_constants(oc, ColourSettings("ACEScg"))
    assert aces.in_gamut and aces.reduced[0, 0] == pytest.approx(0.90, abs=0.01)


def test_every_metal_reproduces_its_reduced_reflectance(shared):
    metals = _metals(shared)
    assert len(metals) >= 15
    for f in metals:
        oc = load_optical_constants(f)
        for space in ("sRGB", "ACEScg"):
            res = reduce_optical_constants(oc, ColourSettings(space))
            if not res.in_gamut:
                assert space == "sRGB", f.name  # every metal here is in gamut in ACEScg
                continue
            np.testing.assert_array_equal(res.target, res.reduced)
            e = res.errors()
            assert np.max(np.abs(e["f0_relative_error"])) < 0.005, (f.name, space, e)
            assert np.max(e["rms_relative_error"]) < 0.01, (f.name, space, e)
            assert not res.dielectric and np.all(res.k > 0.5)


def test_reflectance_method_beats_reducing_nk_spectra(shared):
    """Why the reflectance method is the default: the renderer-table method's colour is off."""
    for name in ("Au_Johnson", "Cu_Johnson", "Au_McPeak"):
        oc = load_optical_constants(shared / "refractiveindex_info" / f"{name}.yml")
        res = reduce_optical_constants(oc, ColourSettings("ACEScg"))
        alt = reduce_optical_constants(oc, ColourSettings("ACEScg"), method="spectral-nk")
        assert alt.method == "spectral-nk"
        assert np.max(alt.errors()["rms_relative_error"]) > 3 * np.max(res.errors()["rms_relative_error"])


def test_dielectrics_have_k_zero_and_eta_of_the_dominant_wavelength(shared):
    for name in GLASSES + DISPERSIVE:
        oc = load_optical_constants(shared / "refractiveindex_info" / f"{name}.yml")
        for space in SPACES:
            s = ColourSettings(space)
            res = reduce_optical_constants(oc, s)
            assert res.dielectric and np.all(res.k == 0)
            if name in GLASSES:
                n_dom, _ = oc.nk(dominant_wavelengths(s) / 1000.0)
                np.testing.assert_allclose(res.eta, n_dom, rtol=0.005, err_msg=f"{name} {space}")
            else:  # rutile disperses 10% over the visible: a channel's index is a band average
                n_vis, _ = oc.nk(np.linspace(0.43, 0.7, 100))
                assert np.all((res.eta > n_vis.min()) & (res.eta < n_vis.max()))
                assert res.eta[0] < res.eta[1] < res.eta[2]  # normal dispersion survives


def test_changing_the_space_changes_only_the_rgb_numbers(shared):
    m = load(shared / "spectral_reflectance" / "brick__nix_export.csv")
    fits = {sp: fit_spectral(m, settings=ColourSettings(sp), model="lambert") for sp in SPACES}
    xyz = {sp: rgb_to_xyz(fits[sp].values()["kd"], ColourSettings(sp)) for sp in SPACES}
    for sp in SPACES[1:]:
        assert np.max(np.abs(fits[sp].values()["kd"] - fits["sRGB"].values()["kd"])) > 1e-3
        np.testing.assert_allclose(xyz[sp], xyz["sRGB"], atol=1e-4)  # same colour, other numbers
        assert fits[sp].extra["colour"]["space"] == sp and fits[sp].colour_space != fits["sRGB"].colour_space
        assert fits[sp].model == fits["sRGB"].model and fits[sp].channels == ("R", "G", "B")


@pytest.mark.slow
def test_per_band_and_reduce_first_agree_on_a_spectral_brdf(shared):
    wl = np.linspace(400.0, 700.0, 7)
    oc = load_optical_constants(shared / "refractiveindex_info" / "Cu_Johnson.yml")
    n, k = oc.nk(wl / 1000.0)
    kd = np.linspace(0.05, 0.2, 7)
    truth = {"kd": kd, "ks": np.ones(7), "alpha": 0.2, "eta": n, "k": k}
    m = scattered_measurement("lambert+ggx*fresnel", truth, n=3000, noise=0.01, wavelengths_nm=wl)
    red = reducer(wl)
    rgb_kd = red.rgb(kd)
    f0_true = red.rgb(np.asarray(((n - 1) ** 2 + k ** 2) / ((n + 1) ** 2 + k ** 2)))
    for method in ("reduce-first", "per-band"):
        r = fit_spectral(m, method, model="lambert+ggx*fresnel", loss="l2")
        v = r.values()
        assert r.extra["spectral"]["method"] == method and r.colour_space == "linear-srgb"
        np.testing.assert_allclose(v["kd"], rgb_kd, rtol=0.03)
        assert v["alpha"] == pytest.approx(0.2, rel=0.03)
        f0 = v["ks"] * ((v["eta"] - 1) ** 2 + v["k"] ** 2) / ((v["eta"] + 1) ** 2 + v["k"] ** 2)
        np.testing.assert_allclose(f0, f0_true, rtol=0.03)
    assert reduce_measurement(m).meta.wavelengths_nm is None


@pytest.mark.slow
def test_ior_cli_writes_presets_mitsuba_reads(shared, tmp_path):
    mi = pytest.importorskip("mitsuba")
    src = shared / "refractiveindex_info" / "Cu_Johnson.yml"
    run = subprocess.run([sys.executable, "-m", "fitter.cli", "ior", str(src), "-e", "json,mitsuba,mtlx,osl,vex,rsl",
                          "-o", str(tmp_path), "-n", "copper"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    d = json.loads((tmp_path / "copper.ior.json").read_text())
    assert d["method"] == "reflectance" and d["colour"]["space"] == "sRGB" and d["alternative"]["method"] == "spectral-nk"
    for f in ("copper.mtlx", "copper.osl", "copper_seed.cmd", "copper.rib"):
        text = (tmp_path / f).read_text()
        assert "illuminant D65" in text and f"{d['eta'][0]:.6g}"[:5] in text
    mi.set_variant("scalar_rgb")
    bsdf = mi.load_string((tmp_path / "copper.mitsuba.xml").read_text())
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    _, weight = bsdf.sample(mi.BSDFContext(), si, 0.5, mi.Point2f(0.5, 0.5))
    np.testing.assert_allclose([weight[0], weight[1], weight[2]], d["f0"], rtol=1e-5)
    bad = subprocess.run([sys.executable, "-m", "fitter.cli", "ior", str(shared / "refractiveindex_info" /
                          "Au_Johnson.yml"), "--gamut", "error", "-o", str(tmp_path)], capture_output=True, text=True)
    assert bad.returncode == 2 and "out of gamut" in bad.stderr and "Traceback" not in bad.stderr


def _mitsuba_spd(name):
    import mitsuba

    from fitter.io.optical import OpticalConstants, _Block

    folder = __import__("pathlib").Path(mitsuba.__file__).parent / "data" / "ior"
    cols = []
    for part in ("eta", "k"):
        rows = [line.split() for line in (folder / f"{name}.{part}.spd").read_text().splitlines()
                if line.strip() and not line.startswith("#")]
        cols.append(np.asarray(rows, float))
    assert np.array_equal(cols[0][:, 0], cols[1][:, 0])
    table = np.column_stack([cols[0][:, 0] / 1000.0, cols[0][:, 1], cols[1][:, 1]])
    return OpticalConstants(f"mitsuba {name}", (_Block("nk", ("n", "k"), table[0, 0], table[-1, 0], table=table),))


@pytest.mark.parametrize("metal", ["Au", "Cu", "Ag", "Al", "Cr"])
def test_renderer_table_method_reproduces_mitsubas_own_rgb_tables(metal):
    """Mitsuba 3 turns its spectral Au.eta.spd/Au.k.spd into RGB for scalar_rgb; the renderer-table
    method given the same spectra gives the same numbers (its source is the ground truth here)."""
    mi = pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    mi.set_variant("scalar_rgb")
    p = mi.traverse(mi.load_dict({"type": "conductor", "material": metal}))
    want_eta, want_k = np.asarray(p["eta.value"], float), np.asarray(p["k.value"], float)
    res = reduce_optical_constants(_mitsuba_spd(metal), ColourSettings(), method="renderer-table")
    assert res.method == "renderer-table" and res.settings.illuminant == "E" and res.settings.adaptation == "none"
    np.testing.assert_allclose(res.eta, np.maximum(want_eta, 1e-3), rtol=2e-3, atol=1e-3)
    np.testing.assert_allclose(res.k, want_k, rtol=2e-3, atol=1e-3)


def test_no_negative_index_reaches_a_preset_and_headers_agree(shared, tmp_path):
    """Copper (McPeak) reduced by spectral-nk has eta[R] = -0.13 before the clamp."""
    from fitter.models.fresnel import nk_to_gulbrandsen
    from fitter.presets.smooth import export_ior

    oc = load_optical_constants(shared / "refractiveindex_info" / "Cu_McPeak.yml")
    res = reduce_optical_constants(oc, ColourSettings(), method="spectral-nk")
    assert np.all(res.eta > 0) and np.all(res.k >= 0)
    assert any("eta[R]" in n and "clamped" in n for n in res.notes)
    d = res.to_json()
    r, _ = nk_to_gulbrandsen(res.eta, res.k)
    np.testing.assert_allclose(d["f0"], np.asarray(r), rtol=1e-9)  # one F0 in the header, not two
    np.testing.assert_allclose(d["gulbrandsen"]["reflectivity"], d["f0"], rtol=1e-9)
    assert np.all(np.asarray(d["f0"]) <= 1)
    import xml.etree.ElementTree as ET

    written = {p.suffix: p for p in export_ior(res, "json,mitsuba", tmp_path, "cu")}
    assert min(json.loads(written[".json"].read_text())["eta"]) > 0
    rgb = {e.get("name"): e.get("value") for e in ET.parse(written[".xml"]).getroot().iter("rgb")}
    assert min(float(x) for x in rgb["eta"].split(",")) > 0
