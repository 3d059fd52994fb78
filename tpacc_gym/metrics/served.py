"""What traffic a run saw and served, and whether a P(B) point was throttled.

A low P(B) is only a good result when the road carried its demand: a controller that keeps long
gaps can hold the bottleneck in free flow by letting fewer vehicles onto the road (a queue grows
at the entrance), and a controller that requests too much can leave its car-following to the
safe speed (A8). Per realisation `served_traffic` gives, over the observation period:

- realised flow (veh/h, vehicles counted / observed time) at the breakdown detector and
  downstream of the merge (x_on + L_m + 500 m by default);
- mean speed (m/s, vehicle-weighted) at the breakdown detector;
- the largest entrance queue of each inflow (vehicles due by the regular arrivals but not yet
  on the road), when its first queue formed (s of observation), the vehicles the observation
  sees at the entrances (`due`: those due in it plus those the warm-up left waiting), and the
  mean entrance delay (s): the queue summed over the observation's steps (vehicle-s) per such
  vehicle (Little's law; a vehicle still waiting counts its wait so far, one left waiting by
  the warm-up only its wait within the observation);
- for automated or external vehicles: their vehicle-steps, the share whose next speed the
  safe speed capped (C3), and the mean override of a capped step (m/s).

`summarise_point` pools a point's realisations and applies `ThrottleRule`
(docs/model.md, "Served traffic and throttling").
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from tpacc_gym.core.params import check_number
from tpacc_gym.core.road import vehicles_due
from tpacc_gym.core.step import (
    T_AV_CAPPED,
    T_AV_OVERRIDE,
    T_AV_STEPS,
    T_QINIT,
    T_QMAX,
    T_QSTART,
    T_QSUM,
)

# Per-realisation columns of `served_traffic`, in the order sweeps write them.
SERVED_FIELDS = ("flow_detector_veh_h", "flow_down_veh_h", "demand_down_veh_h",
                 "speed_detector_mps", "queue_max_main", "queue_max_ramp",
                 "queue_start_main_s", "queue_start_ramp_s", "due",
                 "entrance_delay_s", "av_steps", "av_capped", "cap_share", "override_mps")
# Per-point columns of `summarise_point`.
POINT_FIELDS = ("realised_q_detector", "realised_q_sum", "demand_net", "queue_max",
                "entrance_delay_s", "speed_detector_mps", "cap_share", "override_mps",
                "throttled")


@dataclasses.dataclass(frozen=True)
class ThrottleRule:
    """When a P(B) point counts as throttled (a starved bottleneck, not a broken-down road).

    What breakdown explains is left out: the point is throttled when
    - in a realisation, the largest entrance queue of an inflow exceeds `queue_share` of the
      vehicles its observation sees at both entrances (`due`), unless it broke down and that
      inflow's first queue formed after the breakdown (the congestion reached the entrance: on the
      paper's road it never does within 30 min, so a queue there is a starved road whether or
      not the bottleneck broke down too), or
    - the realised flow downstream, averaged over all runs, is below `flow_share` × the demand
      net of what breakdown explains: the mean over runs of the demand a free road brings past
      the detector in the window (`demand_downstream`: q_sum less the on-ramp's start-up, whose
      vehicles enter only after the warm-up) for a free run, and of its own realised flow for a
      broken-down one.

    queue_share: in (0, 1], default 0.01; flow_share: in (0, 1], default 0.97.

    Why 0.97 and not 0.99: a road that admits its whole demand still delivers less downstream
    over a finite window while it stores vehicles: merging slows the main road upstream of the
    merge, so human-only runs without breakdown carry about 98.5 % of q_sum = 2300-2340 veh/h
    past x_on + L_m + 500 m in 30 min (1.6 % of the main road's 2000 veh/h stays on the road);
    with 0.99 human-only would be "throttled" at q_sum 2300. A starved bottleneck (ACC with long
    time headways at 20 %) shows far larger deficits and a growing entrance queue.
    """

    queue_share: float = 0.01
    flow_share: float = 0.97

    def __post_init__(self):
        check_number("ThrottleRule", "queue_share", self.queue_share, 0.0, 1.0, low_open=True)
        check_number("ThrottleRule", "flow_share", self.flow_share, 0.0, 1.0, low_open=True)


DEFAULT_THROTTLE = ThrottleRule()


def _ratio(num, den) -> np.ndarray:
    """num / den elementwise, NaN where den == 0."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    out = np.full(np.broadcast(num, den).shape, np.nan)
    np.divide(num, den, out=out, where=den > 0)
    return out


def vehicles_due_in_observation(q_in: float, q_on: float, n_warm: int, duration: int) -> int:
    """Vehicles due at both entrances during the observation [n_warm, n_warm + duration) s: the
    main road's arrivals run from t = 0, the on-ramp's from the end of the warm-up."""
    main = vehicles_due(q_in, n_warm + duration) - vehicles_due(q_in, n_warm)
    return int(main + vehicles_due(q_on, duration))


def demand_downstream(scenario, duration: int, x_down_m: float) -> float:
    """The flow (veh/h) a free road would bring past x_down_m (m) in the observation window
    of `duration` s: q_in, plus q_on over the part of the window that the on-ramp's vehicles,
    which enter only from the end of the warm-up, can reach the detector in at free speed
    (v_free,on on the on-ramp lane up to x_on, then v_free)."""
    road, v_free = scenario.road, scenario.kk.v_free
    travel = road.ramp_length / road.v_free_on + max(0.0, x_down_m - road.x_on) / v_free
    return float(scenario.q_in + scenario.q_on * max(0.0, duration - travel) / duration)


def served_traffic(det_count, det_vsum, traffic, k_detector: int, k_down: int,
                   due: int, demand_down: float = math.nan) -> dict[str, np.ndarray]:
    """Per-realisation `SERVED_FIELDS` (arrays (B,)) from the recorders of a batch.

    det_count, det_vsum: (B, M, D) vehicles and summed speeds (cm/s) per minute and detector;
    traffic: (B, len(TRAFFIC_FIELDS)) `core.step.TRAFFIC_FIELDS`; k_detector, k_down: detector
    indices of the breakdown detector and the downstream one (k_down None: no such detector,
    its figures NaN); due: vehicles due in the observation (both inflows,
    `vehicles_due_in_observation`; the queues the warm-up left are added per run);
    demand_down: veh/h a free road would bring past the downstream detector in the window
    (`demand_downstream`). NaN where a ratio has nothing to divide by.
    """
    count = np.asarray(det_count)
    minutes = count.shape[1]
    per_hour = 60.0 / minutes if minutes else math.nan
    vsum = np.asarray(det_vsum)[:, :, k_detector].sum(axis=1)
    n_det = count[:, :, k_detector].sum(axis=1)
    t = np.asarray(traffic)
    qmax = t[:, T_QMAX:T_QMAX + 2]
    start = t[:, T_QSTART:T_QSTART + 2].astype(float)
    start[start < 0] = np.nan
    seen = int(due) + t[:, T_QINIT] + t[:, T_QINIT + 1]
    down = (np.full(t.shape[0], np.nan) if k_down is None
            else count[:, :, k_down].sum(axis=1) * per_hour)
    return {
        "flow_detector_veh_h": n_det * per_hour,
        "flow_down_veh_h": down,
        "demand_down_veh_h": np.full(t.shape[0], math.nan if k_down is None
                                     else float(demand_down)),
        "speed_detector_mps": _ratio(vsum, n_det * 100.0),
        "queue_max_main": qmax[:, 0].copy(), "queue_max_ramp": qmax[:, 1].copy(),
        "queue_start_main_s": start[:, 0], "queue_start_ramp_s": start[:, 1],
        "due": seen,
        "entrance_delay_s": _ratio(t[:, T_QSUM] + t[:, T_QSUM + 1], seen),
        "av_steps": t[:, T_AV_STEPS].copy(), "av_capped": t[:, T_AV_CAPPED].copy(),
        "cap_share": _ratio(t[:, T_AV_CAPPED], t[:, T_AV_STEPS]),
        "override_mps": _ratio(t[:, T_AV_OVERRIDE] / 100.0, t[:, T_AV_CAPPED]),
    }


def _nanmean(x) -> float:
    x = np.asarray(x, float)
    x = x[~np.isnan(x)]
    return float(x.mean()) if x.size else math.nan


def summarise_point(served: dict, breakdown, q_sum: float,
                    rule: ThrottleRule = DEFAULT_THROTTLE, breakdown_time=None) -> dict:
    """One P(B) point's `POINT_FIELDS` from its realisations.

    served: `SERVED_FIELDS` arrays (or lists) over the runs; breakdown: (runs,) bool; q_sum:
    the demand, veh/h; breakdown_time: (runs,) s of observation (NaN or None where a run did
    not break down; None for all: every queue counts as formed before its breakdown).
    realised_q_* are means over runs (veh/h); queue_max the largest entrance
    queue of any run and inflow (vehicles); cap_share the pooled share of AV-steps capped (NaN
    without AVs) and override_mps the pooled mean override of a capped step (m/s); throttled
    by `rule` (see `ThrottleRule`).
    """
    if not isinstance(rule, ThrottleRule):
        raise TypeError(f"summarise_point: rule = {rule!r} must be a ThrottleRule")
    check_number("summarise_point", "q_sum", q_sum, 0.0, 1e6)
    broke = np.asarray(breakdown, bool)
    s = {k: np.asarray(served[k], float) for k in SERVED_FIELDS}
    down = s["flow_down_veh_h"]
    queue = np.maximum(s["queue_max_main"], s["queue_max_ramp"])
    demand = np.where(np.isnan(s["demand_down_veh_h"]), q_sum, s["demand_down_veh_h"])
    demand_net = float(np.mean(np.where(broke, down, demand))) if broke.size else math.nan
    t_b = (np.full(broke.shape, np.inf) if breakdown_time is None else
           np.array([np.nan if t is None else t for t in breakdown_time], float))
    starved_queue = False
    for lane in ("main", "ramp"):                  # a lane's queue counts unless it formed
        explained = broke & (s[f"queue_start_{lane}_s"] > t_b)   # after that run's breakdown
        big = s[f"queue_max_{lane}"] > rule.queue_share * s["due"]
        starved_queue |= bool((big & ~explained).any())
    realised = float(np.mean(down)) if down.size else math.nan
    short = bool((~broke).any() and realised < rule.flow_share * demand_net)
    capped, steps = s["av_capped"].sum(), s["av_steps"].sum()
    override = np.nansum(s["override_mps"] * s["av_capped"])
    return {
        "realised_q_detector": _nanmean(s["flow_detector_veh_h"]),
        "realised_q_sum": realised, "demand_net": demand_net,
        "queue_max": int(queue.max()) if queue.size else 0,
        "entrance_delay_s": _nanmean(s["entrance_delay_s"]),
        "speed_detector_mps": _nanmean(s["speed_detector_mps"]),
        "cap_share": float(capped / steps) if steps > 0 else math.nan,
        "override_mps": float(override / capped) if capped > 0 else math.nan,
        "throttled": starved_queue or short,
    }
