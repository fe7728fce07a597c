"""The report's pictures: polar plots, theta_h x theta_d maps and lit spheres.

All drawing uses ``matplotlib.figure.Figure`` with the Agg canvas directly (never pyplot), so it
works headless and leaves the user's backend alone.  Every file is written atomically.

Geometry of the pictures (stated here once; the EXR headers repeat it):

* **polar plots**: the light in the x-z plane at ``theta_i`` (``wi = (-sin theta_i, 0, cos theta_i)``),
  the view swept over the same plane, ``wo = (sin theta_v, 0, cos theta_v)``; positive ``theta_v``
  is the specular side (the mirror direction is ``theta_v = theta_i``).
* **lit spheres**: an orthographic camera on +z looking down -z at a unit sphere filling the
  image; pixel ``(row, col)`` of an ``S x S`` image has ``x = 2 (col + 0.5)/S - 1``,
  ``y = 1 - 2 (row + 0.5)/S``, normal ``n = (x, y, sqrt(1 - x^2 - y^2))``, view ``v = (0, 0, 1)``;
  directional lights of irradiance ``E`` (default ``pi``, so a white Lambertian surface facing the
  light has radiance 1); radiance ``L = sum E rho(wi, wo) max(n.l, 0)`` with ``wi, wo`` the light and
  view in the frame of ``n`` (isotropic models: the tangent does not matter).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..runtime.atomic import atomic_path

INCIDENCES_DEG = (15, 30, 45, 60, 75)
CHANNEL_COLOURS = {"R": "tab:red", "G": "tab:green", "B": "tab:blue", "Y": "black"}
LIGHTS = {
    "key": (((-1.0, 1.0, 1.5), np.pi),),
    "studio": (((-1.0, 1.0, 1.5), 0.7 * np.pi), ((1.2, 0.2, 0.8), 0.25 * np.pi), ((0.3, -1.0, 0.4), 0.15 * np.pi)),
}


def _figure(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path) -> Any:
    """The figure written to ``path`` as PNG (atomically), or the figure itself when ``path`` is None."""
    if path is None:
        return fig
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    return path


def _colours(channels):
    return [CHANNEL_COLOURS.get(c, f"C{i}") for i, c in enumerate(channels)]


def _eval(model_fn, wi, wo):
    return np.asarray(model_fn(np.asarray(wi, float), np.asarray(wo, float)))


# -- polar plots ------------------------------------------------------------------------------
def in_plane(theta_i_deg, theta_v_deg):
    ti, tv = np.radians(theta_i_deg), np.radians(np.asarray(theta_v_deg, float))
    wi = np.tile([-np.sin(ti), 0.0, np.cos(ti)], (tv.size, 1))
    wo = np.stack([np.sin(tv), np.zeros_like(tv), np.cos(tv)], -1)
    return wi, wo


PANEL_W, PANEL_H = 2.5, 1.75  # one half-disc's cell, in disc radii: the disc, its labels and its title


@dataclass(frozen=True)
class Panels:
    ax: Any  # one plain matplotlib axes
    rows: int


def disc_panels(fig, rows: int, cols: int, rect) -> Panels:
    """One plain axes (at ``rect``, figure fractions) holding a ``rows x cols`` grid of
    :class:`HalfDisc` panels: one axes for all, since building an axes is costly and matplotlib's
    polar axes are slower still to build and draw."""
    ax: Any = fig.add_axes(rect)
    ax.set_axis_off()
    ax.set_xlim(0.0, cols * PANEL_W)
    ax.set_ylim(0.0, rows * PANEL_H)
    ax.set_aspect("equal")
    return Panels(ax, rows)


class HalfDisc:
    """A half-disc over the plane of incidence, panel ``(row, col)`` of :func:`disc_panels`: 0 at
    the normal (up), the specular side (positive theta_v) to the right, -90..90 degrees; the
    radius runs from ``lo`` (centre) to ``hi`` (rim).  It draws what matplotlib's polar axes drew
    here (rim, spokes every 30 degrees, rings at the radial ticks, their labels along the left
    baseline)."""

    def __init__(self, panels: Panels, row: int, col: int, lo: float, hi: float, ticks=(), labels=()):
        from matplotlib.collections import LineCollection

        ax = self.ax = panels.ax
        self.lo, self.hi = float(lo), float(hi)
        self.cx, self.cy = (col + 0.5) * PANEL_W, (panels.rows - 1 - row) * PANEL_H + 0.2
        arc = np.radians(np.linspace(-90.0, 90.0, 181))
        rim = np.column_stack([np.sin(arc), np.cos(arc)])
        lines: list = [rim * r for r in map(self._radius, ticks) if 0.0 < r < 1.0]
        for deg in range(-90, 91, 30):
            a = np.radians(deg)
            lines.append(np.array([[0.0, 0.0], [np.sin(a), np.cos(a)]]))
            self._text(1.1 * np.sin(a) if abs(deg) < 90 else 1.03 * np.sign(deg), 1.1 * np.cos(a),
                       f"{deg}\N{DEGREE SIGN}", fontsize=7,
                       ha="center" if abs(deg) < 90 else ("left" if deg > 0 else "right"), va="center")
        at = np.array([self.cx, self.cy])
        ax.add_collection(LineCollection([xy + at for xy in lines], colors="0.72", linewidths=0.7, zorder=0))
        ax.add_collection(LineCollection([rim + at, np.array([[-1.0, 0.0], [1.0, 0.0]]) + at], colors="k",
                                         linewidths=(1.0, 0.8), zorder=1))
        for t, lab in zip(ticks, labels, strict=True):
            r = self._radius(t)
            if 0.0 <= r <= 1.0:
                self._text(-r, -0.05, lab, fontsize=7, ha="center", va="top")

    def _text(self, x, y, text, **kwargs):
        self.ax.text(self.cx + x, self.cy + y, text, **kwargs)

    def _radius(self, r):
        return np.clip((np.asarray(r, float) - self.lo) / (self.hi - self.lo), 0.0, 1.0)

    def plot(self, theta_deg, r, *args, **kwargs):
        """``ax.plot`` at angles ``theta_deg`` (degrees from the normal) and radii ``r``; radii outside
        ``lo..hi`` are drawn at the centre or the rim."""
        a, rr = np.radians(np.asarray(theta_deg, float)), self._radius(r)
        return self.ax.plot(self.cx + rr * np.sin(a), self.cy + rr * np.cos(a), *args, **kwargs)

    def light(self, theta_i_deg: float) -> None:
        """The light's direction: a marker on the rim at ``-theta_i``."""
        a = np.radians(-theta_i_deg)
        self.ax.plot([self.cx + np.sin(a)], [self.cy + np.cos(a)], marker="v", color="orange", ms=8, clip_on=False,
                     zorder=3)

    def title(self, text: str) -> None:
        self._text(0.0, 1.3, text, fontsize=9, ha="center", va="bottom")


def linear_axis(top: float):
    """``(lo, hi, ticks, labels)`` of a linear radial axis from 0 to just above ``top``."""
    from matplotlib.ticker import MaxNLocator

    hi = top * 1.08 if top > 0 else 1.0
    ticks = [t for t in MaxNLocator(3).tick_values(0.0, hi) if 0.0 <= t <= hi]
    return 0.0, hi, ticks, [f"{t:g}" for t in ticks]


def polar_plot(model_fn, lookup, channels, path, incidences=INCIDENCES_DEG, title="") -> Any:
    """In-plane slices: data as points, fit as lines, per channel; top row linear, bottom log."""
    k = len(incidences)
    fig = _figure(3.2 * k, 5.6)
    panels = disc_panels(fig, 2, k, (0.02, 0.08, 0.96, 0.8))
    cols = _colours(channels)
    tv_fit = np.linspace(-89.5, 89.5, 359)
    tv_dat = np.arange(-88.0, 89.0, 2.0)
    for j, ti in enumerate(incidences):
        fit = _eval(model_fn, *in_plane(ti, tv_fit))
        dat = lookup(*in_plane(ti, tv_dat)) if lookup is not None else np.full((tv_dat.size, len(channels)), np.nan)
        top = float(np.nanmax([np.nanmax(fit), np.nanmax(dat) if np.isfinite(dat).any() else 0.0]))
        pos = np.concatenate([fit[fit > 0], dat[np.isfinite(dat) & (dat > 0)]])
        floor = max(float(pos.min()) if pos.size else top * 1e-4, top * 1e-4)
        for row, scale in enumerate(("linear", "log")):
            disc = HalfDisc(panels, row, j, *(log_axis(floor, top) if scale == "log" else linear_axis(top)))
            for c, col in enumerate(cols):
                if scale == "log":
                    disc.plot(tv_fit, np.log10(np.maximum(fit[:, c], floor)), color=col, lw=1.2)
                    ok = np.isfinite(dat[:, c]) & (dat[:, c] > 0)
                    disc.plot(tv_dat[ok], np.log10(np.maximum(dat[ok, c], floor)), ".", color=col, ms=3)
                else:
                    first = j == 0  # one legend entry per line style
                    disc.plot(tv_fit, fit[:, c], color=col, lw=1.2, label=f"fit {channels[c]}" if first else None)
                    ok = np.isfinite(dat[:, c])
                    disc.plot(tv_dat[ok], dat[ok, c], ".", color=col, ms=3, label=f"data {channels[c]}" if first else None)
            disc.light(ti)
            disc.title(f"theta_i = {ti} deg, {scale}")
    handles, labels = panels.ax.get_legend_handles_labels()  # the first panel's lines carry the labels
    fig.legend(handles, labels, loc="lower center", ncol=2 * len(channels), fontsize=8, frameon=False)
    fig.suptitle((title + ": " if title else "") + "rho (1/sr) in the plane of incidence; points data, lines fit; "
                 "orange marker = light; positive angles = specular side", fontsize=10)
    return _save(fig, path)


def log_axis(floor: float, top: float):
    """``(lo, hi, ticks, labels)`` of a log10 radial axis from ``floor`` to ``top``: at least one
    decade wide (a nearly flat BRDF otherwise filled the panel with a blob and small differences
    between channels looked like factors of two), with at least two labelled ticks (decades when
    the range holds two, else values between)."""
    hi = float(np.log10(top * 1.5))
    lo = min(float(np.log10(floor)), hi - 1.0)
    ticks = np.arange(np.ceil(lo), np.floor(hi) + 1)
    if len(ticks) >= 2:
        ticks = ticks[::max(1, int(np.ceil(len(ticks) / 3)))]
        return lo, hi, ticks, [f"1e{int(t)}" for t in ticks]
    ticks = np.linspace(lo, hi, 4)[1:-1]
    return lo, hi, ticks, [f"{10 ** t:.2g}" for t in ticks]


# -- theta_h x theta_d maps ---------------------------------------------------------------------
def halfdiff_grid(n_h=90, n_d=90):
    """MERL's bin centres on theta_h (sqrt-spaced) and theta_d, at phi_d = 90 degrees."""
    from ..geometry import rusinkiewicz_to_directions

    th = ((np.arange(n_h) + 0.5) / n_h) ** 2 * (np.pi / 2)
    td = (np.arange(n_d) + 0.5) / n_d * (np.pi / 2)
    TH, TD = np.meshgrid(th, td)  # rows theta_d, cols theta_h
    wi, wo = rusinkiewicz_to_directions(TH.ravel(), TD.ravel(), np.pi / 2)
    return th, td, wi, wo


def halfdiff_map(model_fn, lookup, path, title="") -> Any:
    """log10 of the channel mean: data | fit (shared colour bar) | log10(fit/data), at phi_d = 90."""
    th, td, wi, wo = halfdiff_grid()
    shape = (td.size, th.size)
    fit = _eval(model_fn, wi, wo).mean(axis=1).reshape(shape)
    dat = lookup(wi, wo).mean(axis=1).reshape(shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        ld = np.where(dat > 0, np.log10(dat), np.nan)
        lf = np.where(fit > 0, np.log10(fit), np.nan)
        ratio = lf - ld
    both = np.concatenate([ld[np.isfinite(ld)], lf[np.isfinite(lf)]])
    vmin, vmax = (np.percentile(both, 1), np.percentile(both, 99.9)) if both.size else (-3, 1)
    lim = float(np.nanpercentile(np.abs(ratio), 99)) if np.isfinite(ratio).any() else 1.0
    lim = max(lim, 1e-3)
    import matplotlib

    seq = matplotlib.colormaps["magma"].with_extremes(bad="0.75")
    div = matplotlib.colormaps["RdBu_r"].with_extremes(bad="0.75")
    fig = _figure(14, 4.6)
    ext = (0.0, float(th.size), 0.0, float(td.size))
    axes = [fig.add_axes((x, 0.14, 0.24, 0.72)) for x in (0.04, 0.33, 0.68)]
    im = None
    for ax, img, name in ((axes[0], ld, "data"), (axes[1], lf, "fit")):
        im = ax.imshow(np.ma.masked_invalid(img), origin="lower", cmap=seq, vmin=vmin, vmax=vmax, extent=ext,
                       aspect="auto", interpolation="nearest")
        ax.set_title(f"log10 rho, {name}", fontsize=10, y=1.0)  # y given: no tick-label measuring
    fig.colorbar(im, cax=fig.add_axes((0.58, 0.14, 0.01, 0.72)), label="log10 rho (1/sr), channel mean")
    im2 = axes[2].imshow(np.ma.masked_invalid(ratio), origin="lower", cmap=div, vmin=-lim, vmax=lim, extent=ext,
                         aspect="auto", interpolation="nearest")
    axes[2].set_title("log10(fit / data)", fontsize=10, y=1.0)
    fig.colorbar(im2, cax=fig.add_axes((0.93, 0.14, 0.01, 0.72)), label="log10 ratio")
    deg = np.array([0, 2, 10, 20, 40, 60, 90])
    for ax in axes:
        ax.set_xticks(np.sqrt(np.radians(deg) / (np.pi / 2)) * th.size)
        ax.set_xticklabels([str(d) for d in deg], fontsize=8)
        ax.set_yticks(np.linspace(0, td.size, 7))
        ax.set_yticklabels([f"{d:.0f}" for d in np.linspace(0, 90, 7)], fontsize=8)
        ax.set_xlabel("theta_h (deg, sqrt scale)", fontsize=9)
    axes[0].set_ylabel("theta_d (deg)", fontsize=9)
    fig.suptitle((title + ": " if title else "") + "theta_h x theta_d at phi_d = 90 deg; grey = no data",
                 fontsize=10)
    return _save(fig, path)


# -- lit spheres ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class SphereImage:
    radiance: np.ndarray  # (S, S, C) linear, 0 outside the sphere
    inside: np.ndarray  # (S, S) bool
    missing: int  # pixels inside the sphere with no data (data spheres)


def sphere_geometry(size: int):
    """``(normals (S, S, 3), inside (S, S))`` of the orthographic sphere (see the module doc)."""
    c = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    X, Y = np.meshgrid(c, -c)
    r2 = X ** 2 + Y ** 2
    inside = r2 < 1.0
    n = np.stack([X, Y, np.sqrt(np.clip(1.0 - r2, 0.0, None))], -1)
    return n, inside


def local_frame(n):
    """Tangent and bitangent for unit normals ``n`` (Duff et al. 2017, branchless)."""
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    sign = np.where(z >= 0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    t = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], -1)
    bt = np.stack([b, sign + y * y * a, -y], -1)
    return t, bt


def lit_sphere(fn, size: int, lights="key") -> SphereImage:
    """Radiance of ``fn(wi, wo) -> (N, C)`` on the sphere under ``lights`` (a LIGHTS name or a list
    of ``(direction, irradiance)``)."""
    n, inside = sphere_geometry(size)
    t, bt = local_frame(n)
    nv = n[inside]
    tv, bv = t[inside], bt[inside]
    view = np.array([0.0, 0.0, 1.0])
    to_local = lambda d: np.stack([tv @ d, bv @ d, nv @ d], -1)  # noqa: E731
    wo = to_local(view)
    total = None
    missing = np.zeros(len(nv), bool)
    for d, e in (LIGHTS[lights] if isinstance(lights, str) else lights):
        d = np.asarray(d, float) / np.linalg.norm(d)
        wi = to_local(d)
        lit = wi[:, 2] > 0
        val = np.zeros((len(nv), 1))
        if lit.any():
            rho = np.asarray(fn(wi[lit], wo[lit]), float)
            val = np.zeros((len(nv), rho.shape[1]))
            bad = ~np.isfinite(rho).all(axis=1)
            missing[np.flatnonzero(lit)[bad]] = True
            val[lit] = np.nan_to_num(rho) * e * wi[lit, 2:3]
        total = val if total is None else total + val
    assert total is not None  # at least one light
    img = np.zeros((size, size, total.shape[1]))
    img[inside] = total
    return SphereImage(img, inside, int(missing.sum()))


def srgb_encode(x):
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def tone_map(images, exposure=None):
    """One exposure for all images (the last image's 90th-percentile brightest channel -> 0.5), then
    extended Reinhard ``x (1 + x / w^2) / (1 + x)`` with white ``w`` at that image's maximum, so the
    highlight and the body both stay readable; then sRGB encoding."""
    ref = images[-1]
    vals = ref.radiance[ref.inside].max(axis=1) if ref.inside.any() else np.ones(1)
    exposure = exposure or 0.5 / max(float(np.percentile(vals, 90)), 1e-12)
    white = max(float(vals.max()) * exposure, 1.0)
    out = []
    for im in images:
        rgb = im.radiance if im.radiance.shape[-1] == 3 else np.repeat(im.radiance[..., :1], 3, -1)
        x = np.clip(rgb * exposure, 0.0, None)
        enc = srgb_encode(x * (1.0 + x / white ** 2) / (1.0 + x))
        enc[~im.inside] = 0.12  # a dark grey background
        out.append(enc)
    return out, exposure


def write_png(path, rgb) -> Path:
    from PIL import Image

    arr = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        Image.fromarray(arr, "RGB").save(tmp, format="PNG")
    return path


def sphere_pngs(images, path, gap: int = 8) -> tuple[Path, float]:
    """Data and fit side by side (left to right, as given), one shared exposure."""
    enc, exposure = tone_map(images)
    h = enc[0].shape[0]
    parts = []
    for i, e in enumerate(enc):
        if i:
            parts.append(np.full((h, gap, 3), 1.0))
        parts.append(e)
    return write_png(path, np.concatenate(parts, axis=1)), exposure


def write_sphere_exr(path, image: SphereImage, lights, what: str) -> Path:
    """Linear radiance (float32) with the camera, lights and units in the header."""
    import OpenEXR

    rad = image.radiance.astype(np.float32)
    names = ("R", "G", "B") if rad.shape[-1] == 3 else ("Y",)
    spec = LIGHTS[lights] if isinstance(lights, str) else lights
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              "fitter:content": f"lit sphere, {what}: linear radiance L = sum E rho(wi, wo) max(n.l, 0)",
              "fitter:camera": "orthographic on +z looking down -z; x = 2(col+0.5)/S - 1, y = 1 - 2(row+0.5)/S, "
                               "n = (x, y, sqrt(1 - x^2 - y^2)), view (0, 0, 1)",
              "fitter:lights": "; ".join(f"dir ({', '.join(f'{v:.6g}' for v in np.asarray(d) / np.linalg.norm(d))}) "
                                         f"E {e:.9g}" for d, e in spec),
              "fitter:units": "irradiance E = pi: a white Lambertian facing the light has radiance 1 (seed units)"}
    chans = {n: np.ascontiguousarray(rad[..., i]) for i, n in enumerate(names)}
    path = Path(path)
    with atomic_path(path, suffix=".exr") as tmp:
        OpenEXR.File(header, chans).write(str(tmp))
    return path


# -- residual views ------------------------------------------------------------------------------
RESIDUAL_SAMPLES = 200_000  # at most this many measured pairs feed the residual profiles (a fixed subsample)
RESIDUAL_DOTS = 5_000  # of which this many are drawn as dots behind the binned medians
ALBEDO_COVERAGE = 0.98  # data albedo only at incidences where the data cover this share of the cos-weighted hemisphere


def binned_quantiles(x, y, edges, min_count: int = 3):
    """``(centres, q16, q50, q84)`` of ``y`` in the bins ``edges`` of ``x``; bins holding fewer
    than ``min_count`` finite values give NaN."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    idx = np.digitize(x[ok], edges) - 1
    yy = y[ok]
    out = np.full((3, len(edges) - 1), np.nan)
    for b in range(len(edges) - 1):
        v = yy[idx == b]
        if v.size >= min_count:
            out[:, b] = np.percentile(v, (16, 50, 84))
    return 0.5 * (edges[1:] + edges[:-1]), out[0], out[1], out[2]


def albedo_curves(model_fn, lookup, angles_deg, n_theta: int = 48, n_phi: int = 64):
    """``(fit (A, C), data (A, C), covered (A,))`` directional albedo ``integral rho cos theta_o
    d omega_o`` at each incidence, by the half-vector rule of :mod:`fitter.models.albedo`.  The
    data's albedo sums the measured values at the same nodes; it is NaN where the measured nodes
    carry less than :data:`ALBEDO_COVERAGE` of the cos-weighted hemisphere (an unmeasured node is
    not filled with anything)."""
    from ..models.albedo import _albedo_rule

    fit, data, covered = [], [], []
    for t in angles_deg:
        wi, wo, w = _albedo_rule(float(np.radians(t)), n_theta, n_phi)
        cw = w * wo[:, 2]
        fit.append(cw @ _eval(model_fn, wi, wo))
        if lookup is None:
            data.append(np.full(fit[-1].shape, np.nan))
            covered.append(0.0)
            continue
        d = lookup(wi, wo)
        seen = np.isfinite(d).all(axis=1)
        share = float(cw[seen].sum() / cw.sum())
        covered.append(share)
        data.append(cw[seen] @ d[seen] if share >= ALBEDO_COVERAGE else np.full(d.shape[1], np.nan))
    return np.asarray(fit), np.asarray(data), np.asarray(covered)


def residual_views(model_fn, lookup, measurement, channels, path, title="") -> Any:
    """Where the fit misses: log10(fit / data) of every measured pair against theta_h and against
    theta_d (dots: up to :data:`RESIDUAL_DOTS` pairs; line: median per 2-degree bin, band 16-84%),
    and the directional albedo of data and fit against incidence."""
    from ..geometry import directions_to_rusinkiewicz

    m = measurement.valid()
    if m.n_samples > RESIDUAL_SAMPLES:
        m = m.subsample(RESIDUAL_SAMPLES, seed=0)
    fit = _eval(model_fn, m.wi, m.wo)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where((fit > 0) & (m.values > 0), np.log10(fit / m.values), np.nan)
    th, _, td, _ = directions_to_rusinkiewicz(m.wi, m.wo)
    cols = _colours(channels)
    fig = _figure(14, 4.4)
    axes = [fig.add_axes((x, 0.14, 0.255, 0.68)) for x in (0.065, 0.39, 0.715)]
    edges = np.arange(0.0, 92.0, 2.0)
    dots = np.random.default_rng(1).permutation(m.n_samples)[:RESIDUAL_DOTS]
    for ax, angle, name in ((axes[0], th, "theta_h"), (axes[1], td, "theta_d")):
        deg = np.degrees(angle)
        for c, col in enumerate(cols):
            ax.plot(deg[dots], ratio[dots, c], ".", color=col, ms=2.5, alpha=0.35, rasterized=True)
            x, lo, mid, hi = binned_quantiles(deg, ratio[:, c], edges)
            ax.fill_between(x, lo, hi, color=col, alpha=0.15, lw=0)
            ax.plot(x, mid, "o-", color=col, lw=1.3, ms=2.5, label=channels[c])  # markers: a lone bin shows
        ax.axhline(0.0, color="0.3", lw=0.8, ls="--")
        ax.set_xlim(0, 90)
        ax.set_xlabel(f"{name} (deg)", fontsize=9)
        ax.set_title(f"log10(fit / data) against {name}", fontsize=10, y=1.0)
        ax.tick_params(labelsize=8)
    axes[0].set_ylabel("pairs (dots); median per 2-deg bin, 16-84%", fontsize=9)
    axes[0].legend(fontsize=8, frameon=False)
    angles = np.arange(0.0, 87.5, 2.5)
    a_fit, a_dat, covered = albedo_curves(model_fn, lookup, angles)
    for c, col in enumerate(cols):
        axes[2].plot(angles, a_fit[:, c], color=col, lw=1.3, label=f"fit {channels[c]}")
        axes[2].plot(angles, a_dat[:, c], "o", color=col, ms=3, label=f"data {channels[c]}")
    shown = np.isfinite(a_dat).all(axis=1)
    axes[2].set_title("directional albedo against incidence\n" + (
        "data: points, fit: lines" if shown.all() else
        f"fit only: the data cover < {ALBEDO_COVERAGE:.0%} of the hemisphere" if not shown.any() else
        f"data points where they cover >= {ALBEDO_COVERAGE:.0%} of the hemisphere"), fontsize=10, y=1.0)
    axes[2].set_xlabel("theta_i (deg)", fontsize=9)
    axes[2].set_xlim(0, 90)
    axes[2].tick_params(labelsize=8)
    fig.suptitle((title + ": " if title else "") + f"residuals of {m.n_samples:,} measured pairs"
                 f"{' (a fixed subsample)' if measurement.n_valid > m.n_samples else ''}; lines at 0 = a perfect fit",
                 fontsize=10)
    return _save(fig, path)


def sweep_overlay(models, lookup, path, incidences=(30, 60), title="") -> Any:
    """A sweep's models in one log polar plot per incidence: ``models`` is ``[(label, fn)]`` best
    first; the channel mean of each model as a line, the data's as points."""
    k = len(incidences)
    fig = _figure(4.6 * k, 5.0)
    panels = disc_panels(fig, 1, k, (0.03, 0.18, 0.94, 0.68))
    tv_fit = np.linspace(-89.5, 89.5, 359)
    tv_dat = np.arange(-88.0, 89.0, 2.0)
    for j, ti in enumerate(incidences):
        curves = [_eval(fn, *in_plane(ti, tv_fit)).mean(axis=1) for _, fn in models]
        dat = lookup(*in_plane(ti, tv_dat)).mean(axis=1) if lookup is not None else np.full(tv_dat.size, np.nan)
        pos = np.concatenate([*(c[c > 0] for c in curves), dat[np.isfinite(dat) & (dat > 0)]])
        top = float(pos.max()) if pos.size else 1.0
        floor = max(float(pos.min()) if pos.size else top * 1e-4, top * 1e-4)
        disc = HalfDisc(panels, 0, j, *log_axis(floor, top))
        for i, ((label, _), c) in enumerate(zip(models, curves, strict=True)):
            disc.plot(tv_fit, np.log10(np.maximum(c, floor)), color=f"C{i}", lw=1.4, label=label if j == 0 else None)
        ok = np.isfinite(dat) & (dat > 0)
        disc.plot(tv_dat[ok], np.log10(dat[ok]), ".", color="k", ms=4, label="data" if j == 0 else None)
        disc.light(ti)
        disc.title(f"theta_i = {ti} deg, log")
    handles, labels = panels.ax.get_legend_handles_labels()  # the first panel's lines carry the labels
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 3), fontsize=8, frameon=False)
    fig.suptitle((title + ": " if title else "") + "every model of the sweep, channel mean of rho (1/sr) in the "
                 "plane of incidence; best first; orange marker = light", fontsize=10)
    return _save(fig, path)
