"""Time–space speed map: time (min) on the x-axis, location (km) on the y-axis, like the paper."""

from __future__ import annotations

import math

import numpy as np

SPEED_CMAP = "inferno"           # why: plot_speed_map's docstring
EMPTY_CELL_COLOR = "0.8"         # grey: cells without vehicles (NaN), unlike pale-yellow free flow
_STEPS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)


def speed_range(*speed_maps) -> tuple[float, float]:
    """(vmin, vmax), m/s: the colour range of `plot_speed_map` by default, the finite speeds of
    all `speed_maps` (arrays of any shape; NaN ignored) widened to a round step of about a tenth
    of their span, so that a map of 29.56-30 m/s shows its structure (29.55-30) and one of
    6.8-30 m/s its jams (5-30). Pass several maps for one scale shared by panels. Without any
    finite speed: (0, 30)."""
    values = np.concatenate([np.asarray(m, dtype=float).ravel() for m in speed_maps] or [[]])
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return 0.0, 30.0
    lo, hi = float(finite.min()), float(finite.max())
    if hi - lo < _STEPS[0]:
        return round(lo - 0.5, 10), round(hi + 0.5, 10)
    step = next((s for s in _STEPS if s >= (hi - lo) / 10.0), _STEPS[-1])
    return (round(math.floor(lo / step + 1e-9) * step, 10),
            round(math.ceil(hi / step - 1e-9) * step, 10))


def _bin_edges(name: str, starts: np.ndarray, width: float | None) -> np.ndarray:
    """Edges (N+1,) of N uniform bins whose starts are `starts` (N,); width inferred if None."""
    if starts.ndim != 1 or starts.size == 0 or not np.isfinite(starts).all():
        raise ValueError(f"plot_speed_map: {name} must be a non-empty 1-D array of finite bin "
                         f"starts; got shape {starts.shape}")
    if width is None:
        if starts.size < 2:
            raise ValueError(f"plot_speed_map: {name} has 1 bin, so its width cannot be inferred; "
                             f"pass the bin width explicitly")
        steps = np.diff(starts)
        width = float(steps[0])
        if width <= 0 or not np.allclose(steps, width, rtol=1e-6, atol=1e-9):
            raise ValueError(f"plot_speed_map: {name} must be increasing with uniform spacing; "
                             f"got spacings in [{steps.min():g}, {steps.max():g}]")
    elif not np.isfinite(width) or width <= 0:
        raise ValueError(f"plot_speed_map: bin width for {name} = {width!r} is outside the "
                         f"allowed range (0, inf)")
    return np.append(starts, starts[-1] + width)


def plot_speed_map(speed_map_mps, map_times_s, map_positions_m, *, ax=None, title=None,
                   x_on_m=None, merge_end_m=None, vmin: float | None = None,
                   vmax: float | None = None, cmap=SPEED_CMAP, time_bin_s: float | None = None,
                   space_bin_m: float | None = None):
    """Draw a speed map with pcolormesh and return the matplotlib Axes.

    speed_map_mps: (T, X) mean speeds in m/s, NaN for empty cells (drawn grey).
    map_times_s: (T,) starts of uniform time bins, s; shown in min on the x-axis.
    map_positions_m: (X,) starts of uniform space bins, m; shown in km on the y-axis.
    ax: Axes to draw into; None creates a new `matplotlib.figure.Figure` (no pyplot).
    title: Axes title. x_on_m, merge_end_m: m, start / end of the merging region, drawn as dashed
        horizontal lines (white, outlined in black: visible on every speed) when given.
    vmin, vmax: m/s, colour range (vmin < vmax); None: from the map's own speeds
        (`speed_range`), so a string-stable TPACC map of 29.6-30 m/s is not one flat colour; pass
        both (e.g. `speed_range(map_a, map_b)`) to compare panels on one scale.
    cmap: colormap name or Colormap, low speeds first. The default "inferno" (`SPEED_CMAP`) is
        perceptually uniform with monotone lightness (it survives greyscale printing and
        colour-blind readers, unlike "jet" or red-green maps) and reads like the paper's speed
        scale: black / red = slow, congested; light yellow = free flow.
    time_bin_s, space_bin_m: bin widths (s, m); inferred from the spacing when None (needed when
        there is only one bin).
    A colorbar labelled in m/s is added.
    """
    speed = np.asarray(speed_map_mps, dtype=float)
    times = np.asarray(map_times_s, dtype=float)
    positions = np.asarray(map_positions_m, dtype=float)
    if speed.ndim != 2:
        raise ValueError(f"plot_speed_map: speed_map_mps must have shape (T, X); got shape "
                         f"{speed.shape}")
    t_edges = _bin_edges("map_times_s", times, time_bin_s)
    x_edges = _bin_edges("map_positions_m", positions, space_bin_m)
    if speed.shape != (times.size, positions.size):
        raise ValueError(f"plot_speed_map: speed_map_mps shape {speed.shape} must equal "
                         f"(len(map_times_s), len(map_positions_m)) = "
                         f"{(times.size, positions.size)}")
    if vmin is None or vmax is None:
        auto = speed_range(speed)
        vmin = auto[0] if vmin is None else vmin
        vmax = auto[1] if vmax is None else vmax
    if not (np.isfinite(vmin) and np.isfinite(vmax) and vmin < vmax):
        raise ValueError(f"plot_speed_map: need finite vmin < vmax; got vmin = {vmin!r}, "
                         f"vmax = {vmax!r}")

    import matplotlib
    from matplotlib import patheffects

    colormap = matplotlib.colormaps[cmap] if isinstance(cmap, str) else cmap
    if ax is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(8.0, 4.5))
        ax = fig.add_subplot()
    mesh = ax.pcolormesh(t_edges / 60.0, x_edges / 1000.0, np.ma.masked_invalid(speed.T),
                         vmin=vmin, vmax=vmax, cmap=colormap.with_extremes(bad=EMPTY_CELL_COLOR),
                         shading="flat")
    ax.figure.colorbar(mesh, ax=ax, label="speed (m/s)")
    outline = [patheffects.Stroke(linewidth=2.5, foreground="k"), patheffects.Normal()]
    for pos in (x_on_m, merge_end_m):
        if pos is not None:
            ax.axhline(float(pos) / 1000.0, color="w", linestyle="--", linewidth=1.0,
                       path_effects=outline)
    ax.set_xlabel("time (min)")
    ax.set_ylabel("location (km)")
    if title is not None:
        ax.set_title(title)
    return ax
