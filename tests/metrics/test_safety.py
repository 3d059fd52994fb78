"""Safety and comfort figures: hand-computed follower-steps, trajectories, the envelope."""

import math

import numpy as np
import pytest

from tpacc_gym.metrics.safety import (
    Envelope,
    FollowerSteps,
    concat_steps,
    platoon_steps,
    step_safety,
    trajectory_steps,
)


def _steps(gap, v, vl, a, jerk):
    return FollowerSteps(*(np.asarray(x, float) for x in (gap, v, vl, a, jerk)))


def test_step_safety_by_hand():
    # four steps: h = 30/20 = 1.5 s; 8/20 = 0.4 s closing at 4 m/s (TTC 2 s, DRAC 16/16 = 1);
    # 15/25 = 0.6 s closing at 1 m/s (TTC 15 s); stopped (v = 0.5 < 1 m/s, no headway)
    s = _steps(gap=[30, 8, 15, 2], v=[20, 20, 25, 0.5], vl=[20, 16, 24, 0.5],
               a=[0.0, -4.0, 2.5, np.nan], jerk=[0.0, -3.0, 0.5, np.nan])
    out = step_safety(s)
    assert out["steps"] == 4 and out["collisions"] == 0
    assert out["headway_median_s"] == pytest.approx(0.6)
    assert out["headway_below_1s"] == 0.5 and out["headway_below_0p5s"] == 0.25
    assert out["ttc_below_1p5s"] == 0.0 and out["ttc_below_3s"] == 0.25
    assert out["drac_above_3p35"] == 0.0
    assert out["accel_above_2"] == 0.5 and out["decel_below_3p5"] == 0.25
    assert out["jerk_above_2p5"] == 0.25
    # outside the envelope (0.8 s, 3.5 m/s², 2.5 m/s³): step 2 (h, a, jerk) and step 3 (h)
    assert out["envelope_share"] == 0.5
    assert step_safety(s, Envelope(min_time_gap_s=0.5))["envelope_share"] == 0.25


def test_a_negative_gap_is_a_collision():
    out = step_safety(_steps([-0.5, 10], [10, 10], [10, 10], [0, 0], [0, 0]))
    assert out["collisions"] == 1


@pytest.mark.parametrize("field, value", [("min_time_gap_s", 0.0), ("min_time_gap_s", 6.0),
                                          ("max_decel_mps2", -1.0), ("max_jerk_mps3", 50.0)])
def test_an_envelope_out_of_range_names_its_field(field, value):
    with pytest.raises(ValueError, match=f"Envelope.{field} = .* outside the allowed range"):
        Envelope(**{field: value})


def test_trajectory_steps_pair_each_vehicle_with_its_leader():
    # two steps; main road: vehicles 1 (human, x 100) and 2 (AV, x 50); vehicle 3 on the ramp
    traj = {"t": np.array([0, 0, 0, 1, 1, 1.0]), "vid": np.array([1, 2, 3, 1, 2, 3]),
            "lane": np.array([0, 0, 1, 0, 0, 1]),
            "x": np.array([100, 50, 60, 120, 68, 80.0]),
            "v": np.array([20, 18, 20, 20, 19, 20.0]), "vtype": np.array([0, 3, 3, 0, 3, 3])}
    s = trajectory_steps(traj, 7.5, vtypes=(3,))
    np.testing.assert_allclose(s.gap, [42.5, 44.5])          # 100 − 50 − 7.5, 120 − 68 − 7.5
    np.testing.assert_allclose(s.v_leader, [20, 20])
    np.testing.assert_allclose(s.accel[:1], [1.0])            # 19 − 18
    assert math.isnan(s.accel[1]) and math.isnan(s.jerk[0])   # no later step
    both = concat_steps([s, s])
    assert both.gap.size == 4


def test_platoon_steps_from_headways():
    speeds = np.array([[[20.0, 20.0]], [[20.0, 19.0]], [[20.0, 19.0]]])    # (T+1, P, N+1)
    headways = np.array([[[1.5]], [[1.6]], [[np.nan]]])
    s = platoon_steps(speeds, headways)
    np.testing.assert_allclose(s.gap, [30.0, 30.4])
    np.testing.assert_allclose(s.accel, [-1.0, np.nan])      # the step after ends: undefined


def test_a_standing_queue_at_gap_zero_is_no_collision():
    # positions in cm as the kernels keep them: 1024.83 − 1017.33 − 7.5 is −1e-13 in floats
    traj = {"t": np.array([0.0, 0.0]), "vid": np.array([1, 2]), "lane": np.array([0, 0]),
            "x": np.array([102483, 101733]) / 100.0, "v": np.array([0.0, 0.0]),
            "vtype": np.array([0, 3])}
    s = trajectory_steps(traj, 7.5, vtypes=(3,))
    assert s.gap.tolist() == [0.0] and step_safety(s)["collisions"] == 0
