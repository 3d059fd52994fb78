"""FleetVecEnv (tpacc_gym.envs.fleet.sb3), the fleet env as a stable-baselines3 VecEnv with one
slot per AV: argument and driver checks, episode statistics of the slots (vacant slots never
count), SB3's advantages staying inside each AV's episode, and a PPO smoke run."""

import importlib
import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
# FleetVecEnv should not need PettingZoo, but its module imports the ParallelEnv's (see
# test_fleet_vec_env_needs_only_the_train_extra)
pytest.importorskip("pettingzoo")

import torch as th  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.utils import obs_as_tensor  # noqa: E402

from tpacc_gym.envs.fleet import FleetVecEnv  # noqa: E402

SHORT = {"road": {"length": 4000.0, "x_on": 2500.0}, "max_steps": 150}


class ZeroDriver:
    """Drives the AVs without a slot with action 0; declares no spaces."""

    observation_space = None

    def __init__(self):
        self.calls = 0

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        return np.zeros((len(observation), 1), np.float32), None


class Box5Env(gym.Env):
    """A gymnasium env with a 5-feature observation: a model built on it does not fit."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (5,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, seed=None, options=None):
        return np.zeros(5, np.float32), {}

    def step(self, action):
        return np.zeros(5, np.float32), 0.0, True, False, {}


# ------------------------------------------------------------------ arguments, driver --------

def test_bad_arguments_name_the_argument():
    for name in ("n_roads", "slots_per_road"):
        for bad in (0, -1, 2.0, True):
            with pytest.raises(ValueError, match=name):
                FleetVecEnv(**{name: bad}, config=SHORT)
    with pytest.raises(ValueError, match="unknown config key"):
        FleetVecEnv(n_roads=1, slots_per_road=1, config={"max_step": 10})


def test_a_driver_of_another_layout_is_refused_before_anything_runs():
    env = FleetVecEnv(n_roads=1, slots_per_road=4, config=SHORT, seed=0)
    model = PPO("MlpPolicy", Box5Env(), n_steps=8, batch_size=8, device="cpu")
    with pytest.raises(ValueError, match=r"observation space has shape \(5,\)"):
        env.driver = model
    assert env.driver is None and env.roads.steps == 0
    with pytest.raises(ValueError, match="observation space"):
        FleetVecEnv(n_roads=1, slots_per_road=4, config=SHORT, driver=model)
    with pytest.raises(TypeError, match="predict"):
        env.driver = object()

    class WrongAction(ZeroDriver):
        action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    with pytest.raises(ValueError, match="action space"):
        env.driver = WrongAction()
    env.driver = ZeroDriver()                  # a fitting one is taken


def test_too_few_slots_without_a_driver_is_an_error_at_the_step():
    env = FleetVecEnv(n_roads=2, slots_per_road=2, config=SHORT, seed=0)
    obs = env.reset()
    assert obs.shape == (4, 17) and obs.dtype == np.float32
    assert env.mean_avs() > 2                  # more AVs than slots on the roads
    with pytest.raises(RuntimeError, match="driver"):
        env.step(np.zeros((4, 1), np.float32))
    assert env.roads.steps == 0                # nothing advanced
    env.driver = driver = ZeroDriver()
    env.step(np.zeros((4, 1), np.float32))
    assert env.roads.steps == 1 and driver.calls == 1


# ------------------------------------------------------------------ episode statistics -------

@pytest.mark.parametrize("slots", [30, 6])
def test_episode_statistics_are_the_slots_real_av_episodes(slots):
    """30 slots: more than the ~19 AVs on the road (vacant slots); 6: fewer (the driver)."""
    config = {**SHORT, "max_steps": 250}
    env = FleetVecEnv(n_roads=2, slots_per_road=slots, config=config, seed=4, driver=ZeroDriver())
    n = env.num_envs
    obs = env.reset()
    rng = np.random.default_rng(0)
    acc, length = np.zeros(n), np.zeros(n, np.int64)
    vid = [None] * n
    ends = {"terminated": 0, "truncated": 0}
    vacant_steps = 0
    for step in range(1, 2 * config["max_steps"] + 21):
        obs, rewards, dones, infos = env.step(rng.uniform(-1, 1, (n, 1)).astype(np.float32))
        assert rewards.dtype == np.float32 and dones.dtype == bool and len(infos) == n
        truncation = step % config["max_steps"] == 0
        for i, info in enumerate(infos):
            if info.get("vacant"):
                assert rewards[i] == 0.0 and dones[i]
                assert "episode" not in info and "terminal_observation" not in info
                assert acc[i] == 0.0 and length[i] == 0 and vid[i] is None
                vacant_steps += 1
                continue
            if vid[i] is None:
                vid[i] = info["vid"]
            assert info["vid"] == vid[i]             # one AV for the whole slot episode
            acc[i] += rewards[i]
            length[i] += 1
            if "episode" in info:
                assert dones[i]
                assert info["episode"]["r"] == pytest.approx(acc[i], rel=1e-5, abs=1e-4)
                assert info["episode"]["l"] == length[i]
                term = info["terminal_observation"]
                if info["TimeLimit.truncated"]:
                    assert truncation and term in env.observation_space and term.any()
                    ends["truncated"] += 1
                else:
                    assert not term.any()              # terminated: no bootstrap
                    ends["terminated"] += 1
                acc[i], length[i], vid[i] = 0.0, 0, None
            else:
                assert not dones[i] and not truncation
        if truncation:                                 # every slot's episode ended
            assert dones.all() and vid == [None] * n
        # the next observation: zeros exactly for the slots vacant in the next step
        held = env.slot_row >= 0
        assert not obs[~held].any()
        assert all(o.any() and o in env.observation_space for o in obs[held])
    # the slots hold the newest AVs, so with few slots few reach the road's end in an episode
    assert ends["terminated"] >= (10 if slots == 30 else 3) and ends["truncated"] >= slots
    if slots == 30:
        assert vacant_steps > 0 and env.vacant_steps == vacant_steps
    else:
        assert env.driven_steps > 0 and env.vacant_steps == vacant_steps == 0


# ------------------------------------------------------------------ advantages ---------------

class Recorder(BaseCallback):
    """Keeps what every env step of the rollout returned (before SB3 bootstraps time-outs)."""

    def __init__(self):
        super().__init__()
        self.rewards, self.dones, self.infos = [], [], []

    def _on_step(self) -> bool:
        self.rewards.append(np.array(self.locals["rewards"], np.float64))
        self.dones.append(self.locals["dones"].copy())
        self.infos.append([dict(i) for i in self.locals["infos"]])
        return True


def gae(rewards, values, gamma, lam) -> np.ndarray:
    """GAE of one whole episode that ends in a terminal state (no bootstrap after it)."""
    adv = np.zeros(len(rewards))
    last = 0.0
    for t in reversed(range(len(rewards))):
        nxt = values[t + 1] if t + 1 < len(rewards) else 0.0
        last = rewards[t] + gamma * nxt - values[t] + gamma * lam * last
        adv[t] = last
    return adv


@pytest.fixture(scope="module")
def rollout():
    env = FleetVecEnv(n_roads=1, slots_per_road=24, config={**SHORT, "max_steps": 100}, seed=3)
    model = PPO("MlpPolicy", env, n_steps=256, batch_size=256, n_epochs=1, gamma=0.9,
                gae_lambda=0.8, seed=0, device="cpu")
    env.driver = model
    rec = Recorder()
    _, callback = model._setup_learn(model.n_steps * env.num_envs, rec)
    callback.on_training_start(locals(), globals())
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
    return model, rec


def value_of(model, obs) -> float:
    with th.no_grad():
        return float(model.policy.predict_values(obs_as_tensor(obs[None], model.device))[0, 0])


def test_advantages_stay_inside_each_av_episode(rollout):
    model, rec = rollout
    buf = model.rollout_buffer
    gamma, lam = model.gamma, model.gae_lambda
    dones = np.array(rec.dones)                        # (T, n)
    env_rewards = np.array(rec.rewards)
    T, n = dones.shape
    assert (T, n) == buf.rewards.shape == (256, 24)
    # episode_starts mark the step after every done (and the first step after the reset)
    assert (buf.episode_starts[1:] == dones[:-1]).all() and buf.episode_starts[0].all()
    checked = {"terminated": 0, "truncated": 0, "vacant": 0, "after_other": 0}
    for i in range(n):
        for t1 in range(T):
            info = rec.infos[t1][i]
            if info.get("vacant"):
                # a one-step episode of reward 0 ending in a terminal state: A = −V
                assert buf.rewards[t1, i] == 0.0
                assert buf.advantages[t1, i] == pytest.approx(-buf.values[t1, i], abs=1e-6)
                checked["vacant"] += 1
                continue
            if "episode" not in info:
                continue
            t0 = t1 - info["episode"]["l"] + 1
            assert t0 >= 0                             # the rollout began at the reset
            ep = slice(t0, t1 + 1)
            assert buf.episode_starts[t0, i] and not dones[t0:t1, i].any()
            assert {rec.infos[t][i]["vid"] for t in range(t0, t1 + 1)} == {info["vid"]}
            rewards = env_rewards[ep, i].copy()
            assert rewards.sum() == pytest.approx(info["episode"]["r"], rel=1e-5, abs=1e-4)
            if info["TimeLimit.truncated"]:             # SB3 bootstraps from the final obs
                boot = gamma * value_of(model, info["terminal_observation"])
                assert buf.rewards[t1, i] == pytest.approx(rewards[-1] + boot, abs=1e-5)
                rewards[-1] += boot
                checked["truncated"] += 1
            else:
                checked["terminated"] += 1
                # a done step: no bootstrap, A = r − V
                assert buf.advantages[t1, i] == pytest.approx(
                    buf.rewards[t1, i] - buf.values[t1, i], abs=1e-5)
            assert np.allclose(buf.rewards[ep, i], rewards, atol=1e-5)
            want = gae(rewards, buf.values[ep, i].astype(np.float64), gamma, lam)
            np.testing.assert_allclose(buf.advantages[ep, i], want, rtol=1e-4, atol=1e-4)
            np.testing.assert_allclose(buf.returns[ep, i], want + buf.values[ep, i],
                                       rtol=1e-4, atol=1e-4)
            if t0 > 0 and not rec.infos[t0 - 1][i].get("vacant"):
                checked["after_other"] += 1            # right after another AV's episode
    assert checked["terminated"] >= 5 and checked["truncated"] >= 10
    assert checked["vacant"] > 0 and checked["after_other"] > 0, checked


# ------------------------------------------------------------------ PPO smoke run ------------

def test_ppo_learns_on_the_fleet_env():
    env = FleetVecEnv(n_roads=2, slots_per_road=16, config={"max_steps": 200}, seed=0)
    model = PPO("MlpPolicy", env, n_steps=100, batch_size=800, n_epochs=1, seed=0, device="cpu")
    env.driver = model
    model.learn(total_timesteps=200 * env.num_envs)   # one road episode: the slots' ends count
    assert model.num_timesteps >= 6400
    assert len(model.ep_info_buffer) > 0
    assert all(1 <= e["l"] <= 200 and np.isfinite(e["r"]) for e in model.ep_info_buffer)
    assert env.driven_steps > 0


# ------------------------------------------------------------------ packaging ----------------

# Regression: FleetVecEnv needs only the "train" extra; its helpers once came from parallel.py,
# which imports pettingzoo.
def test_fleet_vec_env_needs_only_the_train_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pettingzoo", None)       # as if it were not installed
    for name in ("tpacc_gym.envs.fleet.sb3", "tpacc_gym.envs.fleet.parallel"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    sb3 = importlib.import_module("tpacc_gym.envs.fleet.sb3")
    assert sb3.FleetVecEnv.__name__ == "FleetVecEnv"


def test_actions_of_the_wrong_size_are_refused():
    env = FleetVecEnv(n_roads=1, slots_per_road=4, config={"max_steps": 20},
                      driver=ZeroDriver())
    env.reset()
    for bad in (np.zeros((8, 1)), np.zeros(7), np.zeros((4, 2)), np.zeros((1, 4, 1))):
        with pytest.raises(ValueError, match=r"expected one per slot"):
            env.step_async(bad)
    env.step_async(np.zeros(4))                      # (n,) and (n, 1) are both fine
    env.step_wait()


def test_stats_count_every_av_step_of_every_road_and_clear():
    """stats(): the reward terms' mean per AV-step equals the mean of the step's own terms over
    every AV (slotted or driven), the cap share counts the overrides, and a call clears them."""
    from tpacc_gym.control.reward import REWARD_TERMS

    env = FleetVecEnv(n_roads=2, slots_per_road=4, config=SHORT, seed=1, driver=ZeroDriver())
    env.reset()
    sums, n, capped = np.zeros(len(REWARD_TERMS)), 0, 0
    step = env.roads.step

    def counting(requests):
        nonlocal sums, n, capped
        out = step(requests)
        sums += out.terms.sum(axis=0)
        n += out.terms.shape[0]
        capped += int((out.override > 0).sum())
        return out

    env.roads.step = counting
    rng = np.random.default_rng(0)
    for _ in range(60):
        env.step(rng.uniform(-1, 1, (env.num_envs, 1)).astype(np.float32))
    st = env.stats()
    assert st["av_steps"] == n > 4 * 60                    # more AVs than the 8 slots
    for k, t in enumerate(REWARD_TERMS):
        assert st["terms"][t] == pytest.approx(sums[k] / n)
    assert st["cap_share"] == pytest.approx(capped / n) and 0 < st["cap_share"] < 1
    assert 0.0 <= st["breakdown_share"] <= 1.0
    again = env.stats()
    assert again["av_steps"] == 0 and np.isnan(again["cap_share"])
