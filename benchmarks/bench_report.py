"""Where a report's time goes: each part of ``build_report`` for the shipped samples, warm (the
second of two passes in this process), and the polar figure against its baseline, the same ten
panels on matplotlib's polar axes (what the report drew before commit 6c93a10), same data.

    python bench_report.py             # gold, red plastic, grey felt, blue paint (about 2 minutes)
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CASES = [("gold-ggx.binary.gz", "lambert+ggx*fresnel"), ("red-plastic.csv", "lambert+ggx*dielectric"),
         ("grey-felt.alta", "lambert+beckmann*dielectric"), ("blue-paint-slice.exr", "lambert+blinn-phong-normalized")]


def polar_axes_baseline(model_fn, lookup, channels, path, incidences=(15, 30, 45, 60, 75)):
    """The ten in-plane panels on matplotlib's polar axes, as ``figures.polar_plot`` drew them."""
    from matplotlib.ticker import MaxNLocator

    from fitter.report import figures as F

    k = len(incidences)
    fig = F._figure(3.2 * k, 7.0)
    cols = F._colours(channels)
    tv_fit, tv_dat = np.linspace(-89.5, 89.5, 359), np.arange(-88.0, 89.0, 2.0)
    for j, ti in enumerate(incidences):
        fit = F._eval(model_fn, *F.in_plane(ti, tv_fit))
        dat = lookup(*F.in_plane(ti, tv_dat))
        top = float(np.nanmax([np.nanmax(fit), np.nanmax(dat) if np.isfinite(dat).any() else 0.0]))
        pos = np.concatenate([fit[fit > 0], dat[np.isfinite(dat) & (dat > 0)]])
        floor = max(float(pos.min()) if pos.size else top * 1e-4, top * 1e-4)
        for row, scale in enumerate(("linear", "log")):
            ax = fig.add_subplot(2, k, row * k + j + 1, projection="polar")
            ax.set_theta_zero_location("N")
            ax.set_theta_direction(-1)
            ax.set_thetamin(-90)
            ax.set_thetamax(90)
            for c, col in enumerate(cols):
                y, d = (np.log10(np.maximum(fit[:, c], floor)), np.log10(np.maximum(dat[:, c], floor))) \
                    if scale == "log" else (fit[:, c], dat[:, c])
                ax.plot(np.radians(tv_fit), y, color=col, lw=1.2)
                ax.plot(np.radians(tv_dat), d, ".", color=col, ms=3)
            if scale == "log":
                lo, hi, ticks, labels = F.log_axis(floor, top)
                ax.set_rlim(lo, hi)
                ax.set_rticks(ticks)
                ax.set_yticklabels(labels)
            else:
                ax.set_rlim(0, top * 1.08)
                ax.yaxis.set_major_locator(MaxNLocator(3))
            ax.tick_params(labelsize=7)
            ax.set_rlabel_position(-80)
            ax.set_title(f"theta_i = {ti} deg, {scale}", fontsize=9)
    fig.subplots_adjust(left=0.03, right=0.98, top=0.88, bottom=0.08, wspace=0.3, hspace=0.3)
    return F._save(fig, path)


def main() -> None:
    from fitter import fit, load
    from fitter.presets import export
    from fitter.report import _with_data, figures
    from fitter.report.renders import compare

    out = Path(tempfile.mkdtemp(prefix="fitter-bench-report-"))
    print(f"{'case':24s} {'polar':>6s} {'(polar axes)':>12s} {'halfdiff':>8s} {'residuals':>9s} {'spheres':>7s} "
          f"{'renders':>7s}  seconds, warm")
    ratios = []
    for name, model in CASES:
        m = load(ROOT / "data" / name)
        r = fit(m, model, loss="log")
        presets = export(r, ["mitsuba"], out, Path(name).stem)
        fn, mm, lookup = _with_data(r, m)
        for _pass in range(2):  # the first pass pays the imports and first calls; the second is printed
            t = {}
            t0 = time.perf_counter()
            figures.polar_plot(fn, lookup, r.channels, out / "p.png")
            t["polar"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            polar_axes_baseline(fn, lookup, r.channels, out / "b.png")
            t["baseline"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            if mm.meta.grid is not None:
                figures.halfdiff_map(fn, lookup, out / "h.png")
            t["halfdiff"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            figures.residual_views(fn, lookup, mm, r.channels, out / "r.png")
            t["residuals"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            figures.sphere_pngs([figures.lit_sphere(lookup, 256), figures.lit_sphere(fn, 256)], out / "s.png")
            t["spheres"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            compare(r, presets, out / "c.png")
            t["renders"] = time.perf_counter() - t0
        ratios.append(t["baseline"] / t["polar"])
        print(f"{name:24s} {t['polar']:6.2f} {t['baseline']:12.2f} {t['halfdiff']:8.2f} {t['residuals']:9.2f} "
              f"{t['spheres']:7.2f} {t['renders']:7.2f}")
    print(f"polar figure: matplotlib's polar axes / fitter's half-discs = {min(ratios):.1f}-{max(ratios):.1f}x")


if __name__ == "__main__":
    main()
