"""RGL `.bsdf` files: fitter's reader against Mitsuba 3's `measured` plugin, the baseline that
renders these files, on the same file and the same direction pairs.

For an isotropic file (a fit of the project's gold table) and an anisotropic one (a brushed GGX
lobe, alpha_u 0.1, alpha_v 0.35), it prints:
* the time to write the file from the model and to read it (tables built);
* the time to evaluate N random pairs: fitter (NumPy, all channels at once, the spectra at every
  stored wavelength) against Mitsuba 3 (`scalar_spectral`, one call a pair from Python, four
  wavelengths a pair: the vectorised `llvm_ad_*` variants stop with "LLVM ERROR: Cannot select
  fminimum" on the 2-core CI machine's LLVM), as pairs per second and their ratio;
* the largest relative difference between the two at Mitsuba's wavelengths.

    python benchmarks/bench_rgl.py [--pairs 20000]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_rgl import _brushed, _conductor  # noqa: E402  (the two independent NumPy models)

from fitter.io import rgl  # noqa: E402


def _pairs(rng, n):
    out = []
    for _ in range(2):
        v = rng.normal(size=(n, 3))
        v[:, 2] = np.abs(v[:, 2]) + 1e-3
        out.append(v / np.linalg.norm(v, axis=1, keepdims=True))
    return out


def _mitsuba(path, wi, wo, lams):
    import mitsuba as mi

    mi.set_variant("scalar_spectral")
    bsdf = mi.load_dict({"type": "measured", "filename": str(path)})
    ctx, out = mi.BSDFContext(), np.empty((len(wi), 4))
    t = time.perf_counter()
    for k in range(len(wi)):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*wi[k])
        si.wavelengths = mi.UnpolarizedSpectrum(*lams[k])
        out[k] = np.asarray(bsdf.eval(ctx, si, mi.Vector3f(*wo[k])))
    return time.perf_counter() - t, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=20_000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    wi, wo = _pairs(rng, args.pairs)
    lams = rng.uniform(380.0, 780.0, (args.pairs, 4))
    print(f"{'file':<24} {'write s':>8} {'read s':>7} {'fitter pairs/s':>15} {'mitsuba pairs/s':>16} "
          f"{'ratio':>6} {'max rel diff':>13}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, f, iso in (("isotropic conductor", _conductor, True), ("anisotropic brushed", _brushed, False)):
            path = Path(tmp) / f"{name.split()[0]}.bsdf"
            t = time.perf_counter()
            rgl.write_function(path, f, isotropic=iso)
            t_write = time.perf_counter() - t
            t = time.perf_counter()
            mat = rgl.load_material(path, "spectra")
            t_read = time.perf_counter() - t
            t = time.perf_counter()
            ours = mat.eval_cos(wi, wo)
            t_ours = time.perf_counter() - t
            t_mi, theirs = _mitsuba(path, wi, wo, lams)
            wl = np.asarray(mat.wavelengths_nm)
            pick = rng.choice(args.pairs, 2000, replace=False)
            ours_l = np.array([np.interp(lams[k], wl, ours[k]) for k in pick])
            scale = np.maximum(np.abs(theirs[pick]).max(axis=1, keepdims=True), 1e-6)
            diff = float(np.max(np.abs(ours_l - theirs[pick]) / scale))
            print(f"{name:<24} {t_write:>8.2f} {t_read:>7.2f} {args.pairs / t_ours:>15,.0f} "
                  f"{args.pairs / t_mi:>16,.0f} {t_mi / t_ours:>6.2f} {diff:>13.1e}")


if __name__ == "__main__":
    main()
