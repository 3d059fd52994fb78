"""The ego's reward (tpacc_gym.control.reward): every term kernel against hand-computed values,
the one time headway, the term slots, the weighted sum, and the env's `info["rewards"]` and
reward against the formulas applied to what its infos show (issue 15: a flipped or zeroed term
must fail here)."""

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tpacc_gym  # noqa: F401  (registers the env)
from tpacc_gym.control.external import NO_LEADER_GAP_M, OBS_INDEX
from tpacc_gym.control.reward import (
    DEFAULT_WEIGHTS,
    HEADWAY_MIN_SPEED_MPS,
    R_COMFORT,
    R_DISTURBANCE,
    R_EFFICIENCY,
    R_HEADWAY,
    R_SAFETY,
    R_SPEED_DIP,
    REWARD_TERMS,
    comfort,
    disturbance,
    efficiency,
    headway,
    safety,
    speed_dip,
    time_headway,
    time_headways,
    weight_vector,
    weighted_sum,
    write_terms,
)

NO_LEADER = NO_LEADER_GAP_M / 2          # gaps from here on mean "no leader"


# ------------------------------------------------------------------ term kernels -------------

def test_term_names_slots_and_default_weights():
    assert REWARD_TERMS == ("efficiency", "comfort", "speed_dip", "disturbance", "headway",
                            "safety")
    slots = (R_EFFICIENCY, R_COMFORT, R_SPEED_DIP, R_DISTURBANCE, R_HEADWAY, R_SAFETY)
    assert [REWARD_TERMS[k] for k in slots] == list(REWARD_TERMS)
    assert set(DEFAULT_WEIGHTS) == set(REWARD_TERMS)


def test_efficiency():
    assert efficiency(15.0, 30.0) == pytest.approx(0.5)          # 15 / 30
    assert efficiency(0.0, 30.0) == 0.0                          # standing: 0 / 30
    assert efficiency(33.0, 30.0) == pytest.approx(1.1)          # 33 / 30, not clipped


def test_comfort():
    # v=20, v_before=22, a_max=3: Δv = −2 → −(−2/3)² = −4/9 = −0.4444…
    assert comfort(20.0, 22.0, 3.0) == pytest.approx(-4.0 / 9.0)
    # speeding up costs the same as slowing down: Δv = +2 → −(2/3)² = −4/9
    assert comfort(22.0, 20.0, 3.0) == pytest.approx(-4.0 / 9.0)
    # v=25, v_before=24, a_max=2: −(1/2)² = −0.25
    assert comfort(25.0, 24.0, 2.0) == pytest.approx(-0.25)
    assert comfort(17.0, 17.0, 3.0) == 0.0                       # no change, no cost


def test_speed_dip_inside_and_outside_the_zone():
    # inside, v_ref=25, v=19, v_free=30: −max(0, 25 − 19)/30 = −6/30 = −0.2
    assert speed_dip(19.0, 25.0, True, 30.0) == pytest.approx(-0.2)
    # inside, faster than on entering: −max(0, 25 − 28)/30 = 0
    assert speed_dip(28.0, 25.0, True, 30.0) == 0.0
    # the reference is v_ref, not v_free: v_ref=20, v=18 → −2/30, though v_free − v = 12
    assert speed_dip(18.0, 20.0, True, 30.0) == pytest.approx(-2.0 / 30.0)
    # outside the zone always 0, even with a dip and with v_ref still undefined (NaN)
    assert speed_dip(5.0, 25.0, False, 30.0) == 0.0
    assert speed_dip(5.0, math.nan, False, 30.0) == 0.0


def test_disturbance():
    # followers' summed drops 4.5 m/s, v_free=30: −4.5/30 = −0.15
    assert disturbance(4.5, 30.0) == pytest.approx(-0.15)
    assert disturbance(0.0, 30.0) == 0.0


def test_headway():
    # headway_max=2.5: h=4 → −max(0, 4 − 2.5)/2.5 = −1.5/2.5 = −0.6
    assert headway(4.0, 2.5) == pytest.approx(-0.6)
    # h=10, headway_max=2 → −(10 − 2)/2 = −4
    assert headway(10.0, 2.0) == pytest.approx(-4.0)
    # at or below headway_max: 0 (close following is not this term's business)
    assert headway(2.5, 2.5) == 0.0
    assert headway(1.0, 2.5) == 0.0
    assert headway(-0.3, 2.5) == 0.0                             # negative gap (merging)
    # undefined headway (standing, or no leader): 0
    assert headway(math.nan, 2.5) == 0.0


def test_safety():
    assert safety(0) == 0.0
    assert safety(1) == -1.0
    assert safety(3) == -3.0


# ------------------------------------------------------------------ time headway -------------

def test_time_headway_values():
    assert time_headway(50.0, 25.0) == pytest.approx(2.0)        # 50 m / 25 m/s
    assert time_headway(3.0, 1.5) == pytest.approx(2.0)          # just above 1 m/s: defined
    assert time_headway(-2.0, 10.0) == pytest.approx(-0.2)       # negative gap: still g / v
    assert time_headway(0.0, 10.0) == 0.0
    # the largest gap that still has a leader: defined
    gap = np.nextafter(NO_LEADER, 0.0)
    assert time_headway(gap, 20.0) == pytest.approx(gap / 20.0)


@pytest.mark.parametrize("gap, v", [
    (50.0, 0.0),                        # standing
    (50.0, 0.5),                        # crawling
    (50.0, HEADWAY_MIN_SPEED_MPS),      # exactly 1 m/s: not above it
    (NO_LEADER, 20.0),                  # no leader (half NO_LEADER_GAP_M)
    (NO_LEADER_GAP_M, 20.0),            # no leader (what the control row reports)
    (NO_LEADER_GAP_M, 0.0),
])
def test_time_headway_undefined_is_nan(gap, v):
    assert math.isnan(time_headway(gap, v))
    assert math.isnan(time_headways(np.array([gap]), np.array([v]))[0])


_EDGE_GAPS = [0.0, -1.0, 50.0, NO_LEADER, np.nextafter(NO_LEADER, 0.0), NO_LEADER_GAP_M]
_EDGE_SPEEDS = [0.0, 0.5, HEADWAY_MIN_SPEED_MPS, np.nextafter(HEADWAY_MIN_SPEED_MPS, 2.0), 30.0]
_gaps = st.one_of(st.sampled_from(_EDGE_GAPS),
                  st.floats(-200.0, 2 * NO_LEADER_GAP_M, allow_nan=False))
_speeds = st.one_of(st.sampled_from(_EDGE_SPEEDS), st.floats(0.0, 60.0, allow_nan=False))


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(st.lists(st.tuples(_gaps, _speeds), min_size=1, max_size=20))
def test_time_headways_equals_the_scalar_kernel_elementwise(pairs):
    gap = np.array([g for g, _ in pairs])
    v = np.array([s for _, s in pairs])
    expected = np.array([time_headway(g, s) for g, s in pairs])
    np.testing.assert_array_equal(time_headways(gap, v), expected)   # NaN where NaN
    # broadcasting (the vector env's infos) and the 2-D case
    np.testing.assert_array_equal(time_headways(gap[:, None], v[None, :]),
                                  np.array([[time_headway(g, s) for s in v] for g in gap]))


# ------------------------------------------------------------------ all terms, the sum -------

def test_write_terms_puts_each_term_in_its_slot():
    out = np.full(len(REWARD_TERMS), 99.0)
    # v=20 after v_before=23 (a_max=3), inside the zone entered at v_ref=26, followers dropped
    # 1.5 m/s in all, gap 70 m, 2 interventions, v_free=30, headway_max=2.5
    write_terms(out, 20.0, 23.0, 26.0, True, 1.5, 70.0, 2, 30.0, 3.0, 2.5)
    expected = {
        "efficiency": 20.0 / 30.0,                   # 0.6667
        "comfort": -((20.0 - 23.0) / 3.0) ** 2,      # −(−1)² = −1
        "speed_dip": -(26.0 - 20.0) / 30.0,          # −0.2
        "disturbance": -1.5 / 30.0,                  # −0.05
        "headway": -(70.0 / 20.0 - 2.5) / 2.5,       # h = 3.5 s → −1/2.5 = −0.4
        "safety": -2.0,
    }
    assert dict(zip(REWARD_TERMS, out.tolist(), strict=True)) == pytest.approx(expected)
    assert len(set(np.round(out, 9))) == len(out)    # all distinct: a slot swap shows


def test_write_terms_outside_the_zone_and_without_leader():
    out = np.full(len(REWARD_TERMS), 99.0)
    write_terms(out, 12.0, 12.0, math.nan, False, 0.0, NO_LEADER_GAP_M, 0, 30.0, 3.0, 2.5)
    np.testing.assert_allclose(out, [12.0 / 30.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    # standing right behind a leader: headway undefined, 0
    write_terms(out, 0.0, 0.5, 10.0, True, 0.0, 2.0, 0, 30.0, 3.0, 2.5)
    np.testing.assert_allclose(out, [0.0, -(0.5 / 3.0) ** 2, -10.0 / 30.0, 0.0, 0.0, 0.0])
    # crawling at exactly 1 m/s, 100 m behind: g/v would be 100 s (−39 with headway_max 2.5),
    # but below the headway's speed it is undefined, so 0
    write_terms(out, HEADWAY_MIN_SPEED_MPS, 1.0, math.nan, False, 0.0, 100.0, 0, 30.0, 3.0, 2.5)
    np.testing.assert_allclose(out, [1.0 / 30.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def test_weighted_sum_with_hand_weights():
    weights = weight_vector({"efficiency": 2.0, "comfort": 0.5, "speed_dip": 3.0,
                             "disturbance": 0.25, "headway": 4.0, "safety": 10.0})
    np.testing.assert_array_equal(weights, [2.0, 0.5, 3.0, 0.25, 4.0, 10.0])
    terms = np.array([0.8, -0.4, -0.1, -0.2, -0.5, -1.0])
    # 2·0.8 + 0.5·(−0.4) + 3·(−0.1) + 0.25·(−0.2) + 4·(−0.5) + 10·(−1)
    # = 1.6 − 0.2 − 0.3 − 0.05 − 2 − 10 = −10.95
    assert weighted_sum(weights, terms) == pytest.approx(-10.95)
    assert weighted_sum(weight_vector(DEFAULT_WEIGHTS), np.zeros(6)) == 0.0


# ------------------------------------------------------------------ through the env ----------

# Non-default, pairwise distinct weights and scales: a weight, a_max or headway_max taken from
# the wrong place changes the reward. A busy on-ramp (q_on 600 veh/h): vehicles merging in front
# of a full-throttle ego make the safe speed cap it (safety interventions).
WEIGHTS = {"efficiency": 0.7, "comfort": 0.3, "speed_dip": 1.3, "disturbance": 0.9,
           "headway": 0.2, "safety": 2.0}
CONFIG = {"road": {"length": 6000.0, "x_on": 4000.0}, "q_on": 600.0, "max_steps": 150,
          "a_max": 2.5, "b_max": 3.5, "discrete_actions": [-3.5, 0.0, 2.5],
          "headway_max": 2.0, "reward_weights": WEIGHTS}
ZONE_BEFORE_M = 500.0                   # control.episode.MERGE_ZONE_M, before and after


def cycling(k, rng):
    """15 s of random requests, 15 s full throttle, 15 s braking: speed changes, dips,
    followers' drops, long headways."""
    phase = (k // 15) % 3
    return rng.uniform(-1.0, 1.0) if phase == 0 else (1.0 if phase == 1 else -0.8)


def full_throttle(k, rng):
    """Always the most: into the merging vehicles (safety interventions)."""
    return 1.0


def drive(env, seed, policy, steps=150):
    """(infos from the reset on, rewards, terminated flags) of an episode."""
    _, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    infos, rewards, ended = [info], [], []
    for k in range(steps):
        _, r, terminated, truncated, info = env.step(np.array([policy(k, rng)], np.float32))
        infos.append(info)
        rewards.append(r)
        ended.append(terminated)
        if terminated or truncated:
            break
    return infos, rewards, ended


@pytest.fixture(scope="module")
def episodes():
    env = gym.make("TPACC-OnRamp-v0", config=CONFIG)
    return env.unwrapped, [drive(env, 1, cycling), drive(env, 1, full_throttle)]


def test_env_reward_terms_follow_the_formulas(episodes):
    env, runs = episodes
    v_free = float(env.scenario.kk.v_free)
    assert v_free == 30.0
    zone = (-ZONE_BEFORE_M, float(env.scenario.road.merge_length) + ZONE_BEFORE_M)
    seen = dict.fromkeys(REWARD_TERMS, 0)                    # steps where a term is ≠ 0
    for infos, rewards, ended in runs:
        assert len(rewards) > 50
        v_ref = None
        for k, (before, info, r, left) in enumerate(
                zip(infos, infos[1:], rewards, ended, strict=False), 1):
            terms, ego = info["rewards"], info["ego"]
            where = (k, info)
            if left:                   # the ego left the road: only its interventions count
                assert terms == dict.fromkeys(REWARD_TERMS, 0.0) | {
                    "safety": -float(info["safety_interventions"])}, where
                assert r == pytest.approx(WEIGHTS["safety"] * terms["safety"]), where
                continue
            v, v_prev, x_rel = ego["v"], before["ego"]["v"], ego["x_rel_merge"]
            h = ego["time_headway"]
            in_zone = zone[0] <= x_rel <= zone[1]
            if in_zone and v_ref is None:
                v_ref = v_prev                               # speed on entering the zone
            expected = {
                "efficiency": v / v_free,
                "comfort": -(((v - v_prev) / CONFIG["a_max"]) ** 2),
                "headway": -max(0.0, (h or 0.0) - CONFIG["headway_max"]) / CONFIG["headway_max"],
                "safety": -float(info["safety_interventions"]),
                "speed_dip": -max(0.0, v_ref - v) / v_free if in_zone else 0.0,
            }
            for term, value in expected.items():
                assert terms[term] == pytest.approx(value, rel=1e-9, abs=1e-12), (term, *where)
            if x_rel < zone[0]:
                assert terms["speed_dip"] == 0.0, where
            elif in_zone:
                assert terms["speed_dip"] <= 0.0, where
            assert terms["disturbance"] <= 0.0, where
            total = sum(WEIGHTS[t] * terms[t] for t in REWARD_TERMS)
            assert r == pytest.approx(total, rel=1e-9, abs=1e-12), where
            # the ego info is the control row's: v, and the one time headway of its gap
            row = info["ego_observation"]
            assert row[OBS_INDEX["v"]] == v, where
            th = time_headway(row[OBS_INDEX["gap"]], v)
            assert (h is None and math.isnan(th)) or h == th, where
            for t in REWARD_TERMS:
                seen[t] += terms[t] != 0.0
        assert v_ref is not None                             # it entered the merge zone
    # the episodes exercise every term (else a zeroed term would pass unnoticed)
    assert all(n > 0 for n in seen.values()), seen
