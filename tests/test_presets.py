"""Presets: round trips through the consumer (the seed's shader code, Mitsuba 3, MaterialX, MERL)."""
import json
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import materialx_document

import fitter
from fitter.fit import fit
from fitter.models.albedo import random_directions
from fitter.presets import PRESETS, export
from fitter.presets.approx import sample_pairs
from fitter.presets.seed import seed_presets
from fitter.presets.shading import python_rho
from fitter.synthetic import scattered_measurement

GGX = ("lambert+ggx*fresnel", {"kd": [0.1, 0.2, 0.3], "ks": [1.0, 0.9, 0.8], "alpha": 0.2,
                               "eta": [1.5, 1.3, 0.9], "k": [0.3, 1.5, 2.5]})
PHONG = ("lambert+phong", {"kd": [0.2, 0.3, 0.4], "ks": [0.5, 0.4, 0.3], "exponent": 30.0})
BLINN = ("lambert+blinn-phong", {"kd": [0.2, 0.3, 0.4], "ks": [0.5, 0.4, 0.3], "rough": 0.06})
NORMALISED = ("lambert+blinn-phong-normalized*schlick", {"kd": [0.2, 0.3, 0.4], "ks": [0.8, 0.8, 0.8],
                                                        "exponent": 80.0, "r0": [0.05, 0.05, 0.05]})


def arr(p):
    return {k: np.asarray(v, float) for k, v in p.items()}


_CACHE = {}


def fit_of(case, name="material"):
    spec, truth = case
    if spec not in _CACHE:
        m = scattered_measurement(spec, arr(truth), n=1500, seed=3, source=f"synthetic {spec}")
        _CACHE[spec] = fit(m, spec, loss="l2")
    return _CACHE[spec]


def pairs(seed=123, n=3000):
    rng = np.random.default_rng(seed)
    return random_directions(rng, n), random_directions(rng, n)


# -- the seed's shaders, transliterated -------------------------------------------------------
def dot(a, b):
    return np.sum(a * b, axis=-1, keepdims=True)


def normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def reflect(incident, N):  # VEX/RSL reflect(): the incident vector points towards the surface
    return incident - 2 * dot(N, incident) * N


def brdf_diffuse(light, n):
    return np.maximum(dot(light, n), 0)


def brdf_phong(light, n, v, shine):
    return np.maximum(dot(v, reflect(-light, n)), 0) ** shine


def brdf_blph(light, n, v, rough):
    return np.maximum(dot(n, normalize(light + v)), 0) ** (2.83 / max(rough, 1e-4))


def seed_shade(presets, shader, L, V):
    """Diffuse + the given specular shader, one directional light with Cl = 1 (illuminance sum)."""
    N = np.broadcast_to([0.0, 0.0, 1.0], L.shape)
    d = {p.shader: p for p in presets}
    out = np.asarray(d["Diffuse"].params["Cdiff"]) * d["Diffuse"].params["Kd"] * brdf_diffuse(L, N)
    s = d[shader].params
    g = brdf_phong(L, N, V, s["shine"]) if shader == "Phong" else brdf_blph(L, N, V, s["rough"])
    return out + np.asarray(s["Cph"]) * s["Kph"] * g, d[shader]


@pytest.mark.parametrize("case, shader", [(PHONG, "Phong"), (BLINN, "BlinnPhong")])
def test_exact_seed_mappings_reproduce_pi_rho_cos(case, shader):
    f = fit_of(case).fitted()
    L, V = pairs()
    shaded, preset = seed_shade(seed_presets(f), shader, L, V)
    want = np.pi * np.asarray(f.model(f.values, L, V)) * L[:, 2:3]
    assert preset.exact
    np.testing.assert_allclose(shaded, want, rtol=1e-6, atol=1e-12)


@pytest.mark.slow(seconds=5)
@pytest.mark.parametrize("case", [GGX, NORMALISED])
@pytest.mark.parametrize("shader", ["Phong", "BlinnPhong"])
def test_approximate_seed_mappings_state_their_error(case, shader):
    f = fit_of(case).fitted()
    L, V = sample_pairs(6000, seed=2024)  # an independent draw from the stated distribution
    shaded, preset = seed_shade(seed_presets(f), shader, L, V)
    want = np.pi * np.asarray(f.model(f.values, L, V)) * L[:, 2:3]
    measured = np.sqrt(((shaded - want) ** 2).sum() / (want ** 2).sum())
    assert not preset.exact and preset.error > 1e-3
    assert abs(measured - preset.error) < 0.15 * preset.error + 1e-3, (measured, preset.error)


# -- generated shader code, executed through its Python dialect ---------------------------------
@pytest.mark.parametrize("case", [GGX, PHONG, BLINN, NORMALISED,
                                  ("beckmann*dielectric", {"ks": [0.9, 1.0, 1.1], "alpha": 0.3, "eta": [1.4, 1.6, 1.9]}),
                                  ("lambert+ggx*fresnel+ggx*fresnel", None)])
def test_generated_shader_math_equals_the_model(case):
    if case[1] is None:
        r = fit_of(GGX)
        from fitter.fit.result import FitResult

        d = r.to_json()
        d["model"] = case[0]
        d["parameters"] = {"kd": d["parameters"]["kd"]}
        for i, scale in ((1, 1.0), (2, 0.3)):
            for k, v in r.to_json()["parameters"].items():
                if k != "kd":
                    vv = dict(v)
                    vv["value"] = (np.asarray(v["value"]) * (scale if k == "alpha" else 1)).tolist() \
                        if k != "alpha" else v["value"] * (1 if i == 1 else 3)
                    d["parameters"][f"spec{i}.{k}"] = vv
        r = FitResult.from_json(d)
    else:
        r = fit_of(case)
    f = r.fitted()
    rho, src = python_rho(f)
    L, V = pairs(7)
    np.testing.assert_allclose(rho(L, V), np.asarray(f.model(f.values, L, V)), rtol=1e-12, atol=1e-14)


ANISO = ("lambert+ggx-aniso*fresnel", {"kd": [0.1, 0.2, 0.3], "ks": [1.0, 0.9, 0.8], "alpha_u": 0.08, "alpha_v": 0.3,
                                     "rotation": 0.6, "eta": [1.5, 1.3, 0.9], "k": [0.3, 1.5, 2.5]})


@pytest.mark.parametrize("case", [ANISO, ("beckmann-aniso*dielectric", {"ks": [0.9, 1.0, 1.1], "alpha_u": 0.3,
                                                                     "alpha_v": 0.1, "rotation": -1.0,
                                                                     "eta": [1.4, 1.6, 1.9]}),
                                  ("ward-aniso", {"ks": [0.5, 0.4, 0.3], "alpha_u": 0.12, "alpha_v": 0.25,
                                                  "rotation": 2.0})])
def test_generated_anisotropic_shader_math_equals_the_model_in_any_tangent_frame(case):
    """The shaders' anisotropic lobes read the surface tangent and turn it by the fit's rotation:
    given a tangent 0.4 rad from the x axis, the generated code is the model with its rotation
    0.4 rad more."""
    f = fit_of(case).fitted()
    rho, src = python_rho(f)
    L, V = pairs(7)
    np.testing.assert_allclose(rho(L, V), np.asarray(f.model(f.values, L, V)), rtol=1e-12, atol=1e-14)
    turned = {**f.values, "rotation": np.asarray(f.values["rotation"]) + 0.4}
    np.testing.assert_allclose(rho(L, V, tangent=(np.cos(0.4), np.sin(0.4), 0.0)),
                               np.asarray(f.model(turned, L, V)), rtol=1e-12, atol=1e-14)


# -- Mitsuba 3 -------------------------------------------------------------------------------
def mitsuba_eval(xml, L, V):
    mi = pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    mi.set_variant("scalar_rgb")
    bsdf = mi.load_string(xml)
    ctx = mi.BSDFContext()
    out = np.empty((len(L), 3))
    for j in range(len(L)):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*V[j])
        si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
        out[j] = np.asarray(bsdf.eval(ctx, si, mi.Vector3f(*L[j])))
    return out  # rho * cos(theta of L)


def test_mitsuba_xml_matches_a_microfacet_fit(tmp_path):
    f = fit_of(GGX).fitted()
    (path,) = export(f.result, "mitsuba", tmp_path, "ggx")
    L, V = pairs(5, 1500)
    theirs = mitsuba_eval(path.read_text(), L, V)
    ours = np.asarray(f.model(f.values, L, V)) * L[:, 2:3]
    big = (theirs > 1e-4 * theirs.max()).all(-1)
    assert big.sum() > 1000
    np.testing.assert_allclose(ours[big], theirs[big], rtol=1e-4)
    assert "approximation error: relative RMS of pi*rho*cos(theta_i) over the hemisphere = 0" in path.read_text()


def test_mitsuba_xml_of_an_anisotropic_fit_with_its_uv_axis_turned_as_the_header_says(tmp_path):
    f = fit_of(ANISO).fitted()
    (path,) = export(f.result, "mitsuba", tmp_path, "brushed")
    text = path.read_text()
    turn = float(re.search(r"u axis is turned by ([0-9.+-]+) deg", text).group(1))
    assert '<float name="alpha_u"' in text and '<float name="alpha_v"' in text
    L, V = pairs(5, 1500)
    c, s = np.cos(np.radians(turn)), np.sin(np.radians(turn))

    def local(v):  # the measurement's directions in a frame whose x axis (Mitsuba's dp/du) is turned
        return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], -1)

    theirs = mitsuba_eval(text, local(L), local(V))
    ours = np.asarray(f.model(f.values, L, V)) * L[:, 2:3]
    big = (theirs > 1e-4 * theirs.max()).all(-1)
    assert big.sum() > 1000
    np.testing.assert_allclose(ours[big], theirs[big], rtol=2e-4)


@pytest.mark.slow(seconds=5)
def test_mitsuba_xml_states_the_error_of_an_approximated_fit(tmp_path):
    f = fit_of(NORMALISED).fitted()
    (path,) = export(f.result, "mitsuba", tmp_path, "plastic")
    text = path.read_text()
    stated = float(re.search(r"over the hemisphere = ([0-9.e+-]+)", text).group(1))
    L, V = sample_pairs(1200, seed=77)
    theirs = mitsuba_eval(text, L, V)
    ours = np.asarray(f.model(f.values, L, V)) * L[:, 2:3]
    measured = np.sqrt(((theirs - ours) ** 2).sum() / (ours ** 2).sum())
    assert stated > 1e-3 and abs(measured - stated) < 0.2 * stated + 2e-3, (measured, stated)


# -- MaterialX ------------------------------------------------------------------------------
def test_materialx_validates_and_reads_back(tmp_path):
    f = fit_of(GGX).fitted()
    (path,) = export(f.result, "mtlx", tmp_path, "ggx")
    doc = materialx_document(path.read_text())
    nodes = {n.getCategory(): n for n in doc.getNodes()}
    v = f.values
    np.testing.assert_allclose(list(nodes["conductor_bsdf"].getInputValue("ior")), v["eta"], rtol=1e-6)
    np.testing.assert_allclose(list(nodes["conductor_bsdf"].getInputValue("extinction")), v["k"], rtol=1e-6)
    rough = nodes["conductor_bsdf"].getInputValue("roughness")
    np.testing.assert_allclose([rough[0], rough[1]], [v["alpha"], v["alpha"]], rtol=1e-6)
    np.testing.assert_allclose(list(nodes["oren_nayar_diffuse_bsdf"].getInputValue("color")), v["kd"], rtol=1e-6)
    np.testing.assert_allclose(list(nodes["multiply"].getInputValue("in2")), v["ks"], rtol=1e-6)
    assert doc.getMaterialNodes()


def test_anisotropic_presets_carry_both_widths_and_the_turned_tangent(tmp_path):
    """MaterialX: roughness (alpha_u, alpha_v) and the conductor's tangent the surface tangent turned
    about the normal by the rotation (it validates); JSON: the widths and rotation; VEX, RSL: the
    surface tangent passed to fitter_rho; OSL: a turned dPdu in the closure."""
    f = fit_of(ANISO).fitted()
    v = f.values
    rotation = (float(v["rotation"]) + np.pi / 2) % np.pi - np.pi / 2
    paths = {p.suffix: p for p in export(f.result, "mtlx,json,vex,rsl,osl", tmp_path, "brushed")}
    doc = materialx_document(paths[".mtlx"].read_text())
    nodes = {n.getCategory(): n for n in doc.getNodes()}
    rough = nodes["conductor_bsdf"].getInputValue("roughness")
    np.testing.assert_allclose([rough[0], rough[1]], [v["alpha_u"], v["alpha_v"]], rtol=1e-6)
    assert nodes["conductor_bsdf"].getInput("tangent").getNodeName() == nodes["rotate3d"].getName()
    np.testing.assert_allclose(nodes["rotate3d"].getInputValue("amount"), np.degrees(rotation), rtol=1e-6)
    assert nodes["rotate3d"].getInput("axis").getNodeName() == nodes["normal"].getName()
    form = json.loads(paths[".json"].read_text())["microfacet_form"]
    np.testing.assert_allclose([form["alpha_u"], form["alpha_v"], form["rotation_rad"]],
                               [v["alpha_u"], v["alpha_v"], rotation], rtol=1e-9)
    assert "fitter_rho(Ln, Nn, V, normalize(dPds), " in paths[".vfl"].read_text()
    assert "fitter_rho(Ln, Nn, V, normalize(dPdu), " in paths[".sl"].read_text()
    assert "cross(N, normalize(dPdu - dot(dPdu, N) * N))" in paths[".osl"].read_text()


# -- MERL and JSON -------------------------------------------------------------------------------
def test_merl_export_loads_back_as_the_model(tmp_path):
    f = fit_of(GGX).fitted()
    (path,) = export(f.result, "merl", tmp_path, "ggx")
    m = fitter.load(path)
    want = np.asarray(f.model(f.values, m.wi, m.wo))
    np.testing.assert_allclose(m.values, want, rtol=3e-16, atol=0)


def test_json_preset_carries_uncertainties_and_conventions(tmp_path):
    f = fit_of(GGX).fitted()
    (path,) = export(f.result, "json", tmp_path, "ggx")
    d = json.loads(path.read_text())
    assert d["schema"] == "fitter.preset/1"
    assert d["fit"]["parameters"]["eta"]["stderr"] is not None
    assert d["microfacet_form"]["exact"] is True
    text = " ".join(d["header"])
    for phrase in ("light units", "BRDF in 1/sr", "colour space", "roughness", "source measurement",
                   "loss:", "fitter 0.1.0"):
        assert phrase in text


# -- hostile names -------------------------------------------------------------------------------
HOSTILE = ['x"; system("rm -rf /"); //', '</bsdf><shape type="sphere"/>', "a\nb\r\n#include <evil>\nc",
           "naïve ünïcødé ☃ 材料", "A" * 500, "*/ surface evil() { } /*", "--> <!-- x"]


@pytest.mark.slow(seconds=5)
@pytest.mark.parametrize("name", HOSTILE)
def test_hostile_names_give_valid_inert_output(tmp_path, name):
    r = fit_of(GGX)
    paths = export(r, [p for p in PRESETS.names() if p != "merl"], tmp_path, name)
    assert all(p.parent == tmp_path.resolve() for p in paths)
    for p in paths:
        text = p.read_text()
        if p.suffix in (".vfl", ".sl", ".osl", ".cmd", ".rib"):
            for line in text.splitlines():
                s = line.strip()
                if 'system("rm' in s or "#include <evil>" in s or "surface evil" in s:
                    assert s.startswith(("//", "#")) and not s.startswith("#include"), (p.name, s)
            code = "\n".join(x for x in text.splitlines() if not x.strip().startswith(("//", "#")))
            for ident in re.findall(r"(?:surface|shader) (\w+)\(", code):
                assert re.fullmatch(r"fitter_[A-Za-z0-9_]{1,57}", ident)
        if p.suffix == ".xml":
            root = ET.fromstring(text)
            assert root.tag == "bsdf" and not root.findall(".//shape")
            mitsuba_eval(text, *pairs(1, 3))
        if p.suffix == ".mtlx":
            assert not ET.fromstring(text).findall(".//shape")
        if p.name.endswith(".json"):
            assert json.loads(text)["material"] == name


def _mitsuba_reflectances(text):
    import xml.etree.ElementTree as ET

    root = ET.fromstring(text)
    return root, [np.array([float(x) for x in e.get("value").split(",")]) for e in root.iter("rgb")
                  if e.get("name") in ("reflectance", "specular_reflectance", "color")]


def test_mitsuba_presets_are_artist_editable(tmp_path):
    """GGX's fit (max kd + max ks = 1.3 > 1) needs one unbounded texture, said in the weights; a fit
    with kd + ks <= 1 gets plain colours at or below 1 and a meaningful blend weight; a pure
    conductor is a plain roughconductor.  All three still evaluate exactly in Mitsuba."""
    dim = ("lambert+ggx*fresnel", {"kd": [0.1, 0.2, 0.3], "ks": [0.6, 0.5, 0.4], "alpha": 0.2,
                                   "eta": [1.5, 1.3, 0.9], "k": [0.3, 1.5, 2.5]})
    metal = ("ggx*fresnel", {"ks": [0.9, 0.8, 0.7], "alpha": 0.25, "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]})
    L, V = pairs(9, 800)
    for case, name in ((dim, "dim"), (metal, "metal"), (GGX, "bright")):
        spec, truth = case  # fitted here: fit_of caches by spec, and dim shares GGX's
        f = fit(scattered_measurement(spec, arr(truth), n=1500, seed=3), spec, loss="l2").fitted()
        (path,) = export(f.result, "mitsuba", tmp_path, name)
        text = path.read_text()
        root, refl = _mitsuba_reflectances(text)
        if name == "metal":
            assert root.get("type") == "roughconductor" and "blendbsdf" not in text
        else:
            assert root.get("type") == "blendbsdf"
            weight = float(root.find("float[@name='weight']").get("value"))
            kd, ks = np.max(f.values["kd"]), np.max(f.values["ks"])
            assert abs(weight - ks / (kd + ks)) < 1e-6  # the conductor's share of the reflectance
        if name != "bright":
            assert "unbounded" not in text and all(r.max() <= 1.0 for r in refl), refl
        theirs = mitsuba_eval(text, L, V)
        ours = np.asarray(f.model(f.values, L, V)) * L[:, 2:3]
        big = (theirs > 1e-4 * theirs.max()).all(-1)
        np.testing.assert_allclose(ours[big], theirs[big], rtol=1e-4)


def test_a_lambert_fit_is_exact_in_every_closure_preset(tmp_path):
    """Lambert alone needs no conductor lobe: Mitsuba gets a plain diffuse BSDF, OSL a diffuse
    closure, MaterialX a zero-weight conductor; each evaluates to kd / pi (Mitsuba and MaterialX
    read back, not trusted), with no approximation fitted (it used to fit GGX to a Lambert)."""
    spec, truth = "lambert", {"kd": [0.7, 0.5, 0.2]}
    r = fit(scattered_measurement(spec, arr(truth), n=600, seed=4), spec, loss="l2")
    paths = {p.suffix: p for p in export(r, ["mitsuba", "osl", "mtlx"], tmp_path, "paper")}
    kd = np.asarray(r.parameters["kd"].value)
    text = paths[".xml"].read_text()
    assert ET.fromstring(text).get("type") == "diffuse" and "over the hemisphere = 0 -->" in text
    L, V = pairs(11, 400)
    np.testing.assert_allclose(mitsuba_eval(text, L, V), kd / np.pi * L[:, 2:3], rtol=1e-5)
    assert "BSDF = kd * diffuse(N);" in paths[".osl"].read_text()
    doc = materialx_document(paths[".mtlx"].read_text())
    nodes = {n.getCategory(): n for n in doc.getNodes()}
    np.testing.assert_allclose(list(nodes["oren_nayar_diffuse_bsdf"].getInputValue("color")), kd, rtol=1e-6)
    assert list(nodes["multiply"].getInputValue("in2")) == [0.0, 0.0, 0.0]
