"""Time–space speed map: time (min) on the x-axis, location (km) on the y-axis, like the paper."""

from __future__ import annotations

import numpy as np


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
                   x_on_m=None, merge_end_m=None, vmin: float = 0.0, vmax: float = 30.0,
                   cmap: str = "jet_r", time_bin_s: float | None = None,
                   space_bin_m: float | None = None):
    """Draw a speed map with pcolormesh and return the matplotlib Axes.

    speed_map_mps: (T, X) mean speeds in m/s, NaN for empty cells (drawn blank).
    map_times_s: (T,) starts of uniform time bins, s; shown in min on the x-axis.
    map_positions_m: (X,) starts of uniform space bins, m; shown in km on the y-axis.
    ax: Axes to draw into; None creates a new `matplotlib.figure.Figure` (no pyplot).
    title: Axes title. x_on_m, merge_end_m: m, start / end of the merging region, drawn as dashed
        horizontal lines when given.
    vmin, vmax: m/s, colour range (vmin < vmax); cmap: colormap name ("jet_r": red = slow).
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
    if not (np.isfinite(vmin) and np.isfinite(vmax) and vmin < vmax):
        raise ValueError(f"plot_speed_map: need finite vmin < vmax; got vmin = {vmin!r}, "
                         f"vmax = {vmax!r}")

    if ax is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(8.0, 4.5))
        ax = fig.add_subplot()
    mesh = ax.pcolormesh(t_edges / 60.0, x_edges / 1000.0, np.ma.masked_invalid(speed.T),
                         vmin=vmin, vmax=vmax, cmap=cmap, shading="flat")
    ax.figure.colorbar(mesh, ax=ax, label="speed (m/s)")
    for pos in (x_on_m, merge_end_m):
        if pos is not None:
            ax.axhline(float(pos) / 1000.0, color="k", linestyle="--", linewidth=1.0)
    ax.set_xlabel("time (min)")
    ax.set_ylabel("location (km)")
    if title is not None:
        ax.set_title(title)
    return ax
