"""The ego's reward (TPACC-OnRamp-v0): named terms, one formula each, and one time headway.

The reward of a step is Σ_k w_k · term_k with the weights `reward_weights` of the env config
(default `DEFAULT_WEIGHTS`); every term is in `info["rewards"]`. Units: speeds m/s, gaps m,
times s; every term is dimensionless.

- efficiency = v / v_free: moving is the point;
- comfort = −(Δv / a_max)², Δv (m/s) the speed change of the 1 s step: no needless jerks;
- speed_dip = −max(0, v_ref − v) / v_free inside the merge zone (x_on − 500 m … end + 500 m),
  v_ref the ego's speed on entering it, 0 outside: the paper's criterion, dips at the bottleneck;
- disturbance = −Σ_f max(0, v_f,before − v_f) / v_free over the next `disturbance_followers`
  followers: the disturbance the ego passes upstream (string stability in traffic);
- headway = −max(0, h − headway_max) / headway_max with h the time headway `time_headway`
  (0 where h is undefined): hanging back is not free;
- safety = −(safety interventions of the step): the safe speed v_s (A7) had to cap the request.

The kernels here are pure functions of scalars; `control.episode` gathers their inputs for each
ego every step. `time_headway` is also what the envs' infos report.
"""

from __future__ import annotations

import math

import numpy as np

from tpacc_gym.control.external import NO_LEADER_GAP_M
from tpacc_gym.core._jit import kernel

REWARD_TERMS = ("efficiency", "comfort", "speed_dip", "disturbance", "headway", "safety")
R_EFFICIENCY, R_COMFORT, R_SPEED_DIP, R_DISTURBANCE, R_HEADWAY, R_SAFETY = range(6)
DEFAULT_WEIGHTS = {"efficiency": 1.0, "comfort": 0.1, "speed_dip": 0.5,
                   "disturbance": 0.5, "headway": 0.5, "safety": 1.0}
# Below this speed (m/s) a time headway is not defined (a standing or crawling vehicle).
HEADWAY_MIN_SPEED_MPS = 1.0


@kernel
def time_headway(gap_m, v_mps):
    """Time headway g / v (s); NaN when v ≤ HEADWAY_MIN_SPEED_MPS or there is no leader (gap of
    at least half NO_LEADER_GAP_M)."""
    if v_mps > HEADWAY_MIN_SPEED_MPS and gap_m < NO_LEADER_GAP_M / 2:
        return gap_m / v_mps
    return math.nan


@kernel
def efficiency(v_mps, v_free_mps):
    """v / v_free."""
    return v_mps / v_free_mps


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
def headway(h_s, headway_max_s):
    """−max(0, h − headway_max) / headway_max; 0 where h is NaN (undefined)."""
    if math.isnan(h_s):
        return 0.0
    return -max(0.0, h_s - headway_max_s) / headway_max_s


@kernel
def safety(interventions):
    """−(safety interventions of the step)."""
    return -float(interventions)


@kernel
def write_terms(out, v, v_before, v_ref, in_zone, drops, gap, interventions, v_free, a_max,
                headway_max):
    """All terms of one step into out (6,), REWARD_TERMS order (SI inputs)."""
    out[R_EFFICIENCY] = efficiency(v, v_free)
    out[R_COMFORT] = comfort(v, v_before, a_max)
    out[R_SPEED_DIP] = speed_dip(v, v_ref, in_zone, v_free)
    out[R_DISTURBANCE] = disturbance(drops, v_free)
    out[R_HEADWAY] = headway(time_headway(gap, v), headway_max)
    out[R_SAFETY] = safety(interventions)


@kernel
def weighted_sum(weights, terms):
    """Σ_k weights[k] · terms[k]: the reward."""
    total = 0.0
    for k in range(weights.shape[0]):
        total += weights[k] * terms[k]
    return total


def weight_vector(weights: dict) -> np.ndarray:
    """The weights of a config (dict by term) as an array in REWARD_TERMS order."""
    return np.array([weights[t] for t in REWARD_TERMS], np.float64)


def time_headways(gap_m: np.ndarray, v_mps: np.ndarray) -> np.ndarray:
    """`time_headway` of arrays (s, NaN where undefined)."""
    gap, v = np.asarray(gap_m, float), np.asarray(v_mps, float)
    out = np.full(np.broadcast(gap, v).shape, np.nan)
    np.divide(gap, v, out=out, where=(v > HEADWAY_MIN_SPEED_MPS) & (gap < NO_LEADER_GAP_M / 2))
    return out
