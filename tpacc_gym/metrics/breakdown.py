"""Breakdown (F→S transition) detection from 1-min detector speeds (docs/model.md#observables).

A breakdown is the first minute at which the 1-min speed at the detector upstream of the on-ramp
(x_on − 500 m by default) is below 20 m/s and stays below it for at least 5 consecutive minutes, or
(convention `at_window_end="count"`, the default) until the observation period ends; with
`at_window_end="require_full"` a slow spell cut short by the end of the window is no breakdown.
Minutes without any passing vehicle have speed NaN and count
as the last measured minute before them did (docs/model.md, "Observables": an empty minute inside
congestion is standing traffic, one in light free flow is just empty).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tpacc_gym.core.params import check_group, check_number

# Conventions for a slow spell that the end of the observation window cuts short.
AT_WINDOW_END = ("count", "require_full")


@dataclasses.dataclass(frozen=True)
class BreakdownCriterion:
    """Thresholds of the breakdown criterion (docs/model.md#observables).

    detector_offset: m, position of the detector relative to the on-ramp start x_on (finite;
        default −500 m, i.e. upstream of the merging region).
    speed_threshold: m/s, in (0, 1000]; a minute is "slow" when its speed is below this.
    min_minutes: int >= 1, number of consecutive slow minutes that make a breakdown.
    at_window_end: what a slow spell shorter than min_minutes that reaches the end of the
        observation window is: "count" (a breakdown, the default: the traffic is congested when
        the window closes) or "require_full" (no breakdown: only min_minutes full slow minutes
        inside the window count). docs/model.md#breakdown compares the two.
    """

    detector_offset: float = -500.0
    speed_threshold: float = 20.0
    min_minutes: int = 5
    # (omitted from a sweep's identity while at its default, so sweeps made before it existed
    # keep their spec and seeds: `experiments.spec`)
    at_window_end: str = dataclasses.field(default="count", metadata={"identity": "if_changed"})

    def __post_init__(self):
        check_number("BreakdownCriterion", "detector_offset", self.detector_offset, -1e9, 1e9)
        check_number("BreakdownCriterion", "speed_threshold", self.speed_threshold, 0.0, 1000.0,
                    low_open=True)
        check_number("BreakdownCriterion", "min_minutes", self.min_minutes, 1, 10**9, integer=True)
        if self.at_window_end not in AT_WINDOW_END:
            raise ValueError(f"BreakdownCriterion.at_window_end = {self.at_window_end!r} is not "
                             f"one of {list(AT_WINDOW_END)}")

    def detector_position(self, x_on_m: float) -> float:
        """Position (m) of the breakdown detector on a road whose on-ramp starts at `x_on_m` (m)."""
        check_number("BreakdownCriterion.detector_position", "x_on_m", x_on_m, -1e9, 1e9)
        return float(x_on_m) + float(self.detector_offset)


# The seed paper's criterion: detector at x_on − 500 m, below 20 m/s for >= 5 min.
DEFAULT_CRITERION = BreakdownCriterion()


def _as_speeds(name: str, speed_mps, ndim: int) -> np.ndarray:
    """`speed_mps` as a float array of `ndim` dimensions; NaN allowed, ±inf rejected."""
    try:
        arr = np.asarray(speed_mps, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be an array of speeds in m/s; got {type(speed_mps).__name__}"
                        ) from exc
    if arr.ndim != ndim:
        shape = "(minutes,)" if ndim == 1 else "(batch, minutes)"
        raise ValueError(f"{name} must have shape {shape}; got shape {arr.shape}")
    if np.isinf(arr).any():
        raise ValueError(f"{name} contains ±inf; allowed values are finite speeds (m/s) or NaN")
    return arr


def _check_criterion_and_minute(owner: str, criterion, minute_s) -> None:
    check_group(owner, "criterion", criterion, BreakdownCriterion)
    check_number(owner, "minute_s", minute_s, 0.0, 1e9, low_open=True)


def _first_breakdown_minute(speed: np.ndarray, criterion: BreakdownCriterion) -> np.ndarray:
    """Index of the first breakdown minute per row of `speed` (B, M), −1 where none; shape (B,).

    run[:, i] is the length of the slow run starting at minute i. Minute i qualifies when that run
    lasts >= min_minutes or reaches the end of the series; the first qualifying minute is always
    the start of its run, because the minute before a qualifying slow minute would qualify too.
    """
    n_rows, n_min = speed.shape
    slow = _slow_minutes(speed, criterion.speed_threshold)
    minutes = np.arange(n_min)
    # first minute >= i that is not slow (n_min if none): a reversed running minimum
    not_slow_at = np.where(slow, n_min, minutes[None, :])
    next_fast = np.minimum.accumulate(not_slow_at[:, ::-1], axis=1)[:, ::-1]
    run = np.where(slow, next_fast - minutes[None, :], 0)
    cut_short_counts = criterion.at_window_end == "count"
    qualifies = slow & ((run >= criterion.min_minutes) | ((next_fast == n_min) & cut_short_counts))
    first = np.argmax(qualifies, axis=1) if n_min else np.zeros(n_rows, dtype=np.int64)
    any_q = qualifies.any(axis=1)
    return np.where(any_q, first, -1)


def _slow_minutes(speed: np.ndarray, threshold: float) -> np.ndarray:
    """(B, M) bool: measured minutes below the threshold; a minute with no passing vehicle
    (NaN) takes the state of the last measured minute before it (not slow at the start): an
    empty minute inside congestion is standing traffic, one in light free flow is just empty."""
    measured = ~np.isnan(speed)
    slow = measured & (speed < threshold)
    idx = np.where(measured, np.arange(speed.shape[1])[None, :], -1)
    last = np.maximum.accumulate(idx, axis=1)
    carried = np.take_along_axis(slow, np.maximum(last, 0), axis=1) & (last >= 0)
    return np.where(measured, slow, carried)


def detect_breakdown(speed_mps, criterion: BreakdownCriterion = DEFAULT_CRITERION,
                     minute_s: float = 60.0) -> tuple[bool, float | None]:
    """Detect a breakdown in one run.

    speed_mps: shape (minutes,), 1-min detector speeds in m/s over the observation period; NaN
        (no vehicle passed) counts as the last measured minute before it did (free at the start).
    criterion: the thresholds (`BreakdownCriterion`).
    minute_s: s, length of one aggregation interval (> 0), used to convert the minute index.

    Returns (True, T_B) with T_B = index of the first breakdown minute × minute_s (s from the start
    of the observation period), or (False, None). A slow run shorter than min_minutes that lasts
    until the end of the series counts as a breakdown under at_window_end="count" only.
    """
    _check_criterion_and_minute("detect_breakdown", criterion, minute_s)
    speed = _as_speeds("speed_mps", speed_mps, 1)
    idx = int(_first_breakdown_minute(speed[None, :], criterion)[0])
    if idx < 0:
        return False, None
    return True, idx * float(minute_s)


def detect_breakdowns(speed_mps_2d, criterion: BreakdownCriterion = DEFAULT_CRITERION,
                      minute_s: float = 60.0) -> tuple[np.ndarray, np.ndarray]:
    """Detect breakdowns in a batch of runs; same rule as `detect_breakdown`.

    speed_mps_2d: shape (B, minutes), 1-min detector speeds in m/s (NaN: as detect_breakdown).

    Returns (flags, times): flags bool (B,); times float (B,) in s, NaN where no breakdown.
    """
    _check_criterion_and_minute("detect_breakdowns", criterion, minute_s)
    speed = _as_speeds("speed_mps_2d", speed_mps_2d, 2)
    idx = _first_breakdown_minute(speed, criterion)
    flags = idx >= 0
    times = np.where(flags, idx * float(minute_s), np.nan).astype(float)
    return flags, times


def full_breakdowns(flags, times_s, duration_s: float, min_minutes: int = 5,
                    minute_s: float = 60.0) -> tuple[np.ndarray, np.ndarray]:
    """Breakdowns found under at_window_end="count" restated under "require_full", from the
    stored flags and times alone (no rerun): a counted breakdown whose first slow minute starts
    at most min_minutes before the end of the whole minutes of the window had its full slow
    minutes; one that starts later was a spell cut short. The breakdown time is the same.

    flags (B,) bool, times_s (B,) s (NaN where none), duration_s: observation window, s.
    Returns (flags, times) like `detect_breakdowns`.
    """
    check_number("full_breakdowns", "duration_s", duration_s, 0.0, 1e12)
    check_number("full_breakdowns", "min_minutes", min_minutes, 1, 10**9, integer=True)
    flags = np.asarray(flags, bool)
    times = np.asarray(times_s, float)
    if flags.shape != times.shape:
        raise ValueError(f"full_breakdowns: flags {flags.shape} and times_s {times.shape} differ")
    last_start = (int(duration_s // minute_s) - int(min_minutes)) * minute_s
    full = flags & (np.nan_to_num(times, nan=np.inf) <= last_start)
    return full, np.where(full, times, np.nan)
