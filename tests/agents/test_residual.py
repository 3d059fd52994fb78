"""Residual policies: TPACC's action plus a scaled correction, the sidecar that marks a model as
one, and the training wrapper that hands the env the combined action."""

import json

import numpy as np
import pytest

from tpacc_gym.agents import make_policy
from tpacc_gym.agents.residual import (
    ResidualPolicy,
    base_policy,
    read_residual_file,
    write_residual_file,
)
from tpacc_gym.control.policy import expected_shape


class Constant:
    """A stand-in correction model: the same action for every observation."""

    def __init__(self, value):
        self.value = value

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        n = np.asarray(observation).reshape(-1, expected_shape()[0]).shape[0]
        return np.full((n, 1), self.value, np.float32), state


def observations(n=64, seed=0):
    from tpacc_gym.envs.fleet.spaces import observation_space

    space = observation_space()
    space.seed(seed)
    return np.stack([space.sample() for _ in range(n)])


def test_a_zero_correction_is_tpacc_and_a_constant_one_moves_it_by_scale():
    obs = observations()
    assert base_policy("tpacc-kdv-0.6").params == make_policy("tpacc-kdv-0.6").params
    tpacc, _ = make_policy("tpacc-kdv-0.6").predict(obs)
    zero, _ = ResidualPolicy(Constant(0.0), scale=0.25).predict(obs)
    np.testing.assert_allclose(zero, np.clip(tpacc, -1, 1), atol=1e-6)
    up, _ = ResidualPolicy(Constant(1.0), scale=0.25).predict(obs)
    np.testing.assert_allclose(up, np.clip(np.asarray(tpacc) + 0.25, -1, 1), atol=1e-6)
    one, _ = ResidualPolicy(Constant(-1.0), scale=0.5).predict(obs[0])
    assert one.shape == (1,)
    with pytest.raises(ValueError, match="scale"):
        ResidualPolicy(Constant(0.0), scale=0.0)
    with pytest.raises(ValueError, match="residual base = 'acc'"):
        ResidualPolicy(Constant(0.0), base="acc")


def test_the_sidecar_round_trips_and_a_damaged_one_names_its_file(tmp_path):
    assert read_residual_file(tmp_path) is None
    write_residual_file(tmp_path, "tpacc-kdv-0.6", 0.25)
    assert read_residual_file(tmp_path) == {"base": "tpacc-kdv-0.6", "scale": 0.25}
    (tmp_path / "residual.json").write_text(json.dumps({"base": "tpacc-kdv-0.6", "scale": 3}))
    with pytest.raises(ValueError, match=r"residual.json: not a residual policy record"):
        read_residual_file(tmp_path)


def test_the_training_wrapper_sends_tpacc_plus_the_scaled_correction():
    pytest.importorskip("stable_baselines3")
    from tpacc_gym.envs.sb3 import OneObjectVecEnv
    from tpacc_gym.training.residual_env import ResidualVecEnv

    obs = observations(4)

    class Recorder(OneObjectVecEnv):
        def __init__(self):
            from tpacc_gym.envs.fleet.spaces import action_space, observation_space

            self.render_mode = None
            super().__init__(4, observation_space(), action_space())
            self.sent = None

        def reset(self):
            return obs

        def step_async(self, actions):
            self.sent = np.asarray(actions)

        def step_wait(self):
            return obs, np.zeros(4), np.zeros(4, bool), [{}] * 4

        def close(self):
            pass

    base = Recorder()
    env = ResidualVecEnv(base, ResidualPolicy(None, scale=0.5))
    env.reset()
    env.step(np.array([[1.0], [-1.0], [0.0], [2.0]]))        # 2.0: clipped to 1 first
    tpacc, _ = make_policy("tpacc-kdv-0.6").predict(obs)
    want = np.clip(np.asarray(tpacc).reshape(-1) + 0.5 * np.array([1, -1, 0, 1]), -1, 1)
    np.testing.assert_allclose(base.sent.reshape(-1), want, atol=1e-6)
