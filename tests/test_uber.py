"""Uber-shader presets (OpenPBR, Standard Surface, UsdPreviewSurface, glTF 2.0): each file loads in
its real library, and the error it states matches an independent evaluation of the target's BRDF.

The BRDFs here are written again from the references in vector form (half vectors, complex
arithmetic for the conductor, Smith G through Lambda) and read their parameters from the files,
not from the fit; the one table they share with MaterialX, the directional-albedo fit, is read
from MaterialX's own GLSL source in the installed package."""
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import materialx_document

import fitter
from fitter.fit import fit
from fitter.presets import PRESETS, export, fidelity
from fitter.presets.artist import uv_sphere
from fitter.synthetic import scattered_measurement

pytestmark = pytest.mark.xdist_group("uber")  # one process compiles each target's solver once for every case

mx = pytest.importorskip("MaterialX", reason="the test extra installs materialx")
ROOT = Path(__file__).resolve().parents[1]
UBER = "openpbr,stdsurface,usd,gltf,mitsuba-principled"

CASES = {
    "conductor": ("ggx*fresnel", {"ks": [1.0, 1.0, 1.0], "alpha": 0.25, "eta": [0.2, 0.4, 1.4], "k": [3.5, 2.6, 1.9]}),
    "dielectric": ("lambert+ggx*dielectric", {"kd": [0.5, 0.1, 0.1], "ks": [1.0, 1.0, 1.0], "alpha": 0.15,
                                             "eta": [1.5, 1.5, 1.5]}),
    "brushed": ("ggx-aniso*fresnel", {"ks": [1.0, 1.0, 1.0], "alpha_u": 0.1, "alpha_v": 0.3, "rotation": 0.5,
                                      "eta": [0.2, 0.5, 1.4], "k": [3.9, 2.4, 1.6]}),
}
_FITS: dict = {}


def fit_case(name):
    if name not in _FITS:
        if name in CASES:
            spec, truth = CASES[name]
            m = scattered_measurement(spec, {k: np.asarray(v, float) for k, v in truth.items()}, n=1500, seed=3,
                                      source=f"synthetic {name}")
            _FITS[name] = fit(m, spec, loss="l2")
        elif name == "gold-ggx":
            m = fitter.load(ROOT / "data" / "gold-ggx.binary.gz").subsample(20000, 0)
            _FITS[name] = fit(m)
        else:
            _FITS[name] = fit(fitter.load(ROOT / "data" / name), "lambert+ggx*fresnel")
    return _FITS[name]


# -- the references, in vector form --------------------------------------------------------------
def _dirs(L, V):
    H = L + V
    H /= np.linalg.norm(H, axis=1, keepdims=True)
    return L[:, 2:3], V[:, 2:3], H[:, 2:3], np.sum(V * H, axis=1, keepdims=True)


def ndf(nh, a):
    return a * a / (np.pi * (nh * nh * (a * a - 1) + 1) ** 2)


def lam(c, a):
    return 0.5 * (np.sqrt(1 + a * a * (1 - c * c) / (c * c)) - 1)


def fresnel_nk(c, n, k):
    eta = np.asarray(n) + 1j * np.asarray(k)
    ct = np.sqrt(1 - (1 - c * c) / eta ** 2)
    rs = (c - eta * ct) / (c + eta * ct)
    rp = (eta * c - ct) / (eta * c + ct)
    return 0.5 * (np.abs(rs) ** 2 + np.abs(rp) ** 2)


def _albedo_table():
    src = (Path(mx.__file__).parent / "libraries/pbrlib/genglsl/lib/mx_microfacet_specular.glsl").read_text()
    body = src[src.index("mx_ggx_dir_albedo_analytic"):]
    body = body[:body.index("AB")]
    return np.array([[float(x) for x in v.split(",")] for v in re.findall(r"vec4\(([^)]*)\)", body)])


TABLE = _albedo_table()


def albedo(mu, a, f0, f90):
    x, y = mu, a
    terms = [1, x, y, x * y, x * x, y * y, x * x * y, x * y * y, x * x * y * y]
    r = sum(t[..., None] * row for t, row in zip(np.broadcast_arrays(*[np.asarray(t, float) + 0 * x for t in terms]),
                                                 TABLE, strict=True))
    return f0 * np.clip(r[..., 0] / r[..., 2], 0, 1)[..., None] + f90 * np.clip(r[..., 1] / r[..., 3], 0, 1)[..., None]


def microfacet(L, V, a, F):
    """MaterialX's GGX reflection with height-correlated G and energy compensation (rho, 1/sr)."""
    nl, nv, nh, vh = _dirs(L, V)
    ess = albedo(nv[:, 0], a, 1.0, 1.0)
    comp = 1 + F * (1 - ess) / ess
    return F * ndf(nh, a) / (1 + lam(nl, a) + lam(nv, a)) / (4 * nl * nv) * comp, comp


def gulbrandsen(r, g):
    r = np.clip(r, 0, 0.99)
    n = g * (1 - r) / (1 + r) + (1 - g) * (1 + np.sqrt(r)) / (1 - np.sqrt(r))
    k = np.sqrt(np.maximum(((n + 1) ** 2 * r - (n - 1) ** 2) / (1 - r), 0))
    return n, k


def layered_dielectric(L, V, a, ior, tint, base):
    vh = _dirs(L, V)[3]
    spec, comp = microfacet(L, V, a, fresnel_nk(vh, ior, 0.0))
    f0 = ((ior - 1) / (ior + 1)) ** 2
    return spec * tint + (1 - albedo(V[:, 2], a, f0, 1.0) * comp) * base / np.pi


def openpbr(p, L, V):
    a = p["specular_roughness"] ** 2
    vh = _dirs(L, V)[3]
    f0, tint = p["base_color"], p["specular_color"]
    x = np.clip(vh, 0, 1)
    schl = lambda c: f0 + (1 - f0) * (1 - c) ** 5  # noqa: E731
    F = schl(x) - schl(1 / 7) * (1 - tint) / ((1 / 7) * (6 / 7) ** 6) * x * (1 - x) ** 6
    metal = microfacet(L, V, a, F)[0]
    m = p["base_metalness"]
    return m * metal + (1 - m) * layered_dielectric(L, V, a, p["specular_ior"], tint, f0)


def stdsurface(p, L, V):
    a = p["specular_roughness"] ** 2
    vh = _dirs(L, V)[3]
    metal = microfacet(L, V, a, fresnel_nk(vh, *gulbrandsen(p["base_color"], p["specular_color"])))[0]
    m = p["metalness"]
    return m * metal + (1 - m) * layered_dielectric(L, V, a, p["specular_IOR"], p["specular_color"], p["base_color"])


def preview_surface(p, L, V):
    a = p["roughness"] ** 2
    vh = np.clip(_dirs(L, V)[3], 0, 1)
    c = p["diffuseColor"]
    if p["useSpecularWorkflow"]:
        f0, f90, m = p["specularColor"], np.ones(3), 0.0
    else:
        m = p["metallic"]
        f90 = m * c + (1 - m)
        f0 = f90 * (m + (1 - m) * ((1 - p["ior"]) / (1 + p["ior"])) ** 2)
    spec, comp = microfacet(L, V, a, f0 + (f90 - f0) * (1 - vh) ** 5)
    through = 1 - np.mean(albedo(V[:, 2], a, f0, f90) * comp, axis=1, keepdims=True)
    metal = microfacet(L, V, a, fresnel_nk(vh, *gulbrandsen(c, c)))[0]
    return m * metal + (1 - m) * (spec + through * c / np.pi)


def gltf(material, L, V):
    pbr = material["pbrMetallicRoughness"]
    c, m, a = np.array(pbr["baseColorFactor"][:3]), pbr["metallicFactor"], pbr["roughnessFactor"] ** 2
    ext = material.get("extensions", {})
    ior = ext.get("KHR_materials_ior", {}).get("ior", 1.5)
    spec = ext.get("KHR_materials_specular", {})
    w, tint = spec.get("specularFactor", 1.0), np.array(spec.get("specularColorFactor", [1.0, 1.0, 1.0]))
    nl, nv, nh, vh = _dirs(L, V)
    s = ndf(nh, a) / (1 + lam(nl, a)) / (1 + lam(nv, a)) / (4 * nl * nv)
    f0 = np.minimum(((ior - 1) / (ior + 1)) ** 2 * tint, 1) * w
    fd = f0 + (w - f0) * (1 - np.abs(vh)) ** 5
    fm = c + (1 - c) * (1 - np.abs(vh)) ** 5
    return (1 - m) * ((1 - fd) * c / np.pi + fd * s) + m * fm * s


def gltf_anisotropic(material, L, V):
    """KHR_materials_anisotropy over the core metal (metallic 1): alpha_t = mix(alpha, 1, strength^2)
    along the mesh tangent (the measurement's x axis) turned by anisotropyRotation, alpha_b =
    alpha, Smith G through the anisotropic Lambda, separable as the preset states."""
    pbr, ext = material["pbrMetallicRoughness"], material["extensions"]["KHR_materials_anisotropy"]
    c, a = np.array(pbr["baseColorFactor"][:3]), pbr["roughnessFactor"] ** 2
    s, rot = ext["anisotropyStrength"], ext["anisotropyRotation"]
    at, ab = a + (1 - a) * s * s, a
    t, b = np.array([np.cos(rot), np.sin(rot), 0.0]), np.array([-np.sin(rot), np.cos(rot), 0.0])
    H = L + V
    H /= np.linalg.norm(H, axis=1, keepdims=True)
    d = 1 / (np.pi * at * ab * ((H @ t / at) ** 2 + (H @ b / ab) ** 2 + H[:, 2] ** 2) ** 2)

    def lam_aniso(w):
        return (np.sqrt(1 + ((w @ t * at) ** 2 + (w @ b * ab) ** 2) / w[:, 2] ** 2) - 1) / 2

    spec = (d / (1 + lam_aniso(L)) / (1 + lam_aniso(V)) / (4 * L[:, 2] * V[:, 2]))[:, None]
    vh = np.sum(V * H, axis=1, keepdims=True)
    assert pbr["metallicFactor"] == 1.0  # a metal: the dielectric half is not written here
    return (c + (1 - c) * (1 - np.abs(vh)) ** 5) * spec


def _anisotropic_grid(n=64, n_phi_h=16):
    """All pairs on a midpoint grid with the half vector's azimuth too (an anisotropic material)."""
    t = (np.arange(n) + 0.5) / n
    th, td, pd, ph = np.meshgrid(0.5 * np.pi * t ** 2, (np.arange(n // 2) + 0.5) / (n // 2) * np.pi / 2,
                                 t * 2 * np.pi, (np.arange(n_phi_h) + 0.5) / n_phi_h * 2 * np.pi, indexing="ij")
    w = 4 * np.cos(td) * np.sin(th) * np.sin(td) * (np.pi * t / n)[:, None, None, None]
    h = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    d = np.stack([np.sin(td) * np.cos(pd), np.sin(td) * np.sin(pd), np.cos(td)], -1).reshape(-1, 3)
    # d in the frame whose z is h (x in the plane of h and the normal): wi, and wo its mirror about h
    x = np.stack([np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph), -np.sin(th)], -1).reshape(-1, 3)
    y = np.cross(h, x)
    L = d[:, :1] * x + d[:, 1:2] * y + d[:, 2:3] * h
    V = 2 * np.sum(L * h, axis=1, keepdims=True) * h - L
    keep = (L[:, 2] > 0) & (V[:, 2] > 0)
    return L[keep], V[keep], w.ravel()[keep]


# -- reading the files back ----------------------------------------------------------------------
def mtlx_doc(path):
    return materialx_document(path.read_text())


def mtlx_params(doc, category):
    (node,) = [n for n in doc.getNodes() if n.getCategory() == category]
    out = {}
    for i in node.getInputs():
        if i.getNodeName():  # connected (a turned tangent): no value of its own
            continue
        v = i.getValue()
        out[i.getName()] = np.array([v[0], v[1], v[2]]) if i.getType() == "color3" else float(v)
    return out


def stated(text):
    return float(re.search(r"over the hemisphere = ([0-9.]+(?:e[+-]?[0-9]+)?)", text).group(1))


def _grid(n=112):
    """All pairs of directions above the horizon on a finer Rusinkiewicz grid than the stated
    error's (n x n/2 x n midpoints, theta_h = (pi/2) t^2), with d wi d wo = 4 cos(theta_d) d h d d."""
    t = (np.arange(n) + 0.5) / n
    th, td, pd = np.meshgrid(0.5 * np.pi * t ** 2, (np.arange(n // 2) + 0.5) / (n // 2) * np.pi / 2,
                             t * 2 * np.pi, indexing="ij")
    w = 4 * np.cos(td) * np.sin(th) * np.sin(td) * (np.pi * t / n)[:, None, None]
    h = np.stack([np.sin(th), 0 * th, np.cos(th)], -1).reshape(-1, 3)
    d = np.stack([np.sin(td) * np.cos(pd), np.sin(td) * np.sin(pd), np.cos(td)], -1).reshape(-1, 3)
    # wi: d rotated about y by theta_h; wo: its mirror about h
    c, s = np.cos(th).ravel(), np.sin(th).ravel()
    L = np.stack([c * d[:, 0] + s * d[:, 2], d[:, 1], -s * d[:, 0] + c * d[:, 2]], -1)
    V = 2 * np.sum(L * h, axis=1, keepdims=True) * h - L
    keep = (L[:, 2] > 0) & (V[:, 2] > 0)
    return L[keep], V[keep], w.ravel()[keep]


GRID = _grid()


def independent_error(rho, f):
    L, V, w = GRID
    ours = np.broadcast_to(np.asarray(f.model(f.values, L, V)), (len(L), 3)) * L[:, 2:3]
    theirs = np.broadcast_to(rho(L, V), (len(L), 3)) * L[:, 2:3]
    return float(np.sqrt((w[:, None] * (theirs - ours) ** 2).sum() / (w[:, None] * ours ** 2).sum()))


def usd_inputs(path, context=""):
    from pxr import Usd, UsdShade

    stage = Usd.Stage.Open(str(path))
    name = stage.GetDefaultPrim().GetName()
    material = UsdShade.Material(stage.GetPrimAtPath(f"/{name}/Looks/{name}"))
    shader = material.ComputeSurfaceSource(context)[0]
    values = {}
    for i in shader.GetInputs():
        v = i.Get()
        values[i.GetBaseName()] = np.array(list(v), float) if hasattr(v, "__len__") else float(v)
    return shader.GetIdAttr().Get(), values, stage


# -- the checks ----------------------------------------------------------------------------------
SAMPLES = ["conductor", "dielectric", "gold-ggx", "red-plastic.csv"]


@pytest.mark.slow
@pytest.mark.parametrize("case", SAMPLES)
def test_stated_errors_match_independent_evaluations(tmp_path, case):

    r = fit_case(case)
    f = r.fitted(case)
    paths = {p.name.split(".", 1)[1]: p for p in export(r, UBER, tmp_path, case)}
    checks = []
    for key, category, rho in (("openpbr.mtlx", "open_pbr_surface", openpbr),
                               ("stdsurface.mtlx", "standard_surface", stdsurface)):
        text = paths[key].read_text()
        p = mtlx_params(mtlx_doc(paths[key]), category)
        checks.append((key, stated(text), independent_error(lambda L, V, p=p, rho=rho: rho(p, L, V), f)))
    sid, p, stage = usd_inputs(paths["usda"])
    assert sid == "UsdPreviewSurface"
    p.setdefault("useSpecularWorkflow", 0.0)
    checks.append(("usda", stated(stage.GetRootLayer().documentation),
                   independent_error(lambda L, V: preview_surface(p, L, V), f)))
    material = json.loads(paths["gltf"].read_text())["materials"][0]
    checks.append(("gltf", material["extras"]["approximation_error"],
                   independent_error(lambda L, V: gltf(material, L, V), f)))
    for key, said, measured in checks:
        assert abs(measured - said) <= 0.1 * said + 1e-4, (case, key, said, measured)
    # a shipped metal and plastic are well within reach of every target
    if case in ("gold-ggx", "dielectric", "conductor"):
        assert max(s for _, s, _ in checks) < 0.15, checks


def mitsuba_rho(xml, L, V):
    """rho of a Mitsuba 3 BSDF, evaluated by Mitsuba itself (scalar_rgb): eval / cos(theta of L)."""
    mi = pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    mi.set_variant("scalar_rgb")
    bsdf, ctx = mi.load_string(xml), mi.BSDFContext()
    out = np.empty((len(L), 3))
    si = mi.SurfaceInteraction3f()
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    for j in range(len(L)):
        si.wi = mi.Vector3f(*V[j])
        out[j] = np.asarray(bsdf.eval(ctx, si, mi.Vector3f(*L[j])))
    return out / L[:, 2:3]


@pytest.mark.slow
@pytest.mark.parametrize("case", ["conductor", "dielectric"])
def test_mitsuba_principled_error_matches_mitsuba_itself(tmp_path, case):

    r = fit_case(case)
    (path,) = export(r, "mitsuba-principled", tmp_path, case)
    text = path.read_text()
    L, V, w = _grid(48)
    f = r.fitted(case)
    ours = np.broadcast_to(np.asarray(f.model(f.values, L, V)), (len(L), 3)) * L[:, 2:3]
    theirs = mitsuba_rho(text, L, V) * L[:, 2:3]
    measured = float(np.sqrt((w[:, None] * (theirs - ours) ** 2).sum() / (w[:, None] * ours ** 2).sum()))
    said = stated(text)
    assert abs(measured - said) <= 0.1 * said + 1e-4, (said, measured)
    assert said < 0.15


@pytest.mark.slow(seconds=5)
def test_uber_targets_expose_the_physics():
    """A conductor fit comes out metallic with its colour, a dielectric fit non-metallic with its
    albedo and a plausible ior, in every target's own parameters."""
    from fitter.presets.uber import fit_target

    metal, plastic = fit_case("conductor").fitted(), fit_case("dielectric").fitted()
    metal_key = {"openpbr": "base_metalness", "stdsurface": "metalness", "gltf": "metallic"}
    colour_key = {"openpbr": "base_color", "stdsurface": "base_color", "gltf": "baseColor", "usd": "diffuseColor"}
    for t in ("openpbr", "stdsurface", "gltf"):
        assert fit_target(metal, t).values[metal_key[t]] > 0.85, t
        assert fit_target(plastic, t).values[metal_key[t]] < 0.15, t
        c = fit_target(plastic, t).values[colour_key[t]]
        assert c[0] > 3 * c[1] and abs(c[0] - 0.5) < 0.08, (t, c)  # kd = (0.5, 0.1, 0.1)
    for t, key in (("openpbr", "specular_roughness"), ("gltf", "roughness"), ("usd", "roughness")):
        assert abs(fit_target(metal, t).values[key] - 0.5) < 0.05, t  # alpha 0.25 = 0.5^2
    assert 1.35 < fit_target(plastic, "openpbr").values["specular_ior"] < 1.75


@pytest.mark.slow(seconds=19)
def test_materialx_uber_documents_generate_glsl_and_osl(tmp_path):
    from MaterialX import PyMaterialXGenGlsl as mx_glsl
    from MaterialX import PyMaterialXGenOsl as mx_osl
    from MaterialX import PyMaterialXGenShader as mx_gen

    r = fit_case("dielectric")
    for path in export(r, "openpbr,stdsurface", tmp_path, "plastic"):
        doc = mtlx_doc(path)
        (material,) = doc.getMaterialNodes()
        for gen, stage in ((mx_glsl.GlslShaderGenerator.create(), mx_gen.PIXEL_STAGE),
                           (mx_osl.OslShaderGenerator.create(), mx_gen.PIXEL_STAGE)):
            ctx = mx_gen.GenContext(gen)
            ctx.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
            shader = gen.generate(material.getName(), material, ctx)
            src = shader.getSourceCode(stage)
            assert len(src) > 1000 and ("open_pbr" in src or "standard_surface" in src), (path.name, gen)


@pytest.mark.slow(seconds=11)
def test_usd_preset_reads_back_and_validates(tmp_path):
    pytest.importorskip("pxr", reason="the test extra installs usd-core")
    from pxr import UsdGeom, UsdShade, UsdValidation

    (path,) = export(fit_case("dielectric"), "usd", tmp_path, 'red "plastic" </x>')
    sid, _, stage = usd_inputs(path)
    assert sid == "UsdPreviewSurface"
    mid, mvals, _ = usd_inputs(path, "mtlx")
    assert mid == "ND_open_pbr_surface_surfaceshader"
    library = materialx_document('<?xml version="1.0"?><materialx version="1.39"/>')  # the libraries alone
    nodedef = library.getNodeDef(mid)
    assert nodedef is not None and all(nodedef.getInput(k) is not None for k in mvals)
    sphere = [p for p in stage.Traverse() if p.IsA(UsdGeom.Sphere)]
    (bound,) = [UsdShade.MaterialBindingAPI(p).ComputeBoundMaterial()[0] for p in sphere]
    assert bound.GetPrim().IsValid()
    registry = UsdValidation.ValidationRegistry()
    errors = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators()).Validate(stage)
    # usd-core's wheel has no usdMtlx plug-in, so the MaterialX node id is unknown to its shader
    # registry (checked above against MaterialX's own library instead); nothing else may fail
    rest = [e for e in errors if not (e.GetName() == "MissingShaderIdInRegistry" and mid in e.GetMessage())]
    assert not rest, [e.GetMessage() for e in rest]


def gltf_validator():
    node = shutil.which("node")
    module = ROOT / ".ci" / "node" / "node_modules" / "gltf-validator"
    assert node and module.is_dir(), "the README's test command installs gltf-validator with npm"
    return node, module


@pytest.mark.slow(seconds=11)
def test_gltf_preset_passes_the_khronos_validator(tmp_path):
    node, module = gltf_validator()
    paths = export(fit_case("dielectric"), "gltf", tmp_path, "plastic") + \
        export(fit_case("conductor"), "gltf", tmp_path / "metal", "metal")
    script = ("const v = require(process.argv[1]); const fs = require('fs');"
              "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])), {format: 'gltf'})"
              ".then(r => console.log(JSON.stringify(r.issues)))")
    for path in paths:
        out = subprocess.run([node, "-e", script, str(module), str(path)], capture_output=True, text=True,
                             timeout=120, check=True)
        issues = json.loads(out.stdout)
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
        doc = json.loads(path.read_text())
        material = doc["materials"][0]
        assert ("extensions" in material) == ("extensionsUsed" in doc)


@pytest.mark.slow(seconds=40)
def test_anisotropic_presets_carry_the_anisotropy_and_state_their_error(tmp_path):
    """A brushed metal (GGX alpha_u 0.1, alpha_v 0.3, tangent at 0.5 rad): glTF writes
    KHR_materials_anisotropy with mesh tangents (the validator passes it) and states the error an
    independent evaluation over every azimuth of the half vector finds; the MaterialX targets write
    their anisotropy inputs and their turned tangents, and each stated error is well below the
    0.69-0.76 of their isotropic forms."""
    r = fit_case("brushed")
    f = r.fitted("brushed")
    paths = {p.name.split(".", 1)[1]: p for p in export(r, "gltf,openpbr,stdsurface,usd", tmp_path, "brushed")}
    doc = json.loads(paths["gltf"].read_text())
    material = doc["materials"][0]
    ext = material["extensions"]["KHR_materials_anisotropy"]
    assert "KHR_materials_anisotropy" in doc["extensionsUsed"] and "TANGENT" in doc["meshes"][0]["primitives"][0][
        "attributes"]
    assert abs(ext["anisotropyRotation"] - (0.5 + np.pi / 2)) < 1e-3  # along the wider width, alpha_v's
    L, V, w = _anisotropic_grid()
    ours = np.asarray(f.model(f.values, L, V)) * L[:, 2:3]
    theirs = gltf_anisotropic(material, L, V) * L[:, 2:3]
    measured = float(np.sqrt((w[:, None] * (theirs - ours) ** 2).sum() / (w[:, None] * ours ** 2).sum()))
    said = material["extras"]["approximation_error"]
    assert said < 0.03 and abs(measured - said) <= 0.1 * said + 1e-3, (said, measured)
    node, module = gltf_validator()
    script = ("const v = require(process.argv[1]); const fs = require('fs');"
              "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])), {format: 'gltf'})"
              ".then(r => console.log(JSON.stringify(r.issues)))")
    out = subprocess.run([node, "-e", script, str(module), str(paths["gltf"])], capture_output=True, text=True,
                         timeout=120, check=True)
    issues = json.loads(out.stdout)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    for key, category, aniso in (("openpbr.mtlx", "open_pbr_surface", "specular_roughness_anisotropy"),
                                 ("stdsurface.mtlx", "standard_surface", "specular_anisotropy")):
        p = mtlx_params(mtlx_doc(paths[key]), category)
        assert 0.3 < p[aniso] < 0.9, (key, p)
        assert stated(paths[key].read_text()) < 0.3, key
    assert abs(mtlx_params(mtlx_doc(paths["stdsurface.mtlx"]), "standard_surface")["specular_rotation"]
               - (0.5 + np.pi / 2) / (2 * np.pi)) < 0.005  # within 2 deg: its lobe differs from the fit's
    assert "turn the surface tangent by" in paths["usda"].read_text()


def test_sphere_mesh_faces_outwards():
    pos, idx = uv_sphere()
    a, b, c = (pos[idx.reshape(-1, 3)[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    assert np.all(np.sum(n * (a + b + c), axis=1) > 0) and np.all(np.linalg.norm(n, axis=1) > 1e-6)
    np.testing.assert_allclose(np.linalg.norm(pos, axis=1), 1, rtol=1e-6)


@pytest.mark.slow(seconds=8)
def test_every_preset_says_how_faithful_it_is():
    lines = fidelity(fit_case("dielectric"), PRESETS.names(), "plastic")
    assert len(lines) == len(PRESETS.names())
    for line in lines:
        name = line.split(":")[0]
        assert name in PRESETS.names()
        if name in UBER.split(","):
            assert re.search(r"relative RMS error [0-9.e-]+", line), line


@pytest.mark.slow
def test_renders_tell_an_exact_preset_from_an_approximate_one(tmp_path):
    """The fitted model, rendered in Mitsuba as a Python BSDF, against the exported files: the exact
    roughconductor differs by float32 rounding only, the principled approximation by its error."""
    pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    from fitter.report.renders import SIZE, compare

    r = fit_case("conductor")
    paths = export(r, "mitsuba,mitsuba-principled", tmp_path, "metal")
    png, checks = compare(r, paths, tmp_path / "renders.png")
    by = {c.preset.split(".", 1)[1]: c for c in checks}
    exact, approx = by["mitsuba.xml"], by["principled.xml"]
    assert exact.difference < 1e-5, exact  # the same BSDF: float32 rounding only
    assert approx.difference > 1e-3 and approx.difference > 100 * exact.difference, (approx, exact)
    from PIL import Image

    with Image.open(png) as im:
        w, h = im.size
    assert h == 3 * SIZE and w == 3 * (3 * SIZE + 2 * 4)


def test_the_render_checks_table_answers_as_the_model_does():
    """The reference render's shortcut (record the shading points, evaluate them together, read
    them back) returns what evaluating each point alone returns, for recorded points (repeated ones
    too) and for a point it never saw; while recording it returns zeros."""
    from fitter.report.renders import _Values

    def rho(wi, wo):  # light, view: a non-symmetric stand-in, so a swapped pair would show
        return np.stack([wi[:, 2] + 2 * wo[:, 2], wi[:, 0] * wo[:, 1], np.exp(wi[:, 1] - wo[:, 0])], -1)

    rng = np.random.default_rng(2)
    keys = [tuple(x) for x in rng.normal(size=(500, 6)).tolist()]
    keys += keys[:50]
    values = _Values(rho)
    assert all(np.all(values(k) == 0) for k in keys)
    values.evaluate(np.unique(np.asarray(values.keys, float), axis=0))
    for k in keys + [tuple(rng.normal(size=6).tolist())]:
        direct = rho(np.array([k[3:]]), np.array([k[:3]]))[0]
        np.testing.assert_allclose(values(k), direct, rtol=1e-14, atol=0)  # SIMD and scalar exp may differ by an ulp
    assert values.misses == 1  # the point it never saw


def test_render_pairs_are_kept_and_a_damaged_entry_is_recorded_again(tmp_path, monkeypatch):
    """The pairs a render asks for are recorded once and kept (in the process and in the cache
    folder): a later reference render, in this process or a new one, finds every pair it asks for
    in the table (no pair is evaluated alone), and the image is the same; a damaged cache entry is
    recorded again, not trusted."""
    pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
    from fitter.presets.shading import python_rho
    from fitter.report import renders

    monkeypatch.setenv("FITTER_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(renders, "_PAIRS", {})
    mi = renders._mitsuba()
    rho, _ = python_rho(fit_case("conductor").fitted())

    def reference():
        values = renders._Values(rho)
        renders._register(mi, values)
        values.evaluate(renders._pairs(mi, values))
        return renders._render(mi, {"type": renders._PLUGIN}, seed=0), values.misses

    first, misses = reference()
    assert misses == 0
    files = list((tmp_path / "cache").rglob("pairs-*.npy"))
    assert len(files) == 1
    renders._PAIRS.clear()  # as a new process: from the file
    again, misses = reference()
    assert misses == 0 and np.array_equal(again, first)
    files[0].write_bytes(b"not an array")
    renders._PAIRS.clear()
    third, misses = reference()
    assert misses == 0 and np.array_equal(third, first)
    assert np.load(files[0]).shape[1] == 6  # written again
    code = "from fitter.report import renders; print(renders._scene_key(renders._mitsuba()))"
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert other.stdout.strip() == renders._scene_key(mi), other.stderr  # a new process finds the file


def test_fit_json_and_terminal_state_each_presets_error(tmp_path, capsys):
    """`fit --export` records the lines in the fit JSON and prints them; `export` of the saved fit
    in other formats prints the lines of those formats, not the recorded ones."""
    from fitter.cli import main

    main(["fit", str(ROOT / "data" / "red-plastic.csv"), "-o", str(tmp_path), "--export", "openpbr,mitsuba"])
    err = capsys.readouterr().err
    saved = json.loads((tmp_path / "red-plastic.fit.json").read_text())
    lines = saved["extra"]["preset_fidelity"]
    assert [x.split(":")[0] for x in lines] == ["openpbr", "mitsuba"]
    assert all(f"preset {x}" in " ".join(err.split()) for x in lines), err
    main(["export", str(tmp_path / "red-plastic.fit.json"), "--format", "gltf", "-o", str(tmp_path / "again")])
    err = capsys.readouterr().err
    assert "preset gltf: approximate" in err and "preset openpbr" not in err, err


def test_a_new_process_loads_the_targets_programs_and_traces_nothing(tmp_path, monkeypatch):
    """The variants' solve and evaluation programs are stored (fitter.runtime.programs): a process that finds
    them loads them, traces and compiles nothing, and fits the same values with the same error."""
    from conftest import Compiles

    from fitter.presets import uber
    from fitter.runtime import programs

    f = fit_case("dielectric").fitted("dielectric")
    monkeypatch.setattr(programs, "folder", lambda: tmp_path / "traced")
    monkeypatch.setattr(uber, "_FITS", {})
    programs.forget()
    first = uber.fit_target(f, "gltf")  # two variants: the core and the extensions
    stored = {p.name for p in (tmp_path / "traced").glob("*" + programs.SUFFIX)}
    assert len(stored) >= 3  # the solve of each variant (their parameters differ) and the BRDF evaluation

    def no_tracing(fn, args, options):
        raise AssertionError(f"{fn.__qualname__} was traced although it is stored")

    uber._FITS.clear()
    programs.forget()  # a new process's empty memory
    monkeypatch.setattr(programs, "compile_flat", no_tracing)
    try:
        with Compiles() as c:
            second = uber.fit_target(f, "gltf")
        assert (c.events, c.traces) == ([], [])
    finally:
        programs.forget()  # nothing loaded from this test's store outlives it
    assert second.variant is first.variant and second.error == first.error and second.clamped == first.clamped
    assert all(np.array_equal(second.values[k], first.values[k]) for k in first.values)
    assert {p.name for p in (tmp_path / "traced").glob("*" + programs.SUFFIX)} == stored
