"""Patterns of three-phase traffic, not only P(B) (docs/model.md#congested-patterns; slow): human
drivers at a strong on-ramp inflow form synchronized flow upstream of the bottleneck and wide moving
jams emerge from it (S → J); 100 % ACC with K2 = 0.3 at Fig. 1's flows grows its waves into wide
moving jams within a long run."""

import pytest

import tpacc_gym as tg
from tpacc_gym.metrics.patterns import moving_jams, synchronized_share

pytestmark = pytest.mark.slow
X_ON = tg.RoadParams().x_on


def speed_map(scenario, duration: int, seed: int):
    r = tg.simulate(scenario, duration=duration, seed=seed, progress=False, map_dt=10, map_dx=50)
    return r.speed_map, r.map_times, r.map_positions


def test_human_traffic_forms_synchronized_flow_and_jams_emerge_from_it():
    """q_in = 2000, q_on = 800 veh/h, 60 min (seed 1). Measured: synchronized share of
    the 2 km upstream of x_on after 10 min 0.84; 8 wide moving jams, the first from 10 min, fronts
    at −14.0 … −16.5 km/h, 0.6–4.4 m/s inside."""
    m, t, x = speed_map(tg.Scenario(q_in=2000, q_on=800), 3600, 1)
    assert synchronized_share(m, t, x, X_ON - 2000, X_ON, t_from_s=600) > 0.5
    jams = moving_jams(m, t, x)
    wide = [j for j in jams if j.mean_width_m >= 300 and j.mean_speed_mps < 2.0]
    assert wide, jams
    for j in wide:
        assert -20.0 <= j.front_velocity_kmh <= -10.0, j          # about −15 km/h
        assert X_ON - 3000 <= j.x_front_start_m <= X_ON + 300, j  # born in S at the bottleneck
    assert max(j.x_front_start_m - j.x_front_end_m for j in wide) > 5000   # through S, upstream


def test_string_unstable_acc_grows_waves_into_wide_moving_jams():
    """100 % ACC, K2 = 0.3 (Fig. 1 c), q_in = 2002.6, q_on = 320 veh/h, 90 min (seed 0): no jam in
    the first 45 min (growing waves only), at least one wide moving jam later. Measured: the
    first from 67.8 min, front −19.0 km/h."""
    sc = tg.Scenario(q_in=2002.6, q_on=320, av_share=1.0, av_model="acc",
                     acc=tg.ACCParams(k2=0.3))
    m, t, x = speed_map(sc, 5400, 0)
    jams = moving_jams(m, t, x)
    assert jams
    assert min(j.t_start_s for j in jams) > 2700
    assert all(j.front_velocity_kmh < -5.0 for j in jams)


def test_the_entrance_transient_of_equilibrium_acc_traffic_ends_within_a_kilometre():
    """100 % ACC at its 30 m/s equilibrium (q_in = 2322.6, q_on = 0 veh/h): vehicles that enter
    one step after the previous one open their gap in the first ~700 m
    (docs/model.md#boundaries-as-implemented); beyond 1 km the road runs at 30 m/s."""
    import numpy as np

    sc = tg.Scenario(q_in=2322.6, q_on=0, av_share=1.0, av_model="acc")
    r = tg.simulate(sc, duration=1800, seed=0, progress=False, map_dt=60, map_dx=100)
    after = r.speed_map[5:]                                  # after the first 5 minutes
    x = r.map_positions
    assert np.nanmin(after[:, x >= 1000]) >= 29.9
    assert 26.0 <= np.nanmean(after[:, 0]) < 29.0            # the dip exists at the entrance
