"""The RGL material format (.bsdf): the tensor container, the reference readers' warp, the
evaluation against Mitsuba 3's own ``measured`` plugin, the writer against the model it
tabulates, the CLI paths, and the refusals."""
from __future__ import annotations

import importlib.util
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import run_main

from fitter.io import rgl, tensorfile
from fitter.io.warp import Warp2D

mi = pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
RNG_SEED = 7


def _tensor_io():
    """Mitsuba 3's own Python reader of tensor files, from its wheel."""
    path = Path(mi.__file__).parent / "python" / "tensor_io.py"
    spec = importlib.util.spec_from_file_location("mitsuba_tensor_io", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _hemisphere(rng, n):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2])
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _pairs(rng, n, min_cos=0.0):
    wi, wo = _hemisphere(rng, n), _hemisphere(rng, n)
    keep = (wi[:, 2] > min_cos) & (wo[:, 2] > min_cos)
    return wi[keep], wo[keep]


def _conductor(wi, wo):
    """An independent NumPy GGX conductor lobe plus Lambert: the exact Fresnel of a conductor with
    eta, k per channel, Walter 2007's D and the separable Smith G (Mitsuba 3's default)."""
    kd, alpha = np.array([0.08, 0.06, 0.03]), 0.25
    eta, k = np.array([0.27, 0.68, 1.32]), np.array([3.61, 2.62, 2.29])
    h = wi + wo
    h = h / np.linalg.norm(h, axis=1, keepdims=True)
    c = np.sum(wi * h, 1)[:, None]
    n2 = (eta + 1j * k) ** 2
    g = np.sqrt(n2 - 1 + c ** 2 + 0j)
    fr = 0.5 * np.abs((g - c) / (g + c)) ** 2 * (1 + np.abs((c * (g + c) - 1) / (c * (g - c) + 1)) ** 2)
    d = alpha ** 2 / (np.pi * (h[:, 2] ** 2 * (alpha ** 2 - 1) + 1) ** 2)

    def lam(w):
        t2 = (1 - w[:, 2] ** 2) / w[:, 2] ** 2
        return (np.sqrt(1 + alpha ** 2 * t2) - 1) / 2

    gg = 1 / ((1 + lam(wi)) * (1 + lam(wo)))
    return kd / np.pi + fr * (d * gg / (4 * wi[:, 2] * wo[:, 2]))[:, None]


def _brushed(wi, wo, au=0.1, av=0.35, rot=0.6):
    """An anisotropic GGX lobe (alpha_u != alpha_v, tangent turned by ``rot``), Fresnel constant."""
    c, s = np.cos(rot), np.sin(rot)

    def turn(v):
        return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], -1)

    wi, wo = turn(wi), turn(wo)
    h = wi + wo
    h = h / np.linalg.norm(h, axis=1, keepdims=True)
    d = 1 / (np.pi * au * av * ((h[:, 0] / au) ** 2 + (h[:, 1] / av) ** 2 + h[:, 2] ** 2) ** 2)

    def lam(w):
        return (np.sqrt(1 + ((w[:, 0] * au) ** 2 + (w[:, 1] * av) ** 2) / w[:, 2] ** 2) - 1) / 2

    return (d / (1 + lam(wi) + lam(wo)) / (4 * wi[:, 2] * wo[:, 2]))[:, None] * np.array([0.9, 0.6, 0.3])


ISO = rgl.Resolution(theta_i=12, values=24, step_nm=10.0)
ANISO = rgl.Resolution(theta_i=8, phi_i=17, ndf=64, vndf=48, values=28, step_nm=40.0)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("rgl")
    iso = rgl.write_function(d / "conductor.bsdf", _conductor, resolution=ISO, description="conductor")
    aniso = rgl.write_function(d / "brushed.bsdf", _brushed, isotropic=False, resolution=ANISO,
                               description="brushed")
    return iso, aniso


def test_tensor_files_round_trip_with_mitsubas_own_reader(tmp_path):
    fields = {"a": np.arange(12, dtype=np.float32).reshape(3, 4), "j": np.ones(1, np.uint8),
              "d": np.linspace(0, 1, 5), "description": "text é"}
    tensorfile.write_fields(tmp_path / "x.bsdf", fields)
    theirs = _tensor_io().read(str(tmp_path / "x.bsdf"))
    ours = tensorfile.read_fields(tmp_path / "x.bsdf")
    for k in ("a", "j", "d"):
        np.testing.assert_array_equal(theirs[k], fields[k])
        np.testing.assert_array_equal(ours[k], fields[k])
        assert ours[k].dtype == np.asarray(fields[k]).dtype
    assert bytes(ours["description"]).decode() == "text é"
    _tensor_io().write(str(tmp_path / "y.bsdf"), a=fields["a"], j=fields["j"])
    np.testing.assert_array_equal(tensorfile.read_fields(tmp_path / "y.bsdf")["a"], fields["a"])


def test_the_warp_is_the_reference_readers_warp():
    """sample, invert and eval against Mitsuba 3's MarginalContinuous2D2 (the class its measured
    plugin builds), with parameters between, before and after the nodes and a zero in the table."""
    mi.set_variant("scalar_rgb")
    rng = np.random.default_rng(RNG_SEED)
    p0, p1 = np.array([-1.0, 0.3, 2.0]), np.array([0.0, 0.5, 0.9, 1.4])
    data = (rng.random((3, 4, 7, 9)) + 0.05).astype(np.float32)
    data[..., 2, 3] = 0
    ref = mi.MarginalContinuous2D2(data, [p0.tolist(), p1.tolist()])
    ours = Warp2D(data, (p0, p1))
    n = 200
    u = rng.random((n, 2))
    prm = np.column_stack([rng.uniform(-1.5, 2.5, n), rng.uniform(-0.1, 1.6, n)])
    s, s_pdf = ours.sample(u, prm)
    i, i_pdf = ours.invert(u, prm)
    e = ours.eval(u, prm)
    for k in range(n):
        p, par = mi.Point2f(*u[k]), [float(prm[k, 0]), float(prm[k, 1])]
        rs, rs_pdf = ref.sample(p, par)
        ri, ri_pdf = ref.invert(p, par)
        np.testing.assert_allclose(s[k], [rs[0], rs[1]], atol=2e-5)
        np.testing.assert_allclose(i[k], [ri[0], ri[1]], atol=2e-6)
        np.testing.assert_allclose([s_pdf[k], i_pdf[k], e[k]], [rs_pdf, ri_pdf, ref.eval(p, par)], rtol=2e-4)
    back, _ = ours.invert(s, prm)
    np.testing.assert_allclose(back, np.clip(u, 1e-7, 1 - 1e-7), atol=2e-6)  # invert undoes sample


def _mitsuba_eval(path, wi, wo, rng):
    """Mitsuba 3's measured plugin (scalar_spectral) at each pair, at four random wavelengths."""
    mi.set_variant("scalar_spectral")
    bsdf = mi.load_dict({"type": "measured", "filename": str(path)})
    ctx, out, lams = mi.BSDFContext(), [], rng.uniform(370.0, 790.0, (len(wi), 4))
    for k in range(len(wi)):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*wi[k])
        si.wavelengths = mi.UnpolarizedSpectrum(*lams[k])
        out.append(np.array(bsdf.eval(ctx, si, mi.Vector3f(*wo[k]))))
    return np.array(out), lams


@pytest.mark.parametrize("which", ["isotropic", "anisotropic"])
def test_our_evaluation_is_mitsubas_measured_plugin(files, which):
    path = files[0] if which == "isotropic" else files[1]
    mat = rgl.load_material(path, "spectra")
    assert mat.isotropic == (which == "isotropic")
    rng = np.random.default_rng(RNG_SEED)
    wi, wo = _pairs(rng, 400)
    theirs, lams = _mitsuba_eval(path, wi, wo, rng)
    cos_vals = mat.eval_cos(wi, wo)
    wl = np.asarray(mat.wavelengths_nm)
    ours = np.array([np.interp(lams[k], wl, cos_vals[k]) for k in range(len(wi))])
    assert (theirs > 0).mean() > 0.9
    np.testing.assert_allclose(ours, theirs, rtol=1e-4, atol=1e-6 * theirs.max())


@pytest.mark.parametrize("which", ["isotropic", "anisotropic"])
def test_a_written_file_holds_the_model_it_tabulates(files, which):
    """The stored values are the model to float32; between them, away from grazing (theta_i and
    theta_o <= 75 deg, where the model is above 5% of its peak), the bilinear tables hold it to a
    median relative error below 0.5%, a 90th percentile below 3% and a 99th percentile below 6%
    (isotropic) or 20% (the brushed lobe, alpha_u 0.1: its tables are interpolated in phi_i too)."""
    path, f = (files[0], _conductor) if which == "isotropic" else (files[1], _brushed)
    m = rgl.read_rgl(path).valid()
    np.testing.assert_allclose(m.values, f(m.wi, m.wo), rtol=2e-4, atol=1e-6)
    mat = rgl.load_material(path)
    wi, wo = _pairs(np.random.default_rng(RNG_SEED), 30000, np.cos(np.radians(75)))
    got, want = mat.eval(wi, wo), f(wi, wo)
    big = want > 0.05 * want.max(axis=0)
    rel = np.abs(got - want)[big] / want[big]
    top = 0.06 if which == "isotropic" else 0.2
    assert np.median(rel) < 0.005 and np.percentile(rel, 90) < 0.03 and np.percentile(rel, 99) < top, \
        np.percentile(rel, [50, 90, 99])


def test_spectra_reduce_back_to_the_rgb_they_were_made_from(files):
    from fitter.spectral import reduce_measurement

    rgb = rgl.read_rgl(files[0], values="rgb")
    spec = rgl.read_rgl(files[0], values="spectra")
    assert spec.meta.wavelengths_nm is not None and len(spec.channels) == 41  # 380-780 nm at ISO's 10 nm
    back = reduce_measurement(spec)
    ok = rgb.mask
    np.testing.assert_allclose(back.values[ok], rgb.values[ok], rtol=0.012, atol=1e-5)


def test_symmetry_reductions_fold_as_mitsuba_does(tmp_path):
    """A file whose azimuths span pi (reduction 2) or pi / 2 (reduction 4) is evaluated with both
    directions mirrored into the stored wedge: the same value as the unfolded pair."""
    full = rgl.load_material(rgl.write_function(tmp_path / "f.bsdf", _brushed, isotropic=False, resolution=ANISO))
    for reduction in (2, 4):
        folded = rgl.Material(**{**full.__dict__, "phi_i": full.phi_i / reduction, "reduction": reduction})
        wi = np.array([[0.3, 0.4, 0.866], [0.3, 0.4, 0.866]])
        wo = np.array([[-0.2, 0.1, 0.97], [-0.2, 0.1, 0.97]])
        flip = np.array([[1.0, 1.0, 1.0], [-1.0 if reduction == 4 else -1.0, -1.0, 1.0]])
        v = folded.eval_cos(wi * flip, wo * flip)
        np.testing.assert_allclose(v[0], v[1])


@pytest.mark.slow(seconds=25)
def test_the_cli_fits_converts_and_exports_a_bsdf(tmp_path, files, capsys):
    """A .bsdf from a known model: `fit` recovers it with its own family and writes the presets;
    `convert` goes to MERL and back from a fit."""
    code, said = _cli(["fit", files[0], "-m", "lambert+ggx*fresnel", "--export", "mitsuba,openpbr,gltf",
                       "-o", tmp_path, "--json"], capsys)
    assert code == 0, said
    fit = json.loads((tmp_path / "conductor.fit.json").read_text())
    p = fit["parameters"]
    np.testing.assert_allclose(p["alpha"]["value"], 0.25, rtol=2e-3)
    np.testing.assert_allclose(p["eta"]["value"], [0.27, 0.68, 1.32], rtol=2e-2)
    np.testing.assert_allclose(p["kd"]["value"], [0.08, 0.06, 0.03], rtol=2e-2)
    for suffix in ("mitsuba.xml", "openpbr.mtlx", "gltf"):
        assert (tmp_path / f"fitter_conductor.{suffix}").is_file()
    code, said = _cli(["convert", files[0], tmp_path / "c.binary"], capsys)
    assert code == 0, said
    from fitter.io import load

    merl = load(tmp_path / "c.binary")
    near = (merl.wi[:, 2] > 0.3) & (merl.wo[:, 2] > 0.3)
    want = _conductor(merl.wi[near], merl.wo[near])
    assert np.median(np.abs(merl.values[near] - want) / want) < 0.01
    code, said = _cli(["convert", tmp_path / "conductor.fit.json", tmp_path / "again.bsdf"], capsys)
    assert code == 0, said
    again = rgl.read_rgl(tmp_path / "again.bsdf").valid()
    np.testing.assert_allclose(again.values, _conductor(again.wi, again.wo), rtol=0.02, atol=1e-4)


def _cli(args, capsys) -> tuple[int, str]:
    """The CLI in this process: its exit code and everything it printed."""
    code, out, err = run_main(args, capsys)
    return code, out + err


def _corrupt(path: Path, out: Path, edit) -> Path:
    raw = bytearray(path.read_bytes())
    edit(raw)
    out.write_bytes(bytes(raw))
    return out


def _field_at(raw: bytearray, name: str) -> int:
    """Byte position of a field's header entry (its name's length)."""
    return raw.index(struct.pack("<H", len(name)) + name.encode())


def test_broken_files_are_one_line_and_exit_2(tmp_path, files, capsys):
    src = files[0]
    size = src.stat().st_size
    at = tensorfile.read_header(src)["rgb"][2] + 4 * 777

    def huge_shape(raw):  # the spectra claim 10^12 values: refused from the header, nothing allocated
        i = _field_at(raw, "spectra") + 2 + len("spectra") + 2 + 1 + 8
        raw[i:i + 8] = struct.pack("<Q", 10 ** 12)

    def nan(raw):
        raw[at:at + 4] = struct.pack("<f", float("nan"))

    def bad_shape(raw):  # luminance says 5 theta_i where the others say 12
        i = _field_at(raw, "luminance") + 2 + len("luminance") + 2 + 1 + 8 + 8
        raw[i:i + 8] = struct.pack("<Q", 5)

    cases = {
        "magic": (lambda raw: raw.__setitem__(slice(0, 6), b"tenser"), "not a tensor file"),
        "truncated": (lambda raw: raw.__delitem__(slice(size // 2, size)), "runs past the end"),
        "huge": (huge_shape, "runs past the end"),
        "nan": (nan, "non-finite value"),
        "shape": (bad_shape, "disagrees"),
        "header": (lambda raw: raw.__delitem__(slice(40, size)), "truncated tensor file"),
    }
    for name, (edit, words) in cases.items():
        bad = _corrupt(src, tmp_path / f"{name}.bsdf", edit)
        code, said = _cli(["info", bad], capsys)
        assert code == 2, (name, said)
        line = said.strip()
        assert "\n" not in line and words in line and "Traceback" not in line, (name, line)
    missing = tensorfile.write_fields(tmp_path / "missing.bsdf", {k: v for k, v in tensorfile.read_fields(src).items()
                                                                  if k != "sigma"})
    code, said = _cli(["fit", missing, "-o", tmp_path / "out"], capsys)
    assert code == 2 and "field 'sigma' is missing" in said and not list(tmp_path.glob("out/*.json")), said


def test_a_merl_table_tabulates_into_a_bsdf(tmp_path, capsys):
    """`convert M.binary M.bsdf`: each stored value is the MERL bin its pair falls in."""
    from fitter.io import load, merl

    src = Path(__file__).resolve().parents[1] / "data" / "gold-ggx.binary.gz"
    code, said = _cli(["convert", src, tmp_path / "gold.bsdf"], capsys)
    assert code == 0, said
    table = load(src)
    m = rgl.read_rgl(tmp_path / "gold.bsdf").valid()
    want = merl.lookup(merl.dense_table(table), m.wi, m.wo)
    ok = np.isfinite(want).all(axis=1)
    assert ok.mean() > 0.95
    np.testing.assert_allclose(m.values[ok], want[ok], rtol=2e-4, atol=1e-6)
    assert "gold-ggx.binary.gz" in rgl.load_material(tmp_path / "gold.bsdf").description
