"""Loaders: real files load, round trips are exact, and every kind of bad input is one clear error."""
import gzip
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, run_main

import fitter
from fitter import geometry
from fitter.errors import FitterError, InputError
from fitter.io import exr, merl

pytestmark = pytest.mark.xdist_group("io")  # its module fixture is computed once


def lambert_like_table():
    """A (3, 90, 90, 180) table with a known closed form and the below-horizon bins at -1."""
    wi, wo = merl.table_directions()
    th, _, td, _ = geometry.directions_to_rusinkiewicz(wi, wo)
    base = 0.1 + 0.5 * np.cos(th) ** 8 + 0.01 * td
    table = np.stack([base, 0.8 * base, 0.6 * base])
    below = (wi[:, 2] <= 0) | (wo[:, 2] <= 0)
    table[:, below] = -1.0
    return table.reshape(3, 90, 90, 180), below


@pytest.fixture(scope="module")
def merl_file(tmp_path_factory):
    table, below = lambert_like_table()
    p = tmp_path_factory.mktemp("merl") / "synthetic.binary"
    merl.write_merl_table(p, table)
    return p, table, below


# -- MERL ------------------------------------------------------------------------------------
def test_merl_reads_layout_scale_and_mask(merl_file):
    p, table, below = merl_file
    assert p.stat().st_size == 34_992_012
    m = fitter.load(p)
    assert m.meta.format == "merl" and m.channels == ("R", "G", "B")
    assert m.n_samples == int((~below).sum())  # masked bins are kept out, by grid index
    flat = m.meta.grid.index
    # arbitrary doubles survive the 1/1500 scaling to within one ulp; read->write->read is exact
    np.testing.assert_allclose(m.values, table.reshape(3, -1)[:, flat].T, rtol=3e-16, atol=0)
    # raw bytes: channel-major with the documented scale
    raw = np.fromfile(p, "<f8", offset=12).reshape(3, -1)
    np.testing.assert_allclose(raw[1, flat] * 1.15 / 1500, m.values[:, 1], rtol=1e-15)
    # directions sit at the bin centres of the reference lookup
    th, _, td, pd = geometry.directions_to_rusinkiewicz(m.wi, m.wo)
    i = merl.flat_index(merl.theta_h_index(th), merl.theta_d_index(td), merl.phi_d_index(pd))
    assert (i == flat).all()


def test_merl_round_trip_is_exact(merl_file, tmp_path):
    p, _, _ = merl_file
    m = fitter.load(p)
    q = tmp_path / "again.binary"
    fitter.save(m, q, "merl")
    m2 = fitter.load(q)
    assert (m2.values == m.values).all() and (m2.meta.grid.index == m.meta.grid.index).all()
    assert q.read_bytes() == p.read_bytes()


def test_merl_gz(merl_file, tmp_path):
    p, _, _ = merl_file
    q = tmp_path / "x.binary.gz"
    q.write_bytes(gzip.compress(p.read_bytes(), 1))
    assert (fitter.load(q).values == fitter.load(p).values).all()


def test_merl_negative_bins_are_masked_never_data(merl_file, tmp_path):
    p, _, _ = merl_file
    raw = bytearray(p.read_bytes())
    body = np.frombuffer(raw, "<f8", offset=12).reshape(3, -1).copy()
    m = fitter.load(p)
    victim = m.meta.grid.index[1000]
    body[2, victim] = -1.0  # only blue missing: the bin is not data
    q = tmp_path / "holes.binary"
    q.write_bytes(bytes(raw[:12]) + body.tobytes())
    m2 = fitter.load(q)
    assert m2.n_samples == m.n_samples - 1 and victim not in set(m2.meta.grid.index)
    assert (m2.values >= 0).all()


@pytest.mark.parametrize("cut, word", [(-8, "truncated"), (8, "oversized")])
def test_merl_wrong_size_names_expected_and_actual(merl_file, tmp_path, cut, word):
    p, _, _ = merl_file
    data = p.read_bytes()
    data = data[:cut] if cut < 0 else data + b"\0" * cut
    q = tmp_path / "bad.binary"
    q.write_bytes(data)
    with pytest.raises(InputError, match=f"{word} MERL file: expected 34992012 bytes, got {len(data)}"):
        fitter.load(q)


def test_merl_absurd_header_refused_before_allocating(tmp_path):
    q = tmp_path / "huge.binary"
    q.write_bytes(np.asarray([90000, 90000, 18000], "<i4").tobytes() + b"\0" * 64)
    with pytest.raises(InputError, match="dimensions 90000 90000 18000, expected 90 90 180"):
        fitter.load(q)


def test_merl_nan_is_an_error_with_its_bin(merl_file, tmp_path):
    p, _, _ = merl_file
    body = np.fromfile(p, "<f8", offset=12).reshape(3, 90, 90, 180)
    body[0, 10, 20, 30] = np.nan
    q = tmp_path / "nan.binary"
    q.write_bytes(np.asarray([90, 90, 180], "<i4").tobytes() + body.tobytes())
    with pytest.raises(InputError, match=r"channel R at bin \(theta_h 10, theta_d 20, phi_d 30\)"):
        fitter.load(q)


# -- ALTA --------------------------------------------------------------------------------------
ALTA_HEAD = "#DIM 3 1\n#PARAM_IN ISOTROPIC_TL_TV_PROJ_DPHI\n#PARAM_OUT {out}\n"


def test_alta_cosine_factor_is_divided_out(tmp_path):
    tl, tv, dphi = 0.5, 0.7, 2.0
    rho = 0.3
    p = tmp_path / "a.alta"
    p.write_text(ALTA_HEAD.format(out="INV_STERADIAN_COSINE_FACTOR") +
                 f"{tl} {tv * np.cos(dphi)} {tv * np.sin(dphi)} {rho * np.cos(tv)}\n")
    m = fitter.load(p)
    assert m.meta.stored_cosine == "cos_o"
    np.testing.assert_allclose(m.values[0, 0], rho, rtol=1e-14)
    np.testing.assert_allclose(m.wi[0], [np.sin(tl), 0, np.cos(tl)], atol=1e-15)
    np.testing.assert_allclose(m.wo[0], [np.sin(tv) * np.cos(dphi), np.sin(tv) * np.sin(dphi), np.cos(tv)],
                               atol=1e-15)


def test_alta_unknown_parameterisation_is_named(tmp_path):
    p = tmp_path / "a.dat"
    p.write_text("#DIM 2 1\n#PARAM_IN NEUMANN_2D\n#PARAM_OUT INV_STERADIAN\n0.1 0.2 0.3\n")
    with pytest.raises(InputError, match="unknown ALTA input parameterisation 'NEUMANN_2D'"):
        fitter.load(p)


def test_alta_ragged_row_and_text_cell_name_the_line(tmp_path):
    p = tmp_path / "a.dat"
    p.write_text(ALTA_HEAD.format(out="INV_STERADIAN") + "0.1 0.2 0.3 0.4\n0.1 0.2 0.3\n")
    with pytest.raises(InputError, match=r"a.dat:5: expected 4 columns, found 3"):
        fitter.load(p)
    p.write_text(ALTA_HEAD.format(out="INV_STERADIAN") + "0.1 0.2 x 0.4\n")
    with pytest.raises(InputError, match=r"a.dat:4: non-numeric value 'x'"):
        fitter.load(p)


def test_alta_degrees_where_radians_required(tmp_path):
    p = tmp_path / "a.dat"
    p.write_text(ALTA_HEAD.format(out="INV_STERADIAN") + "30 10 0 0.4\n")
    with pytest.raises(InputError, match=r"a.dat:4: field 'theta_l': theta_l = 30 outside .*degrees"):
        fitter.load(p)


def test_real_alta_files_load(shared):
    d = shared / "alta_measured"
    m = fitter.load(d / "retro-3M-jaune.dat")
    assert m.n_samples == 7397 and m.channels == ("Y",) and m.meta.stored_cosine == "cos_o"
    th_i = np.degrees(np.arccos(m.wi[:, 2]))
    assert set(np.round(th_i).astype(int)) == {15, 30, 60}
    assert m.values[m.mask].max() > 10  # the retro-reflection peak
    # the gray tape file has no #PARAM_OUT: refused, then loaded when the user states it
    with pytest.raises(InputError, match="no #PARAM_OUT"):
        fitter.load(d / "retro-gray-tape.dat")
    g = fitter.load(d / "retro-gray-tape.dat", options={"param_out": "INV_STERADIAN_COSINE_FACTOR"})
    assert g.n_valid > 7000
    felt = fitter.load(d / "pink-felt-1d.alta")
    assert felt.n_samples == 90 and felt.channels == ("R", "G", "B")
    assert any("theta_d" in n for n in felt.meta.notes)


# -- fitter table --------------------------------------------------------------------------------
def write(tmp_path, text, name="t.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_table_angles_degrees_sigma_and_cosine(tmp_path):
    p = write(tmp_path, "# quantity: brdf*cos_i\n# angles: degrees\n"
                        "theta_i,phi_i,theta_o,phi_o,R,G,B,sigma_R,sigma_G,sigma_B,weight\n"
                        "60,0,30,180,0.5,0.25,0.1,0.05,0.05,0.05,2\n")
    m = fitter.load(p)
    np.testing.assert_allclose(m.values[0], np.array([0.5, 0.25, 0.1]) / 0.5, rtol=1e-12)
    np.testing.assert_allclose(m.sigma[0], [0.1, 0.1, 0.1], rtol=1e-12)
    assert m.weight[0] == 2 and m.meta.stored_cosine == "cos_i"
    np.testing.assert_allclose(m.wo[0], [-0.5, 0, np.cos(np.radians(30))], atol=1e-15)


def test_table_vectors_tabs_and_spectral_columns(tmp_path):
    p = write(tmp_path, "wi_x\twi_y\twi_z\two_x\two_y\two_z\t450nm\t550nm\n0\t0\t1\t0\t0\t1\t0.2\t0.3\n",
              "s.tsv")
    m = fitter.load(p)
    assert m.channels == ("450nm", "550nm") and m.meta.wavelengths_nm == (450.0, 550.0)


def test_table_write_read_round_trip(tmp_path, rng):
    p = write(tmp_path, "# angles: radians\ntheta_i,theta_o,phi_o,Y\n" +
              "".join(f"{a},{b},{c},{d}\n" for a, b, c, d in rng.uniform(0.1, 1.5, (20, 4))))
    m = fitter.load(p)
    q = tmp_path / "back.csv"
    fitter.save(m, q, "table")
    m2 = fitter.load(q)
    np.testing.assert_allclose(m2.wi, m.wi, atol=1e-15)
    assert (m2.values == m.values).all()


@pytest.mark.parametrize("text, pattern", [
    ("# angles: degrees\ntheta_i,phi_i,R\n10,20,0.1\n", r"t.csv:2: field 'theta_o': missing column 'theta_o'"),
    ("# angles: degrees\ntheta_i,phi_i,theta_o,phi_o,R\n10,0,20,180,0.1\n10,0,x,180,0.2\n",
     r"t.csv:4: field 'theta_o': non-numeric value 'x'"),
    ("# angles: degrees\ntheta_i,phi_i,theta_o,phi_o,R\n10,0,20,180,0.1\n10,0,20,180\n",
     r"t.csv:4: row has 4 cells, header has 5"),
    ("theta_i,phi_i,theta_o,phi_o,R\n10,0,20,180,0.1\n", r"angle unit of 'theta_i' is not stated"),
    ("# angles: radians\ntheta_i,phi_i,theta_o,phi_o,R\n0.1,0,45,3,0.1\n",
     r"t.csv:3: field 'theta_o': 45 is outside \[0, pi/2\] \(is this column in degrees\?\)"),
    ("# angles: degrees\ntheta_i,phi_i,theta_o,phi_o,R\n10,0,20,180,nan\n", r"t.csv:3: field 'R': nan is not"),
    ("# angles: degrees\ntheta_i,phi_i,theta_o,phi_o,R\n", r"header but no data rows"),
    ("# angles: degrees\nphi_i,theta_o,phi_o,R\n1,2,3,4\n", r"missing column 'theta_i'"),
    ("# angles: degrees\ntheta_i,phi_i,theta_o,phi_o,R,sigma_R\n10,0,20,180,0.1,0\n", r"sigma must be positive"),
])
def test_table_bad_input(tmp_path, text, pattern):
    p = write(tmp_path, text)
    with pytest.raises(InputError, match=pattern):
        fitter.load(p)


# -- spectral and optical constants -----------------------------------------------------------
def test_real_spectrophotometer_exports_load(shared):
    files = sorted((shared / "spectral_reflectance").glob("*__nix_export.csv"))
    assert len(files) >= 18
    for f in files:
        m = fitter.load(f)
        assert m.meta.format == "spectral" and m.meta.wavelengths_nm[0] == 400 and m.n_channels == 31
        assert 0 < m.values.max() * np.pi <= 1.0
        assert "Illuminant" in m.meta.extra["device"][0]


def test_two_column_spectrum_units_detected(tmp_path):
    p = write(tmp_path, "wavelength,reflectance\n0.4,40\n0.5,50\n0.6,60\n", "s.spd")
    m = fitter.load(p)
    assert m.meta.wavelengths_nm == (400.0, 500.0, 600.0)
    np.testing.assert_allclose(m.values[0] * np.pi, [0.4, 0.5, 0.6])
    assert len(m.meta.notes) == 2


def test_real_optical_constants_load(shared):
    d = shared / "refractiveindex_info"
    for f in sorted(d.glob("*.yml")):
        oc = fitter.load_optical_constants(f)
        lo, hi = oc.range_um
        n, k = oc.nk(np.linspace(lo, hi, 7))
        assert np.isfinite(n).all() and (n > 0).all() and (k >= 0).all(), f.name
    # closed forms from the files' own coefficients (FORMATS.md; Dispersion_formulas.pdf)
    bk7 = fitter.load_optical_constants(d / "N-BK7_Schott.yml")
    assert abs(bk7.nk(0.5875618)[0] - 1.5168) < 1e-4  # Schott's catalogue n_d
    sio2 = fitter.load_optical_constants(d / "SiO2_Malitson.yml")
    assert abs(sio2.nk(0.5875618)[0] - 1.4585) < 1e-4  # Malitson's fused silica n_d
    tio2 = fitter.load_optical_constants(d / "TiO2_Devore-o.yml")
    np.testing.assert_allclose(tio2.nk(0.6)[0], np.sqrt(5.913 + 0.2441 / (0.36 - 0.0803)), rtol=1e-12)
    au = fitter.load_optical_constants(d / "Au_Johnson.yml")
    n, k = au.nk(0.6)
    assert 0.1 < n < 0.4 and 2.5 < k < 3.5
    with pytest.raises(FitterError, match="outside the data's range"):
        au.nk(5.0)


def test_optical_constants_bad_yaml(tmp_path):
    p = write(tmp_path, "DATA:\n  - type: formula 42\n    coefficients: 1 2\n", "x.yml")
    with pytest.raises(InputError, match=r"field 'DATA\[0\].type': unknown dispersion formula"):
        fitter.load_optical_constants(p)


# -- EXR --------------------------------------------------------------------------------------
def test_exr_slice_round_trip_with_attributes(tmp_path):
    rows, cols = 32, 48
    img = np.random.default_rng(1).uniform(0.01, 1, (rows, cols, 3)).astype(np.float32)
    p = exr.write_exr_slice(tmp_path / "s.exr", img, "theta_h_theta_d", (0, np.pi / 2), (0, np.pi / 2),
                            phi_d=np.pi / 2)
    m = fitter.load(p)
    assert m.meta.grid.shape == (rows, cols)
    v = np.full((rows * cols, 3), -1.0)
    v[m.meta.grid.index] = m.values
    ok = m.meta.grid.index
    assert (v[ok] == img.reshape(-1, 3)[ok]).all()
    th, _, td, pd = geometry.directions_to_rusinkiewicz(m.wi, m.wo)
    r, c = np.divmod(ok, cols)
    np.testing.assert_allclose(th, (c + 0.5) / cols * np.pi / 2, atol=1e-12)
    np.testing.assert_allclose(td, (r + 0.5) / rows * np.pi / 2, atol=1e-12)
    q = tmp_path / "again.exr"
    fitter.save(m, q, "exr")
    assert (fitter.load(q).values == m.values).all()


def test_exr_without_attributes_needs_the_command_line(tmp_path, shared):
    f = shared / "alta_measured" / "merl-red-fabric_stark2d_slice.exr"
    with pytest.raises(InputError, match="no fitter:parameterisation attribute"):
        fitter.load(f)
    m = fitter.load(f, options={"parameterisation": "stark_2d"})
    assert m.meta.grid.shape == (512, 512)
    # STARK_2D: wi and wo are mirror images across the x-z plane; pixels off the disk are masked
    np.testing.assert_allclose(m.wi[:, 1], -m.wo[:, 1])
    assert 0.7 * 512 ** 2 < m.n_samples < np.pi / 4 * 512 ** 2 + 512


def test_not_an_exr(tmp_path):
    p = tmp_path / "x.exr"
    p.write_bytes(b"v/1\x01garbage" * 10)
    with pytest.raises(InputError, match="not a readable OpenEXR file"):
        fitter.load(p)


def test_a_truncated_exr_is_one_line_and_the_library_prints_nothing(tmp_path, capfd):
    """A real EXR cut short: OpenEXR's C library writes its own lines to file descriptor 2 before
    the binding raises (17 for this file); the CLI's stderr holds the one error line only, and
    stderr works again afterwards."""
    import os

    src = ROOT / "data" / "blue-paint-slice.exr"
    p = tmp_path / "cut.exr"
    p.write_bytes(src.read_bytes()[:3000])
    code, _, err = run_main(["info", p], capfd)
    assert code == 2 and err.count("\n") == 1 and "not a readable OpenEXR file" in err, err
    os.write(2, b"still written\n")
    assert capfd.readouterr().err == "still written\n"


# -- dispatch and CLI ------------------------------------------------------------------------
def test_unknown_suffix_lists_formats(tmp_path):
    p = write(tmp_path, "hello", "x.qqq")
    with pytest.raises(InputError, match="unknown file type '.qqq'; known formats: alta"):
        fitter.load(p)


def test_empty_file_and_directory(tmp_path):
    p = write(tmp_path, "", "e.csv")
    with pytest.raises(InputError, match="file is empty"):
        fitter.load(p)
    with pytest.raises(InputError, match="is a directory"):
        fitter.load(tmp_path)


def run_cli(*args):
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def test_cli_info_json_and_one_line_errors(tmp_path, merl_file):
    p, _, below = merl_file
    r = run_cli("info", p, "--json")
    assert r.returncode == 0, r.stderr
    import json

    s = json.loads(r.stdout)
    assert s["format"] == "merl" and s["valid"] == int((~below).sum())
    assert s["coverage_deg"]["theta_h"][1] < 90
    bad = write(tmp_path, "# angles: degrees\ntheta_i,phi_i,theta_o,phi_o,R\n10,0,x,180,0.2\n")
    r = run_cli("info", bad)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and r.stderr.strip().count("\n") == 0
    assert "t.csv:3: field 'theta_o'" in r.stderr


# -- UTIA BRDF database (.bin) -------------------------------------------------------------------
def _utia_reference_file(path, f):
    """A .bin written as the database's readers index it (ALTA's data_utia ``get(i)``: phi_v
    fastest, then theta_v, phi_i, theta_i; planes R, G, B; 15 and 7.5 degree steps), with the value
    ``f(channel, theta_i, phi_i, theta_v, phi_v)`` (degrees) at each sample: written here, not by
    fitter."""
    body = np.empty(3 * 6 * 48 * 6 * 48)
    n = 6 * 48 * 6 * 48
    for c in range(3):
        for i in range(n):
            j = i
            pv = 7.5 * (j % 48)
            j //= 48
            tv = 15.0 * (j % 6)
            j //= 6
            pi_ = 7.5 * (j % 48)
            ti = 15.0 * (j // 48)
            body[c * n + i] = f(c, ti, pi_, tv, pv)
    body.astype("<f8").tofile(path)


def _anisotropic(c, ti, pi_, tv, pv):
    """A value that tells every angle apart (the azimuths only where theta is not 0)."""
    s_i, s_v = np.sin(np.radians(ti)), np.sin(np.radians(tv))
    return (0.1 * (c + 1) + 0.01 * ti / 15 + 0.003 * tv / 15 + 0.02 * s_i * np.cos(np.radians(pi_) * 2)
            + 0.05 * s_v * (1 + np.sin(np.radians(pv))) + 0.01 * s_i * s_v * np.cos(np.radians(pv - pi_)))


def test_a_utia_file_is_read_with_the_databases_indexing(tmp_path):
    path = tmp_path / "m.bin"
    _utia_reference_file(path, _anisotropic)
    m = fitter.load(path)
    assert m.meta.format == "utia" and m.n_samples == 82944 and m.n_valid == 82944 and m.channels == ("R", "G", "B")
    deg = lambda w: (np.degrees(np.arccos(np.clip(w[:, 2], -1, 1))),  # noqa: E731
                     np.degrees(np.arctan2(w[:, 1], w[:, 0])) % 360.0)
    (ti, pi_), (tv, pv) = deg(m.wi), deg(m.wo)
    for c in range(3):
        np.testing.assert_allclose(m.values[:, c], _anisotropic(c, ti, pi_, tv, pv), rtol=1e-12, atol=1e-12)
    again = tmp_path / "again.bin"
    fitter.io.save(m, again, "utia")
    assert again.read_bytes() == path.read_bytes()  # read -> write is exact


def _cli(args, capsys) -> tuple[int, str]:
    code, _, err = run_main(args, capsys)
    return code, err


def test_a_utia_file_fits_converts_and_refuses_what_is_broken(tmp_path, capsys):
    path = tmp_path / "m.bin"
    _utia_reference_file(path, lambda c, ti, pi_, tv, pv: -1.0 if (ti, pi_, tv, pv) == (30.0, 7.5, 45.0, 15.0)
                         else _anisotropic(c, ti, pi_, tv, pv))
    m = fitter.load(path)
    assert m.n_valid == 82943 and "1 samples hold a negative value" in m.meta.notes[0]
    r = fitter.fit(m, "lambert", noise="none")
    assert r.verdict is not None and np.all(np.asarray(r.parameters["kd"].value) > 0)
    fit_json = tmp_path / "m.fit.json"
    fit_json.write_text(r.dumps())
    assert _cli(["convert", fit_json, tmp_path / "lambert.bin"], capsys)[0] == 0
    table = fitter.load(tmp_path / "lambert.bin")
    np.testing.assert_allclose(table.values[table.wi[:, 2] > 0], (np.asarray(r.parameters["kd"].value) / np.pi)[None]
                               * np.ones((int((table.wi[:, 2] > 0).sum()), 3)), rtol=1e-12)
    short = tmp_path / "short.bin"
    short.write_bytes(path.read_bytes()[:-8])
    bad = tmp_path / "nan.bin"
    raw = np.fromfile(path, "<f8")
    raw[5] = np.nan
    raw.tofile(bad)
    for f, said in ((short, "truncated UTIA BRDF file: expected 1990656 bytes"),
                    (bad, "non-finite value nan in channel R at theta_i 0, phi_i 0, theta_v 0, phi_v 37.5 deg")):
        code, err = _cli(["info", f], capsys)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and said in lines[0], err
