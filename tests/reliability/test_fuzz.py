"""Fuzzing: extreme scenarios, adversarial actions, resets and config changes between episodes.

After every single step: no collision, order kept, speeds and positions in range, vehicles
conserved (`core.invariants`), observations inside the observation space and rewards finite.
The only exceptions allowed are the documented ValueErrors for non-finite actions, and those must
leave the state unchanged. The default run tries a few examples per target; the long mode
(tests/conftest.py) runs hundreds and writes the tally that results/reliability.md quotes.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import tpacc_gym  # noqa: F401  (registers the env ids)
from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.invariants import count_violations, describe
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.params import ACCParams, ExternalParams, KKParams, RoadParams, TPACCParams
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.envs.vector_env import TPACCOnRampVectorEnv

ATTACKS = ("throttle", "brake", "alternate", "random", "nan", "brake_check")
# A brake-checker brakes at its limit whenever a follower is within this gap (cm), else floors it.
BRAKE_CHECK_GAP_CM = 1000


def edge(low: float, high: float) -> st.SearchStrategy[float]:
    """Values at the ends of [low, high] as often as inside it."""
    return st.one_of(st.sampled_from([low, high]), st.floats(low, high, allow_nan=False))


unit = edge(0.0, 1.0)
gain = edge(0.0, 10.0)
limit = edge(0.01, 10.0)
flow = edge(0.0, 3600.0)                       # up to saturation: one vehicle per second


@st.composite
def kk_params(draw) -> KKParams:
    """Human-driver parameters anywhere in their validated ranges, ends included."""
    a = draw(limit)
    return KKParams(
        av_leader_drop=draw(st.sampled_from(["a_floor", "b_max"])),   # both collision-free
        d=draw(edge(1.0, 50.0)), v_free=draw(edge(1.0, 60.0)),
        a=a, b=draw(limit), k=draw(st.integers(0, 20)),
        p1=draw(unit), p0_low=draw(unit), p0_high=draw(unit), p2_low=draw(unit),
        p2_high=draw(unit), pa=draw(unit), pb=draw(unit), p_zero=draw(edge(0.0, 0.5)),
        v01=draw(edge(0.01, 60.0)), v21=draw(edge(0.0, 60.0)),
        a_accel=draw(gain), a_decel=draw(edge(0.0, a)), a_zero=draw(edge(0.0, a)))


@st.composite
def road_params(draw, max_length: float = 6000.0) -> RoadParams:
    """Roads of 100 m to `max_length` m with merge and ramp lengths at their limits."""
    length = draw(edge(100.0, max_length))
    merge = draw(edge(0.01, length))
    ramp = draw(edge(0.0, length - merge))
    x_on = draw(edge(ramp, length - merge))
    return RoadParams(length=length, x_on=x_on, merge_length=merge, ramp_length=ramp,
                      v_free_on=draw(edge(0.01, 60.0)),
                      lambda_b=draw(gain), dv_r1=draw(edge(0.0, 60.0)),
                      dv_r2=draw(edge(0.0, 60.0)))


@st.composite
def extreme_scenarios(draw) -> Scenario:
    return Scenario(
        q_in=draw(flow), q_on=draw(flow), av_share=draw(unit),
        av_share_on=draw(st.one_of(st.none(), unit)),
        av_model=draw(st.sampled_from(["acc", "tpacc", "external"])),
        acc=ACCParams(k1=draw(gain), k2=draw(gain), tau_d=draw(gain), a_max=draw(limit),
                      b_max=draw(limit)),
        tpacc=TPACCParams(k1=draw(gain), k2=draw(gain), k_dv=draw(gain), tau_p=draw(gain),
                          tau_g=draw(gain), a_max=draw(limit), b_max=draw(limit)),
        external=ExternalParams(a_max=draw(limit), b_max=draw(limit)),
        kk=draw(kk_params()), road=draw(road_params()),
        warmup=draw(st.sampled_from([0.0, 30.0, 120.0])))


def attack_values(attack: str, n: int, t: int, rng: np.random.Generator, low: float,
                  high: float) -> np.ndarray:
    """n requests of one kind: full throttle, full braking, alternating extremes, uniform noise
    beyond the range, or the same with NaN/inf mixed in."""
    if attack == "throttle":
        return np.full(n, high)
    if attack == "brake":
        return np.full(n, low)
    if attack == "alternate":
        return np.full(n, high if t % 2 else low)
    values = rng.uniform(2 * low, 2 * high, n)
    if attack == "nan" and n:
        values[rng.integers(n)] = rng.choice([np.nan, np.inf, -np.inf])
    return values


def brake_check_values(sim, where: np.ndarray, low: float, high: float) -> np.ndarray:
    """Requests of brake-checking external vehicles: `low` (full braking) for each vehicle with
    a follower closer than BRAKE_CHECK_GAP_CM in its lane, `high` for the others. The attack that
    (A11) as written cannot survive (docs/model.md#model-switches)."""
    st, d = sim.state, sim.kp.d
    out = np.full(where.shape[0], high)
    for k, (b, lane, slot, _) in enumerate(where):
        last = st.head[b, lane] + st.count[b, lane] - 1
        if slot < last and st.x[b, lane, slot] - st.x[b, lane, slot + 1] - d < BRAKE_CHECK_GAP_CM:
            out[k] = low
    return out


def state_copy(sim) -> list[np.ndarray]:
    return [a.copy() for a in sim.state]


def assert_same_state(sim, before) -> None:
    for name, a, b in zip(sim.state._fields, sim.state, before, strict=True):
        assert np.array_equal(a, b, equal_nan=True), f"{name} changed by a refused request"


def assert_invariants(sim, where: str) -> None:
    counts = count_violations(sim.state, sim.kp)
    assert not counts.any(), f"{where}: {describe(counts)}"


def drive(sim, scenario, plan, rng) -> tuple[int, int, int]:
    """Run `plan` [(attack, steps)] on the external vehicles, checking every invariant after
    every step and that a non-finite request is refused without a trace. Returns (steps,
    vehicle-steps, refused requests)."""
    ext = scenario.external
    steps = vehicle_steps = expected = 0
    for attack, n in plan:
        for _ in range(n):
            obs, where = sim.external_observations()
            if attack == "brake_check":
                a = brake_check_values(sim, where, -2 * ext.b_max, 2 * ext.a_max)
            else:
                a = attack_values(attack, obs.shape[0], steps, rng, -2 * ext.b_max,
                                  2 * ext.a_max)
            if not np.isfinite(a).all():
                before = state_copy(sim)
                with pytest.raises(ValueError, match="finite"):
                    sim.set_external_accelerations(a)
                assert_same_state(sim, before)
                expected += 1
                a = np.nan_to_num(a, nan=0.0, posinf=ext.a_max, neginf=-ext.b_max)
            if obs.shape[0]:
                sim.set_external_accelerations(a)
            sim.advance(1)
            steps += 1
            vehicle_steps += int(sim.vehicles().sum())
            assert_invariants(sim, f"step {steps} ({attack})")
    return steps, vehicle_steps, expected


def attack_plans(max_steps: int = 80):
    return st.lists(st.tuples(st.sampled_from(ATTACKS), st.integers(1, max_steps)),
                    min_size=1, max_size=12)


def test_fuzz_core(fuzz_settings, fuzz_tally):
    """ControlledSimulator: extreme scenarios, two realisations, adversarial external requests."""

    @fuzz_settings
    @given(scenario=extreme_scenarios(), seed=st.integers(0, 2**32 - 1), plan=attack_plans())
    def run(scenario, seed, plan):
        sim = ControlledSimulator(scenario, [realisation_rng(seed, 0), realisation_rng(seed, 1)],
                                  duration=3600)
        steps, vehicle_steps, expected = drive(sim, scenario, plan, np.random.default_rng(seed))
        fuzz_tally.add("core", cases=1, steps=steps, vehicle_steps=vehicle_steps,
                       expected_errors=expected)

    run()


@st.composite
def bottleneck_scenarios(draw) -> Scenario:
    """The paper's bottleneck (L_m 300 m, L_r 500 m) on a 3-km road, at and beyond its flows,
    under the default S1: native ACC/TPACC of the board's parameter ranges, or external
    vehicles driven by the attacks."""
    return Scenario(
        q_in=draw(edge(1500.0, 2600.0)), q_on=draw(edge(0.0, 1000.0)),
        av_share=draw(st.sampled_from([0.02, 0.2, 0.5, 1.0])),
        av_model=draw(st.sampled_from(["acc", "tpacc", "external"])),
        acc=ACCParams(k2=draw(edge(0.3, 1.2)), tau_d=draw(edge(1.0, 4.0))),
        tpacc=TPACCParams(k_dv=draw(edge(0.3, 1.2)), k2=draw(edge(0.3, 1.2)),
                          tau_g=draw(edge(1.0, 2.0))),
        road=RoadParams(length=3000.0, x_on=2000.0), warmup=draw(st.sampled_from([0.0, 120.0])))


def test_collision_search_at_the_bottleneck(fuzz_settings, fuzz_tally):
    """The follower floor (S1 "a_floor", docs/model.md#model-switches) against the attacks that
    break (A11) as written: brake-checking, full braking, alternating extremes, on a busy
    bottleneck; no collision or other violation after any step."""

    @fuzz_settings
    @given(scenario=bottleneck_scenarios(), seed=st.integers(0, 2**32 - 1),
           plan=attack_plans(200))
    def run(scenario, seed, plan):
        sim = ControlledSimulator(scenario, [realisation_rng(seed, 0), realisation_rng(seed, 1)],
                                  duration=3600)
        if scenario.warmup_steps:
            sim.advance(scenario.warmup_steps)
        steps, vehicle_steps, expected = drive(sim, scenario, plan, np.random.default_rng(seed))
        fuzz_tally.add("bottleneck", cases=1, steps=steps, vehicle_steps=vehicle_steps,
                       expected_errors=expected)

    run()


@st.composite
def env_configs(draw) -> dict:
    """Valid TPACC-OnRamp-v0 configs across every key, traffic near its limits."""
    road = draw(st.one_of(st.just({}), road_params(max_length=15000.0).map(
        lambda r: {k: getattr(r, k) for k in r.__dataclass_fields__})))
    x_on = road.get("x_on", 10000.0)
    cfg = {
        "q_in": draw(flow), "q_on": draw(flow), "av_share": draw(unit),
        "av_model": draw(st.sampled_from(["acc", "tpacc"])), "road": road,
        "ego_lane": draw(st.sampled_from(["main", "ramp", "both"])),
        "ramp_probability": draw(unit),
        "a_max": draw(limit), "b_max": draw(limit),
        "max_steps": draw(st.integers(1, 300)),
        "traffic_horizon": draw(st.sampled_from([0.0, 60.0, 1800.0])),
        "follower": draw(st.booleans()), "frames": draw(st.integers(1, 4)),
        "action": draw(st.sampled_from(["continuous", "discrete"])),
        "reward_weights": {"safety": draw(edge(-1e6, 1e6)), "comfort": draw(gain),
                           "queue": draw(gain)},
        "fresh_road_probability": draw(unit),
        "disturbance_followers": draw(st.integers(0, 8)),
        "warmup": draw(st.sampled_from([None, 0.0, 60.0])),
    }
    kk = draw(st.one_of(st.none(), kk_params()))
    cfg["kk"] = {} if kk is None else {k: getattr(kk, k) for k in kk.__dataclass_fields__}
    ramp_ok = road.get("ramp_length", 500.0) >= road.get("v_free_on", 22.2)
    if x_on < 1.0 or not ramp_ok:                 # room for an ego on the lane (validate)
        cfg["ego_lane"] = "ramp" if ramp_ok else "main"
        if x_on < 1.0 and not ramp_ok:
            cfg["road"] = {}
            x_on = 10000.0
    lanes = ("main", "ramp") if cfg["ego_lane"] == "both" else (cfg["ego_lane"],)
    for lane in lanes:
        flow_key = "q_in" if lane == "main" else "q_on"
        cfg[flow_key] = max(cfg[flow_key], 1.0)   # a vehicle to become the ego within 1 h
    cfg["ego_start"] = (draw(edge(0.0, x_on - 1.0)) if "main" in lanes
                        else draw(edge(0.0, 1000.0)))
    if draw(st.booleans()):                       # a range instead of a number
        cfg["ego_start"] = [cfg["ego_start"] / 2, cfg["ego_start"]]
    low = draw(edge(0.1, 100.0))
    cfg["headway_band"] = [low, draw(edge(low, 100.0))]
    cfg["discrete_actions"] = [-cfg["b_max"], 0.0, cfg["a_max"]]
    return cfg


BAD_CONFIGS = ({"q_in": -5.0}, {"frames": 0}, {"no_such_key": 1}, {"av_model": "idm"},
               {"reward_weights": {"speed": 1.0}}, {"kk": {"d": 0.0}}, {"a_max": float("nan")})


def env_action(env, attack: str, t: int, rng: np.random.Generator):
    """One action of the env's space for an attack ('nan' gives a non-finite one)."""
    space = env.action_space
    if isinstance(space, gym.spaces.Discrete):
        pick = {"throttle": space.n - 1, "brake": 0, "alternate": (space.n - 1) * (t % 2)}
        return int(pick.get(attack, rng.integers(space.n)))
    return attack_values(attack, 1, t, rng, -1.0, 1.0).astype(np.float32)


def check_step(env, obs, reward, info, where: str) -> None:
    assert env.observation_space.contains(obs), f"{where}: observation outside the space"
    assert np.isfinite(reward), f"{where}: reward {reward}"
    assert all(np.isfinite(v) for v in info["rewards"].values()), f"{where}: {info['rewards']}"
    assert_invariants(env.unwrapped.sim, where)


def test_fuzz_env(fuzz_settings, fuzz_tally):
    """TPACC-OnRamp-v0: random configs, adversarial actions, resets with and without seeds and
    config changes between episodes."""

    @fuzz_settings
    @given(configs=st.lists(env_configs(), min_size=1, max_size=3),
           seed=st.integers(0, 2**31 - 1),
           plan=st.lists(st.tuples(st.sampled_from(ATTACKS + ("reset", "reseed", "reconfig",
                                                              "badconfig")),
                                   st.integers(1, 120)), min_size=1, max_size=10))
    def run(configs, seed, plan):
        env = gym.make("TPACC-OnRamp-v0", config=configs[0])
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=seed)
        assert_invariants(env.unwrapped.sim, "after the first reset")
        steps = vehicle_steps = expected = 0
        for k, (attack, n) in enumerate(plan):
            if attack == "badconfig":             # refused; the running episode goes on
                with pytest.raises((ValueError, TypeError)):
                    env.reset(options={"config": BAD_CONFIGS[n % len(BAD_CONFIGS)]})
                expected += 1
                attack = "random"
            if attack in ("reset", "reseed", "reconfig"):
                options = ({"config": configs[k % len(configs)]} if attack == "reconfig"
                           else None)
                obs, info = env.reset(seed=seed + k if attack == "reseed" else None,
                                      options=options)
                assert env.observation_space.contains(obs)
                assert_invariants(env.unwrapped.sim, f"after {attack} {k}")
                continue
            for _ in range(n):
                action = env_action(env, attack, steps, rng)
                if attack == "nan" and not isinstance(action, int):
                    before = state_copy(env.unwrapped.sim)
                    with pytest.raises(ValueError, match="finite"):
                        env.step(action)
                    assert_same_state(env.unwrapped.sim, before)
                    expected += 1
                    action = np.nan_to_num(action, nan=0.0, posinf=1.0, neginf=-1.0)
                obs, reward, terminated, truncated, info = env.step(action)
                steps += 1
                vehicle_steps += int(env.unwrapped.sim.vehicles().sum())
                check_step(env, obs, reward, info, f"step {steps} ({attack})")
                if terminated or truncated:
                    obs, info = env.reset()
                    assert_invariants(env.unwrapped.sim, f"after the reset at step {steps}")
        env.close()
        fuzz_tally.add("env", cases=1, steps=steps, vehicle_steps=vehicle_steps,
                       expected_errors=expected)

    run()


def test_fuzz_vector_env(fuzz_settings, fuzz_tally):
    """The native vector env: autoresets, one sub-env's NaN refuses the whole step."""

    @fuzz_settings
    @given(config=env_configs(), num_envs=st.integers(1, 4), seed=st.integers(0, 2**31 - 1),
           plan=st.lists(st.tuples(st.sampled_from(ATTACKS), st.integers(1, 150)), min_size=1,
                         max_size=6))
    def run(config, num_envs, seed, plan):
        config = {**config, "action": "continuous"}
        env = TPACCOnRampVectorEnv(num_envs, config=config)
        rng = np.random.default_rng(seed)
        obs, _ = env.reset(seed=seed)
        steps = vehicle_steps = expected = 0
        for attack, n in plan:
            for _ in range(n):
                actions = attack_values(attack, num_envs, steps, rng, -1.0, 1.0)[:, None]
                if not np.isfinite(actions).all():
                    before = state_copy(env.sim)
                    with pytest.raises(ValueError, match="finite"):
                        env.step(actions)
                    assert_same_state(env.sim, before)
                    expected += 1
                    actions = np.nan_to_num(actions, nan=0.0, posinf=1.0, neginf=-1.0)
                obs, rewards, _, _, _ = env.step(actions.astype(np.float32))
                steps += 1
                vehicle_steps += int(env.sim.vehicles().sum())
                assert env.observation_space.contains(obs)
                assert np.isfinite(rewards).all()
                assert_invariants(env.sim, f"step {steps} ({attack})")
        env.close()
        fuzz_tally.add("vector_env", cases=1, steps=steps, vehicle_steps=vehicle_steps,
                       expected_errors=expected)

    run()
