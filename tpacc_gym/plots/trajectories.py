"""Trajectory fragments and microscopic speeds along them (seed paper Figs. 2-3 b, c, e-g)."""

from __future__ import annotations

import numpy as np


def plot_fragments(trajectories: dict, vids, t_from_s: float, t_to_s: float, *, ax_x=None,
                   ax_v=None, labels=None, x_on_m=None, merge_end_m=None, v_range=None):
    """x(t) (km) and v(t) (m/s) of the vehicles `vids` in [t_from, t_to] s of observation.

    ax_x, ax_v: Axes for positions and speeds (None: a new two-panel Figure). labels: legend
    names per vehicle (default 1, 2, ...). x_on_m / merge_end_m: dashed merging region.
    v_range: (v_min, v_max) of the speed axis, for a finer scale. Returns (ax_x, ax_v).
    """
    if ax_x is None or ax_v is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6.0, 6.0))
        ax_x, ax_v = fig.subplots(2, 1, sharex=True)
    t, vid, lane = trajectories["t"], trajectories["vid"], trajectories["lane"]
    x, v = trajectories["x"], trajectories["v"]
    window = (t >= t_from_s) & (t <= t_to_s)
    labels = labels or [str(i + 1) for i in range(len(vids))]
    for name, v_id in zip(labels, vids, strict=True):
        sel = window & (vid == v_id)
        ramp = sel & (lane == 1)
        line, = ax_x.plot(t[sel] / 60.0, x[sel] / 1000.0, label=name)
        if ramp.any():
            ax_x.plot(t[ramp] / 60.0, x[ramp] / 1000.0, ls=":", color=line.get_color(), lw=3)
        ax_v.plot(t[sel] / 60.0, v[sel], color=line.get_color(), label=name)
    for pos in (x_on_m, merge_end_m):
        if pos is not None:
            ax_x.axhline(pos / 1000.0, color="k", ls="--", lw=0.8)
    ax_x.set_ylabel("location (km)")
    ax_v.set_ylabel("speed (m/s)")
    ax_v.set_xlabel("time (min)")
    if v_range is not None:
        ax_v.set_ylim(*v_range)
    ax_x.legend(loc="upper left", fontsize="small", title="vehicle")
    ax_x.set_xlim(t_from_s / 60.0, t_to_s / 60.0)
    return ax_x, ax_v


def speed_limits(values, pad: float = 0.1) -> tuple[float, float]:
    """(low, high) around finite values with `pad` of their span, for a finer speed scale."""
    arr = np.asarray(values, float)
    arr = arr[np.isfinite(arr)]
    lo, hi = float(arr.min()), float(arr.max())
    span = max(hi - lo, 0.05)
    return lo - pad * span, hi + pad * span
