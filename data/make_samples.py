"""Regenerate the synthetic sample files in data/ (run from the repository root).

Every file is drawn from a known model with a fixed seed through fitter.synthetic, so "how it was
made" is this script; the truths are printed to data/README.md by hand from TRUTHS below.
"""
from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np

from fitter import geometry
from fitter.io import exr, merl
from fitter.models import parse_model
from fitter.synthetic import merl_measurement, scattered_measurement

HERE = Path(__file__).resolve().parent

TRUTHS = {
    # Mitsuba 3's RGB gold (eta 0.143/0.375/1.442, k 3.983/2.386/1.603) on a GGX lobe, a faint base
    "gold-ggx": ("lambert+ggx*fresnel", {"kd": [0.02, 0.015, 0.01], "ks": [1, 1, 1], "alpha": 0.12,
                                         "eta": [0.143, 0.375, 1.442], "k": [3.983, 2.386, 1.603]}),
    "red-plastic": ("lambert+ggx*dielectric", {"kd": [0.55, 0.08, 0.05], "ks": [1, 1, 1], "alpha": 0.25,
                                               "eta": [1.5, 1.5, 1.5]}),
    "blue-paint-slice": ("lambert+blinn-phong-normalized", {"kd": [0.05, 0.12, 0.45], "ks": [0.3, 0.3, 0.3],
                                                             "exponent": 120.0}),
    "grey-felt": ("lambert+beckmann*dielectric", {"kd": [0.4], "ks": [0.6], "alpha": 0.45, "eta": [1.4]}),
}


def arr(p):
    return {k: np.asarray(v, float) for k, v in p.items()}


def quantise(x, bits=10):
    """Round each value to a 10-bit mantissa (0.05% steps, far below the 2% noise) so the table
    compresses to a few MB; negative sentinels are kept."""
    m, e = np.frexp(x)
    return np.ldexp(np.round(m * (1 << bits)) / (1 << bits), e)


def main():
    spec, p = TRUTHS["gold-ggx"]
    m = merl_measurement(spec, arr(p), noise=0.02, seed=7, source="gold-ggx")
    table = -np.ones((3, merl.N_BINS))
    table[:, m.meta.grid.index] = quantise(m.values).T
    raw = merl._unscale(table.reshape(3, *merl.SHAPE))
    raw = np.where(table.reshape(raw.shape) < 0, -1.0, quantise(raw))
    payload = np.asarray(merl.SHAPE, "<i4").tobytes() + raw.astype("<f8").tobytes()
    (HERE / "gold-ggx.binary.gz").write_bytes(gzip.compress(payload, 9))

    spec, p = TRUTHS["red-plastic"]
    t = scattered_measurement(spec, arr(p), n=1500, noise=0.03, seed=3, source="red-plastic")
    th_i, ph_i = geometry.vector_to_spherical(t.wi)
    th_o, ph_o = geometry.vector_to_spherical(t.wo)
    rows = np.column_stack([np.degrees(th_i), np.degrees(ph_i), np.degrees(th_o), np.degrees(ph_o),
                            t.values, t.sigma])
    lines = ["# fitter-table 1", "# quantity: brdf", "# angles: degrees", "# colour_space: linear-srgb",
             "# synthetic: lambert+ggx*dielectric, 3% multiplicative noise, sigma known (data/make_samples.py)",
             "theta_i,phi_i,theta_o,phi_o,R,G,B,sigma_R,sigma_G,sigma_B"]
    lines += [",".join(f"{v:.6g}" for v in row) for row in rows]
    (HERE / "red-plastic.csv").write_text("\n".join(lines) + "\n")

    spec, p = TRUTHS["blue-paint-slice"]
    rows_, cols = 90, 90
    wi, wo, valid, _ = exr.slice_directions("theta_h_theta_d", (rows_, cols), (0, np.pi / 2), (0, np.pi / 2),
                                            np.pi / 2)
    model = parse_model(spec)
    img = np.asarray(model(arr(p), wi, wo))
    rng = np.random.default_rng(5)
    img = img * (1 + 0.02 * rng.standard_normal(img.shape))
    img[~valid] = -1.0
    exr.write_exr_slice(HERE / "blue-paint-slice.exr", img.reshape(rows_, cols, 3), "theta_h_theta_d",
                        (0, np.pi / 2), (0, np.pi / 2), np.pi / 2)

    spec, p = TRUTHS["grey-felt"]
    model = parse_model(spec, 1)
    lines = ["#SAMPLE \"grey felt (synthetic)\"", "#ORIGIN \"fitter data/make_samples.py: "
             "lambert+beckmann*dielectric, 2% noise\"", "#DIM 3 1", "#PARAM_IN ISOTROPIC_TL_TV_PROJ_DPHI",
             "#PARAM_OUT INV_STERADIAN_COSINE_FACTOR"]
    rng = np.random.default_rng(9)
    for tl in np.radians([15, 30, 45, 60]):
        for tv in np.radians(np.arange(0, 86, 5)):
            for dphi in np.radians(np.arange(0, 181, 15)):
                wi = geometry.spherical_to_vector(np.array([tl]), np.array([0.0]))
                wo = geometry.spherical_to_vector(np.array([tv]), np.array([dphi]))
                val = float(np.asarray(model(arr(p), wi, wo))[0, 0]) * np.cos(tv) * (1 + 0.02 * rng.standard_normal())
                lines.append(f"{tl:.17g} {tv * np.cos(dphi):.17g} {tv * np.sin(dphi):.17g} {val:.10g}")
    (HERE / "grey-felt.alta").write_text("\n".join(lines) + "\n")
    for f in sorted(HERE.iterdir()):
        print(f"{f.name:32} {f.stat().st_size:>10,} bytes")


if __name__ == "__main__":
    main()
