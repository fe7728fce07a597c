"""Corner plot of a posterior (the ``corner`` package where installed, else plain matplotlib).

Drawn on a ``matplotlib.figure.Figure`` with the Agg canvas, never pyplot, so it works headless and
leaves the user's backend (a notebook's, say) alone."""
from __future__ import annotations

import contextlib
import logging
from pathlib import Path


@contextlib.contextmanager
def _quiet_logging():
    """Log records up to WARNING dropped while inside (a library's per-panel chatter)."""
    previous = logging.root.manager.disable
    logging.disable(logging.WARNING)
    try:
        yield
    finally:
        logging.disable(previous)


def corner_plot(post, path, max_params: int = 14) -> Path:
    """A corner plot PNG with the optimum marked (red); falls back to plain matplotlib without corner."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..runtime.atomic import atomic_path

    s = post.samples[:, :max_params]
    names = post.names[:max_params]
    truths = post.optimum[:max_params]
    k = s.shape[1]
    fig = Figure(figsize=(max(2.0 * k, 4.0), max(2.0 * k, 4.0)))
    FigureCanvasAgg(fig)
    dashed = ""
    try:
        import corner

        dashed = "; dashed: the 16%, 50% and 84% quantiles (titles: median and the distances to them)"

        # corner logs "Too few points to create valid contours" through the root logger for each
        # panel of a narrow or bound-cut pair (25 lines for one short chain): the panels still
        # show the samples, so those lines are kept off the terminal
        with _quiet_logging():
            corner.corner(s, labels=names, truths=truths, truth_color="tab:red", quantiles=[0.16, 0.5, 0.84],
                          show_titles=True, title_fmt=".4g", label_kwargs={"fontsize": 8}, fig=fig)
    except ImportError:
        axes = fig.subplots(k, k, squeeze=False)
        for i in range(k):
            for j in range(k):
                ax = axes[i, j]
                if j > i:
                    ax.axis("off")
                elif i == j:
                    ax.hist(s[:, i], bins=40, color="0.4")
                    ax.axvline(truths[i], color="tab:red")
                else:
                    ax.plot(s[:, j], s[:, i], ",", color="0.2", alpha=0.3)
                    ax.plot(truths[j], truths[i], "s", color="tab:red")
                if i == k - 1:
                    ax.set_xlabel(names[j], fontsize=8)
                if j == 0 and i > 0:
                    ax.set_ylabel(names[i], fontsize=8)
    fig.suptitle("emcee posterior samples; red lines and squares: the least-squares optimum" + dashed, fontsize=9)
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    return path
