"""The seed paper's Figs. 1-2 qualitatively (slow: seconds; 100 % automated, deterministic)."""

import pytest

import tpacc_gym as tg
from tpacc_gym.metrics.disturbances import merge_speed_drops, minimum_speed, moving_jams

pytestmark = pytest.mark.slow
ROAD = tg.RoadParams()


def run(model: str, gain: float, trajectories: bool = False) -> tg.SimResult:
    kw = ({"acc": tg.ACCParams(k2=gain)} if model == "acc"
          else {"tpacc": tg.TPACCParams(k2=gain, k_dv=gain)})
    sc = tg.Scenario(q_in=2002.6, q_on=320, av_share=1.0, av_model=model, **kw)
    return tg.simulate(sc, duration=1800, seed=0, trajectories=trajectories, progress=False)


def test_fig1_acc_forms_moving_waves_tpacc_disturbances_decay():
    acc, tpacc = run("acc", 0.3), run("tpacc", 0.3)
    up = (ROAD.x_on - 5000.0, ROAD.x_on)
    assert minimum_speed(acc.speed_map, acc.map_positions, *up) < 12.0
    assert moving_jams(acc.speed_map, acc.map_positions, ROAD.x_on - 1000.0, 15.0) >= 3
    assert minimum_speed(tpacc.speed_map, tpacc.map_positions, *up) > 29.0
    assert not tpacc.breakdown


def test_fig2_acc_dips_at_the_merge_are_several_times_tpaccs():
    window = (ROAD.x_on - 500.0, ROAD.x_on + ROAD.merge_length + 500.0)
    acc = merge_speed_drops(run("acc", 0.6, True).trajectories, *window)
    tpacc = merge_speed_drops(run("tpacc", 0.6, True).trajectories, *window)
    assert acc.largest_drop > 3.0 * tpacc.largest_drop
    main_acc, main_tpacc = acc.drop[~acc.merged].max(), tpacc.drop[~tpacc.merged].max()
    assert main_acc > 5.0 * main_tpacc and main_tpacc < 3.0
    assert acc.vid.size == tpacc.vid.size > 1000
