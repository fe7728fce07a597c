"""Corner plot of a posterior, drawn as one canvas.

Every panel (a 2D histogram of two parameters' samples below the diagonal, one parameter's
histogram with its 16/50/84% quantiles on it) is an image or a line collection placed on one
matplotlib ``Axes``, in panel units.  A plot with one ``Axes`` per panel (the ``corner`` package,
or ``Figure.subplots``) spends most of its time building and drawing each panel's ticks: 196
panels for a 14-parameter fit took 13-23 s on a 2-core machine, where this takes about 1 s.  Each
panel states its range at the plot's edges instead (the values at a panel's two sides).

Drawn on a ``matplotlib.figure.Figure`` with the Agg canvas, never pyplot, so it works headless and
leaves the user's backend (a notebook's, say) alone."""
from __future__ import annotations

from pathlib import Path

import numpy as np

GAP = 0.08  # of a panel, between neighbours
BINS_2D, BINS_1D = 32, 40


def panel_ranges(samples: np.ndarray, optimum: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each parameter's plotted range: its samples' 0.5-99.5% range with the optimum, 5% padded
    (a parameter with one value gets a small range around it), and not below 0 for a parameter
    whose samples are all non-negative (an extinction coefficient at its bound)."""
    lo, hi = np.percentile(samples, [0.5, 99.5], axis=0)
    lo, hi = np.minimum(lo, optimum), np.maximum(hi, optimum)
    pad = 0.05 * (hi - lo)
    pad = np.where(pad > 0, pad, 1e-6 * np.maximum(np.abs(lo), 1e-300))
    floor = np.where((samples >= 0).all(axis=0) & (optimum >= 0), 0.0, -np.inf)
    return np.maximum(lo - pad, floor), hi + pad


def corner_plot(post, path, max_params: int = 14) -> Path:
    """A corner plot PNG of ``post``'s samples with the optimum marked (red)."""
    from ..runtime.atomic import atomic_path

    fig, _ = corner_figure(post, max_params)
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    return path


def corner_figure(post, max_params: int = 14):
    """``(figure, axes)``: the corner plot of the first ``max_params`` parameters.  In the axes'
    data units, the panel of row ``i`` and column ``j`` (``j <= i``; parameter ``j`` across,
    parameter ``i`` up, or its histogram where ``i == j``) spans ``x`` in ``[j, j + 1]`` and ``y``
    in ``[k - 1 - i, k - i]``, ``k`` the number of parameters shown."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    s = np.asarray(post.samples, float)[:, :max_params]
    names = list(post.names[:max_params])
    best = np.asarray(post.optimum, float)[:max_params]
    k = s.shape[1]
    lo, hi = panel_ranges(s, best)
    size = 1.3 * k + 1.2
    fig = Figure(figsize=(size, size))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.07, 0.06, 0.91, 0.88))
    ax.set_axis_off()

    def x(j, v):  # a value of parameter j, as the x of column j
        return j + GAP / 2 + (1 - GAP) * (np.asarray(v) - lo[j]) / (hi[j] - lo[j])

    def y(i, v):  # a value of parameter i, as the y of row i (row 0 at the top)
        return k - 1 - i + GAP / 2 + (1 - GAP) * (np.asarray(v) - lo[i]) / (hi[i] - lo[i])

    frames, steps, quantiles, marks, points = [], [], [], [], []
    for i in range(k):
        bottom, top = k - 1 - i + GAP / 2, k - i - GAP / 2
        for j in range(i):
            H, _, _ = np.histogram2d(s[:, j], s[:, i], bins=BINS_2D, range=[[lo[j], hi[j]], [lo[i], hi[i]]])
            ax.imshow(H.T, extent=(j + GAP / 2, j + 1 - GAP / 2, bottom, top), origin="lower", cmap="Greys",
                      aspect="auto", interpolation="nearest")
            points.append((float(x(j, best[j])), float(y(i, best[i]))))
            frames.append(Rectangle((j + GAP / 2, bottom), 1 - GAP, 1 - GAP))
        frames.append(Rectangle((i + GAP / 2, bottom), 1 - GAP, 1 - GAP))
        h, edges = np.histogram(s[:, i], bins=BINS_1D, range=(lo[i], hi[i]))
        heights = bottom + (1 - GAP) * 0.9 * np.repeat(h, 2) / max(int(h.max()), 1)
        steps.append(np.column_stack([x(i, np.repeat(edges, 2)[1:-1]), heights]))
        q16, q50, q84 = np.percentile(s[:, i], [16, 50, 84])
        quantiles += [[(float(x(i, q)), bottom), (float(x(i, q)), top)] for q in (q16, q50, q84)]
        marks.append([(float(x(i, best[i])), bottom), (float(x(i, best[i])), top)])
        ax.text(i + 0.5, top + 0.03, f"{names[i]} = {q50:.4g}\n+{q84 - q50:.2g} / -{q50 - q16:.2g}",
                ha="center", va="bottom", fontsize=7)
        ax.text(i + 0.5, -0.06, f"{lo[i]:.3g} ... {hi[i]:.3g}", ha="center", va="top", fontsize=6, color="0.35")
        ax.text(i + 0.5, -0.22, names[i], ha="center", va="top", fontsize=8)
        if i > 0:
            ax.text(-0.04, bottom + 0.5 - GAP / 2, f"{lo[i]:.3g} ... {hi[i]:.3g}", ha="right", va="center",
                    rotation=90, fontsize=6, color="0.35")
            ax.text(-0.2, bottom + 0.5 - GAP / 2, names[i], ha="right", va="center", rotation=90, fontsize=8)
    ax.add_collection(PatchCollection(frames, facecolor="none", edgecolor="0.75", linewidth=0.5))
    ax.add_collection(LineCollection(steps, colors="0.2", linewidths=0.8))
    ax.add_collection(LineCollection(quantiles, colors="0.3", linestyles="dashed", linewidths=0.6))
    ax.add_collection(LineCollection(marks, colors="tab:red", linewidths=0.9))
    if points:
        ax.scatter(*zip(*points, strict=True), s=8, marker="s", color="tab:red", zorder=3)
    ax.set_xlim(-0.35, k)
    ax.set_ylim(-0.45, k + 0.35)
    fig.suptitle("emcee posterior samples; red lines and squares: the least-squares optimum; dashed: the 16%, "
                 "50% and 84% quantiles (titles: median and the distances to them); under each column and beside "
                 "each row: the range shown", fontsize=9, wrap=True)
    return fig, ax
