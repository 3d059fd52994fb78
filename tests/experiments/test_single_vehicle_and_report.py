"""One automated vehicle in human traffic, and the sweep report helpers."""

import numpy as np
import pytest

import tpacc_gym as tg
from tpacc_gym.core.state import VTYPE_ACC, VTYPE_HUMAN
from tpacc_gym.experiments.single_vehicle import single_vehicle_run, single_vehicle_runs
from tpacc_gym.metrics import fit_logistic, q_p_interval

ROAD = tg.RoadParams(length=6000.0, x_on=4000.0)
SC = tg.Scenario(q_in=2000, q_on=300, road=ROAD)          # warm-up fills the road: 500 s


def test_only_the_chosen_vehicle_changes_type_and_vehicles_ahead_are_untouched():
    sim_t, vid = single_vehicle_run(SC, "acc", seed=3, duration=240)
    sim_c, vid_c = single_vehicle_run(SC, None, seed=3, duration=240)
    assert vid == vid_c
    tr_t, tr_c = sim_t.trajectories(), sim_c.trajectories()
    assert set(tr_t[tr_t[:, 1] == vid][:, 5]) == {VTYPE_ACC}
    assert set(tr_t[tr_t[:, 1] != vid][:, 5]) == {VTYPE_HUMAN}
    # the vehicles beyond the merge at the start never meet the converted one: same trajectories
    start = tr_c[tr_c[:, 0] == 1]
    ahead = set(start[start[:, 3] > (ROAD.x_on + ROAD.merge_length) * 100][:, 1])
    sel_t = np.isin(tr_t[:, 1], list(ahead))
    sel_c = np.isin(tr_c[:, 1], list(ahead))
    assert len(ahead) > 5 and np.array_equal(tr_t[sel_t], tr_c[sel_c])


def test_single_vehicle_runs_report_treated_and_control():
    runs = single_vehicle_runs(SC, "tpacc", range(4), duration=300)
    s = runs.summary()
    assert s["seeds"] == 4 and runs.vids.shape == (4,)
    assert s["triggered_by_vehicle"] == int((runs.treated & ~runs.control).sum())
    with pytest.raises(ValueError, match="model"):
        single_vehicle_runs(SC, "idm", range(2))


def test_q_p_interval_covers_the_fit():
    q = np.arange(2250.0, 2400.0, 15.0)
    p = 1 / (1 + np.exp(0.1 * (2320 - q)))
    runs = np.full(q.size, 100)
    k = np.round(p * 100).astype(int)
    fit = fit_logistic(q, k, runs)
    low, high = q_p_interval(q, k, runs, n_boot=200)
    assert low < fit.q_p < high and high - low < 15.0
