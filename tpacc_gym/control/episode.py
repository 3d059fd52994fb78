"""The controllable ego of each realisation (TPACC-OnRamp-v0), for all realisations in one kernel
call per step: apply its requested acceleration, advance, find it again, write its observation
row and stacked observation frames, and measure the terms of its reward.

One ego per realisation: an externally controlled vehicle (VTYPE_EXTERNAL,
docs/model.md#external-vehicles) known by its id. The reward terms are defined in `control.reward`;
here their inputs are gathered in SI units from the ego's control row
(`control.external.OBS_FIELDS`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tpacc_gym.control.external import C_LANE, N_OBS, OBS_INDEX, write_observation
from tpacc_gym.control.reward import (
    M_PASSED,
    M_QUEUED,
    M_SPEED,
    N_MEASURES,
    R_SAFETY,
    REWARD_TERMS,
    road_measures,
    row_override_mps,
    safety,
    time_headway,
    weighted_sum,
    write_local_terms,
    write_system_terms,
)
from tpacc_gym.core._jit import kernel
from tpacc_gym.core.state import MAIN, RAMP
from tpacc_gym.core.step import advance

# Frame feature sources beyond the control-row columns (which are >= 0):
SRC_DV = -1              # v_leader - v, m/s
SRC_FOLLOWER_GAP = -2    # gap of the vehicle right behind the ego, m (0 if none)
SRC_FOLLOWER_V = -3      # its speed, m/s (0 if none)
SRC_HAS_FOLLOWER = -4    # 1 if there is one
# Most followers whose speed drops the disturbance term can count.
MAX_FOLLOWERS = 50
# The zone around the merging region where the ego's speed dips count, m before and after it.
MERGE_ZONE_M = 500.0
# Columns of the control row used here.
_V, _GAP, _V_LEADER, _X_REL = (OBS_INDEX[k] for k in ("v", "gap", "v_leader", "x_rel_merge"))
_LANE = OBS_INDEX["lane"]
# Rows of `info_columns`' tables: the per-ego scalars of the env's info (NaN: undefined) ...
INFO_FLOATS = ("safety_override_mps", "bottleneck_speed_mps", "v", "x_rel_merge",
               "time_headway", "min_speed_merge")
# ... and its integers (minutes: whole minutes of observation recorded, for the traffic info).
INFO_INTS = ("safety_interventions", "passed", "queued", "safety_interventions_total", "vid",
             "lane", "t", "traffic_t", "minutes")
# The row of each name, the only way the kernel and the env address the two tables.
(F_OVERRIDE, F_SPEED, F_V, F_X_REL, F_HEADWAY, F_MIN_MERGE) = (
    INFO_FLOATS.index(k) for k in ("safety_override_mps", "bottleneck_speed_mps", "v",
                                   "x_rel_merge", "time_headway", "min_speed_merge"))
(I_CAPPED, I_PASSED, I_QUEUED, I_TOTAL, I_VID, I_LANE, I_T, I_TRAFFIC_T, I_MINUTES) = (
    INFO_INTS.index(k) for k in INFO_INTS)


class EgoState(NamedTuple):
    """The ego of each realisation b, shape (N, ...) with N realisations."""

    vid: np.ndarray            # (N,) int64, vehicle id
    vtype_orig: np.ndarray     # (N,) int64, its type before it became the ego
    present: np.ndarray        # (N,) bool, on the road (False once it has left)
    lane: np.ndarray           # (N,) int64, lane and slot where it was last found
    slot: np.ndarray           # (N,) int64
    row: np.ndarray            # (N, N_OBS) float64, its control row (OBS_FIELDS, SI)
    obs: np.ndarray            # (N, frames * F) float32, stacked frames, oldest first
    fol_vid: np.ndarray        # (N, MAX_FOLLOWERS) int64, followers at the last step
    fol_v: np.ndarray          # (N, MAX_FOLLOWERS) float64, their speeds then, m/s
    n_fol: np.ndarray          # (N,) int64
    v_ref: np.ndarray          # (N,) float64, speed on entering the merge zone, m/s (NaN: not yet)
    min_merge: np.ndarray      # (N,) float64, lowest speed in the merge zone, m/s (inf: none)
    capped_seen: np.ndarray    # (N,) int64, the realisation's intervention count last seen
    steps: np.ndarray          # (N,) int64, steps of the episode
    interventions: np.ndarray  # (N,) int64, safety interventions of the episode
    capped: np.ndarray         # (N,) int64, interventions of the last step
    override: np.ndarray       # (N,) float64, m/s the safe speed cut the last request by
    queued_seen: np.ndarray    # (N,) float64, entrance queue (vehicles) before the last step
    measures: np.ndarray       # (N, N_MEASURES) float64, `reward.road_measures` of the last step
    terms: np.ndarray          # (N, 10) float64, reward terms of the last step (REWARD_TERMS)
    reward: np.ndarray         # (N,) float64, their weighted sum
    terminated: np.ndarray     # (N,) bool, the ego left the road in the last step
    truncated: np.ndarray      # (N,) bool, the episode reached max_steps in the last step


class EgoParams(NamedTuple):
    """Constants of the ego kernels (SI units)."""

    weights: np.ndarray        # (10,) float64, reward weights in REWARD_TERMS order
    v_free: float              # m/s, speed scale of efficiency, speed_dip, disturbance
    v_free_on: float           # m/s, free speed of the on-ramp (the headway band's exemption)
    a_max: float               # m/s², scale of comfort and safety
    band_lo: float             # s, headway band [band_lo, band_hi]
    band_hi: float
    per_vehicle: float         # s/veh, 3600 / q_sum: the unit of throughput and queue
    stretch_lo: int            # cm, bottleneck stretch of `road_measures`
    stretch_hi: int
    x_count: int               # cm, where throughput is counted
    n_followers: int           # followers counted by the disturbance term
    max_steps: int             # steps before truncation
    zone_lo: float             # m, merge zone [zone_lo, zone_hi]
    zone_hi: float
    x_on: float                # m
    src: np.ndarray            # (F,) int64, source of each frame feature (column or SRC_*)
    scale: np.ndarray          # (F,) float64, divisor of each feature
    low: np.ndarray            # (F,) float64, bounds after scaling
    high: np.ndarray


def allocate_egos(n: int, obs_size: int) -> EgoState:
    """Ego state of n realisations with observations of obs_size entries."""
    i64 = lambda: np.zeros(n, np.int64)                                    # noqa: E731
    return EgoState(
        vid=np.full(n, -1, np.int64), vtype_orig=i64(), present=np.zeros(n, np.bool_),
        lane=np.full(n, -1, np.int64), slot=np.full(n, -1, np.int64),
        row=np.zeros((n, N_OBS)), obs=np.zeros((n, obs_size), np.float32),
        fol_vid=np.full((n, MAX_FOLLOWERS), -1, np.int64), fol_v=np.zeros((n, MAX_FOLLOWERS)),
        n_fol=i64(), v_ref=np.full(n, np.nan), min_merge=np.full(n, np.inf),
        capped_seen=i64(), steps=i64(), interventions=i64(), capped=i64(),
        override=np.zeros(n), queued_seen=np.zeros(n), measures=np.zeros((n, N_MEASURES)),
        terms=np.zeros((n, len(REWARD_TERMS))), reward=np.zeros(n),
        terminated=np.zeros(n, np.bool_), truncated=np.zeros(n, np.bool_),
    )


@kernel
def find_vehicle(st, b, vid, lane_hint, slot_hint):
    """(lane, slot) of vehicle `vid` in realisation b, trying the hint first; (-1, -1) if gone."""
    if lane_hint >= 0:
        h = st.head[b, lane_hint]
        if h <= slot_hint < h + st.count[b, lane_hint] and st.vid[b, lane_hint, slot_hint] == vid:
            return lane_hint, slot_hint
    for lane in (MAIN, RAMP):
        h = st.head[b, lane]
        for j in range(h, h + st.count[b, lane]):
            if st.vid[b, lane, j] == vid:
                return lane, j
    return -1, -1


@kernel
def follower_speed(st, b, vid, lane, slot, k):
    """Speed (cm/s) of vehicle `vid`, looked for among the k slots behind (lane, slot) first;
    -1 if it has left the road."""
    end = st.head[b, lane] + st.count[b, lane]
    for j in range(slot + 1, min(slot + 1 + k, end)):
        if st.vid[b, lane, j] == vid:
            return st.v[b, lane, j]
    ln, j = find_vehicle(st, b, vid, -1, -1)
    return st.v[b, ln, j] if ln >= 0 else -1


@kernel
def locate_ego(st, kp, eg, b):
    """Find the ego of realisation b and write its control row; False (row kept) if it left."""
    lane, slot = find_vehicle(st, b, eg.vid[b], eg.lane[b], eg.slot[b])
    if lane < 0:
        eg.present[b] = False
        return False
    eg.present[b] = True
    eg.lane[b] = lane
    eg.slot[b] = slot
    write_observation(st, b, lane, slot - st.head[b, lane], kp, eg.row[b])
    return True


@kernel
def remember_followers(st, eg, ep, b):
    """Keep the ids and speeds (m/s) of the next n_followers vehicles behind the ego."""
    lane, slot = eg.lane[b], eg.slot[b]
    end = st.head[b, lane] + st.count[b, lane]
    n = 0
    for j in range(slot + 1, min(slot + 1 + ep.n_followers, end)):
        eg.fol_vid[b, n] = st.vid[b, lane, j]
        eg.fol_v[b, n] = st.v[b, lane, j] / 100.0
        n += 1
    eg.n_fol[b] = n


@kernel
def frame_from_row(row, follower_gap, follower_v, has_follower, src, scale, low, high, out):
    """One observation frame into `out` (F,): the one builder of every observation (the env's
    ego here, `control.policy.observations_from_rows` for the fleet env, the board, string
    stability and the highway bridge). row: a control row (N_OBS,) float64 SI; the vehicle
    behind it: its gap follower_gap (m) and speed follower_v (m/s), used only if has_follower;
    src, scale, low, high: `control.observation.plan`. Each feature is its source (a row column
    or a derived SRC_*) divided by its scale and clipped to [low, high]."""
    for f in range(src.shape[0]):
        s = src[f]
        if s >= 0:
            value = row[s]
        elif s == SRC_DV:
            value = row[_V_LEADER] - row[_V]
        elif not has_follower:
            value = 0.0
        elif s == SRC_FOLLOWER_GAP:
            value = follower_gap
        elif s == SRC_FOLLOWER_V:
            value = follower_v
        else:
            value = 1.0
        out[f] = min(max(value / scale[f], low[f]), high[f])


@kernel
def frames_from_rows(rows, follower_gap, follower_v, has_follower, src, scale, low, high, out):
    """`frame_from_row` for each of K rows (K, N_OBS) into out (K, F)."""
    for k in range(rows.shape[0]):
        frame_from_row(rows[k], follower_gap[k], follower_v[k], has_follower[k], src, scale,
                       low, high, out[k])


@kernel
def write_frame(st, kp, eg, ep, b, out):
    """One observation frame of the ego of b into `out` (F,) float32 (`frame_from_row`, with
    the vehicle right behind it read from the state)."""
    lane, slot = eg.lane[b], eg.slot[b]
    has_f = slot + 1 < st.head[b, lane] + st.count[b, lane]
    gap = v = 0.0
    if has_f:
        gap = (st.x[b, lane, slot] - st.x[b, lane, slot + 1] - kp.d) / 100.0
        v = st.v[b, lane, slot + 1] / 100.0
    frame_from_row(eg.row[b], gap, v, has_f, ep.src, ep.scale, ep.low, ep.high, out)


@kernel
def begin_episodes(st, kp, eg, ep, mask):
    """Start the episodes of the realisations with mask[b] (ego id already set): locate the egos,
    fill all frames with the first one, remember the followers, zero the counters. Returns the
    first b whose ego is not on the road, or -1."""
    width = ep.src.shape[0]
    for b in range(mask.shape[0]):
        if not mask[b]:
            continue
        eg.lane[b] = -1
        if not locate_ego(st, kp, eg, b):
            return b
        frames = eg.obs.shape[1] // width
        write_frame(st, kp, eg, ep, b, eg.obs[b, (frames - 1) * width:])
        for k in range(frames - 1):
            eg.obs[b, k * width:(k + 1) * width] = eg.obs[b, (frames - 1) * width:]
        remember_followers(st, eg, ep, b)
        eg.v_ref[b] = np.nan
        eg.min_merge[b] = np.inf
        eg.capped_seen[b] = st.capped[b]
        eg.steps[b] = 0
        eg.interventions[b] = 0
        eg.capped[b] = 0
        eg.override[b] = 0.0
        road_measures(st, kp, b, ep.stretch_lo, ep.stretch_hi, ep.x_count, eg.measures[b])
        eg.measures[b, 0] = 0.0                      # nothing passed in a step not yet made
        eg.queued_seen[b] = eg.measures[b, M_QUEUED]
        eg.terms[b, :] = 0.0
        eg.reward[b] = 0.0
        eg.terminated[b] = False
        eg.truncated[b] = False
    return -1


@kernel
def measure_terms(st, eg, ep, b, v_before):
    """Local reward terms (`reward.LOCAL_TERMS`) of the step the ego of b just made, into
    eg.terms[b]: gathers the merge-zone reference speed and the followers' speed drops (m/s)."""
    row = eg.row[b]
    v = row[_V]
    x = ep.x_on + row[_X_REL]
    in_zone = ep.zone_lo <= x <= ep.zone_hi
    if in_zone and np.isnan(eg.v_ref[b]):
        eg.v_ref[b] = v_before
    if in_zone:
        eg.min_merge[b] = min(eg.min_merge[b], v)
    drops = 0.0
    for k in range(eg.n_fol[b]):
        v_now = follower_speed(st, b, eg.fol_vid[b, k], eg.lane[b], eg.slot[b], eg.n_fol[b])
        if v_now >= 0:
            drops += max(0.0, eg.fol_v[b, k] - v_now / 100.0)
    v_lane = ep.v_free if row[C_LANE] == MAIN else ep.v_free_on
    write_local_terms(eg.terms[b], v, v_before, eg.v_ref[b], in_zone, drops, row[_GAP],
                      eg.override[b], ep.v_free, ep.a_max, ep.band_lo, ep.band_hi, v_lane)


@kernel
def ego_step(st, kp, noise, rec, active, accel, eg, ep):
    """One env step of every realisation: the ego of b requests accel[b] (m/s², through
    (C2)-(C3) in the step), all realisations advance one step, then per realisation the ego is
    found again, its reward terms and their weighted sum measured, its frames shifted and the
    new one appended, and `terminated` / `truncated` set."""
    n = eg.vid.shape[0]
    v_before = np.empty(n)
    for b in range(n):
        v_before[b] = eg.row[b, _V]
        if eg.present[b]:
            st.a_ext[b, eg.lane[b], eg.slot[b]] = accel[b]
            eg.override[b] = row_override_mps(eg.row[b], accel[b], kp)
    advance(st, kp, noise, rec, 1, active)
    width = ep.src.shape[0]
    for b in range(n):
        if not active[b] or not eg.present[b]:
            continue
        eg.steps[b] += 1
        capped = st.capped[b] - eg.capped_seen[b]
        eg.capped_seen[b] = st.capped[b]
        eg.capped[b] = capped
        eg.interventions[b] += capped
        eg.terms[b, :] = 0.0
        road_measures(st, kp, b, ep.stretch_lo, ep.stretch_hi, ep.x_count, eg.measures[b])
        write_system_terms(eg.terms[b], eg.measures[b], eg.queued_seen[b], ep.per_vehicle,
                           ep.v_free)
        eg.queued_seen[b] = eg.measures[b, M_QUEUED]
        if locate_ego(st, kp, eg, b):
            eg.terminated[b] = False
            eg.truncated[b] = eg.steps[b] >= ep.max_steps
            measure_terms(st, eg, ep, b, v_before[b])
            size = eg.obs.shape[1]
            for k in range(size - width):                # drop the oldest frame, in place
                eg.obs[b, k] = eg.obs[b, k + width]
            write_frame(st, kp, eg, ep, b, eg.obs[b, size - width:])
            remember_followers(st, eg, ep, b)
        else:
            eg.terminated[b] = True
            eg.truncated[b] = False
            eg.terms[b, R_SAFETY] = safety(eg.override[b], ep.a_max)
        eg.reward[b] = weighted_sum(ep.weights, eg.terms[b])


@kernel
def info_columns(row, override, measures, min_merge, capped, interventions, vid, steps, t,
                 warmup_steps, n_warm, max_minutes, floats, ints):
    """Fill floats (len(INFO_FLOATS), N) and ints (len(INFO_INTS), N) with the info scalars of
    every ego, in one call, from `EgoState` fields (passed one by one: unboxing the whole
    NamedTuple costs more than the work). t is the realisations' step counter (s),
    warmup_steps the traffic's start (s), n_warm and max_minutes bound the recorded minutes.
    time_headway is `reward.time_headway`, NaN when undefined; min_speed_merge NaN before the
    merge zone."""
    for i in range(vid.shape[0]):
        floats[F_OVERRIDE, i] = override[i]
        floats[F_SPEED, i] = measures[i, M_SPEED]
        floats[F_V, i] = row[i, _V]
        floats[F_X_REL, i] = row[i, _X_REL]
        floats[F_HEADWAY, i] = time_headway(row[i, _GAP], row[i, _V])
        floats[F_MIN_MERGE, i] = np.nan if min_merge[i] == np.inf else min_merge[i]
        ints[I_CAPPED, i] = capped[i]
        ints[I_PASSED, i] = int(measures[i, M_PASSED])
        ints[I_QUEUED, i] = int(measures[i, M_QUEUED])
        ints[I_TOTAL, i] = interventions[i]
        ints[I_VID, i] = vid[i]
        ints[I_LANE, i] = int(row[i, _LANE])
        ints[I_T, i] = steps[i]
        ints[I_TRAFFIC_T, i] = t[i] - warmup_steps
        ints[I_MINUTES, i] = min(max(t[i] - n_warm, 0) // 60, max_minutes)
