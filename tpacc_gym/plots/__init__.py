"""Figures in the style of the seed paper: time–space speed maps and P(B)(q_sum) curves.

matplotlib is imported lazily inside the functions, so importing this package stays cheap and
works without a display; figures are created as `matplotlib.figure.Figure` (no pyplot state).
"""

from __future__ import annotations

import os
from pathlib import Path

from tpacc_gym.plots.breakdown_curve import (
    fit_label,
    legend_outside,
    plot_breakdown_curve,
    plot_breakdown_curves,
)
from tpacc_gym.plots.time_space import SPEED_CMAP, plot_speed_map, speed_range
from tpacc_gym.plots.trajectories import plot_fragments, speed_limits

__all__ = ["SPEED_CMAP", "fit_label", "legend_outside", "plot_breakdown_curve",
           "plot_breakdown_curves", "plot_fragments", "plot_speed_map", "save_figure",
           "speed_limits", "speed_range"]


def save_figure(fig, path, *, dpi: int = 150) -> Path:
    """Save `fig` (a matplotlib Figure, or an Axes whose figure is saved) to `path` at `dpi`.

    Parent directories are created; the format follows the suffix (e.g. .png, .pdf). Returns the
    path as a `Path`.
    """
    if hasattr(fig, "figure") and not hasattr(fig, "savefig"):
        fig = fig.figure
    if not hasattr(fig, "savefig"):
        raise TypeError(f"save_figure: fig = {fig!r} ({type(fig).__name__}) must be a matplotlib "
                        f"Figure or Axes")
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"save_figure: path = {path!r} ({type(path).__name__}) must be a str or "
                        f"os.PathLike")
    if isinstance(dpi, bool) or not isinstance(dpi, int) or not 1 <= dpi <= 2400:
        raise ValueError(f"save_figure: dpi = {dpi!r} is outside the allowed range [1, 2400]")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, bbox_inches="tight")
    return out
