"""Agreement with an independent implementation: the benchmarks' plain-NumPy model, written from
the seed's formulas without fitter's code."""
import sys

import numpy as np
from conftest import ROOT

from fitter.models import parse_model
from fitter.models.albedo import random_directions

sys.path.insert(0, str(ROOT / "benchmarks"))
import numpy_reference as ref  # noqa: E402


def test_lambert_blinn_phong_fresnel_matches_numpy_reference():
    rng = np.random.default_rng(0)
    wi, wo = random_directions(rng, 5000), random_directions(rng, 5000)
    theta = np.array([0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.07, 1.4, 0.3, 1.9, 0.2, 2.5, 0.05])
    kd, ks, rough, eta, k = ref.unpack(theta)
    ours = np.asarray(parse_model("lambert+blinn-phong*fresnel")(
        {"kd": kd, "ks": ks, "rough": np.array(rough), "eta": eta, "k": k}, wi, wo))
    np.testing.assert_allclose(ours, ref.rho(theta, wi, wo), rtol=1e-12)
