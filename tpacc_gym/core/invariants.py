"""What must hold after every step, counted per realisation (docs/model.md#road).

`count_violations` checks the whole batch in one pass, cheap enough to run after every step of a
fuzzing run of 10^8 vehicle-steps:

- COLLISION: a vehicle closer to its leader than the vehicle length d (gap x_l − x − d < 0,
  docs/model.md#units);
- ORDER: a vehicle at or ahead of its leader's position (the slot order is the driving order);
- SPEED: a speed below 0 or above the largest free-flow speed of the road (A3, A7);
- BOUNDS: a main-road vehicle off [0, L], an on-ramp vehicle off [x_on − L_r, x_on + L_m];
- CONSERVATION: entered ≠ exited + on the road (vehicles neither appear nor vanish);
- OVERDUE: more vehicles entered a lane than its inflow had made due (⌊q·n/3600⌋, 3.4);
- DUPLICATE: a vehicle id on the road twice (both lanes of a realisation together).

Counts, not asserts: a caller decides what a violation means (tests fail, a fuzzing run reports).
CONSERVATION holds only for roads filled by their inflows: vehicles put on the road by
`BatchSimulator.place_vehicle` (string-stability platoons) are not counted as entered.
"""

from __future__ import annotations

import numpy as np

from tpacc_gym.core._jit import kernel
from tpacc_gym.core.params import KernelParams
from tpacc_gym.core.state import MAIN, N_LANES, RAMP, TrafficState

KINDS = ("collision", "order", "speed", "bounds", "conservation", "overdue", "duplicate")
COLLISION, ORDER, SPEED, BOUNDS, CONSERVATION, OVERDUE, DUPLICATE = range(len(KINDS))


@kernel
def _vehicle_violations(st: TrafficState, kp: KernelParams, out: np.ndarray) -> None:
    """Add the per-vehicle violations (COLLISION, ORDER, SPEED, BOUNDS, DUPLICATE) of every
    realisation to out[b, kind]; positions in cm, speeds in cm/s."""
    v_max = max(kp.v_free, kp.v_free_on)
    for b in range(st.x.shape[0]):
        ids = np.concatenate((
            st.vid[b, MAIN, st.head[b, MAIN]: st.head[b, MAIN] + st.count[b, MAIN]],
            st.vid[b, RAMP, st.head[b, RAMP]: st.head[b, RAMP] + st.count[b, RAMP]]))
        ids.sort()
        for i in range(1, ids.size):
            if ids[i] == ids[i - 1]:
                out[b, DUPLICATE] += 1
        for lane in range(N_LANES):
            lo = st.head[b, lane]
            hi = lo + st.count[b, lane]
            x_low, x_high = (0, kp.length) if lane == MAIN else (kp.ramp_start, kp.merge_end)
            for i in range(lo, hi):
                x, v = st.x[b, lane, i], st.v[b, lane, i]
                if i > lo:
                    x_l = st.x[b, lane, i - 1]
                    if x_l - x - kp.d < 0:
                        out[b, COLLISION] += 1
                    if x >= x_l:
                        out[b, ORDER] += 1
                if v < 0 or v > v_max or (lane == RAMP and v > kp.v_free_on):
                    out[b, SPEED] += 1
                if x < x_low or x > x_high:
                    out[b, BOUNDS] += 1


def due(q_veh_h: float, steps: np.ndarray) -> np.ndarray:
    """Vehicles due after `steps` s of regular arrivals at q veh/h, vectorised `road.vehicles_due`
    (⌊q·n/3600⌋, 0 for n ≤ 0), int64 of the shape of `steps`."""
    n = np.maximum(np.asarray(steps, np.int64), 0)
    return np.floor(q_veh_h * n / 3600.0).astype(np.int64)


def count_violations(st: TrafficState, kp: KernelParams) -> np.ndarray:
    """Violations of each kind (KINDS) per realisation, int64 (B, len(KINDS)); all zero when
    every invariant holds."""
    out = np.zeros((st.x.shape[0], len(KINDS)), np.int64)
    _vehicle_violations(st, kp, out)
    out[:, CONSERVATION] = st.entered.sum(axis=1) != st.exited + st.count.sum(axis=1)
    due_now = np.stack([due(kp.q_in, st.t), due(kp.q_on, st.t - kp.n_warm)], axis=1)
    out[:, OVERDUE] = (st.entered > due_now).sum(axis=1)
    return out


def describe(counts: np.ndarray) -> str:
    """'collision: 3 in realisations [0, 2]; ...' for the non-zero kinds of `count_violations`
    ('' if there are none)."""
    parts = []
    for k, name in enumerate(KINDS):
        bad = np.flatnonzero(counts[:, k])
        if bad.size:
            parts.append(f"{name}: {int(counts[:, k].sum())} in realisations {bad.tolist()}")
    return "; ".join(parts)
