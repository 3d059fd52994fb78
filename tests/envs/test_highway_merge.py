"""TPACC-HighwayMerge-v0: highway-env's merge world with the TPACC-OnRamp-v0 interface."""

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("highway_env")

import tpacc_gym  # noqa: E402,F401
from tpacc_gym.agents import make_policy  # noqa: E402
from tpacc_gym.envs.highway_merge import TPACCHighwayMergeEnv  # noqa: E402

SMALL = {"q_in": 1500.0, "q_on": 400.0, "warmup": 30, "max_steps": 60}


def test_gymnasium_checker_passes_and_spaces_match_the_kk_env():
    from gymnasium.utils.env_checker import check_env

    env = TPACCHighwayMergeEnv(config=SMALL)
    check_env(env, skip_render_check=True)
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    sb3_checker.check_env(TPACCHighwayMergeEnv(config=SMALL), warn=True)   # plain bools
    env.reset(seed=0)
    _, _, terminated, truncated, _ = env.step(env.action_space.sample())
    assert type(terminated) is bool and type(truncated) is bool
    kk = gym.make("TPACC-OnRamp-v0")
    assert env.observation_space == kk.observation_space
    assert env.action_space == kk.action_space
    assert env.observation_names == kk.unwrapped.observation_names


@pytest.mark.parametrize("preset", ["acc-k2-0.6", "tpacc-kdv-0.6", "idm"])
def test_each_baseline_drives_the_ego_through_the_merge(preset):
    env = gym.make("TPACC-HighwayMerge-v0", config=SMALL)
    policy = make_policy(preset)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    done, steps = False, 0
    while not done:
        action, _ = policy.predict(obs)
        obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
        done, steps = terminated or truncated, steps + 1
    assert info["collisions_total"] == 0 and info["ego"]["min_speed_merge"] is not None
    assert steps > 5 and info["ego"]["x_rel_merge"] > 0


def test_bad_input_names_the_key():
    with pytest.raises(ValueError, match=r"unknown config key\(s\) \['lanes'\]"):
        TPACCHighwayMergeEnv(config={"lanes": 2})
    with pytest.raises(ValueError, match="q_in = -1"):
        TPACCHighwayMergeEnv(config={"q_in": -1})
    env = TPACCHighwayMergeEnv(config=SMALL)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], np.float32))


def test_rgb_array_frames_of_the_ego():
    env = TPACCHighwayMergeEnv(config=SMALL, render_mode="rgb_array")
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (150, 900, 3) and frame.dtype == np.uint8
    assert (50, 200, 0) in {tuple(c) for c in frame.reshape(-1, 3)[::7]}    # the ego, green


def test_highway_traffic_does_not_pile_up_at_the_entrance():
    from tpacc_gym.envs.highway_merge import TPACCHighwayMergeEnv as Env

    env = Env(config=SMALL)
    env.reset(seed=0)
    assert not any(v.crashed for v in env.road.vehicles)      # lane speed limits = v_free
    assert len(env.road.vehicles) > 10


def test_the_env_class_carries_gymnasiums_sections_and_its_config_table():
    from tpacc_gym.envs.highway_merge import RANGES, default_config

    doc = gym.make("TPACC-HighwayMerge-v0").unwrapped.__doc__
    for section in ("## Description", "## Action Space", "## Observation Space", "## Rewards",
                    "## Starting State", "## Episode End", "## Arguments", "## Config keys"):
        assert section in doc, section
    assert set(RANGES) == set(default_config())
    for key, value in default_config().items():
        lo, hi = RANGES[key]
        assert f"| `{key}` | `{value!r}` | [{lo:g}, {hi:g}] |" in doc, key
