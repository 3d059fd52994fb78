"""Virtual-detector series and speed maps from the kernels' integer accumulators.

The kernels count vehicles and sum their speeds in cm/s (docs/model.md, "Observables"); these
functions turn the sums into flows (veh/h) and mean speeds (m/s), with NaN where nothing was
counted.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from tpacc_gym.core.params import check_number
from tpacc_gym.metrics.breakdown import BreakdownCriterion

# Offset (m) of the default upstream and downstream detectors from the merging region.
DETECTOR_OFFSET_M = 500.0


class DetectorLayout(NamedTuple):
    """Main-road detector positions of a run and which of them does which job."""

    positions_m: tuple[float, ...]   # m, sorted ascending
    breakdown: int                   # index of the breakdown detector (the criterion's)
    downstream: int | None           # index of the one at x_on + L_m + 500 m (None: not there)


def default_detectors(scenario) -> tuple[float, float, float]:
    """docs/model.md#observables: x_on − 500 m, middle of the merging region, end + 500 m (m)."""
    road = scenario.road
    return (road.x_on - DETECTOR_OFFSET_M, road.x_on + road.merge_length / 2.0,
            road.x_on + road.merge_length + DETECTOR_OFFSET_M)


def detector_layout(scenario, criterion: BreakdownCriterion, positions_m=None,
                    owner: str = "detectors", on_road: bool = True) -> DetectorLayout:
    """The one answer to "which detector is the breakdown detector": `positions_m` (m; default
    `default_detectors`) with the criterion's detector added, sorted, and the indices of the
    breakdown and downstream detectors. With on_road, positions off [0, L] raise ValueError
    naming them; without (the envs, whose fuzzed roads may be shorter than the offsets), such a
    detector just never counts a vehicle."""
    length = scenario.road.length
    positions = list(default_detectors(scenario) if positions_m is None else positions_m)
    crit = criterion.detector_position(scenario.road.x_on)
    if on_road:
        for i, x in enumerate(positions):
            check_number(owner, f"detectors[{i}]", x, 0.0, length)
        check_number(owner, "criterion detector position", crit, 0.0, length)
    ordered = tuple(sorted(set(positions) | {crit}))
    down = default_detectors(scenario)[-1]
    return DetectorLayout(ordered, ordered.index(crit),
                          ordered.index(down) if down in ordered else None)


def _as_array(owner: str, name: str, values, *, counts: bool) -> np.ndarray:
    """`values` as a float array of non-negative finite numbers (integers if `counts`)."""
    try:
        arr = np.asarray(values)
        as_float = arr.astype(float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{owner}: {name} must be a numeric array; got {type(values).__name__}"
                        ) from exc
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.number)):
        raise TypeError(f"{owner}: {name} must be a numeric array; got dtype {arr.dtype}")
    if not np.isfinite(as_float).all():
        raise ValueError(f"{owner}: {name} contains non-finite values; allowed: [0, inf)")
    if (as_float < 0).any():
        raise ValueError(f"{owner}: {name} has a value {as_float.min():g} outside the allowed "
                         f"range [0, inf)")
    if counts and (as_float != np.round(as_float)).any():
        raise ValueError(f"{owner}: {name} must hold integer counts")
    return as_float


def _mean_speed(speed_sum_cm: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """speed_sum_cm / counts / 100 in m/s, NaN where counts == 0."""
    out = np.full(counts.shape, np.nan)
    np.divide(speed_sum_cm, counts * 100.0, out=out, where=counts > 0)
    return out


def detector_series(counts, speed_sum_cm, minute_s: float = 60.0) -> tuple[np.ndarray, np.ndarray]:
    """1-min flows and time-mean speeds at virtual detectors.

    counts: int array (..., minutes, detectors), vehicles passing each detector per interval.
    speed_sum_cm: array of the same shape, sum of those vehicles' speeds in cm/s.
    minute_s: s, length of one interval (> 0).

    Returns (flow_veh_h, speed_mps), both float arrays of the input shape:
    flow = counts · 3600 / minute_s (veh/h); speed = speed_sum_cm / counts / 100 (m/s), NaN where
    counts == 0.
    """
    owner = "detector_series"
    if isinstance(minute_s, bool) or not isinstance(minute_s, (int, float, np.integer,
                                                               np.floating)):
        raise TypeError(f"{owner}: minute_s = {minute_s!r} ({type(minute_s).__name__}) must be "
                        f"a number")
    if not math.isfinite(minute_s) or minute_s <= 0:
        raise ValueError(f"{owner}: minute_s = {minute_s!r} is outside the allowed range (0, inf)")
    c = _as_array(owner, "counts", counts, counts=True)
    s = _as_array(owner, "speed_sum_cm", speed_sum_cm, counts=False)
    if c.ndim < 2:
        raise ValueError(f"{owner}: counts must have shape (..., minutes, detectors); got shape "
                         f"{c.shape}")
    if s.shape != c.shape:
        raise ValueError(f"{owner}: speed_sum_cm shape {s.shape} must equal counts shape "
                         f"{c.shape}")
    flow = c * (3600.0 / float(minute_s))
    return flow, _mean_speed(s, c)


def speed_map(speed_sum_cm, counts) -> np.ndarray:
    """Mean speed (m/s) per time × space cell: speed_sum_cm / counts / 100, NaN where counts == 0.

    speed_sum_cm: array (any shape, typically (T, X)), summed speeds in cm/s of the vehicle-steps
        in each cell; counts: same shape, number of those vehicle-steps (integers >= 0).
    Returns a float array of that shape.
    """
    owner = "speed_map"
    s = _as_array(owner, "speed_sum_cm", speed_sum_cm, counts=False)
    c = _as_array(owner, "counts", counts, counts=True)
    if s.shape != c.shape:
        raise ValueError(f"{owner}: speed_sum_cm shape {s.shape} must equal counts shape "
                         f"{c.shape}")
    return _mean_speed(s, c)
