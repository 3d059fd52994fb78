"""The ego's reward (tpacc_gym.control.reward): every term kernel against hand-computed values,
the one time headway, the term slots, the weighted sum, and the env's `info["rewards"]` and
reward against the formulas applied to what its infos show (issue 15: a flipped or zeroed term
must fail here)."""

import math

import gymnasium as gym
import numpy as np
import pytest

import tpacc_gym  # noqa: F401  (registers the env)
from tpacc_gym.control.external import NO_LEADER_GAP_M, OBS_INDEX
from tpacc_gym.control.reward import (
    DEFAULT_WEIGHTS,
    FLEET_DEFAULT_WEIGHTS,
    FLEET_TERMS,
    HEADWAY_MIN_SPEED_MPS,
    M_PASSED,
    M_QUEUED,
    M_SPEED,
    N_MEASURES,
    R_BOTTLENECK,
    R_BREAKDOWN,
    R_COMFORT,
    R_DISTURBANCE,
    R_EFFICIENCY,
    R_HEADWAY,
    R_QUEUE,
    R_SAFETY,
    R_SPEED_DIP,
    R_THROUGHPUT,
    REWARD_TERMS,
    comfort,
    disturbance,
    efficiency,
    headway,
    override_mps,
    safety,
    speed_dip,
    stretch_cm,
    time_headway,
    weight_vector,
    weighted_sum,
    write_local_terms,
    write_system_terms,
)
from tpacc_gym.core.scenario import Scenario


def tg_kernel_params():
    """The default road's kernel parameters (v_free 30, v_free_on 22.2 m/s, a_max = b_max 3)."""
    return Scenario().kernel_params()

NO_LEADER = NO_LEADER_GAP_M / 2          # gaps from here on mean "no leader"


# ------------------------------------------------------------------ term kernels -------------

def test_term_names_slots_and_default_weights():
    assert REWARD_TERMS == ("efficiency", "comfort", "speed_dip", "disturbance", "headway",
                            "safety", "throughput", "queue", "bottleneck", "breakdown")
    slots = (R_EFFICIENCY, R_COMFORT, R_SPEED_DIP, R_DISTURBANCE, R_HEADWAY, R_SAFETY,
             R_THROUGHPUT, R_QUEUE, R_BOTTLENECK, R_BREAKDOWN)
    assert [REWARD_TERMS[k] for k in slots] == list(REWARD_TERMS)
    assert set(DEFAULT_WEIGHTS) == set(REWARD_TERMS) == set(FLEET_DEFAULT_WEIGHTS)
    assert set(FLEET_TERMS) <= set(REWARD_TERMS)
    # the fleet env does not measure speed_dip and disturbance: their weights are 0 there
    assert all(FLEET_DEFAULT_WEIGHTS[t] == 0.0 for t in REWARD_TERMS if t not in FLEET_TERMS)


def test_efficiency():
    assert efficiency(15.0, 30.0) == pytest.approx(-0.5)         # 15 / 30 − 1
    assert efficiency(0.0, 30.0) == -1.0                         # standing: the whole step lost
    assert efficiency(30.0, 30.0) == 0.0                         # at v_free nothing is lost
    assert efficiency(33.0, 30.0) == pytest.approx(0.1)          # 33 / 30 − 1, not clipped


def test_efficiency_sums_to_minus_the_travel_time_over_a_fixed_distance():
    # 600 m at 30 m/s (20 s) vs at 20 m/s (30 s): Σ (v/30 − 1) = 600/30 − T = 20 − T
    fast = sum(efficiency(30.0, 30.0) for _ in range(20))
    slow = sum(efficiency(20.0, 30.0) for _ in range(30))
    assert fast == pytest.approx(0.0) and slow == pytest.approx(-10.0)   # 20 − 20, 20 − 30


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


def test_headway_band():
    # band [1, 3] s, v_free 30 m/s
    # below: h = 0.6 → −(1 − 0.6)/1 = −0.4; h = 0.25 → −0.75; a negative gap (merging) −1.3
    assert headway(0.6, 20.0, 30.0, 1.0, 3.0) == pytest.approx(-0.4)
    assert headway(0.25, 20.0, 30.0, 1.0, 3.0) == pytest.approx(-0.75)
    assert headway(-0.3, 20.0, 30.0, 1.0, 3.0) == pytest.approx(-1.3)
    # inside, edges included: 0
    for h in (1.0, 1.3, 2.9, 3.0):
        assert headway(h, 20.0, 30.0, 1.0, 3.0) == 0.0
    # above while slower than v_free − 1: −min(1, (h − 3)/3): h = 4 → −1/3; h = 12 → −1 (capped)
    assert headway(4.0, 20.0, 30.0, 1.0, 3.0) == pytest.approx(-1.0 / 3.0)
    assert headway(12.0, 20.0, 30.0, 1.0, 3.0) == -1.0
    # above at (nearly) free speed: the long gap is the traffic's, not hanging back: 0
    assert headway(4.0, 29.5, 30.0, 1.0, 3.0) == 0.0
    assert headway(4.0, 29.0, 30.0, 1.0, 3.0) == 0.0             # exactly v_free − 1: not below
    assert headway(4.0, 28.99, 30.0, 1.0, 3.0) == pytest.approx(-1.0 / 3.0)
    # another band [1.5, 2]: h = 0.75 → −0.5; h = 3 → −0.5
    assert headway(0.75, 10.0, 30.0, 1.5, 2.0) == pytest.approx(-0.5)
    assert headway(3.0, 10.0, 30.0, 1.5, 2.0) == pytest.approx(-0.5)
    # undefined headway (standing, or no leader): 0
    assert headway(math.nan, 0.0, 30.0, 1.0, 3.0) == 0.0


def test_safety_is_proportional_to_the_override():
    assert safety(0.0, 3.0) == 0.0
    assert safety(1.5, 3.0) == pytest.approx(-0.5)               # 1.5 m/s of a_max = 3
    assert safety(3.0, 2.0) == pytest.approx(-1.5)
    # twice the override costs twice as much (a count would not tell them apart)
    assert safety(0.2, 3.0) * 2 == pytest.approx(safety(0.4, 3.0))


def test_override_by_hand():
    kp = tg_kernel_params()
    # v = 20 m/s requests +2 m/s² → wants 22; v_s = 21.5: cut by 0.5 m/s
    assert override_mps(20.0, 21.5, 0, 2.0, kp) == pytest.approx(0.5)
    # the same with v_s above the want: no override
    assert override_mps(20.0, 22.5, 0, 2.0, kp) == 0.0
    # at v_free (30 m/s main road) the want is capped by v_free first: 29 + 3 → 30; v_s 29.6
    assert override_mps(29.0, 29.6, 0, 3.0, kp) == pytest.approx(0.4)
    # on the on-ramp v_free_on = 22.2: 21 + 3 → 22.2; v_s 22.0 → 0.2
    assert override_mps(21.0, 22.0, 1, 3.0, kp) == pytest.approx(0.2)
    # a request beyond a_max is clipped to it first (3 m/s² of ExternalParams): 10 + 3 = 13
    assert override_mps(10.0, 12.0, 0, 9.0, kp) == pytest.approx(1.0)
    # the request is floored to the 0.01 m/s² grid: 1.239 → 1.23, want 11.23, v_s 11.0
    assert override_mps(10.0, 11.0, 0, 1.239, kp) == pytest.approx(0.23)
    # braking past zero: the want is max(0, ·) = 0 and v_s = 0: nothing to cut
    assert override_mps(1.0, 0.0, 0, -3.0, kp) == 0.0


def test_system_terms_by_hand():
    out = np.zeros(len(REWARD_TERMS))
    per_vehicle = 3600.0 / 2400.0                 # q_sum 2400 veh/h: 1.5 s per vehicle due
    measures = np.zeros(N_MEASURES)
    measures[M_PASSED], measures[M_QUEUED], measures[M_SPEED] = 1.0, 5.0, 18.0
    write_system_terms(out, measures, 3.0, per_vehicle, 30.0)
    got = dict(zip(REWARD_TERMS, out.tolist(), strict=True))
    assert got["throughput"] == pytest.approx(1 * 1.5 - 1.0)       # 0.5: above the demand
    assert got["queue"] == pytest.approx(-(5.0 - 3.0) * 1.5)       # the queue grew by 2: −3
    assert got["bottleneck"] == pytest.approx(-(30.0 - 18.0) / 30.0)   # −0.4
    assert got["breakdown"] == -1.0                                # 18 < 20 m/s
    measures[M_PASSED], measures[M_SPEED] = 0.0, 20.0
    write_system_terms(out, measures, 5.0, per_vehicle, 30.0)
    got = dict(zip(REWARD_TERMS, out.tolist(), strict=True))
    assert got["throughput"] == -1.0 and got["queue"] == 0.0       # nothing passed, no growth
    assert got["breakdown"] == 0.0                                 # exactly 20: not below
    measures[M_SPEED] = math.nan                                   # nobody in the stretch
    write_system_terms(out, measures, 5.0, per_vehicle, 30.0)
    assert out[R_BOTTLENECK] == 0.0 and out[R_BREAKDOWN] == 0.0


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


# ------------------------------------------------------------------ all terms, the sum -------

def test_write_local_terms_puts_each_term_in_its_slot():
    out = np.full(len(REWARD_TERMS), 99.0)
    # v=20 after v_before=23 (a_max=3), inside the zone entered at v_ref=26, followers dropped
    # 1.5 m/s in all, gap 70 m (h = 3.5 s), override 0.75 m/s, v_free=30, band [1, 2.5]
    write_local_terms(out, 20.0, 23.0, 26.0, True, 1.5, 70.0, 0.75, 30.0, 3.0, 1.0, 2.5, 30.0)
    expected = {
        "efficiency": 20.0 / 30.0 - 1.0,             # −0.3333
        "comfort": -((20.0 - 23.0) / 3.0) ** 2,      # −(−1)² = −1
        "speed_dip": -(26.0 - 20.0) / 30.0,          # −0.2
        "disturbance": -1.5 / 30.0,                  # −0.05
        "headway": -(3.5 - 2.5) / 2.5,               # −0.4 (20 < 29 m/s: hanging back)
        "safety": -0.75 / 3.0,                       # −0.25
    }
    got = dict(zip(REWARD_TERMS[:6], out[:6].tolist(), strict=True))
    assert got == pytest.approx(expected)
    assert len(set(np.round(out[:6], 9))) == 6       # all distinct: a slot swap shows
    assert (out[6:] == 99.0).all()                   # the system slots are left alone


def test_write_local_terms_outside_the_zone_and_without_leader():
    out = np.zeros(len(REWARD_TERMS))
    write_local_terms(out, 12.0, 12.0, math.nan, False, 0.0, NO_LEADER_GAP_M, 0.0, 30.0, 3.0,
                      1.0, 3.0, 30.0)
    np.testing.assert_allclose(out[:6], [12.0 / 30.0 - 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    # standing right behind a leader: headway undefined, 0
    write_local_terms(out, 0.0, 0.5, 10.0, True, 0.0, 2.0, 0.0, 30.0, 3.0, 1.0, 3.0, 30.0)
    np.testing.assert_allclose(out[:6], [-1.0, -(0.5 / 3.0) ** 2, -10.0 / 30.0, 0.0, 0.0, 0.0])
    # crawling at exactly 1 m/s, 100 m behind: g/v would be 100 s, but below the headway's
    # speed it is undefined, so 0
    write_local_terms(out, HEADWAY_MIN_SPEED_MPS, 1.0, math.nan, False, 0.0, 100.0, 0.0, 30.0,
                      3.0, 1.0, 3.0, 30.0)
    np.testing.assert_allclose(out[:6], [1.0 / 30.0 - 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    # on the on-ramp (free speed 22.2 m/s) at 22 m/s with h = 4 s: at its lane's free speed, no
    # hang-back cost, though 22 < 30 − 1 (the main road's)
    write_local_terms(out, 22.0, 22.0, math.nan, False, 0.0, 88.0, 0.0, 30.0, 3.0, 1.0, 3.0,
                      22.2)
    assert out[R_HEADWAY] == 0.0
    write_local_terms(out, 22.0, 22.0, math.nan, False, 0.0, 88.0, 0.0, 30.0, 3.0, 1.0, 3.0,
                      30.0)
    assert out[R_HEADWAY] == pytest.approx(-1.0 / 3.0)


def test_weighted_sum_with_hand_weights():
    weights = weight_vector({"efficiency": 2.0, "comfort": 0.5, "speed_dip": 3.0,
                             "disturbance": 0.25, "headway": 4.0, "safety": 10.0})
    np.testing.assert_array_equal(weights, [2.0, 0.5, 3.0, 0.25, 4.0, 10.0, 0, 0, 0, 0])
    terms = np.array([0.8, -0.4, -0.1, -0.2, -0.5, -1.0, -7.0, -7.0, -7.0, -7.0])
    # 2·0.8 + 0.5·(−0.4) + 3·(−0.1) + 0.25·(−0.2) + 4·(−0.5) + 10·(−1)
    # = 1.6 − 0.2 − 0.3 − 0.05 − 2 − 10 = −10.95
    assert weighted_sum(weights, terms) == pytest.approx(-10.95)
    assert weighted_sum(weight_vector(DEFAULT_WEIGHTS), np.zeros(10)) == 0.0


# ------------------------------------------------------------------ through the env ----------

# Non-default, pairwise distinct weights and scales: a weight, a_max or the band taken from
# the wrong place changes the reward. A busy on-ramp (q_on 600 veh/h): vehicles merging in front
# of a full-throttle ego make the safe speed cap it (safety interventions).
WEIGHTS = {"efficiency": 0.7, "comfort": 0.3, "speed_dip": 1.3, "disturbance": 0.9,
           "headway": 0.2, "safety": 2.0, "throughput": 0.15, "queue": 0.45,
           "bottleneck": 0.35, "breakdown": 0.05}
BAND = (1.2, 2.0)
CONFIG = {"road": {"length": 6000.0, "x_on": 4000.0}, "q_on": 600.0, "max_steps": 150,
          "a_max": 2.5, "b_max": 3.5, "discrete_actions": [-3.5, 0.0, 2.5],
          "headway_band": list(BAND), "reward_weights": WEIGHTS, "ego_start": 1000.0,
          "fresh_road_probability": 0.0}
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
    per_vehicle = 3600.0 / (2000.0 + 600.0)                  # q_sum = q_in + q_on
    zone = (-ZONE_BEFORE_M, float(env.scenario.road.merge_length) + ZONE_BEFORE_M)
    seen = dict.fromkeys(REWARD_TERMS, 0)                    # steps where a term is ≠ 0
    for infos, rewards, ended in runs:
        assert len(rewards) > 50
        v_ref = None
        for k, (before, info, r, left) in enumerate(
                zip(infos, infos[1:], rewards, ended, strict=False), 1):
            terms, ego, road = info["rewards"], info["ego"], info["road"]
            where = (k, info)
            speed = road["bottleneck_speed_mps"]
            system = {
                "throughput": road["passed"] * per_vehicle - 1.0,
                "queue": -(road["queued"] - before["road"]["queued"]) * per_vehicle,
                "bottleneck": 0.0 if speed is None else -max(0.0, v_free - speed) / v_free,
                "breakdown": 0.0 if speed is None else -float(speed < 20.0),
            }
            override = info["safety_override_mps"]
            # an override exactly when the core counted a safety intervention
            assert (override > 0) == (info["safety_interventions"] > 0), where
            if left:           # the ego left the road: its override and the road's terms count
                local = dict.fromkeys(REWARD_TERMS[:6], 0.0) | {
                    "safety": -override / CONFIG["a_max"]}
                assert terms == pytest.approx(local | system, rel=1e-9, abs=1e-12), where
                continue
            v, v_prev, x_rel = ego["v"], before["ego"]["v"], ego["x_rel_merge"]
            h = ego["time_headway"]
            in_zone = zone[0] <= x_rel <= zone[1]
            if in_zone and v_ref is None:
                v_ref = v_prev                               # speed on entering the zone
            if h is None:
                band = 0.0
            elif h < BAND[0]:
                band = -(BAND[0] - h) / BAND[0]
            elif h > BAND[1] and v < v_free - 1.0:
                band = -min(1.0, (h - BAND[1]) / BAND[1])
            else:
                band = 0.0
            expected = {
                "efficiency": v / v_free - 1.0,
                "comfort": -(((v - v_prev) / CONFIG["a_max"]) ** 2),
                "headway": band,
                "safety": -override / CONFIG["a_max"],
                "speed_dip": -max(0.0, v_ref - v) / v_free if in_zone else 0.0,
            } | system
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
    # the episodes exercise every term (else a zeroed term would pass unnoticed), except
    # queue, which needs a starved entrance (the fleet tests see it)
    assert all(n > 0 for t, n in seen.items() if t != "queue"), seen


def test_throughput_is_counted_where_no_vehicle_can_leave_the_road_in_the_same_step():
    """On a road that ends 500 m after the merge the counting point moves up to v_free · 1 s
    before the end, so every vehicle that leaves the road has been counted (found in review:
    counted 1 m before the end, 19 of 338 exits were seen)."""
    from tpacc_gym.control.fleet import FleetRoads
    from tpacc_gym.envs.fleet.config import default_config, fleet_params, merge_config, scenario

    config = merge_config(default_config(), {"road": {"length": 10800.0}, "max_steps": 400})
    sc = scenario(config)
    kp = sc.kernel_params()
    lo, hi, x_count = stretch_cm(kp)
    assert x_count == kp.length - kp.v_free - 1 < kp.merge_end + 50000
    roads = FleetRoads(sc, 2, fleet_params(config, sc), 400)
    roads.reset([0, 1])
    exited0 = roads.sim.state.exited.copy()
    passed = np.zeros(2)
    for _ in range(400):
        roads.step(np.zeros(roads.n_rows))
        passed += roads.measures[:, M_PASSED]
    exited = roads.sim.state.exited - exited0
    assert (exited > 200).all()
    # the two counts differ only by the vehicles between the point and the end (at most
    # v_free · 1 s of road, 30 m / 7.5 m + 1) at the start or the end of the window
    assert (np.abs(passed - exited) <= 30.0 / 7.5 + 1).all(), (passed, exited)
