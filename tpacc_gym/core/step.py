"""The one orchestrator of a time step (docs/model.md, "Order of one time step").

`advance` runs `n_steps` steps of every realisation of a batch: safe speeds of all vehicles, new
speeds of all vehicles from the old state (parallel update), move, exit, entrances, merges; it
consumes each realisation's noise stream in the documented order and accumulates the observables of
`Recorders` during the observation period (t ≥ n_warm).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tpacc_gym.core._jit import kernel
from tpacc_gym.core.acc_tpacc import automated_new_speed, grid_acceleration, law_acceleration
from tpacc_gym.core.kk import INF, anticipated_leader_speed, kk_new_speed, safe_speed
from tpacc_gym.core.onramp import adaptation_target, apply_merges
from tpacc_gym.core.params import S1_B_MAX, S1_FLOOR
from tpacc_gym.core.road import remove_exited, try_enter, vehicles_due
from tpacc_gym.core.state import (
    MAIN,
    RAMP,
    VTYPE_ACC,
    VTYPE_EXTERNAL,
    VTYPE_HUMAN,
    VTYPE_TPACC,
)


class NoiseBuffers(NamedTuple):
    """Per-realisation streams of U[0, 1) numbers (filled by `noise.NoiseStreams`)."""

    values: np.ndarray   # (B, K) float64
    cursor: np.ndarray   # (B,) int64, next number to use
    filled: np.ndarray   # (B,) int64, numbers valid in values[b, :filled[b]]


# Columns of `Recorders.traffic`, one row per realisation, summed over the observation period:
# automated-vehicle steps (ACC, TPACC and external alike), those whose next speed the safe speed
# capped below the law's or the request's min(v_free, v + a) (C3), the summed override
# min(v_free, v + a) − v_new of the capped steps (cm/s), the entrance queues (vehicles due but
# not entered, after each step's entrances) summed over steps (vehicle-s), their maxima, the
# first second of observation at whose end a lane had a queue (−1: never), and the queue left
# by the warm-up (after the first observation step's entrances).
TRAFFIC_FIELDS = ("av_steps", "av_capped", "av_override_cms", "queue_sum_main",
                  "queue_sum_ramp", "queue_max_main", "queue_max_ramp", "queue_start_main",
                  "queue_start_ramp", "queue_initial_main", "queue_initial_ramp",
                  "av_floored", "av_floor_lift_cms")
T_AV_STEPS, T_AV_CAPPED, T_AV_OVERRIDE = 0, 1, 2
T_QSUM, T_QMAX, T_QSTART, T_QINIT = 3, 5, 7, 9          # + lane (MAIN 0, RAMP 1)
# AV-steps in which the follower floor of S1 "a_floor" raised the next speed, and the summed
# raise (cm/s) (docs/model.md#model-switches)
T_AV_FLOORED, T_AV_FLOOR_LIFT = 11, 12


class Recorders(NamedTuple):
    """Observables accumulated during the observation period; zero-size arrays switch one off
    (except `traffic`, which is always kept).

    Detector and map times count from the end of the warm-up; sums are of speeds in cm/s.
    """

    det_pos: np.ndarray     # (D,) int64, detector positions on the main road, ascending, cm
    det_count: np.ndarray   # (B, M, D) int64, vehicles passing per minute
    det_vsum: np.ndarray    # (B, M, D) int64, their summed speeds
    map_dt: int             # s per time bin of the speed map
    map_dx: int             # cm per space bin
    map_vsum: np.ndarray    # (B, TB, XB) int64, summed speeds of vehicle-steps per cell
    map_count: np.ndarray   # (B, TB, XB) int64, vehicle-steps per cell
    traj: np.ndarray        # (R, 6) int64 rows [t, vid, lane, x, v, vtype] of realisation 0
    traj_n: np.ndarray      # (1,) int64, rows used
    traffic: np.ndarray     # (B, len(TRAFFIC_FIELDS)) int64, see TRAFFIC_FIELDS


@kernel
def next_uniform(noise, b):
    """Take the next number of realisation b's stream."""
    c = noise.cursor[b]
    if c >= noise.filled[b]:
        raise ValueError("noise stream exhausted: refill before advancing")
    noise.cursor[b] = c + 1
    return noise.values[b, c]


@kernel
def gap_and_safe_speed(st, b, lane, i, kp):
    """Gap to the leader (cm) and safe speed v^(safe) (A8) of vehicle i of a lane."""
    j = st.head[b, lane] + i
    if i > 0:
        g = st.x[b, lane, j - 1] - st.x[b, lane, j] - kp.d
        return g, safe_speed(g, st.v[b, lane, j - 1], kp.b)
    if lane == RAMP:                     # end-of-lane obstacle, rear at x_on + L_m, v = 0
        g = kp.merge_end - st.x[b, lane, j]
        return g, safe_speed(g, 0, kp.b)
    return INF, INF                      # free road ahead of the first main-road vehicle


@kernel
def lane_safe_speeds(st, b, lane, kp, gap, v_safe):
    """Gaps and safe speeds of every vehicle of a lane, into scratch."""
    for i in range(st.count[b, lane]):
        gap[lane, i], v_safe[lane, i] = gap_and_safe_speed(st, b, lane, i, kp)


@kernel
def main_ahead_count(st, b, x):
    """Number of main-road vehicles at positions ≥ x (binary search; the lane is sorted)."""
    lo = 0
    hi = st.count[b, MAIN]
    h = st.head[b, MAIN]
    while lo < hi:
        mid = (lo + hi) // 2
        if st.x[b, MAIN, h + mid] >= x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@kernel
def leader_speed_drop(vtype_l, kp):
    """Speed drop (cm/s per step) that (A11) anticipates for a leader of type vtype_l: aτ for a
    human (docs/model.md), max(aτ, b_max τ) for an automated or external leader, which can
    brake at b_max (docs/model.md, "Followers of automated vehicles")."""
    if vtype_l == VTYPE_HUMAN or kp.av_s1 != S1_B_MAX:      # S1 "a", "a_floor": aτ for all
        return kp.a
    if vtype_l == VTYPE_ACC:
        return max(kp.a, kp.acc_b_max)
    if vtype_l == VTYPE_TPACC:
        return max(kp.a, kp.tp_b_max)
    return max(kp.a, kp.ext_b_max)


@kernel
def follower_accel_limit(vtype, kp):
    """Largest speed gain (cm/s per step) of a vehicle of type vtype: aτ for a human (A1),
    a_max τ of its type otherwise (C2)."""
    if vtype == VTYPE_HUMAN:
        return kp.a
    if vtype == VTYPE_ACC:
        return kp.acc_a_max
    if vtype == VTYPE_TPACC:
        return kp.tp_a_max
    return kp.ext_a_max


@kernel
def follower_floor(v_safe_i, v_i, g_i, v_safe_f, g_f, v_f, a_f, v_free, a):
    """S1 "a_floor": the lowest next speed (cm/s) of vehicle i that keeps its follower f off it,
    ⌊f's largest next speed − g_f⌋⁺ (docs/model.md#model-switches). f's largest next speed is
    min(v_free, v_f + a_f, v_s,f), a_f its acceleration limit (`follower_accel_limit`), and its
    (A7) v_s,f = min(v_safe_f, g_f + v_i^(a)) is formed exactly as `speed_inputs` forms it, with
    aτ behind vehicle i (v_safe_i, v_i, g_i: i's own safe speed, speed and gap). Scalars
    only, cm and cm/s: the same rule taking the state and scratch arrays made a whole step six
    times slower (20 % TPACC, 32 realisations, measured), scalars keep it as cheap as the
    rest of the update."""
    v_a = anticipated_leader_speed(v_safe_i, v_i, g_i, a)
    v_s_f = min(v_safe_f, g_f + v_a)                                            # (A7), (A11)
    top = min(v_free, v_f + a_f, v_s_f)
    return max(0, top - g_f)


@kernel
def speed_inputs(st, b, lane, i, kp, g, v_safe_self, g_l, v_safe_l):
    """What vehicle i's speed update refers to: (g, v_ℓ, v_s) in cm and cm/s.

    g, v_safe_self: its gap and safe speed; g_l, v_safe_l: its leader's (unused for i = 0).
    (A7), (A11); the on-ramp end obstacle only through v_s; (B1) inside the merging region.
    """
    j = st.head[b, lane] + i
    v_free = kp.v_free if lane == MAIN else kp.v_free_on
    if i > 0:
        v_l = st.v[b, lane, j - 1]
        drop = leader_speed_drop(st.vtype[b, lane, j - 1], kp)
        v_s = min(v_safe_self, g + anticipated_leader_speed(v_safe_l, v_l, g_l, drop))  # (A7)
    elif lane == RAMP:
        v_s = min(v_safe_self, g + anticipated_leader_speed(INF, 0, INF, kp.a))
        g = INF
        v_l = v_free
    else:
        v_l = v_free
        v_s = INF
    if lane == RAMP and (kp.av_merge_b1 == 1 or st.vtype[b, lane, j] == VTYPE_HUMAN):
        x = st.x[b, lane, j]
        if kp.x_on <= x <= kp.merge_end:                                 # (B1), switch S2
            p = main_ahead_count(st, b, x)
            plus = st.head[b, MAIN] + max(p - 1, 0)
            g, v_l = adaptation_target(st.x[b, MAIN, plus], st.v[b, MAIN, plus], p > 0, x, kp)
    return g, v_l, v_s


@kernel
def lane_new_speeds(st, b, lane, kp, noise, rec, gap, v_safe, v_new, s_new):
    """New speed and S of every vehicle of a lane: (A1)–(A18) for humans, (C1)–(C4) otherwise.
    Counts the safe-speed caps of automated vehicles into rec.traffic during observation."""
    h = st.head[b, lane]
    v_free = kp.v_free if lane == MAIN else kp.v_free_on
    observed = st.t[b] >= kp.n_warm
    for i in range(st.count[b, lane]):
        j = h + i
        v = st.v[b, lane, j]
        i_l = max(i - 1, 0)
        g, v_l, v_s = speed_inputs(st, b, lane, i, kp, gap[lane, i], v_safe[lane, i],
                                   gap[lane, i_l], v_safe[lane, i_l])
        r1 = next_uniform(noise, b)
        r = next_uniform(noise, b)
        vtype = st.vtype[b, lane, j]
        if vtype == VTYPE_HUMAN:
            v_new[lane, i], s_new[lane, i] = kk_new_speed(v, g, v_l, v_s, st.s[b, lane, j],
                                                          v_free, r1, r, kp)
            continue
        a, a_max, b_max = law_acceleration(vtype, g, v, v_l, st.a_ext[b, lane, j], kp)
        a_grid = grid_acceleration(a, a_max, b_max)                           # (C2)
        v_law = automated_new_speed(v, a_grid, v_s, v_free)                   # (C3)
        floor = 0
        if kp.av_s1 == S1_FLOOR and i + 1 < st.count[b, lane]:               # S1 "a_floor"
            floor = follower_floor(v_safe[lane, i], v, gap[lane, i], v_safe[lane, i + 1],
                                   gap[lane, i + 1], st.v[b, lane, j + 1],
                                   follower_accel_limit(st.vtype[b, lane, j + 1], kp),
                                   v_free, kp.a)
        v_new[lane, i] = max(v_law, floor)                 # S1 "a_floor": floor ≤ v_s, v_free
        s_new[lane, i] = 0
        v_want = min(v_free, v + a_grid)
        if observed:
            rec.traffic[b, T_AV_STEPS] += 1
            if v_s < v_want:
                rec.traffic[b, T_AV_CAPPED] += 1
                rec.traffic[b, T_AV_OVERRIDE] += max(0, v_want) - v_law
            if floor > v_law:
                rec.traffic[b, T_AV_FLOORED] += 1
                rec.traffic[b, T_AV_FLOOR_LIFT] += floor - v_law
        if vtype == VTYPE_EXTERNAL and v_s < v_want:
            st.capped[b] += 1                                                # safety intervention


@kernel
def record_detectors(rec, b, minute, x_old, x_new, v):
    """Count a main-road vehicle moving x_old → x_new (cm) at each detector it passes."""
    pos = rec.det_pos
    for k in range(pos.shape[0]):
        if pos[k] > x_new:
            break
        if pos[k] > x_old:
            rec.det_count[b, minute, k] += 1
            rec.det_vsum[b, minute, k] += v


@kernel
def move_lane(st, b, lane, kp, rec, v_new, s_new, t_ob):
    """(A2) Move every vehicle of a lane with its new speed; record observables of the main road."""
    h = st.head[b, lane]
    minute = t_ob // 60
    det_on = lane == MAIN and t_ob >= 0 and minute < rec.det_count.shape[1]
    tbin = t_ob // rec.map_dt if rec.map_dt > 0 else 0
    map_on = lane == MAIN and t_ob >= 0 and tbin < rec.map_count.shape[1]
    traj_on = b == 0 and t_ob >= 0 and rec.traj.shape[0] > 0
    hist = (st.t[b] + 1) % st.v_hist.shape[2]
    for i in range(st.count[b, lane]):
        j = h + i
        x_old = st.x[b, lane, j]
        vn = v_new[lane, i]
        x_new = x_old + vn
        st.x_prev[b, lane, j] = x_old
        st.x[b, lane, j] = x_new
        st.v[b, lane, j] = vn
        st.s[b, lane, j] = s_new[lane, i]
        st.v_hist[b, lane, hist, j] = vn
        if det_on:
            record_detectors(rec, b, minute, x_old, x_new, vn)
        if map_on and x_new <= kp.length:
            xbin = min(x_new // rec.map_dx, rec.map_count.shape[2] - 1)
            rec.map_count[b, tbin, xbin] += 1
            rec.map_vsum[b, tbin, xbin] += vn
        if traj_on and x_new <= kp.length:
            n = rec.traj_n[0]
            if n < rec.traj.shape[0]:
                row = rec.traj[n]
                row[0] = t_ob + 1
                row[1] = st.vid[b, lane, j]
                row[2] = lane
                row[3] = x_new
                row[4] = vn
                row[5] = st.vtype[b, lane, j]
                rec.traj_n[0] = n + 1


@kernel
def enter_lane(st, b, lane, kp, noise, q, due, x_b, v_free, share):
    """Entrance of one lane; draws the type uniform only for a vehicle that enters."""
    if due - st.entered[b, lane] <= 0:
        return
    c = noise.cursor[b]
    if c >= noise.filled[b]:
        raise ValueError("noise stream exhausted: refill before advancing")
    next_id = st.entered[b, MAIN] + st.entered[b, RAMP]
    if try_enter(st, b, lane, due, x_b, v_free, q, kp.d, noise.values[b, c], share, kp.av_type,
                 next_id):
        noise.cursor[b] = c + 1


@kernel
def record_queue(rec, b, lane, queued, t_ob):
    """Add one step's entrance queue of a lane (vehicles) to rec.traffic: sum, maximum,
    t_ob (s of observation at the step's start) if it is the first step with a queue, and the
    queue itself if it is the first step of the observation."""
    rec.traffic[b, T_QSUM + lane] += queued
    rec.traffic[b, T_QMAX + lane] = max(rec.traffic[b, T_QMAX + lane], queued)
    if queued > 0 and rec.traffic[b, T_QSTART + lane] < 0:
        rec.traffic[b, T_QSTART + lane] = t_ob
    if t_ob == 0:
        rec.traffic[b, T_QINIT + lane] = queued


@kernel
def step_realisation(st, b, kp, noise, rec, gap, v_safe, v_new, s_new):
    """One step n → n+1 of realisation b (docs/model.md order)."""
    lane_safe_speeds(st, b, MAIN, kp, gap, v_safe)                      # 1. (A8)
    lane_safe_speeds(st, b, RAMP, kp, gap, v_safe)
    lane_new_speeds(st, b, MAIN, kp, noise, rec, gap, v_safe, v_new, s_new)  # 2. parallel
    lane_new_speeds(st, b, RAMP, kp, noise, rec, gap, v_safe, v_new, s_new)   #    update
    t_ob = st.t[b] - kp.n_warm
    move_lane(st, b, MAIN, kp, rec, v_new, s_new, t_ob)                 # 3. (A2)
    move_lane(st, b, RAMP, kp, rec, v_new, s_new, t_ob)
    remove_exited(st, b, kp.length)                                     # 4. exit
    n_next = st.t[b] + 1                                                # 5. entrances
    enter_lane(st, b, MAIN, kp, noise, kp.q_in, vehicles_due(kp.q_in, n_next), 0,
               kp.v_free, kp.share_in)
    enter_lane(st, b, RAMP, kp, noise, kp.q_on, vehicles_due(kp.q_on, n_next - kp.n_warm),
               kp.ramp_start, kp.v_free_on, kp.share_on)
    if t_ob >= 0:
        record_queue(rec, b, MAIN, vehicles_due(kp.q_in, n_next) - st.entered[b, MAIN], t_ob)
        record_queue(rec, b, RAMP, vehicles_due(kp.q_on, n_next - kp.n_warm)
                     - st.entered[b, RAMP], t_ob)
    st.t[b] = n_next
    apply_merges(st, b, kp)                                             # 6. (B2), (B3)


@kernel
def advance(st, kp, noise, rec, n_steps, active):
    """Run `n_steps` steps of every realisation b with active[b] (in place)."""
    cap = st.x.shape[2]
    gap = np.empty((2, cap), np.int64)
    v_safe = np.empty((2, cap), np.int64)
    v_new = np.empty((2, cap), np.int64)
    s_new = np.empty((2, cap), np.int64)
    for b in range(st.x.shape[0]):
        if not active[b]:
            continue
        for _ in range(n_steps):
            step_realisation(st, b, kp, noise, rec, gap, v_safe, v_new, s_new)
