"""What traffic a run saw and served: hand-computed per-run figures, the throttle rule on a
broken-down road (not throttled) and a starved one (throttled), and the real simulator."""

import math

import numpy as np
import pytest

import tpacc_gym as tg
from tpacc_gym.core.step import TRAFFIC_FIELDS
from tpacc_gym.metrics.served import (
    POINT_FIELDS,
    SERVED_FIELDS,
    ThrottleRule,
    demand_downstream,
    served_traffic,
    summarise_point,
    vehicles_due_in_observation,
)


def test_served_traffic_by_hand():
    # 2 runs, 2 minutes, detectors [breakdown, downstream]; run 1 has no AVs and no vehicles.
    count = np.array([[[30, 35], [34, 40]], [[0, 0], [0, 0]]])
    vsum = np.array([[[30 * 2500, 0], [34 * 2000, 0]], [[0, 0], [0, 0]]])
    traffic = np.zeros((2, len(TRAFFIC_FIELDS)), np.int64)
    # steps, capped, override cm/s, queue sums, maxima, first queues, queues left by the warm-up
    traffic[0] = [200, 10, 1500, 120, 30, 7, 2, 40, 15, 3, 0, 0, 0]    # no follower floor
    traffic[1, 7:9] = -1
    s = served_traffic(count, vsum, traffic, 0, 1, due=150, demand_down=2311.0)
    assert s["flow_detector_veh_h"].tolist() == [64 * 30.0, 0.0]      # 64 vehicles in 2 min
    assert s["flow_down_veh_h"].tolist() == [75 * 30.0, 0.0]
    assert s["demand_down_veh_h"].tolist() == [2311.0, 2311.0]
    assert s["speed_detector_mps"][0] == pytest.approx((30 * 25 + 34 * 20) / 64)
    assert math.isnan(s["speed_detector_mps"][1])
    assert s["queue_max_main"].tolist() == [7, 0] and s["queue_max_ramp"].tolist() == [2, 0]
    assert s["queue_start_main_s"][0] == 40 and s["queue_start_ramp_s"][0] == 15
    assert math.isnan(s["queue_start_main_s"][1])
    assert s["due"].tolist() == [153, 150]                # + the 3 the warm-up left waiting
    assert s["entrance_delay_s"].tolist() == [150 / 153, 0.0]          # 150 vehicle-s / 153
    assert s["cap_share"][0] == pytest.approx(0.05) and math.isnan(s["cap_share"][1])
    assert s["override_mps"][0] == pytest.approx(1.5) and math.isnan(s["override_mps"][1])
    assert set(s) == set(SERVED_FIELDS)


def test_vehicles_due_in_observation_by_hand():
    # main: ⌊2000·(800 + 1800)/3600⌋ − ⌊2000·800/3600⌋ = 1444 − 444 = 1000; ramp ⌊320/2⌋ = 160
    assert vehicles_due_in_observation(2000.0, 320.0, 800, 1800) == 1160


def test_demand_downstream_by_hand():
    # the on-ramp's first vehicle needs 500 m / 22.2 m/s + 800 m / 30 m/s = 49.19 s from the
    # lane's start to x_on + L_m + 500 m = 10800 m: 2000 + 320 · (1800 − 49.19) / 1800 veh/h
    sc = tg.Scenario(q_in=2000, q_on=320)
    travel = 500 / 22.2 + 800 / 30.0
    assert demand_downstream(sc, 1800, 10800.0) == pytest.approx(
        2000 + 320 * (1800 - travel) / 1800)
    assert demand_downstream(sc, 30, 10800.0) == 2000.0          # none arrives in 30 s


def _runs(n, flow, queue, broke, due=1160, queue_start=100.0):
    z = np.zeros(n)
    return ({"flow_detector_veh_h": z + flow, "flow_down_veh_h": z + flow,
             "demand_down_veh_h": z + 2320.0,
             "speed_detector_mps": z + 28.0, "queue_max_main": z + queue,
             "queue_start_main_s": z + (queue_start if queue else np.nan),
             "queue_start_ramp_s": z + np.nan,
             "queue_max_ramp": z, "due": z + due, "entrance_delay_s": z, "av_steps": z + 100,
             "av_capped": z + 5, "cap_share": z + 0.05, "override_mps": z + 0.5},
            np.full(n, broke))


def test_a_broken_down_road_is_not_throttled():
    # every run broke down at 60 s, its queue formed at 100 s: the congestion reached the
    # entrance and explains the queue, and the low flow
    served, broke = _runs(10, flow=1800.0, queue=300, broke=True)
    pt = summarise_point(served, broke, 2320.0, breakdown_time=np.full(10, 60.0))
    assert not pt["throttled"] and pt["demand_net"] == pytest.approx(1800.0)
    assert pt["queue_max"] == 300 and pt["cap_share"] == pytest.approx(0.05)
    assert pt["override_mps"] == pytest.approx(0.5) and set(pt) == set(POINT_FIELDS)


def test_a_queue_that_formed_before_the_breakdown_is_a_starved_road():
    served, broke = _runs(10, flow=1800.0, queue=300, broke=True, queue_start=30.0)
    assert summarise_point(served, broke, 2320.0, breakdown_time=np.full(10, 60.0))[
        "throttled"]
    assert summarise_point(served, broke, 2320.0)["throttled"]       # no times: counts


def test_each_lane_is_judged_by_its_own_first_queue():
    # the main road queued (300) only after the breakdown at 60 s; a 1-vehicle on-ramp queue
    # at 10 s must not make the main road's queue count
    served, broke = _runs(10, flow=1800.0, queue=300, broke=True, queue_start=100.0)
    served["queue_max_ramp"] = served["queue_max_ramp"] + 1
    served["queue_start_ramp_s"] = served["queue_start_ramp_s"] * 0 + 10.0
    assert not summarise_point(served, broke, 2320.0, breakdown_time=np.full(10, 60.0))[
        "throttled"]


def test_a_starved_road_is_throttled_by_its_queue_or_its_flow():
    served, broke = _runs(10, flow=2300.0, queue=12, broke=False)     # 12 > 1 % of 1160
    assert summarise_point(served, broke, 2320.0)["throttled"]
    served, broke = _runs(10, flow=2300.0, queue=11, broke=False)     # 11 < 11.6: fine
    assert not summarise_point(served, broke, 2320.0)["throttled"]
    served, broke = _runs(10, flow=2240.0, queue=0, broke=False)      # < 0.97 · 2320 = 2250.4
    assert summarise_point(served, broke, 2320.0)["throttled"]
    assert not summarise_point(served, broke, 2320.0, ThrottleRule(flow_share=0.96))[
        "throttled"]


def test_breakdowns_explain_their_own_flow_only():
    free, f_b = _runs(6, flow=2310.0, queue=0, broke=False)
    jam, j_b = _runs(4, flow=1700.0, queue=400, broke=True)
    served = {k: np.concatenate([free[k], jam[k]]) for k in free}
    pt = summarise_point(served, np.concatenate([f_b, j_b]), 2320.0,
                         breakdown_time=[None] * 6 + [60.0] * 4)
    assert pt["demand_net"] == pytest.approx((6 * 2320 + 4 * 1700) / 10)
    assert not pt["throttled"]                    # the free runs carry their demand
    assert pt["queue_max"] == 400


@pytest.mark.parametrize("field, value", [("queue_share", 0.0), ("queue_share", 1.5),
                                          ("flow_share", -0.1), ("flow_share", math.nan)])
def test_bad_throttle_thresholds_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ThrottleRule(**{field: value})


def test_breakdown_probability_reports_what_traffic_it_served():
    sc = tg.Scenario(q_in=2000, q_on=320, av_share=0.2, av_model="tpacc")
    est = tg.breakdown_probability(sc, runs=3, duration=1800, seed=0, progress=False)
    assert est.served["av_steps"].shape == (3,) and (est.served["av_steps"] > 0).all()
    assert 0 < est.cap_share < 0.5 and est.queue_max == 0 and not est.throttled
    assert 0.97 * est.point["demand_net"] < est.realised_q_sum < 1.01 * 2320
    short = tg.breakdown_probability(tg.Scenario(q_in=2000, q_on=320), runs=3, duration=120,
                                     progress=False)
    assert not short.throttled                  # the on-ramp's start-up is not a deficit
    human = tg.breakdown_probability(tg.Scenario(q_in=2000, q_on=320), runs=2, duration=600,
                                     progress=False)
    assert math.isnan(human.cap_share) and (human.served["av_steps"] == 0).all()
    with pytest.raises(TypeError, match="throttle"):
        tg.breakdown_probability(sc, runs=1, duration=60, throttle=0.5)
