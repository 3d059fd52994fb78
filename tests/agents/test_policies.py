"""tpacc_gym/agents/: baselines equal simulated vehicles, SB3 models round-trip, bad input names
the file."""

import dataclasses

import numpy as np
import pytest

import tpacc_gym.agents as agents
from tpacc_gym.agents import ACCPolicy, IDMPolicy, TPACCPolicy, load_policy, make_policy
from tpacc_gym.control.policy import PolicyController, expected_shape
from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.params import ACCParams, ExternalParams, TPACCParams
from tpacc_gym.core.runner import snapshot
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import VTYPE_ACC, VTYPE_EXTERNAL, VTYPE_TPACC

SHORT_ROAD = {"length": 5000.0, "x_on": 3500.0}


def run_pair(policy, model, params, steps=500, batch=3):
    """(external run driven by policy, simulated run of `model`) snapshots of every realisation."""
    from tpacc_gym.core.params import RoadParams

    kw = {model: params}
    base = dict(q_in=2100.0, q_on=500.0, av_share=0.3, road=RoadParams(**SHORT_ROAD),
                external=ExternalParams(a_max=params.a_max, b_max=params.b_max), **kw)
    native = ControlledSimulator(Scenario(av_model=model, **base),
                            [realisation_rng(7, i) for i in range(batch)], duration=steps)
    ext = ControlledSimulator(Scenario(av_model="external", **base),
                         [realisation_rng(7, i) for i in range(batch)], duration=steps)
    controller = PolicyController(policy, params.a_max, params.b_max)
    native.run()
    ext.run(controller=controller)
    return [snapshot(ext, b) for b in range(batch)], [snapshot(native, b) for b in range(batch)]


def same_states(a, b):
    for sa, sb in zip(a, b, strict=True):
        for lane in ("main", "ramp"):
            ta, tb = sa[lane].copy(), sb[lane].copy()
            ta[:, 3] = np.where(ta[:, 3] == VTYPE_EXTERNAL, -1, ta[:, 3])   # type column
            tb[:, 3] = np.where(np.isin(tb[:, 3], (VTYPE_ACC, VTYPE_TPACC)), -1, tb[:, 3])
            assert np.array_equal(ta, tb), lane
        assert sa["merges"] == sb["merges"] and sa["exited"] == sb["exited"]


@pytest.mark.parametrize("name", ["acc-k2-0.3", "acc-tau-1.6", "tpacc-kdv-0.6"])
def test_policy_driving_every_automated_vehicle_equals_simulated_vehicles(name):
    policy = make_policy(name)
    ext, native = run_pair(policy, policy.native_model, policy.params)
    assert sum(len(s["main"]) for s in ext) > 100
    same_states(ext, native)


def test_one_predict_per_step_for_all_vehicles_of_all_realisations():
    calls = []

    class Counting(ACCPolicy):
        def predict(self, observation, **kw):
            calls.append(observation.shape[0])
            return super().predict(observation, **kw)

    run_pair(Counting(ACCParams()), "acc", ACCParams(), steps=100)
    warm = Scenario(road=dataclasses.replace(Scenario().road, **SHORT_ROAD)).warmup_steps
    assert len(calls) <= warm + 100 and max(calls) > 10


def test_baselines_are_batched_and_single_observations_work():
    obs = np.zeros((5,) + expected_shape())
    obs[:, 0], obs[:, 1], obs[:, 2] = 20 / 32, 30 / 128, 22 / 32      # v, gap, v_leader
    for policy in (ACCPolicy(), TPACCPolicy(), IDMPolicy()):
        actions, state = policy.predict(obs)
        assert actions.shape == (5, 1) and state is None
        assert ((actions >= -1) & (actions <= 1)).all()
        single, _ = policy.predict(obs[0])
        assert single.shape == (1,) and single[0] == actions[0, 0]
    a = ACCPolicy().accelerations(np.array([30.0]), np.array([20.0]), np.array([22.0]))
    assert a[0] == pytest.approx(0.3 * (30 - 26) + 0.6 * 2)              # (C1) by hand
    idm = IDMPolicy().accelerations(np.array([1e6]), np.array([0.0]), np.array([0.0]))
    assert idm[0] == pytest.approx(1.0)                                  # free road, at rest
    with pytest.raises(ValueError, match="shape"):
        ACCPolicy().predict(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="neither a preset"):
        make_policy("acc-k2-9")
    assert set(agents.PRESETS) >= {"acc-k2-0.3", "acc-k2-0.6", "tpacc-kdv-0.3", "idm"}


def test_string_stability_and_simulate_accept_policies():
    import tpacc_gym as tg
    from tpacc_gym.metrics.string_stability import string_stability

    rep = string_stability(ACCPolicy(ACCParams(k2=0.3)), n_vehicles=3, omegas=(0.2,))
    native = string_stability("acc", ACCParams(k2=0.3), n_vehicles=3, omegas=(0.2,))
    assert rep.gain == native.gain
    sc = tg.Scenario(q_in=1800.0, q_on=200.0, av_share=0.2, av_model="external",
                     road=tg.RoadParams(**SHORT_ROAD))
    r = tg.simulate(sc, duration=120, seed=0, controller=IDMPolicy(), progress=False)
    assert r.counts.on_road > 50


def test_sb3_model_saved_and_loaded_gives_the_same_actions(tmp_path):
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import PPO

    import tpacc_gym  # noqa: F401

    env = gym.make("TPACC-OnRamp-v0", config={"road": SHORT_ROAD, "max_steps": 20})
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(16)
    model.save(tmp_path / "ppo.zip")
    policy = load_policy(tmp_path / "ppo.zip")
    obs = np.random.default_rng(0).uniform(-1, 1, (8,) + expected_shape()).astype(np.float32)
    assert np.array_equal(policy.predict(obs)[0], model.predict(obs, deterministic=True)[0])
    controller = PolicyController(policy)                 # usable in traffic too
    assert controller(np.zeros((4, 17))).shape == (4,)


def test_bad_model_files_name_the_file_and_the_mismatch(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.zip"):
        load_policy(tmp_path / "nope.zip")
    text = tmp_path / "notes.zip"
    text.write_text("not a model")
    with pytest.raises(ValueError, match="notes.zip is not a stable-baselines3 model"):
        load_policy(text)
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import PPO

    other = PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=16, batch_size=16, device="cpu")
    other.save(tmp_path / "pendulum.zip")
    with pytest.raises(ValueError, match=r"pendulum.zip.*shape \(3,\).*\(17,\)"):
        load_policy(tmp_path / "pendulum.zip")


def test_tpacc_params_reach_the_policy():
    p = TPACCPolicy(TPACCParams(k_dv=0.3, k2=0.3))
    assert p.params.k_dv == 0.3 and "0.3" in p.name


def test_safe_speed_law_by_hand_and_never_capped_in_traffic():
    """a = v_s − v − margin: 24.30 − 20 − 0.05 = 4.25, clipped to a_max 3; 20.5 − 20 − 0.05 =
    0.45; 15 − 20 − 0.05 = −5.05, clipped to −3 m/s². In traffic the safe speed never binds
    below its request, except where it drops faster than the law may brake: at the paper's
    q_on 320 veh/h no cap; at q_on 700 veh/h on a short road a few with b_max 3 m/s², none
    with b_max 10 m/s²."""
    from tpacc_gym.agents.baselines import SafeSpeedPolicy
    from tpacc_gym.core.params import RoadParams
    from tpacc_gym.core.step import T_AV_CAPPED, T_AV_STEPS

    law = SafeSpeedPolicy()
    v = np.array([20.0, 20.0, 20.0])
    got = law.law_accelerations(None, v, None, np.array([24.30, 20.5, 15.0]))
    assert got == pytest.approx([3.0, 0.45, -3.0], abs=1e-12)
    with pytest.raises(ValueError, match="needs v_safe"):
        law.accelerations(np.zeros(1), v[:1], v[:1])
    with pytest.raises(ValueError, match=r"SafeSpeedPolicy\.margin = 0 .*\[0\.01, 10\]"):
        SafeSpeedPolicy(margin=0)

    def caps(q_on, b_max):
        ext = ExternalParams(b_max=b_max)
        sc = Scenario(q_in=2000, q_on=q_on, av_share=0.2, av_model="external", warmup=200,
                      road=RoadParams(**SHORT_ROAD), external=ext)
        sim = ControlledSimulator(sc, [realisation_rng(3, i) for i in range(2)], duration=600)
        sim.run(controller=PolicyController(SafeSpeedPolicy(b_max=b_max, limits=ext), 3.0,
                                            b_max))
        traffic = sim.recorders.traffic
        assert traffic[:, T_AV_STEPS].sum() > 5000
        return int(traffic[:, T_AV_CAPPED].sum()), int(sim.state.capped.sum())

    assert caps(320.0, 3.0) == (0, 0)
    assert caps(700.0, 10.0) == (0, 0)
    assert caps(700.0, 3.0)[0] > 0                 # where v_s falls by more than 3 m/s


def test_safe_speed_of_builds_the_law_with_a_margin_and_names_bad_text():
    from tpacc_gym.agents.presets import safe_speed_of

    assert safe_speed_of("0.5").margin == 0.5
    with pytest.raises(ValueError, match=r"safe_speed_of: margin 'x' is not a number"):
        safe_speed_of("x")
    with pytest.raises(ValueError, match=r"SafeSpeedPolicy\.margin = 20\.0 .*\[0\.01, 10\]"):
        safe_speed_of("20")
