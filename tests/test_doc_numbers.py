"""The exact numbers behind some of the pages' examples. `tests/test_docs.py` compares what an
example prints with what its page shows within a tolerance, so that a small change to the
physics needs no new numbers pasted into a page; these tests pin the same runs exactly, so
that no change moves them unnoticed (update them, and the pages if they move far, together)."""

import numpy as np

import tpacc_gym as tg
from tpacc_gym.control.external import OBS_INDEX
from tpacc_gym.simulation import VehicleCounts


def test_the_simulator_example_of_docs_simulator():
    result = tg.simulate(tg.Scenario(q_in=2000, q_on=330), duration=1800, seed=1)
    assert (result.breakdown, result.breakdown_time) == (False, None)
    assert result.speed_map.shape == (180, 300)
    assert result.counts == VehicleCounts(
        due_main=1444, due_ramp=165, entered_main=1444, entered_ramp=165, queued_main=0,
        queued_ramp=0, on_road_main=305, on_road_ramp=3, exited=1301, merges=162)


def test_the_external_control_example_of_docs_simulator():
    def gentle(obs):
        return 0.5 * (obs[:, OBS_INDEX["v_leader"]] - obs[:, OBS_INDEX["v"]])

    ext = tg.Scenario(q_in=2000, q_on=320, av_share=0.2, av_model="external")
    result = tg.simulate(ext, duration=600, seed=1, controller=gentle)
    assert (result.breakdown, result.counts.exited) == (False, 531)


def test_the_vector_env_example_of_docs_envs():
    import gymnasium as gym

    envs = gym.make_vec("TPACC-OnRamp-v0", num_envs=32, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(700):
        actions = rng.uniform(-1, 1, (32, 1)).astype(np.float32)
        _, _, terminated, truncated, _ = envs.step(actions)
        ended += int(np.sum(terminated | truncated))
    assert ended == 47
