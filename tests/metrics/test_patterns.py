"""The wide-moving-jam and synchronized-flow rule (`metrics.patterns`) on hand-made speed maps."""

import numpy as np
import pytest

from tpacc_gym.metrics.patterns import JamRule, moving_jams, synchronized_share

DT, DX = 10.0, 50.0
TIMES = DT * np.arange(180)            # 30 min
XS = DX * np.arange(200)               # 10 km


def free_map() -> np.ndarray:
    return np.full((TIMES.size, XS.size), 30.0)


def test_a_band_moving_upstream_is_a_jam_with_its_front_velocity():
    """A 400 m band at 0.5 m/s whose downstream front starts at 9 km and moves at −15 km/h
    (−4.1667 m/s) for 20 min: one jam, velocity −15 ± 0.3 km/h, width ≈ 400 m."""
    speed = free_map()
    for k, t in enumerate(TIMES[:120]):
        front = 9000.0 - 15 / 3.6 * t
        speed[k, (XS >= front - 400) & (XS < front)] = 0.5
    [jam] = moving_jams(speed, TIMES, XS)
    assert jam.front_velocity_kmh == pytest.approx(-15.0, abs=0.3)
    assert jam.mean_width_m == pytest.approx(400.0, abs=60.0)
    assert jam.mean_speed_mps == pytest.approx(0.5)
    assert jam.t_start_s == 0.0 and jam.t_end_s == 1200.0


def test_synchronized_flow_and_a_standing_queue_are_no_moving_jams():
    speed = free_map()
    speed[:, (XS >= 7000) & (XS < 9000)] = 12.0          # synchronized flow at a bottleneck
    speed[:, (XS >= 9000) & (XS < 9300)] = 1.0           # a standing queue: front does not move
    assert moving_jams(speed, TIMES, XS) == []
    share = synchronized_share(speed, TIMES, XS, 7000, 9000)
    assert share == 1.0
    assert synchronized_share(speed, TIMES, XS, 0, 7000) == 0.0


def test_short_or_narrow_bands_are_not_wide_moving_jams():
    speed = free_map()
    for k, t in enumerate(TIMES[:20]):                    # 200 s < 300 s
        front = 9000.0 - 15 / 3.6 * t
        speed[k, (XS >= front - 400) & (XS < front)] = 0.5
    for k, t in enumerate(TIMES[60:180]):                 # 50 m wide < 100 m
        front = 5000.0 - 15 / 3.6 * t
        speed[60 + k, (XS >= front - 50) & (XS < front)] = 0.5
    assert moving_jams(speed, TIMES, XS) == []


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="JamRule.jam_speed"):
        JamRule(jam_speed=0.0)
    with pytest.raises(ValueError, match="expected"):
        moving_jams(free_map()[:, :10], TIMES, XS)
