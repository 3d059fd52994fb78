"""Episodes over shared traffic (traffic_horizon), the vector env's grouped infos, and the ego
kernels with and without numba."""

import json
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import tpacc_gym  # noqa: F401
from tpacc_gym.core.state import VTYPE_EXTERNAL, VTYPE_HUMAN
from tpacc_gym.envs import ENV_ID, REWARD_TERMS, TPACCOnRampVectorEnv

CFG = {"road": {"length": 6000.0, "x_on": 4000.0}, "max_steps": 30,
       "fresh_road_probability": 0.0, "ego_lane": "main"}


def vtype_of(sim, vid):
    st = sim.state
    hit = np.argwhere(st.vid[0, :, :] == vid)
    for lane, slot in hit:
        if st.head[0, lane] <= slot < st.head[0, lane] + st.count[0, lane]:
            return int(st.vtype[0, lane, slot])
    return None


def test_resets_without_seed_share_the_traffic_until_the_horizon():
    env = gym.make(ENV_ID, config={**CFG, "traffic_horizon": 100.0}).unwrapped
    _, info = env.reset(seed=2)
    stream, first_ego = env.stream, env.ego
    assert info["traffic_t"] == 0
    for _ in range(30):
        *_, trunc, info = env.step(np.array([0.0], np.float32))
    assert trunc and info["traffic_t"] == 30
    _, info = env.reset()
    assert env.stream == stream and info["traffic_t"] == 30 and env.ego != first_ego
    assert vtype_of(env.sim, first_ego) == VTYPE_HUMAN        # the last ego drives on, human
    assert vtype_of(env.sim, env.ego) == VTYPE_EXTERNAL
    for _ in range(3):                                        # past the horizon: a new road
        for _ in range(30):
            env.step(np.array([0.0], np.float32))
        _, info = env.reset()
    assert env.stream != stream and info["traffic_t"] == 0
    _, info = env.reset(seed=2)                               # a seed always starts afresh
    assert env.stream == stream and info["traffic_t"] == 0 and env.ego == first_ego


def test_fresh_road_probability_mixes_fresh_and_continued_roads():
    env = gym.make(ENV_ID, config={**CFG, "traffic_horizon": 10000.0,
                                   "fresh_road_probability": 0.5}).unwrapped
    env.reset(seed=5)
    fresh = []
    for _ in range(16):
        stream = env.stream
        env.step(np.array([0.0], np.float32))
        _, info = env.reset()
        fresh.append(env.stream != stream)
        assert (info["traffic_t"] == 0) == fresh[-1]          # a fresh road starts at 0
    assert 2 <= sum(fresh) <= 14                             # both kinds, about half each
    never = gym.make(ENV_ID, config={**CFG, "traffic_horizon": 10000.0}).unwrapped
    never.reset(seed=5)
    stream = never.stream
    for _ in range(5):
        never.step(np.array([0.0], np.float32))
        never.reset()
    assert never.stream == stream                            # probability 0: always continued


def test_ego_start_range_draws_the_start_per_episode():
    env = gym.make(ENV_ID, config={**CFG, "ego_start": [100.0, 1500.0],
                                   "traffic_horizon": 0.0}).unwrapped
    starts = []
    for seed in range(6):
        _, info = env.reset(seed=seed)
        starts.append(info["ego"]["x_rel_merge"])
    # the nearest vehicle to a start drawn from [-1500, -100] m; spread over the range
    assert all(-1700.0 <= x <= 100.0 for x in starts) and np.ptp(starts) > 300.0
    with pytest.raises(ValueError, match=r"ego_start\[1\]"):
        gym.make(ENV_ID, config={**CFG, "ego_start": [900.0, 100.0]})
    with pytest.raises(ValueError, match="ego_start"):
        gym.make(ENV_ID, config={**CFG, "ego_start": [1.0, 2.0, 3.0]})
    with pytest.raises(ValueError, match="fresh_road_probability"):
        gym.make(ENV_ID, config={**CFG, "fresh_road_probability": 1.5})


def test_ego_lane_both_starts_some_episodes_on_the_on_ramp():
    env = gym.make(ENV_ID, config={**CFG, "ego_lane": "both", "ramp_probability": 0.5,
                                   "traffic_horizon": 10000.0}).unwrapped
    _, info = env.reset(seed=1)
    lanes = [info["ego"]["lane"]]
    for _ in range(15):
        env.step(np.array([0.0], np.float32))
        _, info = env.reset()
        lanes.append(info["ego"]["lane"])
    assert 3 <= sum(lanes) <= 13                             # 1 = on-ramp, about half
    ramp = gym.make(ENV_ID, config={**CFG, "ego_lane": "both", "ramp_probability": 1.0})
    _, info = ramp.reset(seed=1)
    assert info["ego"]["lane"] == 1
    with pytest.raises(ValueError, match="ramp_probability"):
        gym.make(ENV_ID, config={**CFG, "ego_lane": "both", "ramp_probability": -0.1})
    with pytest.raises(ValueError, match="q_on"):             # "both" needs both inflows
        gym.make(ENV_ID, config={**CFG, "ego_lane": "both", "q_on": 0.0})


def test_zero_horizon_warms_up_at_every_reset():
    env = gym.make(ENV_ID, config={**CFG, "traffic_horizon": 0.0}).unwrapped
    env.reset(seed=0)
    streams = {env.stream}
    for _ in range(3):
        env.step(np.array([0.0], np.float32))
        _, info = env.reset()
        streams.add(env.stream)
        assert info["traffic_t"] == 0
    assert len(streams) == 4


def test_vector_infos_are_grouped_with_masks_and_match_the_single_env_info():
    venv = TPACCOnRampVectorEnv(num_envs=3, config=CFG)
    _, infos = venv.reset(seed=1)
    assert infos["_rewards"].all() and set(REWARD_TERMS) <= set(infos["rewards"])
    ended = False
    for _ in range(40):
        _, rewards, terms, truncs, infos = venv.step(np.full((3, 1), 0.3, np.float32))
        for i in range(3):
            single = venv.info_of(i)
            assert infos["ego"]["vid"][i] == single["ego"]["vid"]
            assert infos["safety_interventions"][i] == single["safety_interventions"]
            for t in REWARD_TERMS:
                assert infos["rewards"][t][i] == single["rewards"][t]
            h = single["ego"]["time_headway"]
            assert (np.isnan(infos["ego"]["time_headway"][i]) if h is None else
                    infos["ego"]["time_headway"][i] == h)
        if (terms | truncs).any():
            ended = True
            i = int(np.flatnonzero(terms | truncs)[0])
            assert infos["_final_obs"][i] and infos["final_info"]["_t"][i]
            assert infos["final_info"]["t"][i] == 30 and infos["t"][i] == 0   # reset info
    assert ended


SCRIPT = """
import json, numpy as np, gymnasium as gym, tpacc_gym
env = gym.make("TPACC-OnRamp-v0", config={"road": {"length": 6000.0, "x_on": 4000.0},
               "max_steps": 25, "follower": True, "frames": 2, "av_share": 0.3})
obs, _ = env.reset(seed=4)
out = [obs.tolist()]
rng = np.random.default_rng(0)
for _ in range(60):
    obs, r, te, tr, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
    out.append(obs.tolist() + [r, info["safety_interventions"]])
    if te or tr:
        obs, _ = env.reset()
        out.append(obs.tolist())
print(json.dumps(out))
"""


def test_env_kernels_give_the_same_episodes_without_numba():
    runs = []
    for disable in ("0", "1"):
        env = {**os.environ, "NUMBA_DISABLE_JIT": disable}
        out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                             env=env, timeout=900)
        assert out.returncode == 0, out.stderr
        runs.append(json.loads(out.stdout))
    assert runs[0] == runs[1]


def test_an_ego_on_the_on_ramp_is_found_on_a_fresh_road():
    env = gym.make(ENV_ID, config={**CFG, "ego_lane": "ramp", "ego_start": 300.0})
    obs, info = env.reset(seed=0)
    assert info["ego"]["lane"] == 1 and info["traffic_t"] >= 0
    for _ in range(30):
        obs, r, term, trunc, info = env.step(np.array([0.5], np.float32))
        if term or trunc:
            break
    assert info["ego"]["lane"] == 0                      # merged within the episode


def test_warm_snapshots_replace_the_warm_up_and_keep_seeded_resets_reproducible():
    """warm_snapshots = 1: every fresh road starts as the same warmed-up road (no warm-up run)
    and then differs by its own stream; a seeded reset gives the same episode whatever the env
    ran before. Without snapshots two seeds start from different roads."""
    cfg = dict(CFG, warm_snapshots=1)

    def start(env, seed):
        env.reset(seed=seed)
        sim = env.unwrapped.sim
        return [sim.state.x[0, 0, sim.state.head[0, 0]: sim.state.head[0, 0] + 5].copy(),
                int(sim.state.t[0])]

    env = gym.make(ENV_ID, config=cfg)
    (x1, t1), (x2, t2) = start(env, 1), start(env, 2)
    warm = env.unwrapped.scenario.warmup_steps
    assert np.array_equal(x1, x2) and t1 == t2 == warm
    plain = gym.make(ENV_ID, config=CFG)
    assert not np.array_equal(start(plain, 1)[0], start(plain, 2)[0])

    def episode(env, seed):
        obs = [env.reset(seed=seed)[0]]
        for _ in range(60):
            o, _, te, tr, _ = env.step(np.zeros(1, np.float32))
            obs.append(o if not (te or tr) else env.reset()[0])
        return np.array(obs)

    other = gym.make(ENV_ID, config=cfg)
    episode(other, 9)                                   # history: must not matter
    a, b = episode(env, 5), episode(other, 5)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, episode(env, 6))       # another stream: another episode
    with pytest.raises(ValueError, match="warm_snapshots"):
        gym.make(ENV_ID, config={"warm_snapshots": -1})


def test_the_info_tables_are_addressed_by_name():
    """INFO_FLOATS / INFO_INTS are the tables' one definition: the kernel writes each row by its
    name's index, the env reads it back by name, and the values are the ones they name."""
    import gymnasium as gym

    from tpacc_gym.control import episode
    from tpacc_gym.control.external import OBS_INDEX

    floats = [getattr(episode, n) for n in dir(episode) if n.startswith("F_")]
    ints = [getattr(episode, n) for n in dir(episode) if n.startswith("I_")]
    assert sorted(floats) == list(range(len(episode.INFO_FLOATS)))
    assert sorted(ints) == list(range(len(episode.INFO_INTS)))
    env = gym.make("TPACC-OnRamp-v0", config={"max_steps": 30})
    env.reset(seed=2)
    for _ in range(10):
        _, _, _, _, info = env.step(env.action_space.sample())
    row = info["ego_observation"]
    assert info["ego"]["v"] == row[OBS_INDEX["v"]]
    assert info["ego"]["x_rel_merge"] == row[OBS_INDEX["x_rel_merge"]]
    assert info["ego"]["lane"] == int(row[OBS_INDEX["lane"]]) and info["t"] == 10
