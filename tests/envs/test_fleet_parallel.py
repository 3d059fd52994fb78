"""The fleet env as a PettingZoo ParallelEnv (tpacc_gym.envs.fleet.parallel): PettingZoo's API
test, determinism by seed, agents entering and leaving, spaces, the reward as the weighted sum of
its terms (and the terms against their formulas), config and step errors, the share presets."""

import warnings

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

with warnings.catch_warnings():         # pettingzoo.test imports its deprecated creation API
    warnings.simplefilter("ignore", DeprecationWarning)
    from pettingzoo.test import parallel_api_test  # noqa: E402

from tpacc_gym.control.reward import BREAKDOWN_SPEED_MPS, FLEET_TERMS  # noqa: E402
from tpacc_gym.core.params import KKParams  # noqa: E402
from tpacc_gym.envs.fleet import parallel_env  # noqa: E402

SHORT = {"road": {"length": 4000.0, "x_on": 2500.0}, "max_steps": 400}
# Distinct, non-default weights: a term dropped from the sum or given another's weight shows.
WEIGHTS = {"efficiency": 0.7, "comfort": 0.3, "headway": 0.9, "safety": 1.7,
           "throughput": 0.11, "queue": 0.23, "bottleneck": 0.37, "breakdown": 0.41}
V_FREE = KKParams().v_free            # m/s, the default main-road free speed
Q_SUM = 2320.0                        # veh/h, q_in + q_on of the default preset "20pct"


def random_actions(env, rng) -> dict:
    return {a: rng.uniform(-1, 1, 1).astype(np.float32) for a in env.agents}


@pytest.fixture(scope="module")
def short_run():
    """One whole episode on a short road with random actions: every step's outputs."""
    env = parallel_env(config=SHORT)
    obs, infos = env.reset(seed=11)
    rng = np.random.default_rng(0)
    first = (list(env.agents), obs, infos)
    steps = []
    while env.agents:
        before = list(env.agents)
        out = env.step(random_actions(env, rng))
        steps.append((before, out, list(env.agents)))
    return env, first, steps


# ------------------------------------------------------------------ PettingZoo API -----------

def test_pettingzoo_parallel_api_test_passes():
    with warnings.catch_warnings():
        # The API test passes reset options the env ignores (with a warning), and possible_agents
        # is an upper bound of the vehicle ids, so not all of them end each episode.
        warnings.filterwarnings("ignore", message="reset options")
        warnings.filterwarnings("ignore", message="No agents present")
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        parallel_api_test(parallel_env(config={"max_steps": 150}), num_cycles=200)


# ------------------------------------------------------------------ determinism --------------

def rollout(seed: int, n: int = 50):
    env = parallel_env(config={"max_steps": 150})
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    trace = [sorted((a, o.tobytes()) for a, o in obs.items())]
    for _ in range(n):
        actions = {a: rng.uniform(-1, 1, 1).astype(np.float32) for a in sorted(env.agents)}
        obs, rewards, terms, truncs, _ = env.step(actions)
        trace.append(sorted((a, obs[a].tobytes(), rewards[a], terms[a], truncs[a])
                            for a in obs))
    return trace


def test_same_seed_same_episode_other_seed_other_episode():
    a, b = rollout(3), rollout(3)
    assert len(a) == 51 and a == b
    assert rollout(4) != a
    # a reset with the same seed on a used env replays it too
    env = parallel_env(config={"max_steps": 150})
    env.reset(seed=5)
    for _ in range(10):
        env.step({x: np.zeros(1, np.float32) for x in env.agents})
    obs1, _ = env.reset(seed=3)
    assert sorted((x, o.tobytes()) for x, o in obs1.items()) == a[0]


# ------------------------------------------------------------------ agents come and go -------

def test_agents_enter_leave_and_all_are_truncated_at_the_end(short_run):
    env, (agents0, obs0, infos0), steps = short_run
    assert len(steps) == SHORT["max_steps"]
    assert agents0 and set(obs0) == set(agents0) == set(infos0)
    seen, gone, entered = set(agents0), set(), set()
    for k, (before, (obs, rewards, terms, truncs, infos), after) in enumerate(steps):
        last = k == len(steps) - 1
        new = [a for a in obs if a not in before]
        assert set(obs) == set(rewards) == set(terms) == set(truncs) == set(infos)
        assert set(before) <= set(obs)
        for a in new:                                 # an entering agent: first obs, reward 0
            assert a not in seen and rewards[a] == 0.0 and not terms[a]
            assert "rewards" not in infos[a]
        entered |= set(new)
        seen |= set(new)
        for a in obs:
            assert infos[a]["vid"] == int(a[3:]) and infos[a]["t"] == k + 1
            assert a in env.possible_agents
            assert not (terms[a] and truncs[a])
        left = {a for a in before if terms[a]}
        assert not left & gone and not set(obs) & gone      # a terminated agent never returns
        gone |= left
        if last:
            assert after == []
            assert all(truncs[a] for a in obs if not terms[a])
        else:
            assert not any(truncs.values())
            # the agents now: those that stayed and those that entered, in the order of the
            # road's rows (main road downstream first, then the on-ramp)
            # (test_each_agent_stays_with_its_vehicle checks the order)
            assert sorted(after) == sorted([a for a in before if not terms[a]] + new)
    assert len(entered) >= 10 and len(gone) >= 5
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_spaces_and_observations(short_run):
    env, (agents0, obs0, _), steps = short_run
    space = env.observation_space("av_1")
    assert space is env.observation_space("av_1")
    assert space.dtype == np.float32 and space.shape == (17,)
    assert env.action_space("av_1").shape == (1,)
    for obs in [obs0] + [out[0] for _, out, _ in steps[::10] + steps[-1:]]:
        for a, o in obs.items():
            assert o.dtype == np.float32 and o in env.observation_space(a), (a, o)


# ------------------------------------------------------------------ reward -------------------

def test_reward_is_the_weighted_sum_of_the_fleet_terms_and_terms_follow_their_formulas():
    env = parallel_env(config={**SHORT, "reward_weights": WEIGHTS, "max_steps": 120})
    assert env.config["reward_weights"] == {**env.config["reward_weights"], **WEIGHTS}
    _, infos = env.reset(seed=2)
    rng = np.random.default_rng(1)
    queued_before = next(iter(infos.values()))["road"]["queued"]
    checked_left = 0
    while env.agents:
        before = list(env.agents)
        obs, rewards, terms, truncs, infos = env.step(random_actions(env, rng))
        for a in before:
            t = infos[a]["rewards"]
            assert tuple(t) == FLEET_TERMS
            assert rewards[a] == pytest.approx(sum(WEIGHTS[k] * t[k] for k in FLEET_TERMS),
                                               rel=1e-12, abs=1e-12)
            assert t["safety"] == pytest.approx(-infos[a]["safety_override_mps"] / 3.0)
            if terms[a]:                 # it left: only its safety and system terms count
                assert t["efficiency"] == t["comfort"] == t["headway"] == 0.0
                checked_left += 1
            else:
                v = infos[a]["v"]
                assert t["efficiency"] == pytest.approx(v / V_FREE - 1.0)
                assert -1.0 <= t["headway"] <= 0.0 and t["comfort"] <= 0.0
        # the road's system terms are split evenly among the AVs that were on it
        road = infos[before[0]]["road"]
        system = {k: [infos[a]["rewards"][k] for a in before] for k in FLEET_TERMS[4:]}
        for k, shares in system.items():
            assert max(shares) - min(shares) <= 1e-12, k
        n = len(before)
        v_bar = road["bottleneck_speed_mps"]
        assert sum(system["throughput"]) == pytest.approx(road["passed"] * 3600 / Q_SUM - 1)
        assert sum(system["queue"]) == pytest.approx(
            -(road["queued"] - queued_before) * 3600 / Q_SUM, abs=1e-12)
        if v_bar is None:
            assert system["bottleneck"][0] == system["breakdown"][0] == 0.0
        else:
            assert system["bottleneck"][0] * n == pytest.approx(-max(0, V_FREE - v_bar) / V_FREE,
                                                                abs=1e-12)
            assert system["breakdown"][0] * n == (-1.0 if v_bar < BREAKDOWN_SPEED_MPS else 0.0)
        queued_before = road["queued"]
    assert checked_left > 0


# ------------------------------------------------------------------ errors -------------------

def test_bad_configs_are_refused_at_construction():
    with pytest.raises(ValueError, match="av_share"):
        parallel_env(config={"av_share": 0.0})
    with pytest.raises(ValueError, match="unknown config key"):
        parallel_env(config={"max_step": 100})
    with pytest.raises(ValueError, match="speed_dip"):
        parallel_env(config={"reward_weights": {"speed_dip": 0.5}})
    with pytest.raises(ValueError, match="render_mode"):
        parallel_env(render_mode="human")
    with pytest.raises(ValueError, match="preset"):
        parallel_env(config={"preset": "50pct"})


def test_bad_actions_raise_before_the_step_runs():
    env = parallel_env(config={"max_steps": 20})
    env.reset(seed=0)
    live = list(env.agents)
    assert len(live) >= 2
    actions = {a: np.zeros(1, np.float32) for a in live}
    with pytest.raises(ValueError, match="missing"):
        env.step({a: x for a, x in actions.items() if a != live[1]})
    with pytest.raises(ValueError, match="finite"):
        env.step({**actions, live[0]: np.array([np.nan], np.float32)})
    with pytest.raises(ValueError, match="no live agent"):
        env.step({**actions, "av_999999": np.zeros(1, np.float32)})
    # nothing ran: the next good step is the episode's first
    _, _, _, _, infos = env.step(actions)
    assert all(i["t"] == 1 for i in infos.values())


def test_share_presets():
    env = parallel_env(config={"preset": "2pct"})
    assert env.config["av_share"] == 0.02
    assert (env.config["q_in"], env.config["q_on"]) == (2000.0, 320.0)
    assert parallel_env().config["av_share"] == 0.2
    # a preset key and an explicit share: the explicit one wins
    assert parallel_env(config={"preset": "2pct", "av_share": 0.1}).config["av_share"] == 0.1


# ------------------------------------------------------------------ thin shares --------------

# Regression (found while writing these tests): when every agent left the road in a step, the
# AVs that entered while step() simulated on were dropped and the episode ended early.
def test_a_road_left_without_avs_simulates_on_until_one_enters():
    config = {"preset": "2pct", "road": {"length": 4000.0, "x_on": 2500.0}, "max_steps": 600}
    env = parallel_env(config=config)
    for seed in (0, 1, 3, 4):
        env.reset(seed=seed)
        last = None
        while env.agents:
            obs, _, terms, truncs, infos = env.step({a: np.zeros(1, np.float32)
                                                     for a in env.agents})
            assert set(env.agents) <= set(obs)          # every live agent got an observation
            last = infos
        t = {i["t"] for i in last.values()}
        assert t == {config["max_steps"]}, f"seed {seed}: the episode ended at t = {t}"
        assert any(truncs.values()) or all(terms.values())


# Regression: step() matches agent k with row k of the road's rows, which come in the core's
# order (main road downstream first, then the on-ramp); the agents list once kept the old order
# plus the entered ones, so after a merge actions drove other vehicles.
def test_each_agent_stays_with_its_vehicle():
    env = parallel_env(config={**SHORT, "max_steps": 120})
    _, infos = env.reset(seed=2)
    rng = np.random.default_rng(1)
    v_before = {a: i["v"] for a, i in infos.items()}
    for step in range(1, 121):
        before = list(env.agents)
        _, _, terms, _, infos = env.step(random_actions(env, rng))
        # the comfort term is -(Δv / a_max)², Δv the agent's own speed change: its speed after
        # this step minus its speed after the last one, both as its infos report them
        for a in before:
            if not terms[a]:
                want = -((infos[a]["v"] - v_before[a]) / 3.0) ** 2
                got = infos[a]["rewards"]["comfort"]
                assert got == pytest.approx(want, abs=1e-9), (step, a, got, want)
        v_before = {a: i["v"] for a, i in infos.items() if "v" in i}
        # (internal) the invariant step() relies on: agent k is the vehicle of row k
        if env.agents:
            assert env.agents == [f"av_{v}" for v in env.roads.where[:, 3].tolist()], step


def test_an_action_of_more_than_one_number_is_refused():
    env = parallel_env(config={**SHORT, "max_steps": 20})
    env.reset(seed=0)
    actions = {a: np.zeros(1, np.float32) for a in env.agents}
    actions[env.agents[0]] = np.zeros(3, np.float32)
    with pytest.raises(ValueError, match=r"expected \(1,\)"):
        env.step(actions)
    actions[env.agents[0]] = np.zeros(0, np.float32)
    with pytest.raises(ValueError, match=r"expected \(1,\)"):
        env.step(actions)
    actions[env.agents[0]] = 0.5                       # a plain number is one action
    env.step(actions)


def test_the_env_class_carries_its_sections():
    from tpacc_gym.envs.fleet.parallel import FleetParallelEnv

    doc = FleetParallelEnv.__doc__
    for section in ("## Agents", "## Observation and action", "## Reward",
                    "## Steps without agents", "## Arguments"):
        assert section in doc, section
