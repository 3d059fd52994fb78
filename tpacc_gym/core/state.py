"""Struct-of-arrays traffic state with a batch axis of independent realisations.

Lane 0 is the main road, lane 1 the on-ramp lane. Each lane of realisation b holds its vehicles in
slots `head[b, l] .. head[b, l] + count[b, l] - 1` of the per-vehicle arrays, sorted downstream
first (slot order = driving order). Exits advance `head`; entries append after the last vehicle;
when the slots run out the lane is compacted to slot 0 (`road.compact_lane`).
Positions in cm, speeds in cm/s, int64 throughout.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

MAIN = 0
RAMP = 1
N_LANES = 2

# Vehicle types (one per vehicle, any mix in both lanes).
VTYPE_HUMAN = 0       # Kerner–Klenov driver (docs/model.md#human-drivers)
VTYPE_ACC = 1         # classical ACC (4.1)
VTYPE_TPACC = 2       # three-phase ACC (4.2)
VTYPE_EXTERNAL = 3    # acceleration supplied from outside each step (4.3)
AV_MODELS = {"acc": VTYPE_ACC, "tpacc": VTYPE_TPACC, "external": VTYPE_EXTERNAL}
# Speeds kept per vehicle for the leader-speed history of observations, s.
HISTORY_STEPS = 8
# Slots per lane beyond the most vehicles a lane can hold: room before a compaction is needed.
SLACK_SLOTS = 512


class TrafficState(NamedTuple):
    """All vehicles of all realisations; a NamedTuple of arrays so numba kernels take it whole."""

    x: np.ndarray        # (B, 2, cap) int64, front position, cm
    v: np.ndarray        # (B, 2, cap) int64, speed, cm/s
    x_prev: np.ndarray   # (B, 2, cap) int64, position one step earlier, cm (B3)
    s: np.ndarray        # (B, 2, cap) int64, KK acceleration state S in {-1, 0, 1} (A14)
    vtype: np.ndarray    # (B, 2, cap) int64, vehicle type VTYPE_*
    vid: np.ndarray      # (B, 2, cap) int64, vehicle id, unique per realisation
    a_ext: np.ndarray    # (B, 2, cap) float64, requested acceleration of external vehicles, m/s²
    v_hist: np.ndarray   # (B, 2, H, cap) int64, own speed at step t in [.., t % H, ..], cm/s
    head: np.ndarray     # (B, 2) int64, first occupied slot per lane
    count: np.ndarray    # (B, 2) int64, vehicles per lane
    t: np.ndarray        # (B,) int64, steps done (s since the start of the run)
    entered: np.ndarray  # (B, 2) int64, vehicles that entered each lane
    exited: np.ndarray   # (B,) int64, vehicles that left the main road downstream
    merges: np.ndarray   # (B,) int64, on-ramp -> main road lane changes
    capped: np.ndarray   # (B,) int64, safety interventions: external requests capped by (A7)


def lane_capacity(length_cm: int, d_cm: int) -> int:
    """Slots per lane: the most vehicles with non-negative gaps on the road, plus slack."""
    return length_cm // d_cm + 2 + SLACK_SLOTS


def allocate_state(batch: int, capacity: int) -> TrafficState:
    """An empty road for `batch` realisations, `capacity` slots per lane."""
    per_vehicle = (batch, N_LANES, capacity)
    return TrafficState(
        x=np.zeros(per_vehicle, np.int64), v=np.zeros(per_vehicle, np.int64),
        x_prev=np.zeros(per_vehicle, np.int64), s=np.zeros(per_vehicle, np.int64),
        vtype=np.zeros(per_vehicle, np.int64), vid=np.full(per_vehicle, -1, np.int64),
        a_ext=np.zeros(per_vehicle),
        v_hist=np.zeros((batch, N_LANES, HISTORY_STEPS, capacity), np.int64),
        head=np.zeros((batch, N_LANES), np.int64), count=np.zeros((batch, N_LANES), np.int64),
        t=np.zeros(batch, np.int64), entered=np.zeros((batch, N_LANES), np.int64),
        exited=np.zeros(batch, np.int64), merges=np.zeros(batch, np.int64),
        capped=np.zeros(batch, np.int64),
    )


def lane_table(state: TrafficState, b: int, lane: int) -> np.ndarray:
    """Vehicles of one lane as rows [x, v, S, vtype, vid, x_prev], downstream first (int64)."""
    lo = int(state.head[b, lane])
    hi = lo + int(state.count[b, lane])
    cols = (state.x, state.v, state.s, state.vtype, state.vid, state.x_prev)
    return np.stack([c[b, lane, lo:hi] for c in cols], axis=1).astype(np.int64)
