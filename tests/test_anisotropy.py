"""Anisotropic materials: tables rendered by Mitsuba 3's anisotropic ``roughconductor`` (alpha_u
!= alpha_v, the tangent turned), in a full-hemisphere layout (the UTIA grid) and a sparse one
(MERL-like half vectors at every azimuth), fitted back with their own family; the isotropic fit
judged inadequate with the advice to try the anisotropic lobe."""
from __future__ import annotations

import numpy as np
import pytest

from fitter import geometry
from fitter.fit import fit
from fitter.measurement import Measurement, Meta

mi = pytest.importorskip("mitsuba", reason="the test extra installs mitsuba")
TRUTH = {"alpha_u": 0.1, "alpha_v": 0.3, "rotation": 0.5, "eta": [0.2, 0.5, 1.4], "k": [3.9, 2.4, 1.6]}


def _render(wi, wo):
    """rho of Mitsuba's roughconductor (GGX) whose tangent is turned by TRUTH's rotation: its local
    frame is the measurement's turned by that angle."""
    mi.set_variant("scalar_rgb")
    bsdf = mi.load_dict({"type": "roughconductor", "distribution": "ggx", "alpha_u": TRUTH["alpha_u"],
                         "alpha_v": TRUTH["alpha_v"], "eta": {"type": "rgb", "value": TRUTH["eta"]},
                         "k": {"type": "rgb", "value": TRUTH["k"]}})
    c, s = np.cos(TRUTH["rotation"]), np.sin(TRUTH["rotation"])

    def turn(v):
        return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], -1)

    li, lo = turn(wi), turn(wo)
    ctx, out = mi.BSDFContext(), np.empty((len(wi), 3))
    for j in range(len(wi)):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*li[j])
        out[j] = np.asarray(bsdf.eval(ctx, si, mi.Vector3f(*lo[j]))) / lo[j, 2]
    return out


def _measurement(wi, wo, name):
    return Measurement(wi, wo, _render(wi, wo), ("R", "G", "B"), np.ones(len(wi), bool),
                       Meta(source=name, format="synthetic"))


@pytest.fixture(scope="module")
def tables():
    rng = np.random.default_rng(5)
    n = 3000  # sparse: MERL's spread of half vectors (theta_h ~ u^2), every azimuth
    th, td = (np.pi / 2) * rng.uniform(size=n) ** 2, rng.uniform(0, np.radians(88), n)
    wi, wo = (np.asarray(a) for a in geometry.rusinkiewicz_to_directions(th, td, rng.uniform(0, np.pi, n),
                                                                          rng.uniform(0, 2 * np.pi, n)))
    keep = (wi[:, 2] > 0.05) & (wo[:, 2] > 0.05)
    sparse = _measurement(wi[keep], wo[keep], "sparse")
    from fitter.io import utia

    wi, wo = utia.grid_directions()
    keep = (wi[:, 2] > 0.05) & (wo[:, 2] > 0.05)
    return sparse, _measurement(wi[keep], wo[keep], "utia-grid")


@pytest.mark.slow(seconds=20)
@pytest.mark.parametrize("layout", ["sparse", "full hemisphere"])
def test_an_anisotropic_table_is_fitted_back_with_its_own_family(tables, layout):
    m = tables[0] if layout == "sparse" else tables[1]
    r = fit(m, "ggx-aniso*fresnel", noise="none")
    v = r.values()
    rotation = float(v["rotation"])
    if abs(float(v["alpha_u"]) - TRUTH["alpha_u"]) > 0.05:  # the same lobe named the other way round
        v["alpha_u"], v["alpha_v"], rotation = v["alpha_v"], v["alpha_u"], rotation - np.pi / 2
    rotation = (rotation + np.pi / 2) % np.pi - np.pi / 2  # a lobe repeats every pi
    for name in ("alpha_u", "alpha_v", "eta", "k"):
        np.testing.assert_allclose(v[name], TRUTH[name], rtol=1e-4, err_msg=name)
    np.testing.assert_allclose(rotation, TRUTH["rotation"], atol=1e-4)
    np.testing.assert_allclose(v["ks"], 1.0, rtol=1e-4)
    assert r.verdict["grade"] == "good", r.verdict["summary"]


@pytest.mark.slow(seconds=10)
def test_its_isotropic_fit_is_inadequate_and_told_to_try_the_anisotropic_lobe(tables):
    r = fit(tables[0], "ggx*fresnel", noise="none")
    assert r.verdict["grade"] == "inadequate"
    assert "half vector's azimuth" in r.verdict["summary"]
    assert r.verdict["suggestions"][0].startswith("ggx-aniso*fresnel")
    # the axis it names is the wide one (alpha_v's, 90 deg from the tangent at 28.6 deg)
    axis = float(r.verdict["summary"].split("highest along ")[1].split(" deg")[0])
    assert abs((axis - np.degrees(TRUTH["rotation"]) - 90 + 90) % 180 - 90) < 10


def test_an_isotropic_table_asks_no_anisotropy():
    """A MERL-like isotropic truth at every azimuth: the harmonic finds nothing to report."""
    rng = np.random.default_rng(2)
    wi, wo = (np.asarray(a) for a in geometry.rusinkiewicz_to_directions(
        (np.pi / 2) * rng.uniform(size=2000) ** 2, rng.uniform(0, 1.5, 2000), rng.uniform(0, np.pi, 2000),
        rng.uniform(0, 2 * np.pi, 2000)))
    keep = (wi[:, 2] > 0.05) & (wo[:, 2] > 0.05)
    from fitter.models.model import parse_model

    model = parse_model("lambert+ggx*fresnel")
    p = {"kd": np.array([0.1, 0.1, 0.1]), "ks": np.ones(3), "alpha": np.array(0.2),
         "eta": np.array([0.2, 0.5, 1.4]), "k": np.array([3.9, 2.4, 1.6])}
    values = np.asarray(model(p, wi[keep], wo[keep])) * (1 + 0.03 * rng.standard_normal((int(keep.sum()), 3)))
    m = Measurement(wi[keep], wo[keep], values, ("R", "G", "B"), np.ones(int(keep.sum()), bool),
                    Meta(source="iso", format="synthetic"))
    r = fit(m, "lambert+ggx*fresnel")
    assert "azimuth" not in r.verdict["summary"] and r.verdict["checks"]["azimuth_amplitude"] < 0.02
