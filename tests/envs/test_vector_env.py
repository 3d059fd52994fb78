"""Native vector env: equals N single envs, SAME_STEP autoreset, SB3 bridge and a PPO smoke run."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import tpacc_gym  # noqa: F401
from tpacc_gym.envs import ENV_ID, TPACCOnRampVectorEnv

CFG = {"road": {"length": 6000.0, "x_on": 4000.0}, "max_steps": 80}


def test_make_vec_uses_the_native_vector_env_and_declares_its_autoreset_mode():
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", config=CFG)
    assert isinstance(venv, TPACCOnRampVectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (2, 17) and obs.dtype == np.float32


@pytest.mark.parametrize("extra", [{}, {"warm_snapshots": 2, "fresh_road_probability": 0.8}])
def test_vector_env_with_n_seeds_equals_n_single_envs_across_resets(extra):
    cfg = dict(CFG, **extra)
    venv = TPACCOnRampVectorEnv(num_envs=3, config=cfg)
    singles = [gym.make(ENV_ID, config=cfg) for _ in range(3)]
    obs, _ = venv.reset(seed=5)
    assert np.array_equal(obs, np.stack([e.reset(seed=5 + i)[0] for i, e in
                                         enumerate(singles)]))
    rng = np.random.default_rng(0)
    resets = 0
    for _ in range(200):
        actions = rng.uniform(-1, 1, (3, 1)).astype(np.float32)
        o, r, te, tr, info = venv.step(actions)
        for i, env in enumerate(singles):
            so, sr, ste, stru, _ = env.step(actions[i])
            if ste or stru:
                assert np.array_equal(info["final_obs"][i], so)
                so, _ = env.reset()
                resets += 1
            assert np.array_equal(o[i], so) and r[i] == sr
            assert (te[i], tr[i]) == (ste, stru)
    assert resets >= 3


def test_vector_env_bad_input():
    with pytest.raises(ValueError, match="num_envs"):
        TPACCOnRampVectorEnv(num_envs=0)
    venv = TPACCOnRampVectorEnv(num_envs=2, config=CFG)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 1), np.float32))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.array([[0.0], [np.nan]], np.float32))
    with pytest.raises(ValueError, match="for 2 sub-envs"):
        venv.step(np.zeros((3, 1), np.float32))
    with pytest.raises(TypeError, match="actions = None"):
        venv.step(None)
    with pytest.raises(TypeError, match="dtype bool"):
        venv.step(np.array([[True], [False]]))
    with pytest.raises(TypeError, match="complex"):
        venv.step(np.zeros((2, 1), complex))
    with pytest.raises(ValueError, match=r"shape \(2, 1\), got \(2, 1, 1\)"):
        venv.step(np.zeros((2, 1, 1), np.float32))
    venv.step(np.zeros(2, np.float32))                 # (n,) is fine


def test_sb3_bridge_gives_terminal_observations_and_ppo_learns_a_little():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from tpacc_gym.envs.sb3 import TPACCOnRampSB3VecEnv

    env = TPACCOnRampSB3VecEnv(num_envs=2, config={**CFG, "max_steps": 20}, seed=1)
    env.reset()
    for _ in range(20):
        obs, rewards, dones, infos = env.step(np.zeros((2, 1), np.float32))
    assert dones.all()
    assert all("terminal_observation" in i and i["TimeLimit.truncated"] for i in infos)
    model = PPO("MlpPolicy", VecMonitor(TPACCOnRampSB3VecEnv(num_envs=4, config=CFG, seed=0)),
                n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    assert model.num_timesteps >= 256


def _episode_ends(venv, steps: int = 120):
    """Step a 1-sub-env vector env braking gently (so every real step costs): (t of each ending
    step, the reward, done flag and info["t"] of the step after it)."""
    venv.reset(seed=3)
    ends, after, last_end = [], [], None
    for t in range(steps):
        _, r, te, tr, info = venv.step(np.full((1, 1), -0.3, np.float32))
        if last_end == t - 1:
            after.append((float(r[0]), bool(te[0] or tr[0]), int(info["t"][0])))
        if te[0] or tr[0]:
            ends.append(t)
            last_end = t
    return ends, after


def test_reset_semantics_of_each_vectorization_mode():
    """The native env (SAME_STEP) starts the next episode in the ending step itself; Gymnasium's
    sync env (NEXT_STEP by default) spends one more step on the reset, with reward 0, ignoring
    its action; sync with autoreset_mode=SAME_STEP behaves as the native env."""
    cfg = dict(CFG, max_steps=20)
    native = gym.make_vec(ENV_ID, 1, vectorization_mode="vector_entry_point", config=cfg)
    sync = gym.make_vec(ENV_ID, 1, vectorization_mode="sync", config=cfg)
    assert sync.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    ends, after = _episode_ends(native)
    assert ends == [19, 39, 59, 79, 99, 119]             # every 20 steps, no step lost
    assert all(t == 1 and r != 0.0 for r, _, t in after)  # the step after is the new episode's 1st
    ends, after = _episode_ends(sync)
    assert ends == [19, 40, 61, 82, 103]                 # one extra step per episode
    assert all(r == 0.0 and not done and t == 0 for r, done, t in after)   # the reset step
    same = gym.make_vec(ENV_ID, 1, vectorization_mode="sync", config=cfg,
                        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})
    assert _episode_ends(same)[0] == [19, 39, 59, 79, 99, 119]
