"""One observation builder: the env's ego observation (built in its kernel from the state) and
`observations_from_rows` (built from control rows: the fleet env, the board, string stability,
the highway bridge) agree on real rows, for every layout option (follower, frames)."""

import numpy as np
import pytest

import tpacc_gym  # noqa: F401  (registers the envs)
from tpacc_gym.control import observation as obs_layout
from tpacc_gym.control.policy import observations_from_rows


def _follower_of(env) -> tuple[float, float, bool]:
    """The vehicle right behind the ego, read from the simulator's state: gap m, speed m/s."""
    ep = env.unwrapped.episodes
    st, kp, eg = ep.sim.state, ep.sim.kp, ep.egos
    lane, slot = int(eg.lane[0]), int(eg.slot[0])
    if slot + 1 >= st.head[0, lane] + st.count[0, lane]:
        return 0.0, 0.0, False
    gap = (st.x[0, lane, slot] - st.x[0, lane, slot + 1] - kp.d) / 100.0
    return float(gap), float(st.v[0, lane, slot + 1]) / 100.0, True


def _frame(row, follower, fol) -> np.ndarray:
    followers = tuple(np.array([x]) for x in fol) if follower else None
    return observations_from_rows(row[None], follower, followers)[0].astype(np.float32)


@pytest.mark.parametrize("follower", [False, True])
@pytest.mark.parametrize("frames", [1, 3])
def test_the_env_and_the_row_builder_agree_on_real_rows(follower, frames):
    import gymnasium as gym

    env = gym.make("TPACC-OnRamp-v0", config={"follower": follower, "frames": frames,
                                              "q_on": 600.0, "max_steps": 120})
    width = len(obs_layout.layout(follower))
    obs, info = env.reset(seed=3)
    history = [_frame(info["ego_observation"], follower, _follower_of(env))] * frames
    rng = np.random.default_rng(0)
    checked = with_follower = 0
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, (1,)).astype(np.float32))
        done = terminated or truncated
        if done:
            break
        fol = _follower_of(env)
        history = history[1:] + [_frame(info["ego_observation"], follower, fol)]
        np.testing.assert_array_equal(obs, np.concatenate(history))   # every frame, bit for bit
        checked += 1
        with_follower += fol[2]
    assert obs.shape == (frames * width,) and checked > 50
    assert not follower or with_follower > 0


def test_the_fleet_env_observes_through_the_same_builder():
    from tpacc_gym.envs.fleet.spaces import observations

    pytest.importorskip("pettingzoo")
    from tpacc_gym.envs.fleet import parallel_env

    env = parallel_env(config={"max_steps": 60})
    obs, _ = env.reset(seed=1)
    for _ in range(20):
        obs, *_ = env.step({a: np.zeros(1, np.float32) for a in env.agents})
    rows = env.roads.rows
    built = observations_from_rows(rows).astype(np.float32)
    np.testing.assert_array_equal(observations(rows), built)
    assert rows.shape[0] > 0 and all(o.shape == built[0].shape for o in obs.values())


def test_the_follower_layout_needs_the_follower():
    with pytest.raises(ValueError, match="needs followers"):
        observations_from_rows(np.zeros((1, 17)), follower=True)
