"""Speed disturbances at the bottleneck (seed paper Figs. 1-2): minimum speeds, moving jams,
the speed drops of vehicles passing the merge. Pure numpy on `SimResult` arrays (m, s, m/s).
"""

from __future__ import annotations

import dataclasses

import numpy as np


def minimum_speed(speed_map_mps: np.ndarray, map_positions_m: np.ndarray, x_from_m: float,
                  x_to_m: float) -> float:
    """Lowest cell speed (m/s) of a speed map (T, X) in the road stretch [x_from, x_to) m."""
    cols = (map_positions_m >= x_from_m) & (map_positions_m < x_to_m)
    if not cols.any():
        raise ValueError(f"minimum_speed: no map bin in [{x_from_m}, {x_to_m}) m")
    with np.errstate(all="ignore"):
        return float(np.nanmin(speed_map_mps[:, cols]))


def count_dips(series_mps: np.ndarray, threshold_mps: float) -> int:
    """Number of separate episodes of a time series (m/s) below `threshold_mps` (NaN = not)."""
    below = np.nan_to_num(np.asarray(series_mps, float), nan=np.inf) < threshold_mps
    starts = below & ~np.concatenate([[False], below[:-1]])
    return int(starts.sum())


def moving_jams(speed_map_mps: np.ndarray, map_positions_m: np.ndarray, x_m: float,
                threshold_mps: float) -> int:
    """Low-speed episodes passing location x_m (m): the map column holding x_m, `count_dips`."""
    k = int(np.searchsorted(map_positions_m, x_m, side="right") - 1)
    if k < 0:
        raise ValueError(f"moving_jams: x_m = {x_m} m is upstream of the map")
    return count_dips(speed_map_mps[:, k], threshold_mps)


@dataclasses.dataclass(frozen=True)
class MergeDrops:
    """Per vehicle that left the stretch [x_from, x_to] m on the main road: id, whether it came
    from the on-ramp, its speed when it entered the stretch (in either lane), its lowest speed
    in it (m/s, either lane) and the drop = entry speed − lowest speed."""

    vid: np.ndarray
    merged: np.ndarray
    v_entry: np.ndarray
    v_min: np.ndarray
    drop: np.ndarray

    @property
    def largest_drop(self) -> float:
        return float(self.drop.max()) if self.drop.size else 0.0


def merge_speed_drops(trajectories: dict, x_from_m: float, x_to_m: float) -> MergeDrops:
    """Speed drops of the vehicles passing the merge, from `SimResult.trajectories`.

    A vehicle counts if it is on the main road inside the stretch at some step; its record in
    the stretch includes its on-ramp part (so a merging vehicle's braking before it merges is
    in its drop). Vehicles already inside when the record starts are skipped.
    """
    t, vid, lane = trajectories["t"], trajectories["vid"], trajectories["lane"]
    x, v = trajectories["x"], trajectories["v"]
    order = np.lexsort((t, vid))
    t, vid, lane, x, v = t[order], vid[order], lane[order], x[order], v[order]
    inside = (x >= x_from_m) & (x <= x_to_m)
    rows = []
    bounds = np.flatnonzero(np.diff(vid)) + 1
    for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, vid.size], strict=True):
        sel = inside[lo:hi]
        if not (sel & (lane[lo:hi] == 0)).any():
            continue
        first = lo + int(np.argmax(sel))
        if first == lo and x[first] > x_from_m + 40.0:
            continue                              # already inside when recording started
        came_from_ramp = bool((lane[lo:hi] == 1).any())
        v_in = v[lo:hi][sel]
        rows.append((vid[lo], came_from_ramp, v[first], v_in.min()))
    if not rows:
        empty = np.zeros(0)
        return MergeDrops(empty.astype(int), empty.astype(bool), empty, empty, empty)
    ids, merged, v_entry, v_min = (np.array(c) for c in zip(*rows, strict=True))
    return MergeDrops(ids, merged, v_entry, v_min, v_entry - v_min)


def merge_neighbourhood(trajectories: dict, after_s: float, n_followers: int = 3) -> list[int]:
    """Ids [main-road leader, merging vehicle, its followers...] of the first merge after
    `after_s` s (as in the seed paper's Fig. 2 b, e): order on the main road right after it."""
    t, vid, lane, x = (trajectories[k] for k in ("t", "vid", "lane", "x"))
    on_ramp = set(vid[lane == 1].tolist())
    main = lane == 0
    for tm in np.unique(t[main & (t >= after_s)]):
        now = main & (t == tm)
        ids = vid[now][np.argsort(-x[now])]
        before = set(vid[(t == tm - 1) & main].tolist())
        for k, v_id in enumerate(ids):
            if v_id in on_ramp and v_id not in before and 0 < k < len(ids) - n_followers:
                return [int(i) for i in ids[k - 1: k + 1 + n_followers]]
    raise ValueError(f"merge_neighbourhood: no merge after {after_s} s with {n_followers} "
                     f"followers in the record")


def travel_times(trajectories: dict, x_from_m: float, x_to_m: float) -> np.ndarray:
    """Travel times (s) of the vehicles that cross both x_from and x_to (m) on the main road in
    the record: time of the first record at x >= x_to minus that of the first at x >= x_from
    (1-s steps). Vehicles already past x_from when the record starts are skipped."""
    if not x_to_m > x_from_m:
        raise ValueError(f"travel_times: x_to_m = {x_to_m} must exceed x_from_m = {x_from_m}")
    t, vid, lane, x = (np.asarray(trajectories[k]) for k in ("t", "vid", "lane", "x"))
    main = lane == 0
    t, vid, x = t[main], vid[main], x[main]
    order = np.lexsort((t, vid))
    t, vid, x = t[order], vid[order], x[order]
    bounds = np.flatnonzero(np.diff(vid)) + 1
    out = []
    for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, vid.size], strict=True):
        xs = x[lo:hi]
        if xs.size == 0 or xs[0] >= x_from_m or xs[-1] < x_to_m:
            continue
        t_in = t[lo + int(np.argmax(xs >= x_from_m))]
        t_out = t[lo + int(np.argmax(xs >= x_to_m))]
        out.append(float(t_out - t_in))
    return np.array(out)
