"""Congested patterns in a speed map: synchronized flow and wide moving jams
(docs/model.md#congested-patterns).

Three-phase theory tells the two congested phases apart by what their downstream front does:
a wide moving jam propagates upstream as a whole, through any bottleneck, with a characteristic
speed of its downstream front (about −15 km/h) and vehicles (almost) standing inside;
synchronized flow is fixed at the bottleneck, with low but non-zero speeds. The rule here works on
a speed map (time bins × space bins, m/s, NaN where empty), as `simulate` records it:

- a **jam cell** is one with mean speed below `jam_speed` (default 5 m/s);
- per time bin, the jam cells form runs along the road (gaps of at most `gap_cells` non-jam
  cells inside a run are bridged: a jam's interior is not always measured in every cell);
- runs of consecutive time bins that overlap in space (within `link_cells`) form one **track**;
- a track is a **wide moving jam** if it lasts at least `min_duration_s`, its mean width is at
  least `min_width_m`, and its downstream front moves upstream: the least-squares velocity of
  the front's position over time is in [`v_front_min_kmh`, `v_front_max_kmh`].

The **synchronized share** of a road stretch is the share of its measured cells with speeds in
[jam_speed, v_sync_max): slower than free flow (20 m/s, the breakdown threshold), faster than a
jam.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tpacc_gym.core.params import check_number


@dataclasses.dataclass(frozen=True)
class JamRule:
    """Thresholds of the wide-moving-jam rule (module docstring); SI units, km/h for fronts."""

    jam_speed: float = 5.0            # m/s, a cell slower than this is a jam cell
    gap_cells: int = 1                # non-jam cells bridged inside a run
    link_cells: int = 2               # spatial tolerance linking runs of consecutive bins
    min_duration_s: float = 300.0     # s, shortest lifetime of a wide moving jam
    min_width_m: float = 100.0        # m, smallest mean width (a front alone is narrower)
    v_front_min_kmh: float = -30.0    # km/h, range of the downstream front's velocity
    v_front_max_kmh: float = -5.0
    v_sync_max: float = 20.0          # m/s, synchronized flow is below this (breakdown threshold)

    def __post_init__(self):
        own = "JamRule"
        check_number(own, "jam_speed", self.jam_speed, 0.0, 100.0, low_open=True)
        check_number(own, "gap_cells", self.gap_cells, 0, 100, integer=True)
        check_number(own, "link_cells", self.link_cells, 0, 100, integer=True)
        check_number(own, "min_duration_s", self.min_duration_s, 0.0, 1e9)
        check_number(own, "min_width_m", self.min_width_m, 0.0, 1e9)
        check_number(own, "v_front_min_kmh", self.v_front_min_kmh, -1000.0, 0.0)
        check_number(own, "v_front_max_kmh", self.v_front_max_kmh, self.v_front_min_kmh, 1000.0)
        check_number(own, "v_sync_max", self.v_sync_max, self.jam_speed, 1000.0)


@dataclasses.dataclass(frozen=True)
class MovingJam:
    """One wide moving jam found in a speed map (times s, positions m, speeds m/s)."""

    t_start_s: float
    t_end_s: float
    x_front_start_m: float      # downstream front at the first and the last time bin
    x_front_end_m: float
    front_velocity_kmh: float   # least-squares velocity of the downstream front
    mean_width_m: float
    mean_speed_mps: float       # mean over the jam's cells


def _runs(jam_row: np.ndarray, gap: int) -> list[tuple[int, int]]:
    """(first, last) cell indices of the runs of True in one time bin, gaps ≤ `gap` bridged."""
    idx = np.flatnonzero(jam_row)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > gap + 1)
    starts = np.concatenate(([idx[0]], idx[breaks + 1]))
    ends = np.concatenate((idx[breaks], [idx[-1]]))
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _tracks(jam: np.ndarray, rule: JamRule) -> list[list[tuple[int, int, int]]]:
    """Tracks of runs over time: lists of (time bin, first cell, last cell)."""
    tracks: list[list[tuple[int, int, int]]] = []
    open_tracks: list[int] = []
    for k in range(jam.shape[0]):
        next_open = []
        for lo, hi in _runs(jam[k], rule.gap_cells):
            best = None
            for i in open_tracks:
                _, plo, phi = tracks[i][-1]
                if lo <= phi + rule.link_cells and hi >= plo - rule.link_cells:
                    overlap = min(hi, phi) - max(lo, plo)
                    if best is None or overlap > best[0]:
                        best = (overlap, i)
            if best is not None and best[1] not in next_open:
                tracks[best[1]].append((k, lo, hi))
                next_open.append(best[1])
            else:
                tracks.append([(k, lo, hi)])
                next_open.append(len(tracks) - 1)
        open_tracks = next_open
    return tracks


def moving_jams(speed_map, map_times, map_positions, rule: JamRule = JamRule()) -> list[MovingJam]:
    """The wide moving jams of a speed map (time bins × space bins, m/s; bin starts in s and m),
    oldest first (module docstring)."""
    speed = np.asarray(speed_map, float)
    times = np.asarray(map_times, float)
    xs = np.asarray(map_positions, float)
    if speed.shape != (times.size, xs.size):
        raise ValueError(f"moving_jams: speed_map has shape {speed.shape}; expected "
                         f"(len(map_times), len(map_positions)) = ({times.size}, {xs.size})")
    dx = float(xs[1] - xs[0]) if xs.size > 1 else 1.0
    dt = float(times[1] - times[0]) if times.size > 1 else 1.0
    jam = np.nan_to_num(speed, nan=np.inf) < rule.jam_speed
    found = []
    for track in _tracks(jam, rule):
        k = np.array([t[0] for t in track])
        duration = (k[-1] - k[0] + 1) * dt
        width = np.mean([(t[2] - t[1] + 1) * dx for t in track])
        if duration < rule.min_duration_s or width < rule.min_width_m:
            continue
        front = np.array([xs[t[2]] + dx for t in track])
        t_mid = times[k] + dt / 2
        velocity = float(np.polyfit(t_mid, front, 1)[0]) * 3.6
        if not rule.v_front_min_kmh <= velocity <= rule.v_front_max_kmh:
            continue
        cells = np.concatenate([speed[t[0], t[1]:t[2] + 1] for t in track])
        found.append(MovingJam(float(times[k[0]]), float(times[k[-1]] + dt), float(front[0]),
                               float(front[-1]), velocity, float(width),
                               float(np.nanmean(cells))))
    return found


def synchronized_share(speed_map, map_times, map_positions, x_from_m: float, x_to_m: float,
                       t_from_s: float = 0.0, rule: JamRule = JamRule()) -> float:
    """Share of the measured cells in [x_from_m, x_to_m) from t_from_s on with speeds in
    [jam_speed, v_sync_max) (m/s); NaN if no cell there was measured."""
    speed = np.asarray(speed_map, float)
    rows = np.asarray(map_times, float) >= t_from_s
    cols = (np.asarray(map_positions, float) >= x_from_m) & (
        np.asarray(map_positions, float) < x_to_m)
    part = speed[np.ix_(rows, cols)]
    measured = ~np.isnan(part)
    if not measured.any():
        return float("nan")
    sync = measured & (part >= rule.jam_speed) & (part < rule.v_sync_max)
    return float(sync.sum() / measured.sum())
