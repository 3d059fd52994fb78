"""External control (docs/model.md#external-vehicles): observations, requests through (C2)-(C3),
interventions."""

import numpy as np
import pytest

import tpacc_gym as tg
from tpacc_gym.control.external import N_OBS, OBS_FIELDS, OBS_INDEX
from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.params import ACCParams, ExternalParams, TPACCParams
from tpacc_gym.core.runner import PLACED_ID_BASE, snapshot
from tpacc_gym.core.state import MAIN, RAMP, VTYPE_ACC, VTYPE_EXTERNAL, VTYPE_TPACC

G, V, VL = OBS_INDEX["gap"], OBS_INDEX["v"], OBS_INDEX["v_leader"]
ACC = ACCParams(k2=0.3)
TPACC = TPACCParams(k_dv=0.3, k2=0.3)


def acc_controller(obs):
    """Batched (C1) on observation rows, the same float expression as the core."""
    g, v, vl = obs[:, G], obs[:, V], obs[:, VL]
    return ACC.k1 * (g - v * ACC.tau_d) + ACC.k2 * (vl - v)


def tpacc_controller(obs):
    """Batched (C4)."""
    g, v, vl = obs[:, G], obs[:, V], obs[:, VL]
    inside = TPACC.k_dv * (vl - v)
    outside = TPACC.k1 * (g - v * TPACC.tau_p) + TPACC.k2 * (vl - v)
    return np.where(g <= v * TPACC.tau_g, inside, outside)


def without_vtype(snap):
    out = dict(snap)
    for lane in ("main", "ramp"):
        out[lane] = snap[lane].copy()
        out[lane][:, 3] = 0
    out.pop("capped")
    return out


@pytest.mark.parametrize(("model", "controller"), [("acc", acc_controller),
                                                   ("tpacc", tpacc_controller)])
def test_controller_driving_every_automated_vehicle_equals_the_simulated_law(model, controller):
    road = tg.RoadParams(length=6000.0, x_on=4000.0)
    common = dict(q_in=2002.6, q_on=400, av_share=0.5, acc=ACC, tpacc=TPACC, road=road,
                  warmup=60, external=ExternalParams(a_max=3.0, b_max=3.0))
    simulated = ControlledSimulator(tg.Scenario(av_model=model, **common),
                               [realisation_rng(4, i) for i in range(3)], duration=900)
    driven = ControlledSimulator(tg.Scenario(av_model="external", **common),
                            [realisation_rng(4, i) for i in range(3)], duration=900)
    simulated.run()
    driven.run(controller=controller)
    n_auto = 0
    for b in range(3):
        a, d = snapshot(simulated, b), snapshot(driven, b)
        for key, value in without_vtype(a).items():
            assert np.array_equal(value, without_vtype(d)[key]), (b, key)
        n_auto += int((a["main"][:, 3] > 0).sum())
        assert (d["main"][:, 3] == VTYPE_EXTERNAL).sum() == (a["main"][:, 3] > 0).sum()
    assert n_auto > 50
    assert driven.state.merges.sum() > 30


def test_observation_rows_name_every_column_and_match_the_state():
    sc = tg.Scenario(q_in=2000, q_on=500, av_share=0.3, av_model="external", warmup=100)
    sim = ControlledSimulator(sc, [realisation_rng(2, 0), realisation_rng(2, 1)], duration=300)
    sim.run(controller=lambda obs: np.zeros(obs.shape[0]))
    obs, where = sim.external_observations()
    assert obs.shape[1] == N_OBS == len(OBS_FIELDS) and where.shape == (obs.shape[0], 4)
    assert set(where[:, 0]) == {0, 1} and set(where[:, 1]) <= {MAIN, RAMP}
    st, kp = sim.state, sim.kp
    for row, (b, lane, slot, vid) in zip(obs, where, strict=True):
        assert st.vid[b, lane, slot] == vid and st.vtype[b, lane, slot] == VTYPE_EXTERNAL
        assert row[V] == st.v[b, lane, slot] / 100.0
        assert row[OBS_INDEX["x_rel_merge"]] == (st.x[b, lane, slot] - kp.x_on) / 100.0
        assert row[OBS_INDEX["lane"]] == lane
        h = st.head[b, lane]
        if lane == MAIN and slot > h:
            assert row[G] == (st.x[b, lane, slot - 1] - st.x[b, lane, slot] - kp.d) / 100.0
            assert row[VL] == st.v[b, lane, slot - 1] / 100.0
            assert row[OBS_INDEX["v_leader_lag1"]] == st.v_hist[
                b, lane, (st.t[b] - 1) % st.v_hist.shape[2], slot - 1] / 100.0
        assert 0 <= row[OBS_INDEX["v_safe"]] <= 1e10


def test_requests_are_floored_clipped_and_capped_by_the_safe_speed():
    road = tg.RoadParams(length=3000.0, x_on=2000.0)
    sc = tg.Scenario(q_in=0, q_on=0, road=road, warmup=0,
                     external=ExternalParams(a_max=2.0, b_max=1.0))
    sim = ControlledSimulator(sc, [realisation_rng(0, 0)], duration=10)
    sim.place_vehicle(0, MAIN, 500.0, 10.0, 0)                 # a human leader 500 m ...
    ego = sim.place_vehicle(0, MAIN, 100.0, 10.0, VTYPE_EXTERNAL)  # ... ahead of the ego
    obs, _ = sim.external_observations()
    assert obs[0, G] == pytest.approx(392.5)
    sim.set_external_accelerations([5.0])                      # clipped to a_max = 2 m/s²
    sim.advance(1)
    assert snapshot(sim, 0)["main"][1, 1] == 1200 and sim.state.capped[0] == 0
    sim.external_observations()
    sim.set_external_accelerations([-0.555])                   # ⌊-55.5⌋ = -56 cm/s²
    sim.advance(1)
    assert snapshot(sim, 0)["main"][1, 1] == 1200 - 56
    sim.external_observations()
    sim.set_external_accelerations([-9.0])                     # clipped to -b_max = -1 m/s²
    sim.advance(1)
    assert snapshot(sim, 0)["main"][1, 1] == 1144 - 100
    # now put the ego right behind a standing vehicle: the request is capped (intervention)
    sc2 = tg.Scenario(q_in=0, q_on=0, road=road, warmup=0)
    sim2 = ControlledSimulator(sc2, [realisation_rng(0, 0)], duration=10)
    sim2.place_vehicle(0, MAIN, 120.0, 0.0, 0)
    sim2.place_vehicle(0, MAIN, 100.0, 10.0, VTYPE_EXTERNAL)   # gap 12.5 m, closing at 10 m/s
    obs, _ = sim2.external_observations()
    v_safe = obs[0, OBS_INDEX["v_safe"]]
    assert v_safe < 12.0
    sim2.set_external_accelerations([3.0])
    sim2.advance(1)
    assert snapshot(sim2, 0)["main"][1, 1] == round(v_safe * 100)
    assert sim2.state.capped[0] == 1
    steps, capped, override = sim2.recorders.traffic[0, :3]
    assert (steps, capped, override) == (1, 1, 1300 - round(v_safe * 100))   # wanted 13 m/s
    assert ego >= PLACED_ID_BASE


def test_caps_of_core_acc_and_tpacc_are_counted_like_external_ones():
    """A TPACC and an ACC vehicle closing on a standing one: (C3) caps their speed; both count
    in recorders.traffic (not in state.capped, the env's count of external interventions)."""
    road = tg.RoadParams(length=3000.0, x_on=2000.0)
    for vtype in (VTYPE_ACC, VTYPE_TPACC):
        sim = ControlledSimulator(tg.Scenario(q_in=0, q_on=0, road=road, warmup=0),
                             [realisation_rng(0, 0)], duration=10)
        sim.place_vehicle(0, MAIN, 120.0, 0.0, 0)
        sim.place_vehicle(0, MAIN, 100.0, 10.0, vtype)          # gap 12.5 m at 10 m/s
        sim.advance(1)
        steps, capped, override = sim.recorders.traffic[0, :3]
        v_new = snapshot(sim, 0)["main"][1, 1]
        assert (steps, capped) == (1, 1) and sim.state.capped[0] == 0
        assert 0 < override <= 1000 - v_new + 300                # at most v + a_max − v_new


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_requests_are_rejected_and_change_nothing(bad):
    sc = tg.Scenario(q_in=2000, q_on=300, av_share=0.5, av_model="external", warmup=100)
    sim = ControlledSimulator(sc, [realisation_rng(1, 0)], duration=100)
    sim.run(controller=lambda obs: np.full(obs.shape[0], 0.1))
    obs, _ = sim.external_observations()
    before = sim.state.a_ext.copy()
    accel = np.zeros(obs.shape[0])
    accel[len(accel) // 2] = bad
    with pytest.raises(ValueError, match="finite"):
        sim.set_external_accelerations(accel)
    assert np.array_equal(sim.state.a_ext, before)
    with pytest.raises(ValueError, match="values for"):
        sim.set_external_accelerations(np.zeros(obs.shape[0] + 1))


def test_observation_buffer_grows_with_many_external_vehicles():
    sc = tg.Scenario(q_in=2400, q_on=0, av_share=1.0, av_model="external", warmup=0)
    sim = ControlledSimulator(sc, [realisation_rng(3, i) for i in range(2)], duration=700)
    sim.run(controller=lambda obs: np.full(obs.shape[0], 0.5))
    obs, where = sim.external_observations()
    assert obs.shape[0] == int(sim.state.count.sum()) > 500


def test_fused_step_with_requests_equals_set_advance_gather():
    sc = tg.Scenario(q_in=2000, q_on=500, av_share=0.3, av_model="external", warmup=100)
    a = ControlledSimulator(sc, [realisation_rng(8, i) for i in range(2)], duration=400)
    b = ControlledSimulator(sc, [realisation_rng(8, i) for i in range(2)], duration=400)
    a.advance(100)
    b.advance(100)
    rng = np.random.default_rng(0)
    rows_b, where_b = b.external_observations()
    a.external_observations()
    for _ in range(150):
        accel = rng.uniform(-4, 4, rows_b.shape[0])
        a.set_external_accelerations(accel)
        a.advance(1)
        rows_a, where_a = a.external_observations()
        rows_b, where_b = b.step_with_requests(accel)
        assert np.array_equal(rows_a, rows_b) and np.array_equal(where_a, where_b)
    for k in range(2):
        for key, value in snapshot(a, k).items():
            assert np.array_equal(value, snapshot(b, k)[key]), key
    with pytest.raises(ValueError, match="finite"):
        b.step_with_requests(np.full(rows_b.shape[0], np.nan))
