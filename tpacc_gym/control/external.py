"""External control (docs/model.md#external-vehicles): observations of externally controlled
vehicles and the accelerations they are given, for every realisation of a batch at once.

Each step: `gather_external` writes one observation row per external vehicle (after the step's
merges, so it shows what the next update will react to) and where that vehicle sits; a policy maps
the rows to accelerations (m/s²); `apply_external` writes them into the state; the next `advance`
puts them through (C2)–(C3). Layout of a row: `OBS_FIELDS` (float64, SI units).
"""

from __future__ import annotations

from tpacc_gym.core._jit import kernel
from tpacc_gym.core.kk import INF
from tpacc_gym.core.onramp import adapted_speed
from tpacc_gym.core.state import HISTORY_STEPS, MAIN, RAMP, VTYPE_EXTERNAL
from tpacc_gym.core.step import advance, gap_and_safe_speed, main_ahead_count, speed_inputs

# One observation row of an externally controlled vehicle: names, in column order, with units.
OBS_FIELDS = (
    "v",             # m/s, own speed
    "gap",           # m, the gap the laws (A4, C1, C4) use: leader in the lane, (B1)'s g⁺ in the
                     #    merging region, NO_LEADER_GAP_M with no leader
    "v_leader",      # m/s, the speed they adapt to (leader, (B1)'s v̂⁺; v_free with no leader);
                     #    v_leader_lagK below: the same quantity K s ago
    "v_safe",        # m/s, the safe speed v_s (A7) that caps the next speed
    "x_rel_merge",   # m, x − x_on (negative upstream of the merging region)
    "lane",          # 0 main road, 1 on-ramp lane
    "in_merge",      # 1 inside [x_on, x_on + L_m], else 0
    "other_dx",      # m, position of the nearest vehicle of the other lane minus own position
    "other_v",       # m/s, its speed
    "has_other",     # 1 if there is such a vehicle, else 0 (other_dx = other_v = 0)
) + tuple(f"v_leader_lag{k}" for k in range(1, HISTORY_STEPS))   # m/s, leader's speed k s ago
OBS_INDEX = {name: i for i, name in enumerate(OBS_FIELDS)}
N_OBS = len(OBS_FIELDS)
# Column of each field (numba reads these module constants as compile-time integers).
(C_V, C_GAP, C_V_LEADER, C_V_SAFE, C_X_REL, C_LANE, C_IN_MERGE, C_OTHER_DX, C_OTHER_V,
 C_HAS_OTHER) = range(10)
C_LAG1 = C_HAS_OTHER + 1       # v_leader_lag1; lag k sits at C_LAG1 + k − 1
assert OBS_FIELDS[C_HAS_OTHER] == "has_other" and OBS_FIELDS[C_LAG1] == "v_leader_lag1"
# Where a row's vehicle is: realisation, lane, slot, vehicle id.
WHERE_FIELDS = ("batch", "lane", "slot", "vid")
# "No leader" gap in observations, m (INF cm / 100).
NO_LEADER_GAP_M = INF / 100.0


@kernel
def nearest_other(st, b, lane, x):
    """Nearest vehicle of the other lane: for the main road the on-ramp vehicle closest in x,
    for the on-ramp the "+" vehicle (nearest main-road vehicle with x⁺ ≥ x). Returns
    (found, x_other, v_other) in cm, cm/s."""
    if lane == RAMP:
        p = main_ahead_count(st, b, x)
        if p == 0:
            return False, 0, 0
        j = st.head[b, MAIN] + p - 1
        return True, st.x[b, MAIN, j], st.v[b, MAIN, j]
    best = -1
    best_d = INF
    h = st.head[b, RAMP]
    for i in range(st.count[b, RAMP]):
        d = abs(st.x[b, RAMP, h + i] - x)
        if d < best_d:
            best_d = d
            best = h + i
    if best < 0:
        return False, 0, 0
    return True, st.x[b, RAMP, best], st.v[b, RAMP, best]


@kernel
def write_observation(st, b, lane, i, kp, row):
    """Fill `row` (N_OBS,) with the observation of vehicle i of a lane."""
    j = st.head[b, lane] + i
    g, vs_self = gap_and_safe_speed(st, b, lane, i, kp)
    g_l, vs_l = gap_and_safe_speed(st, b, lane, max(i - 1, 0), kp)
    g_law, v_l, v_s = speed_inputs(st, b, lane, i, kp, g, vs_self, g_l, vs_l)
    x = st.x[b, lane, j]
    row[C_V] = st.v[b, lane, j] / 100.0
    row[C_GAP] = g_law / 100.0
    row[C_V_LEADER] = v_l / 100.0
    row[C_V_SAFE] = v_s / 100.0
    row[C_X_REL] = (x - kp.x_on) / 100.0
    row[C_LANE] = lane
    row[C_IN_MERGE] = 1.0 if kp.x_on <= x <= kp.merge_end else 0.0
    found, x_o, v_o = nearest_other(st, b, lane, x)
    row[C_OTHER_DX] = (x_o - x) / 100.0 if found else 0.0
    row[C_OTHER_V] = v_o / 100.0 if found else 0.0
    row[C_HAS_OTHER] = 1.0 if found else 0.0
    hist = st.v_hist.shape[2]
    t = st.t[b]
    b1 = lane == RAMP and row[C_IN_MERGE] == 1.0 and kp.av_merge_b1 == 1      # switch S2
    for k in range(1, hist):
        if b1 and found:               # (B1): v̂⁺ of the "+" vehicle k s ago
            plus = main_ahead_count(st, b, x) - 1 + st.head[b, MAIN]
            v_hat = adapted_speed(st.v_hist[b, MAIN, (t - k) % hist, plus], kp)
            row[C_LAG1 + k - 1] = v_hat / 100.0
        elif i > 0 and not b1:
            row[C_LAG1 + k - 1] = st.v_hist[b, lane, (t - k) % hist, j - 1] / 100.0
        else:
            row[C_LAG1 + k - 1] = row[C_V_LEADER]      # no leader (or the obstacle): v_leader


@kernel
def gather_external(st, kp, obs, where):
    """Observations of every external vehicle of every realisation, in order (realisation, main
    road then on-ramp, downstream first). Returns the number of rows; if it exceeds the buffer,
    returns minus the number needed and writes only what fits."""
    n = 0
    for b in range(st.x.shape[0]):
        for lane in (MAIN, RAMP):
            h = st.head[b, lane]
            for i in range(st.count[b, lane]):
                if st.vtype[b, lane, h + i] != VTYPE_EXTERNAL:
                    continue
                if n < obs.shape[0]:
                    write_observation(st, b, lane, i, kp, obs[n])
                    where[n, 0] = b
                    where[n, 1] = lane
                    where[n, 2] = h + i
                    where[n, 3] = st.vid[b, lane, h + i]
                n += 1
    return n if n <= obs.shape[0] else -n


@kernel
def apply_external(st, where, accel, n):
    """Set the requested accelerations (m/s²) of the first n rows of `where` (no checks)."""
    for k in range(n):
        st.a_ext[where[k, 0], where[k, 1], where[k, 2]] = accel[k]


@kernel
def control_advance(st, kp, noise, rec, active, where, accel, n, obs, where_out):
    """apply_external + one step of `advance` + gather_external in one kernel call (one numba
    dispatch instead of three: the per-step cost of envs). Returns what gather_external does."""
    apply_external(st, where, accel, n)
    advance(st, kp, noise, rec, 1, active)
    return gather_external(st, kp, obs, where_out)
