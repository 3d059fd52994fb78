"""The reward of every controlled vehicle (TPACC-OnRamp-v0's ego, the fleet env's AVs): named
terms, one formula each, one time headway, one safety override.

The reward of a step is Σ_k w_k · term_k with the weights `reward_weights` of the env config
(defaults `DEFAULT_WEIGHTS`; the fleet env's `FLEET_DEFAULT_WEIGHTS`); every term is in
`info["rewards"]`. Units: speeds m/s, gaps m, times s; every term is dimensionless.

Local terms (what the vehicle itself does):
- efficiency = v / v_free − 1: the share of the step lost against driving at v_free. Summed over
  a trip of fixed length D it is D / v_free − T (minus the travel time T, s), so faster trips
  score higher (a plain v / v_free would sum to D / v_free whatever the speed);
- comfort = −(Δv / a_max)², Δv (m/s) the speed change of the 1 s step: no needless jerks;
- speed_dip = −max(0, v_ref − v) / v_free inside the merge zone (x_on − 500 m … end + 500 m),
  v_ref the speed on entering it, 0 outside: the paper's criterion, dips at the bottleneck
  (single-ego env only);
- disturbance = −Σ_f max(0, v_f,before − v_f) / v_free over the next `disturbance_followers`
  followers: the disturbance passed upstream (single-ego env only);
- headway = a band [τ_low, τ_high] (config `headway_band`, default [τ_safe, τ_G] = [1, 3] s: the
  KK safe time gap τ and the synchronization range G = k v τ, docs/model.md#human-drivers) inside
  which the time headway h is free: −(τ_low − h) / τ_low below it (tailgating), and above it
  −min(1, (h − τ_high) / τ_high) while the vehicle drives slower than its lane's free speed
  (v_free, v_free_on on the on-ramp) − 1 m/s (hanging back; at free speed a long gap is the
  traffic's, not the driver's); 0 where h is undefined;
- safety = −override / a_max, override (m/s) = how far the safe speed v_s (A7) had to cut the
  request: max(0, min(v_free, v + a) − v_s) with a the request on the 0.01 m/s² grid, clipped
  (docs/model.md#external-vehicles); proportional to the size of the override, not a count of caps.

System terms (of the road; `road_measures` counts them). In the fleet env the AVs of a road
share them: each of the N AVs on the road in a step gets 1/N of the road's terms, so a road's
return counts them once per step whatever the share of AVs (and copying them to every AV would
let them swamp the local terms at 20 %); the single ego gets them whole.
- throughput = (vehicles passing x_on + L_m + 500 m in the step) · 3600 / q_sum − 1: 0 on
  average when the road carries its whole demand q_sum = q_in + q_on (veh/h), −1 when nothing
  passes. It is a deficit, like every term (each is ≤ 0 on average), so that no vehicle gains
  by staying on the road longer: a positive reward per step would pay for lingering;
- queue = −(growth of the entrance queues in the step, vehicles) · 3600 / q_sum: a starved
  entrance (gaps too long to let the demand in) costs as much as the flow it turns away;
- bottleneck = −max(0, v_free − v̄) / v_free, v̄ the mean speed of the main-road vehicles in
  [x_on − 500 m, x_on + L_m] (0 with none): the speed drop at the bottleneck;
- breakdown = −1 while v̄ is below the breakdown criterion's 20 m/s (docs/model.md#observables),
else 0.

The kernels here are pure functions of scalars or read the traffic state; `control.episode`
(the ego) and `control.fleet` (every AV) gather their inputs each step.
"""

from __future__ import annotations

import math

import numpy as np

from tpacc_gym.control.external import C_GAP, C_LANE, C_V, C_V_SAFE, NO_LEADER_GAP_M
from tpacc_gym.core._jit import kernel
from tpacc_gym.core.acc_tpacc import grid_acceleration
from tpacc_gym.core.road import vehicles_due
from tpacc_gym.core.state import MAIN, RAMP

REWARD_TERMS = ("efficiency", "comfort", "speed_dip", "disturbance", "headway", "safety",
                "throughput", "queue", "bottleneck", "breakdown")
(R_EFFICIENCY, R_COMFORT, R_SPEED_DIP, R_DISTURBANCE, R_HEADWAY, R_SAFETY, R_THROUGHPUT,
 R_QUEUE, R_BOTTLENECK, R_BREAKDOWN) = range(10)
LOCAL_TERMS = REWARD_TERMS[:6]
SYSTEM_TERMS = REWARD_TERMS[6:]
# The terms the fleet env measures (speed_dip and disturbance need a per-vehicle history that
# only the single-ego env keeps; the system terms say the same for a whole fleet).
FLEET_TERMS = ("efficiency", "comfort", "headway", "safety") + SYSTEM_TERMS
DEFAULT_WEIGHTS = {"efficiency": 1.0, "comfort": 0.1, "speed_dip": 0.5, "disturbance": 0.5,
                   "headway": 0.5, "safety": 5.0, "throughput": 0.0, "queue": 0.0,
                   "bottleneck": 0.0, "breakdown": 0.0}
FLEET_DEFAULT_WEIGHTS = {"efficiency": 1.0, "comfort": 0.1, "speed_dip": 0.0,
                         "disturbance": 0.0, "headway": 0.5, "safety": 20.0, "throughput": 1.0,
                         "queue": 1.0, "bottleneck": 1.0, "breakdown": 1.0}
# Below this speed (m/s) a time headway is not defined (a standing or crawling vehicle).
HEADWAY_MIN_SPEED_MPS = 1.0
# The default headway band [τ_safe, τ_G], s: KK's safe time gap τ = 1 s and G = k v τ, k = 3.
DEFAULT_HEADWAY_BAND = (1.0, 3.0)
# Slower than v_free by more than this (m/s), a headway above the band counts as hanging back.
HANG_BACK_SLACK_MPS = 1.0
# The bottleneck stretch of `road_measures`, m relative to x_on and to the merge end, and the
# point downstream where the throughput is counted, m after the merge end.
BOTTLENECK_BEFORE_M = 500.0
THROUGHPUT_AFTER_M = 500.0
# Breakdown speed of the bottleneck stretch, m/s (the criterion's threshold,
# docs/model.md#observables).
BREAKDOWN_SPEED_MPS = 20.0
# Columns of `road_measures`' output, their one definition: vehicles passed, vehicles queued,
# mean speed (m/s, NaN with no vehicle) in the bottleneck stretch.
MEASURES = ("passed", "queued", "speed_mps")
M_PASSED, M_QUEUED, M_SPEED = (MEASURES.index(k) for k in ("passed", "queued", "speed_mps"))
N_MEASURES = len(MEASURES)


@kernel
def time_headway(gap_m, v_mps):
    """Time headway g / v (s); NaN when v ≤ HEADWAY_MIN_SPEED_MPS or there is no leader (gap of
    at least half NO_LEADER_GAP_M)."""
    if v_mps > HEADWAY_MIN_SPEED_MPS and gap_m < NO_LEADER_GAP_M / 2:
        return gap_m / v_mps
    return math.nan


@kernel
def efficiency(v_mps, v_free_mps):
    """v / v_free − 1 (≤ 0 below v_free)."""
    return v_mps / v_free_mps - 1.0


@kernel
def comfort(v_mps, v_before_mps, a_max_mps2):
    """−(Δv / a_max)², Δv the speed change of the 1 s step (m/s)."""
    return -((v_mps - v_before_mps) / a_max_mps2) ** 2


@kernel
def speed_dip(v_mps, v_ref_mps, in_zone, v_free_mps):
    """−max(0, v_ref − v) / v_free inside the merge zone, else 0."""
    return -max(0.0, v_ref_mps - v_mps) / v_free_mps if in_zone else 0.0


@kernel
def disturbance(drops_mps, v_free_mps):
    """−(summed speed drops of the followers, m/s) / v_free."""
    return -drops_mps / v_free_mps


@kernel
def headway(h_s, v_mps, v_free_mps, band_lo_s, band_hi_s):
    """The headway band: −(τ_lo − h)/τ_lo below it; above it −min(1, (h − τ_hi)/τ_hi) while
    v < v_free − HANG_BACK_SLACK_MPS; 0 inside it and where h is NaN (undefined)."""
    if math.isnan(h_s):
        return 0.0
    if h_s < band_lo_s:
        return -(band_lo_s - h_s) / band_lo_s
    if h_s > band_hi_s and v_mps < v_free_mps - HANG_BACK_SLACK_MPS:
        return -min(1.0, (h_s - band_hi_s) / band_hi_s)
    return 0.0


@kernel
def safety(override_mps, a_max_mps2):
    """−override / a_max: the safe speed's cut of the request (m/s) in units of a_max."""
    return -override_mps / a_max_mps2


@kernel
def override_mps(v_mps, v_safe_mps, lane, accel_mps2, kp):
    """How far (m/s) the safe speed v_safe will cut the request accel (m/s²) of a vehicle with
    speed v (docs/model.md#external-vehicles: (C2) grid and clip, (C3) cap by v_free and v_s), from
    its control row before the step: max(0, min(v_free, v + a) − v_s), exactly as the core caps."""
    v = int(round(v_mps * 100.0))
    v_s = int(round(v_safe_mps * 100.0))
    v_free = kp.v_free if lane == MAIN else kp.v_free_on
    want = min(v_free, v + grid_acceleration(accel_mps2, kp.ext_a_max, kp.ext_b_max))
    if v_s < want:
        return (max(0, want) - max(0, v_s)) / 100.0
    return 0.0


@kernel
def row_override_mps(row, accel_mps2, kp):
    """`override_mps` of a control row (`external.OBS_FIELDS`) and its request."""
    return override_mps(row[C_V], row[C_V_SAFE], int(row[C_LANE]), accel_mps2, kp)


@kernel
def write_local_terms(out, v, v_before, v_ref, in_zone, drops, gap, override, v_free, a_max,
                      band_lo, band_hi, v_free_lane):
    """The local terms of one step into out[:6] (REWARD_TERMS order, SI inputs); v_free_lane:
    the free speed of the vehicle's lane (v_free, or v_free_on on the on-ramp), for the
    headway band's exemption at free speed."""
    out[R_EFFICIENCY] = efficiency(v, v_free)
    out[R_COMFORT] = comfort(v, v_before, a_max)
    out[R_SPEED_DIP] = speed_dip(v, v_ref, in_zone, v_free)
    out[R_DISTURBANCE] = disturbance(drops, v_free)
    out[R_HEADWAY] = headway(time_headway(gap, v), v, v_free_lane, band_lo, band_hi)
    out[R_SAFETY] = safety(override, a_max)


@kernel
def road_measures(st, kp, b, lo_cm, hi_cm, x_count_cm, out):
    """After a step of realisation b, into out (N_MEASURES,): main-road vehicles that passed
    x_count (cm) in it, vehicles due but not yet entered (both lanes), and the mean speed (m/s)
    of the main-road vehicles in [lo, hi] cm (NaN with none)."""
    h = st.head[b, MAIN]
    passed = 0
    v_sum = 0
    n = 0
    for j in range(h, h + st.count[b, MAIN]):
        x = st.x[b, MAIN, j]
        if st.x_prev[b, MAIN, j] < x_count_cm <= x:
            passed += 1
        if lo_cm <= x <= hi_cm:
            v_sum += st.v[b, MAIN, j]
            n += 1
    t = st.t[b]
    queued = (vehicles_due(kp.q_in, t) - st.entered[b, MAIN]
              + vehicles_due(kp.q_on, t - kp.n_warm) - st.entered[b, RAMP])
    out[M_PASSED] = passed
    out[M_QUEUED] = max(queued, 0)
    out[M_SPEED] = v_sum / 100.0 / n if n > 0 else math.nan


@kernel
def write_system_terms(out, measures, queued_before, per_vehicle, v_free):
    """The system terms of one step into out[6:] from `road_measures` (measures) and the queue
    before the step; per_vehicle = 3600 / q_sum (s/veh), the flow unit."""
    out[R_THROUGHPUT] = measures[M_PASSED] * per_vehicle - 1.0
    out[R_QUEUE] = -(measures[M_QUEUED] - queued_before) * per_vehicle
    v = measures[M_SPEED]
    if math.isnan(v):
        out[R_BOTTLENECK] = 0.0
        out[R_BREAKDOWN] = 0.0
    else:
        out[R_BOTTLENECK] = -max(0.0, v_free - v) / v_free
        out[R_BREAKDOWN] = -1.0 if v < BREAKDOWN_SPEED_MPS else 0.0


@kernel
def fleet_terms(old_rows, new_rows, next_index, override, roads, measures, queued_before,
                weights, v_free, v_free_on, a_max, band_lo, band_hi, per_vehicle, terms, reward):
    """Reward terms (K, 10) and rewards (K,) of the K AVs of old_rows after a step: each one's
    local terms from its old row and its new one (new_rows[next_index[k]]; next_index -1: it
    left the road, only its safety and system terms count), and its share of the system terms
    of its road (roads[k]): the road's terms from `road_measures` (measures (B, N_MEASURES))
    and the queues before the step, divided by the number of the road's AVs in old_rows."""
    n_roads = measures.shape[0]
    system = np.zeros((n_roads, terms.shape[1]))
    share = np.zeros(n_roads)
    for k in range(old_rows.shape[0]):
        share[roads[k]] += 1.0
    for b in range(n_roads):
        write_system_terms(system[b], measures[b], queued_before[b], per_vehicle, v_free)
        if share[b] > 0:
            system[b] /= share[b]                  # split among the road's AVs
    for k in range(old_rows.shape[0]):
        terms[k, :] = system[roads[k]]
        j = next_index[k]
        if j >= 0:
            v = new_rows[j, C_V]
            terms[k, R_EFFICIENCY] = efficiency(v, v_free)
            terms[k, R_COMFORT] = comfort(v, old_rows[k, C_V], a_max)
            v_lane = v_free if new_rows[j, C_LANE] == MAIN else v_free_on
            terms[k, R_HEADWAY] = headway(time_headway(new_rows[j, C_GAP], v), v, v_lane,
                                          band_lo, band_hi)
        terms[k, R_SAFETY] = safety(override[k], a_max)
        reward[k] = weighted_sum(weights, terms[k])


@kernel
def weighted_sum(weights, terms):
    """Σ_k weights[k] · terms[k]: the reward."""
    total = 0.0
    for k in range(weights.shape[0]):
        total += weights[k] * terms[k]
    return total


def weight_vector(weights: dict) -> np.ndarray:
    """The weights of a config (dict by term) as an array in REWARD_TERMS order (missing: 0)."""
    return np.array([weights.get(t, 0.0) for t in REWARD_TERMS], np.float64)


def stretch_cm(kp) -> tuple[int, int, int]:
    """(lo, hi, x_count) of `road_measures` on a road (kernel params, cm). On a road ending
    less than 500 m + v_free · 1 s after the merge the throughput is counted v_free · 1 s + 1 cm
    before its end: a vehicle crossing that point in a step is still on the road after it (the
    step removes vehicles beyond the end before the road is measured)."""
    x_count = min(int(kp.merge_end + round(THROUGHPUT_AFTER_M * 100)),
                  int(kp.length) - int(kp.v_free) - 1)
    return int(kp.x_on - round(BOTTLENECK_BEFORE_M * 100)), int(kp.merge_end), x_count
