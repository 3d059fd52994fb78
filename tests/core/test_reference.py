"""Tests of the plain-Python reference simulation alone (tpacc_gym/core/reference.py).

Hand-computed single steps with scripted noise (every number worked out in the comments, in cm,
cm/s, cm/s²) for human drivers, ACC, TPACC and externally controlled vehicles, observations of
external vehicles, the rule values of docs/model.md#values-to-unit-test, and invariants of seeded
runs (human-only 2000 steps; mixed traffic 1500 steps per automated model).
"""

from __future__ import annotations

import numpy as np
import pytest

from tpacc_gym.core.params import ACCParams
from tpacc_gym.core.reference import (
    INF,
    OBS_FIELDS,
    ReferenceSimulation,
    braking_distance,
    safe_speed,
    sync_gap,
)
from tpacc_gym.core.scenario import Scenario

X_ON = 1_000_000
MERGE_END = 1_030_000
RAMP_START = 950_000


class ScriptedRNG:
    """Stand-in for numpy's Generator: `.random()` returns the scripted numbers in order."""

    def __init__(self, values):
        self.values = list(values)
        self.calls = 0

    def random(self):
        if self.calls >= len(self.values):
            raise AssertionError(f"noise exhausted after {self.calls} numbers")
        value = self.values[self.calls]
        self.calls += 1
        return value

    @property
    def exhausted(self) -> bool:
        return self.calls == len(self.values)


def empty_sim(noise, q_in=0.0, q_on=0.0, **kw) -> tuple[ReferenceSimulation, ScriptedRNG]:
    rng = ScriptedRNG(noise)
    return ReferenceSimulation(Scenario(q_in=q_in, q_on=q_on, **kw), rng), rng


def lane(snap, name):
    return [tuple(int(c) for c in row) for row in snap[name]]


# ---------------------------------------------------------------------------------------------
# Rules (docs/model.md#values-to-unit-test)
# ---------------------------------------------------------------------------------------------

def test_rule_values_of_spec_2_5():
    assert sync_gap(3000, 3000, 3, 50) == 9000        # G(30, 30) = 90 m
    assert sync_gap(3000, 2500, 3, 50) == 39000       # G(30, 25) = 390 m
    assert sync_gap(2500, 3000, 3, 50) == 0           # G(25, 30) = 0
    assert braking_distance(3000, 100) == 43500       # X_d(30 m/s) = 435 m
    assert safe_speed(3000, 3000, 100) == 3000        # v_safe(30 m, 30 m/s) = 30 m/s
    assert safe_speed(100, 0, 100) == 100             # v_safe(1 m, 0) = 1 m/s
    assert safe_speed(0, 0, 100) == 0


def test_sync_gap_floors_negative_numerator():
    # 3·10 + ⌊10·(10 − 13)/50⌋ = 30 + ⌊−0.6⌋ = 29 (truncation would give 30)
    assert sync_gap(10, 13, 3, 50) == 29


def test_safe_speed_solves_A9_exactly():
    # v_safe is the floor of the real solution of v + X_d(v) = g + X_d(v_l): X_d is increasing,
    # so v + X_d(v) <= Y < (v+1) + X_d(v+1) must hold on the grid.
    for g in (0, 1, 99, 100, 101, 750, 3000, 12345, 100_000, 1_000_000):
        for v_l in (0, 1, 50, 99, 100, 1999, 2220, 3000):
            y = g + braking_distance(v_l, 100)
            v = safe_speed(g, v_l, 100)
            assert v + braking_distance(v, 100) <= y < v + 1 + braking_distance(v + 1, 100)


# ---------------------------------------------------------------------------------------------
# Hand-computed steps
# ---------------------------------------------------------------------------------------------

def test_free_vehicle_accelerates_with_xi_a():
    # No leader: v_s = ∞, g = ∞ > G → (A4) v_c = v + a_n. P_0 = p_0(2000) = 0.7 (S = 0);
    # r_1 = 0.1 ≤ 0.7 → a_n = 50; ṽ = 2050 > 2000 → S = +1; r = 0.1 ≤ p_a = 0.17 → ξ_a = 50;
    # (A1) v = min(3000, 2100, 2000 + 50, ∞) = 2050.
    sim, rng = empty_sim([0.1, 0.1])
    sim.place("main", 500_000, 2000)
    sim.step()
    assert lane(sim.snapshot(), "main") == [(502_050, 2050, 1, 0, 0, 500_000)]
    assert rng.exhausted


def test_leader_and_follower_in_synchronized_flow():
    # Leader (id 0) x = 100000, v = 2000; follower (id 1) g = 100000 − 96250 − 750 = 3000.
    # Leader: r_1 = 0.9 > 0.7 → a_n = 0 → ṽ = 2000, S = 0; r = 0.5 → ξ^(0) = 0 → v = 2000.
    # Follower: X_d(2000) = 20·2000 − 100·20·21/2 = 19000, Y = 22000, α_s = 20 (420 ≤ 440 < 462),
    #   v_safe = ⌊(21000 + 22000)/21⌋ = 2047; (A11) v_ℓ^(a) = max(0, min(∞, 2000, ∞) − 50) = 1950;
    #   (A7) v_s = min(2047, 3000 + 1950) = 2047; (A6) G(2000, 2000) = 6000 ≥ 3000 →
    #   (A5) r_1 = 0.2: a_n = b_n = 50, Δ = max(−50, min(50, 0)) = 0 → v_c = 2000 → ṽ = 2000,
    #   S = 0; (A18) r = 0.004 ≤ 0.005 → ξ^(0) = −10 → v = min(3000, 1990, 2050, 2047) = 1990.
    sim, rng = empty_sim([0.9, 0.5, 0.2, 0.004])
    sim.place("main", 100_000, 2000)
    sim.place("main", 96_250, 2000)
    sim.step()
    assert lane(sim.snapshot(), "main") == [
        (102_000, 2000, 0, 0, 0, 100_000),
        (98_240, 1990, 0, 0, 1, 96_250),
    ]
    assert rng.exhausted


def test_close_follower_brakes_on_safe_speed_then_recovers():
    # Follower g = 100000 − 98250 − 750 = 1000, v = 2000, leader v = 2000.
    # Y = 1000 + 19000 = 20000, α_s = 19 (380 ≤ 400 < 420), v_safe = ⌊(19000 + 20000)/20⌋ = 1950;
    # v_s = min(1950, 1000 + 1950) = 1950; G = 6000 ≥ 1000, r_1 = 0.2 → Δ = 0 → v_c = 2000;
    # ṽ = min(3000, 1950, 2000) = 1950 < 2000 → S = −1; r = 0.05 ≤ p_b → ξ = −50;
    # v = min(3000, 1900, 2050, 1950) = 1900.
    sim, rng = empty_sim([0.9, 0.5, 0.2, 0.05,
                          # step 2, leader: S = 0, v = 2000: r_1 = 0.9 → a_n = 0; r = 0.5 → 0.
                          0.9, 0.5,
                          # step 2, follower (S = −1, so P_1 = p_2(1900) = 0.8)
                          0.5, 0.5])
    sim.place("main", 100_000, 2000)
    sim.place("main", 98_250, 2000)
    sim.step()
    assert lane(sim.snapshot(), "main")[1] == (100_150, 1900, -1, 0, 1, 98_250)
    # Step 2, follower: g = 102000 − 100150 − 750 = 1100, v = 1900, v_ℓ = 2000.
    #   X_d(2000) = 19000, Y = 20100, α_s = 19, v_safe = ⌊(19000 + 20100)/20⌋ = 1955;
    #   v_ℓ^(a) = 1950, v_s = min(1955, 1100 + 1950) = 1955.
    #   G(1900, 2000) = 5700 + ⌊1900·(−100)/50⌋ = 1900 ≥ 1100 → adaptation.
    #   P_0 = p_0(1900) = 0.7 → r_1 = 0.5: a_n = 50; P_1 = 0.8 → b_n = 50;
    #   Δ = max(−50, min(50, 100)) = 50 → v_c = 1950; ṽ = min(3000, 1955, 1950) = 1950 > 1900
    #   → S = +1; r = 0.5 > p_a → ξ = 0; v = min(3000, 1950, 1950, 1955) = 1950.
    sim.step()
    assert lane(sim.snapshot(), "main")[1] == (102_100, 1950, 1, 0, 1, 100_150)
    assert rng.exhausted


def test_state_minus_one_uses_p2_for_b_n():
    # Leader x = 100000, v = 1800 (r_1 = 0.9, r = 0.5). Follower x = 89250 (g = 10000), v = 2000,
    # S = −1. X_d(1800) = 18·1800 − 100·18·19/2 = 15300, Y = 25300, α_s = 22 (22·23 = 506 exactly
    # on the bracket), v_safe = ⌊(25300 + 25300)/23⌋ = 2200; v_ℓ^(a) = 1750, v_s = 2200.
    # G(2000, 1800) = 6000 + 8000 = 14000 ≥ 10000 → adaptation. r_1 = 0.5: a_n = 50 (≤ 0.7) and,
    # because S = −1, P_1 = p_2(2000) = 0.8 → b_n = 50 (p_1 = 0.3 would give 0):
    # Δ = max(−50, min(50, −200)) = −50 → v_c = 1950 → ṽ = 1950, S = −1; r = 0.5 → ξ = 0 → 1950.
    sim, rng = empty_sim([0.9, 0.5, 0.5, 0.5])
    sim.place("main", 100_000, 1800)
    sim.place("main", 89_250, 2000, S=-1)
    sim.step()
    assert lane(sim.snapshot(), "main")[1] == (91_200, 1950, -1, 0, 1, 89_250)
    # Same with S = 0: P_1 = p_1 = 0.3 < 0.5 → b_n = 0 → Δ = 0 → v_c = 2000; ṽ = 2000, S = 0;
    # r = 0.5 → ξ^(0) = 0 → v = 2000.
    sim, rng = empty_sim([0.9, 0.5, 0.5, 0.5])
    sim.place("main", 100_000, 1800)
    sim.place("main", 89_250, 2000, S=0)
    sim.step()
    assert lane(sim.snapshot(), "main")[1] == (91_250, 2000, 0, 0, 1, 89_250)


def test_p0_is_one_in_state_plus_one():
    # S = +1 → P_0 = 1: even r_1 = 0.99 gives a_n = 50 (p_0 would be 0.7).
    sim, rng = empty_sim([0.99, 0.5])
    sim.place("main", 0, 2000, S=1)
    sim.step()
    assert lane(sim.snapshot(), "main") == [(2050, 2050, 1, 0, 0, 0)]


def test_standing_vehicle_gets_no_positive_xi0():
    # v = 0, no leader: r_1 = 0.99 > p_0(0) = 0.575 → a_n = 0 → ṽ = 0, S = 0;
    # r = 0.007 is in (p^(0), 2p^(0)] but v = 0 → ξ^(0) = 0 → v stays 0.
    sim, rng = empty_sim([0.99, 0.007])
    sim.place("main", 10_000, 0)
    sim.step()
    assert lane(sim.snapshot(), "main") == [(10_000, 0, 0, 0, 0, 10_000)]
    # v = 10: p_0(10) = 0.575 + 0.125·0.01 = 0.57625; r_1 = 0.99 → a_n = 0, ṽ = 10, S = 0;
    # r = 0.007 → ξ^(0) = +10 → v = min(3000, 20, 60, ∞) = 20.
    sim, rng = empty_sim([0.99, 0.007])
    sim.place("main", 10_000, 10)
    sim.step()
    assert lane(sim.snapshot(), "main") == [(10_020, 20, 0, 0, 0, 10_000)]


def test_ramp_vehicle_sees_end_obstacle_only_through_safe_speed():
    # Ramp vehicle upstream of x_on at x = 990000, v = 2000; main road empty (no merge: outside
    # the merging region). Obstacle gap g = 1030000 − 990000 = 40000, v_ℓ = 0:
    # Y = 40000, α_s = 27 (756 ≤ 800 < 812), v_safe = ⌊(37800 + 40000)/28⌋ = 2778;
    # (A11) obstacle: v_ℓ^(a) = max(0, min(∞, 0, ∞) − 50) = 0 → v_s = min(2778, 40000) = 2778.
    # The obstacle is not a leader for (A4)-(A6) (docs/model.md): g = ∞ > G → acceleration:
    # r_1 = 0.2 ≤ p_0(20) = 0.7 → a_n = 50 → v_c = 2050; ṽ = min(2220, 2778, 2050) = 2050 → S = 1;
    # r = 0.5 > p_a → ξ = 0 → v = 2050.
    sim, rng = empty_sim([0.2, 0.5])
    sim.place("ramp", 990_000, 2000)
    sim.step()
    snap = sim.snapshot()
    assert lane(snap, "ramp") == [(992_050, 2050, 1, 0, 0, 990_000)]
    assert snap["merges"] == 0


def test_ramp_vehicle_stops_at_end_of_lane():
    # A standing main-road vehicle (r_1 = 0.99 > p_0(0): it never starts) overlaps the end of the
    # merging region: g⁺ < 0 fails (i), no "−" means no (ii). The ramp vehicle (100 cm before the
    # end, v = 500, noise pushing it to accelerate) is held by the obstacle: v_safe(100, 0) = 100.
    sim, rng = empty_sim([0.99, 0.5, 0.1, 0.1] * 100)
    sim.place("main", MERGE_END + 200, 0)
    sim.place("ramp", MERGE_END - 100, 500)
    for _ in range(100):
        sim.step()
        snap = sim.snapshot()
        assert snap["ramp"][0, 0] <= MERGE_END
        assert snap["main"][0, 0] == MERGE_END + 200
    assert sim.snapshot()["merges"] == 0
    assert rng.exhausted


def test_merge_rule_i_at_end_of_step_then_update_next_step():
    # Merges come last in a step (docs/model.md): the update of step 1 sees the vehicle on the
    # ramp, the merge happens from the state at n+1, the main-road update happens in step 2.
    # Step 1, ramp vehicle 100 cm before the end, v = 500, S = 0: in the merging region with no
    # "+": (B1) g = ∞, v̂⁺ = 2220 → (A4) acceleration; P_0 = p_0(500) = 0.575 + 0.125·0.5 = 0.6375,
    # r_1 = 0.1 → a_n = 50, v_c = 550. Obstacle: v_safe(100, 0) = 100 (α_s = 1: 100 ≤ 100 < 300,
    # ⌊(100 + 100)/2⌋), v_ℓ^(a) = 0 → v_s = min(100, 100) = 100; ṽ = 100 < 500 → S = −1;
    # r = 0.5 > p_b → ξ = 0 → v = 100, x = MERGE_END. Then (B2) with an empty main road: no "+",
    # no "−" → (i): v̂ = min(3000, 100 + 1000) = 1100, position, S = −1 and x_prev kept.
    sim, rng = empty_sim([0.1, 0.5,
                          # step 2 (main road, no leader, S = −1): P_0 = p_0(1100) = 0.7,
                          # r_1 = 0.1 → a_n = 50 → v_c = 1150; ṽ = 1150 > 1100 → S = +1;
                          # r = 0.1 ≤ p_a → ξ_a = 50; v = min(3000, 1200, 1150, ∞) = 1150.
                          0.1, 0.1])
    sim.place("ramp", MERGE_END - 100, 500, x_prev=MERGE_END - 600)
    sim.step()
    snap = sim.snapshot()
    assert snap["merges"] == 1
    assert len(snap["ramp"]) == 0
    assert lane(snap, "main") == [(MERGE_END, 1100, -1, 0, 0, MERGE_END - 100)]
    sim.step()
    snap = sim.snapshot()
    assert lane(snap, "main") == [(MERGE_END + 1150, 1150, 1, 0, 0, MERGE_END)]
    assert rng.exhausted


def test_merge_rule_ii_in_step_uses_positions_after_the_move():
    # "+" (id 0) x = 1010000, v = 1000; "−" (id 1) x = 1008000, v = 0 (external, request 0);
    # ramp vehicle (id 2) x = 1008900, v = 700.
    # Updates from the state at n (noise 0.99, 0.5 each: no a_n, no ξ):
    #   "+": no leader → v_c = 1000 → 1000, x = 1011000.
    #   "−": a = floor(0·100 + 1e-9) = 0 → v_c = 0 → v = 0 (v_s > 0), stays at 1008000.
    #   ramp: (B1) "+" = id 0, g⁺ = 1010000 − 1008900 − 750 = 350, v̂⁺ = min(2220, 1500) = 1500,
    #   G(700, 1500) = max(0, 2100 − 11200) = 0 < 350 → acceleration; P_0 = p_0(700) = 0.6625
    #   < 0.99 → a_n = 0 → v_c = 700; obstacle g = 21100, α_s = 20, v_safe = ⌊42100/21⌋ = 2004;
    #   ṽ = 700, S = 0, ξ = 0 → v = 700, x = 1009600, x_prev = 1008900.
    # Merge from the state at n+1: "+" = 1011000 (v 1000), "−" = 1008000 (v 0), v̂ = 1000;
    #   (i): g⁺ = 650 ≤ min(1000, G(1000, 1000) = 3000) fails.
    #   (ii): 3000 − 1500 = 1500 > 0.75·1000; D_n = 2·1009600 − 2019000 = 200 ≥ 0,
    #   D_{n−1} = 2·1008900 − (1010000 + 1008000) = −200 ≤ 0 → x = ⌊2019000/2⌋ = 1009500.
    # (Merging before the move, from the state at n, D_n = D_{n−1} = −200: no merge.)
    sim, rng = empty_sim([0.99, 0.5] * 3)
    sim.place("main", 1_010_000, 1000)
    sim.place("main", 1_008_000, 0, vtype=3)
    sim.place("ramp", 1_008_900, 700)
    sim.step()
    snap = sim.snapshot()
    assert snap["merges"] == 1 and len(snap["ramp"]) == 0
    assert lane(snap, "main") == [
        (1_011_000, 1000, 0, 0, 0, 1_010_000),
        (1_009_500, 1000, 0, 0, 2, 1_008_900),
        (1_008_000, 0, 0, 3, 1, 1_008_000),
    ]
    assert rng.exhausted
    # The observation of "−" already shows the merged vehicle as its leader (its own history:
    # 700 in both steps so far): g = 1009500 − 1008000 − 750 = 750; v_safe(750, 1000):
    # Y = 750 + 4500 = 5250, α_s = 9, ⌊(4500 + 5250)/10⌋ = 975; (A11) the merged leader's own
    # v_safe(750 to "+", 1000) = 975 and g_ℓ = 750 → v_ℓ^(a) = 700 → v_s = min(975, 1450) = 975.
    [(vid, lane_no, row)] = sim.external_observations()
    assert (vid, lane_no) == (1, 0)
    assert row == [0.0, 7.5, 10.0, 9.75, 80.0, 0.0, 1.0, 0.0, 0.0, 0.0] + [7.0] * 7


def test_merge_rule_ii_goes_to_the_middle():
    # "+" x = 1010000, v = 1000; "−" x = 1006000, v = 1500; ramp vehicle at 1008100 (x_prev 1007900)
    # v = 200. (i): v̂ = min(1000, 1200) = 1000; g⁺ = 1150 > min(1000, G(1000, 1000) = 3000) ok;
    # g⁻ = 1008100 − 1006000 − 750 = 1350 > min(1500, G(1500, 1000) = 19500) = 1500 fails.
    # (ii): 4000 − 1500 = 2500 > 0.75·1000; D_n = 2·1008100 − 2016000 = 200,
    # D_{n−1} = 2·1007900 − 2016000 = −200 → passes the middle → x = 1008000, v = 1000.
    sim, _ = empty_sim([])
    sim.place("main", 1_010_000, 1000)
    sim.place("main", 1_006_000, 1500)
    sim.place("ramp", 1_008_100, 200, S=-1, x_prev=1_007_900)
    sim._merge_phase()
    assert lane(sim.snapshot(), "main") == [
        (1_010_000, 1000, 0, 0, 0, 1_010_000),
        (1_008_000, 1000, -1, 0, 2, 1_007_900),   # keeps S, id and x_prev
        (1_006_000, 1500, 0, 0, 1, 1_006_000),
    ]
    assert sim.merges == 1


def test_merge_rule_ii_needs_passing_the_middle():
    # As above but x_prev = 1008050: D_{n−1} = 100 > 0 and D_n = 200 > 0 → no merge.
    sim, _ = empty_sim([])
    sim.place("main", 1_010_000, 1000)
    sim.place("main", 1_006_000, 1500)
    sim.place("ramp", 1_008_100, 200, x_prev=1_008_050)
    sim._merge_phase()
    assert sim.merges == 0 and len(sim.ramp) == 1 and len(sim.main) == 2


def test_merge_rule_ii_midpoint_is_floored():
    # x⁺ + x⁻ odd: x^(m) = ⌊(1010001 + 1006000)/2⌋ = 1008000.
    sim, _ = empty_sim([])
    sim.place("main", 1_010_001, 1000)
    sim.place("main", 1_006_000, 1500)
    sim.place("ramp", 1_008_100, 200, x_prev=1_007_900)
    sim._merge_phase()
    assert [veh.x for veh in sim.main] == [1_010_001, 1_008_000, 1_006_000]


def test_two_ramp_vehicles_cannot_merge_into_the_same_gap():
    # Empty main road; two ramp vehicles in the merging region. The downstream one merges under
    # (i) (no "+", no "−") with v̂ = 1500. For the upstream one the merged vehicle is "+":
    # v̂ = min(1500, 500 + 1000) = 1500, g⁺ = 1020000 − 1015000 − 750 = 4250 > min(1500,
    # G(1500, 1500) = 4500) = 1500, no "−": it merges too, behind the first one.
    sim, _ = empty_sim([])
    sim.place("ramp", 1_020_000, 500)
    sim.place("ramp", 1_015_000, 500)
    sim._merge_phase()
    assert [veh.x for veh in sim.main] == [1_020_000, 1_015_000]
    assert [veh.v for veh in sim.main] == [1500, 1500]
    # Now a close pair: the upstream one is 1000 cm behind: g⁺ = 250 ≤ min(1500, G) → no (i),
    # no "−" → no (ii): it stays on the ramp.
    sim, _ = empty_sim([])
    sim.place("ramp", 1_020_000, 500)
    sim.place("ramp", 1_019_000, 500)
    sim._merge_phase()
    assert [veh.x for veh in sim.main] == [1_020_000]
    assert [veh.x for veh in sim.ramp] == [1_019_000]


def test_B1_adaptation_to_main_road_vehicle():
    # Ramp vehicle at 1010000, v = 1000; main "+" at 1010500, v = 1000 (g⁺ = −250: no (i), no "−"
    # so no (ii)). Noise: main first (+: r_1 = 0.99 → a_n = 0, r = 0.5 → v = 1000), then ramp.
    # Ramp: obstacle g = 20000 → v_safe = ⌊(19000 + 20000)/20⌋ = 1950, v_s = 1950.
    # (B1) v̂⁺ = max(0, min(2220, 1500)) = 1500, G(1000, 1500) = max(0, 3000 − 10000) = 0 ≥ −250
    # → (A5) r_1 = 0.1: a_n = b_n = 50, Δ = max(−50, min(50, 500)) = 50 → v_c = 1050;
    # ṽ = 1050 → S = +1; r = 0.5 → ξ = 0 → v = 1050. (Without B1 the obstacle, G(1000, 0) =
    # 23000 ≥ 20000, would make it brake to 950.)
    sim, rng = empty_sim([0.99, 0.5, 0.1, 0.5])
    sim.place("main", 1_010_500, 1000)
    sim.place("ramp", 1_010_000, 1000)
    sim.step()
    snap = sim.snapshot()
    assert lane(snap, "main") == [(1_011_500, 1000, 0, 0, 0, 1_010_500)]
    assert lane(snap, "ramp") == [(1_011_050, 1050, 1, 0, 1, 1_010_000)]
    assert rng.exhausted


def test_exit_counts_vehicles_beyond_L():
    sim, rng = empty_sim([0.9, 0.5, 0.9, 0.5])
    sim.place("main", 1_500_000 - 1000, 2000)        # → 1501000 > L: exits
    sim.place("main", 1_500_000 - 5000, 2000)        # g = 3250: stays on the road
    sim.step()
    snap = sim.snapshot()
    assert snap["exited"] == 1
    assert [row[4] for row in snap["main"]] == [1]


# ---------------------------------------------------------------------------------------------
# Automated vehicles (docs/model.md#automated-vehicles, docs/model.md "Automated and externally
# controlled vehicles")
# Defaults: ACC k1 = 0.3, k2 = 0.6, τ_d = 1.3; TPACC k1 = 0.3, k2 = k_Δv = 0.6, τ_p = 1.3,
# τ_G = 1.4; a_max = b_max = 300 cm/s². Every vehicle draws its two numbers, used or not.
# A human leader with r_1 = 0.9 (> P_0 = 0.7 at v ≥ 1000) and r = 0.5 keeps its speed.
# ---------------------------------------------------------------------------------------------

def follower_step(g, v, v_l, vtype, follower_noise=(0.0, 0.0), S=0, **kw):
    """Human leader at 100000 cm with speed v_l (keeps it), follower of `vtype` with gap g."""
    sim, rng = empty_sim([0.9, 0.5, *follower_noise], **kw)
    sim.place("main", 100_000, v_l)
    sim.place("main", 100_000 - 750 - g, v, S=S, vtype=vtype)
    return sim, rng


@pytest.mark.parametrize("g, a_cm", [
    # a = 0.3·(24.15 − 26.0) + 0 = −0.5550000000000004 → ⌊−55.500000000000036 + 1e-9⌋ = −56
    (2415, -56),
    # a = 0.3·(20.2 − 26.0) = −1.7400000000000002 → −174.00000000000003 + 1e-9 → −174
    # (a plain floor would give −175)
    (2020, -174),
    # a = 0.3·(20.0 − 26.0) = −1.7999999999999998 → −179.99999999999997 → −180
    (2000, -180),
])
def test_acc_floors_acceleration_on_the_grid(g, a_cm):
    # v = v_ℓ = 2000. Safe speeds (not binding): g = 2415: Y = 21415, α_s = 20,
    # ⌊42415/21⌋ = 2019; g = 2020: ⌊42020/21⌋ = 2000; g = 2000: ⌊42000/21⌋ = 2000;
    # g + v_ℓ^(a) = g + 1950 is larger. v = 2000 + a_cm. S given as +1 is dropped to 0.
    sim, rng = follower_step(g, 2000, 2000, vtype=1, S=1)
    sim.step()
    x0 = 100_000 - 750 - g
    assert lane(sim.snapshot(), "main")[1] == (x0 + 2000 + a_cm, 2000 + a_cm, 0, 1, 1, x0)
    assert rng.exhausted            # the ACC vehicle drew its two numbers too


def test_acc_clipped_at_b_max():
    # ACCParams(b_max = 1.0) → 100 cm/s²: a = −180 (as above) is clipped to −100 → v = 1900
    # (v_s = 2000 does not bind).
    sim, rng = follower_step(2000, 2000, 2000, vtype=1, acc=ACCParams(b_max=1.0))
    sim.step()
    assert lane(sim.snapshot(), "main")[1] == (97_250 + 1900, 1900, 0, 1, 1, 97_250)


def test_acc_without_leader_clipped_at_a_max_and_v_free():
    # First vehicle: g = ∞, v_ℓ = v_free: a = 0.3·(1e10 − …) → clipped to 300; v_s = ∞.
    sim, _ = empty_sim([0.5, 0.5])
    sim.place("main", 500_000, 2000, vtype=1)
    sim.step()
    assert lane(sim.snapshot(), "main") == [(502_300, 2300, 0, 1, 0, 500_000)]
    sim, _ = empty_sim([0.5, 0.5])
    sim.place("main", 500_000, 2900, vtype=1)
    sim.step()
    assert lane(sim.snapshot(), "main") == [(503_000, 3000, 0, 1, 0, 500_000)]   # v_free


def test_acc_on_ramp_uses_B1_gap_and_speed():
    # As test_B1_adaptation_to_main_road_vehicle with an ACC on the ramp: g⁺ = −250, v̂⁺ = 1500:
    # a = 0.3·(−2.5 − 13.0) + 0.6·(15.0 − 10.0) = −1.6499999999999995 → −164.99999999999994
    # + 1e-9 → −165 → v_c = 835; v_s = 1950 (end obstacle) → v = 835. After the move: g⁺ =
    # 1011500 − 1010835 − 750 < 0 and no "−": no merge.
    sim, rng = empty_sim([0.99, 0.5, 0.1, 0.5])
    sim.place("main", 1_010_500, 1000)
    sim.place("ramp", 1_010_000, 1000, vtype=1)
    sim.step()
    snap = sim.snapshot()
    assert lane(snap, "ramp") == [(1_010_835, 835, 0, 1, 1, 1_010_000)]
    assert snap["merges"] == 0


def test_tpacc_inside_synchronization_range():
    # g = 2500 ≤ v·τ_G = 20.0·1.4 = 28.0 → a = 0.6·(21.0 − 20.0) = 0.6 → 60 → v_c = 2060
    # (the other branch would give 0.3·(25 − 26) + 0.6 = 0.3 → 30).
    # v_s: X_d(2100) = 21000, Y = 23500, α_s = 21, ⌊(23100 + 23500)/22⌋ = 2118 → v = 2060.
    sim, rng = follower_step(2500, 2000, 2100, vtype=2)
    sim.step()
    assert lane(sim.snapshot(), "main")[1] == (96_750 + 2060, 2060, 0, 2, 1, 96_750)
    assert rng.exhausted


@pytest.mark.parametrize("g, v_new", [
    # g = 1400: 14.0 ≤ 10.0·1.4 = 14.0 → a = 0.6·0 = 0 → v = 1000.
    (1400, 1000),
    # g = 1401: 14.01 > 14.0 → a = 0.3·(14.01 − 13.0) = 0.30299999999999994 → 30 → 1030.
    (1401, 1030),
])
def test_tpacc_branch_boundary_g_equals_v_tau_g(g, v_new):
    # v = v_ℓ = 1000; v_s: Y = g + 4500, α_s = 10, ⌊(5500 + Y)/11⌋ = 1036 for both: no cap.
    sim, _ = follower_step(g, 1000, 1000, vtype=2)
    sim.step()
    assert lane(sim.snapshot(), "main")[1][1] == v_new


def test_tpacc_outside_range_from_standstill():
    # Standing leader (r_1 = 0.99 > p_0(0): stays), TPACC at v = 0, g = 300 > 0·1.4 →
    # a = 0.3·(3.0 − 0.0) + 0.6·0 = 0.9 (0.8999999999999999 → 89.99999999999999 + 1e-9 → 90);
    # v_s: v_safe(300, 0) = ⌊(300 + 300)/3⌋ = 200, v_ℓ^(a) = 0 → v_s = 200 → v = 90.
    sim, rng = empty_sim([0.99, 0.5, 0.0, 0.0])
    sim.place("main", 100_000, 0)
    sim.place("main", 98_950, 0, vtype=2)
    sim.step()
    assert lane(sim.snapshot(), "main") == [
        (100_000, 0, 0, 0, 0, 100_000), (99_040, 90, 0, 2, 1, 98_950)]
    assert rng.exhausted


def test_tpacc_capped_by_safe_speed_and_clipped_at_a_max():
    # g = 2500 ≤ 28.0: a = 0.6·(18.0 − 20.0) = −1.2 → −120 → v_c = 1880; v_s: X_d(1800) = 15300,
    # Y = 17800, α_s = 18, ⌊(17100 + 17800)/19⌋ = 1836; g + v_ℓ^(a) = 4250 → v = 1836.
    sim, _ = follower_step(2500, 2000, 1800, vtype=2, warmup=0)   # observed from t = 0
    sim.step()
    assert lane(sim.snapshot(), "main")[1] == (96_750 + 1836, 1836, 0, 2, 1, 96_750)
    assert sim.snapshot()["capped"] == 0     # only external vehicles count interventions
    assert sim.traffic[:3] == [1, 1, 1880 - 1836]   # ... but every AV's cap is measured
    # No leader: 1e10 > v·τ_G → a = 0.3·(1e10 − 26.0) + … → clipped to 300.
    sim, _ = empty_sim([0.5, 0.5])
    sim.place("main", 500_000, 2000, vtype=2)
    sim.step()
    assert lane(sim.snapshot(), "main") == [(502_300, 2300, 0, 2, 0, 500_000)]


def test_external_request_capped_by_safe_speed_counts_intervention():
    # g = 2415, v = v_ℓ = 2000: v_s = 2019 (see the ACC test). Request 2.0 m/s² → 200 →
    # v_c = 2200; v_s = 2019 < min(3000, 2200) → capped: v = 2019, one intervention.
    sim, rng = follower_step(2415, 2000, 2000, vtype=3, warmup=0)
    sim.set_external_accelerations({1: 2.0})
    sim.step()
    snap = sim.snapshot()
    assert lane(snap, "main")[1] == (96_835 + 2019, 2019, 0, 3, 1, 96_835)
    assert snap["capped"] == 1
    assert sim.traffic[:3] == [1, 1, 2200 - 2019]   # one AV step, capped, override 1.81 m/s
    assert rng.exhausted


def test_external_request_not_capped():
    # Request −0.56 (−56.00000000000001 + 1e-9 → −56) → v_c = 1944 < v_s = 2019: no intervention.
    sim, _ = follower_step(2415, 2000, 2000, vtype=3, warmup=0)
    sim.set_external_accelerations({1: -0.56})
    sim.step()
    snap = sim.snapshot()
    assert lane(snap, "main")[1] == (96_835 + 1944, 1944, 0, 3, 1, 96_835)
    assert snap["capped"] == 0
    assert sim.traffic[:3] == [1, 0, 0]


def test_external_request_clipping_persistence_and_default():
    sim, _ = empty_sim([0.5] * 8)
    sim.place("main", 500_000, 2600, vtype=3)
    sim.step()                                   # default request 0.0 → v stays 2600
    assert lane(sim.snapshot(), "main")[0][:2] == (502_600, 2600)
    sim.set_external_accelerations({0: 5.0})     # clipped to a_max = 300
    sim.step()
    assert lane(sim.snapshot(), "main")[0][:2] == (505_500, 2900)
    sim.step()                                   # the request persists: 3200 → v_free = 3000
    assert lane(sim.snapshot(), "main")[0][:2] == (508_500, 3000)
    assert sim.snapshot()["capped"] == 0         # v_free binds, v_s = ∞: not an intervention
    sim.set_external_accelerations({0: 0.29})    # 28.999999999999996 + 1e-9 → 29
    sim.set_external_accelerations({0: -9.0})    # the last request counts: clipped to −300
    sim.step()
    assert lane(sim.snapshot(), "main")[0][:2] == (511_200, 2700)
    with pytest.raises(KeyError):
        sim.set_external_accelerations({99: 1.0})
    with pytest.raises(ValueError):
        sim.set_external_accelerations({0: float("nan")})


def test_external_request_off_the_grid_is_floored():
    # 0.29 m/s² is 28.999999999999996 cm/s² in float64: + 1e-9 keeps it on the grid point 29.
    sim, _ = empty_sim([0.5, 0.5])
    sim.place("main", 500_000, 2000, vtype=3)
    sim.set_external_accelerations({0: 0.29})
    sim.step()
    assert lane(sim.snapshot(), "main")[0][:2] == (502_029, 2029)


def test_set_vehicle_type():
    sim, _ = empty_sim([0.5, 0.5])
    sim.place("main", 500_000, 2000)
    sim.set_vehicle_type(0, 1)
    assert lane(sim.snapshot(), "main")[0][3] == 1
    sim.step()                                   # ACC without leader: +300
    assert lane(sim.snapshot(), "main") == [(502_300, 2300, 0, 1, 0, 500_000)]
    with pytest.raises(KeyError):
        sim.set_vehicle_type(7, 1)
    with pytest.raises(ValueError):
        sim.set_vehicle_type(0, 4)


# ---------------------------------------------------------------------------------------------
# Observations of external vehicles
# ---------------------------------------------------------------------------------------------

def test_observation_fields_match_the_fast_path_layout():
    from tpacc_gym.control.external import OBS_FIELDS as FAST_OBS_FIELDS  # names only
    assert OBS_FIELDS == FAST_OBS_FIELDS


def test_observation_without_leader_or_other_vehicle():
    sim, _ = empty_sim([])
    sim.place("main", 500_000, 2000, vtype=3)
    assert sim.external_observations() == [
        (0, 0, [20.0, INF / 100.0, 30.0, INF / 100.0, -5000.0, 0.0, 0.0, 0.0, 0.0, 0.0]
         + [30.0] * 7)]
    assert len(OBS_FIELDS) == 17


def test_observation_follower_and_leader_speed_lags():
    # Main: human leader (id 0) 100000, v 2000; external (id 1) 96835, v 2000; ramp: human
    # (id 2) 990000, v 1500 (outside the merging region). Before any step: g = 2415, v_s = 2019,
    # x − x_on = −903165 cm, nearest ramp vehicle 893165 cm ahead; lags = the placed speed.
    sim, rng = empty_sim([0.1, 0.1, 0.5, 0.5, 0.99, 0.5,      # step 1: leader → 2050 (S = 1)
                          0.1, 0.1, 0.5, 0.5, 0.99, 0.5])     # step 2: leader → 2100
    sim.place("main", 100_000, 2000)
    sim.place("main", 96_835, 2000, vtype=3)
    sim.place("ramp", 990_000, 1500)
    assert sim.external_observations() == [
        (1, 0, [20.0, 24.15, 20.0, 20.19, -9031.65, 0.0, 0.0, 8931.65, 15.0, 1.0] + [20.0] * 7)]
    # Step 1: leader r_1 = 0.1 → a_n = 50, ṽ = 2050, S = 1, r = 0.1 → ξ_a → v = 2050; external
    # request 0 → 2000; ramp human keeps 1500 (r_1 = 0.99). After it: g = 102050 − 98835 − 750 =
    # 2465; X_d(2050) = 20000, Y = 22465, α_s = 20, v_safe = ⌊43465/21⌋ = 2069; g + 2000 larger.
    sim.step()
    [(_, _, row)] = sim.external_observations()
    assert row == [20.0, 24.65, 20.5, 20.69, -9011.65, 0.0, 0.0, 8926.65, 15.0, 1.0] + [20.0] * 7
    assert dict(zip(OBS_FIELDS, row, strict=True))["v_safe"] == 20.69
    # Step 2: leader (S = 1 → P_0 = 1) → 2100; the external vehicle requests −0.56 → 1944.
    sim.set_external_accelerations({1: -0.56})
    sim.step()
    [(_, _, row)] = sim.external_observations()
    assert row[0] == 19.44 and row[2] == 21.0
    assert row[1] == (104_150 - 100_779 - 750) / 100.0
    assert row[10:] == [20.5] + [20.0] * 6           # the leader 1, 2, … steps ago
    assert rng.exhausted


def test_observation_in_merging_region_and_nearest_other():
    # Main: human "+" (id 0) 1010500, v 1000; external (id 1) 1005000, v 1000. Ramp: external
    # (id 2) 1010000, v 1000; human (id 3) 1000000.
    # id 1: g = 4750, v_safe: Y = 9250, α_s = 13, ⌊(9100 + 9250)/14⌋ = 1310, g + 950 larger;
    #   nearest ramp vehicle: 1010000 and 1000000 both 5000 cm away → the downstream one.
    # id 2: first ramp vehicle, (B1): g⁺ = −250, v̂⁺ = min(2220, 1500) = 1500; v_s = 1950 from
    #   the obstacle; the other lane's vehicle is "+"; lags: no leader in the lane → v̂⁺.
    sim, _ = empty_sim([])
    sim.place("main", 1_010_500, 1000)
    sim.place("main", 1_005_000, 1000, vtype=3)
    sim.place("ramp", 1_010_000, 1000, vtype=3)
    sim.place("ramp", 1_000_000, 1000)
    assert sim.external_observations() == [
        (1, 0, [10.0, 47.5, 10.0, 13.1, 50.0, 0.0, 1.0, 50.0, 10.0, 1.0] + [10.0] * 7),
        (2, 1, [10.0, -2.5, 15.0, 19.5, 100.0, 1.0, 1.0, 5.0, 10.0, 1.0] + [15.0] * 7),
    ]


# ---------------------------------------------------------------------------------------------
# Types of entering vehicles
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("model, vtype", [("acc", 1), ("tpacc", 2), ("external", 3)])
def test_entering_vehicle_types(model, vtype):
    # q_in = q_on = 3600, warm-up 0: one vehicle due per lane in step 1, both lanes empty.
    def entered_types(u_main, u_ramp, **kw):
        sim, rng = empty_sim([u_main, u_ramp], q_in=3600.0, q_on=3600.0, warmup=0.0,
                             av_model=model, **kw)
        sim.step()
        snap = sim.snapshot()
        assert rng.exhausted
        return int(snap["main"][0, 3]), int(snap["ramp"][0, 3])

    assert entered_types(0.0, 0.0, av_share=0.0) == (0, 0)          # u < 0 never holds
    assert entered_types(0.999, 0.999, av_share=1.0) == (vtype, vtype)
    assert entered_types(0.5, 0.49, av_share=0.5) == (0, vtype)       # u < γ, strictly
    assert entered_types(0.3, 0.3, av_share_in=1.0, av_share_on=0.0) == (vtype, 0)


# ---------------------------------------------------------------------------------------------
# Mixed traffic: invariants of seeded runs
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["acc", "tpacc", "external"])
def test_mixed_traffic_run_invariants(model):
    """1500 steps at q_in = 2000, q_on = 600 veh/h, half the inflow automated."""
    sc = Scenario(q_in=2000.0, q_on=600.0, av_share=0.5, av_model=model)
    p = sc.kernel_params()
    av_type = p.av_type
    sim = ReferenceSimulation(sc, np.random.default_rng(7))
    policy = np.random.default_rng(8)
    n_external_updates = 0
    checked = 0
    for _ in range(1500):
        expected = {}
        if model == "external":
            obs = sim.external_observations()
            # Random requests up to beyond a_max, but braking by at most a = 0.5 m/s²: (A11)
            # anticipates a leader slowing by at most a (or to its own safe speed), so a random
            # external leader braking at b_max could make its follower's gap negative.
            requests = {vid: float(policy.uniform(-0.5, 3.5)) for vid, _, _ in obs}
            sim.set_external_accelerations(requests)
            n_external_updates += len(obs)
            for vid, lane_no, row in obs:
                if lane_no == 0:
                    # The next speed of a main-road external vehicle, from its observation.
                    a_cm = max(-p.ext_b_max, min(p.ext_a_max,
                                                 int(np.floor(requests[vid] * 100.0 + 1e-9))))
                    v = round(row[0] * 100.0)
                    expected[vid] = max(0, min(p.v_free, v + a_cm, round(row[3] * 100.0)))
        sim.step()
        snap = sim.snapshot()
        main, ramp = snap["main"], snap["ramp"]
        assert int(snap["entered"].sum()) == snap["exited"] + len(main) + len(ramp)
        assert (snap["queued"] >= 0).all()
        if len(main) > 1:
            assert (main[:-1, 0] - main[1:, 0] - p.d).min() >= 0
        if len(ramp) > 1:
            assert (ramp[:-1, 0] - ramp[1:, 0] - p.d).min() >= 0
        assert (ramp[:, 0] <= p.merge_end).all() and (ramp[:, 0] >= p.ramp_start).all()
        assert ((main[:, 1] >= 0) & (main[:, 1] <= p.v_free)).all()
        assert ((ramp[:, 1] >= 0) & (ramp[:, 1] <= p.v_free_on)).all()
        both = np.concatenate([main, ramp])
        assert set(both[:, 3].tolist()) <= {0, av_type}
        assert (both[both[:, 3] != 0, 2] == 0).all()          # automated: S = 0
        assert len(set(both[:, 4].tolist())) == len(both)
        for row in main:
            if int(row[4]) in expected:
                assert int(row[1]) == expected[int(row[4])]
                checked += 1
    snap = sim.snapshot()
    assert snap["merges"] > 0 and snap["entered"][1] > 0 and snap["exited"] > 0
    both = np.concatenate([snap["main"], snap["ramp"]])
    assert 0 < (both[:, 3] == av_type).sum() < len(both)      # a mix of both types
    if model == "external":
        assert checked > 0
        assert 0 < snap["capped"] <= n_external_updates
    else:
        assert snap["capped"] == 0


# ---------------------------------------------------------------------------------------------
# Entrances, due counts, noise consumption
# ---------------------------------------------------------------------------------------------

def test_empty_road_entrance_and_due_counts():
    # q_in = 3600: floor(3600·1/3600) = 1 vehicle due at the end of step 0 → 1. Empty lane:
    # x = 0, v = v_free = 3000; one u drawn (no vehicle noise on an empty road).
    sim, rng = empty_sim([0.3], q_in=3600.0)
    sim.step()
    snap = sim.snapshot()
    assert snap["t"] == 1
    assert lane(snap, "main") == [(0, 3000, 0, 0, 0, 0)]
    assert snap["entered"].tolist() == [1, 0] and snap["queued"].tolist() == [0, 0]
    assert rng.exhausted


def test_entrance_spacing_uses_q():
    # q_in = 900: due floor(900·n/3600) = 0, 0, 0, 1 at n = 1..4. A placed vehicle (id 0) at
    # x = 10000, v = 1000, each step r_1 = 0.99 (a_n = 0), r = 0.5 → stays at v = 1000.
    # After step 4: x_ℓ = 14000 ≥ 0 + 1000 + 750 → x = max(0, 14000 − max(⌊1000·3600/900⌋ = 4000,
    # 1750)) = 10000, v = 1000, S = 0, id 1; then its u.
    sim, rng = empty_sim([0.99, 0.5] * 4 + [0.7], q_in=900.0)
    sim.place("main", 10_000, 1000)
    sim.run(4)
    snap = sim.snapshot()
    assert lane(snap, "main") == [(14_000, 1000, 0, 0, 0, 13_000), (10_000, 1000, 0, 0, 1, 10_000)]
    assert snap["entered"].tolist() == [1, 0]
    assert rng.exhausted


def test_entrance_blocked_builds_queue():
    # q_in = 3600, a standing vehicle at x = 700 < v_ℓ + d = 750: nobody can enter; the queue grows
    # by one per step and no u is drawn.
    sim, rng = empty_sim([0.99, 0.5] * 3, q_in=3600.0)
    sim.place("main", 700, 0)
    sim.run(3)
    snap = sim.snapshot()
    assert snap["entered"].tolist() == [0, 0]
    assert snap["queued"].tolist() == [3, 0]
    assert rng.exhausted


def test_entrance_spacing_is_at_least_v_plus_d():
    # q_in = 3600: ⌊1000·3600/3600⌋ = 1000 < v_ℓ + d = 1750 → x = 11000 − 1750 = 9250.
    sim, rng = empty_sim([0.99, 0.5, 0.1], q_in=3600.0)
    sim.place("main", 10_000, 1000)
    sim.step()
    assert lane(sim.snapshot(), "main")[1] == (9250, 1000, 0, 0, 1, 9250)


def test_ramp_inflow_starts_after_warmup_and_main_enters_first():
    # warmup = 2 s → n_warm = 2. q_in = q_on = 3600: main due n; ramp due 0 for n ≤ 2, then n − 2.
    # Step 1: main id 0 enters at x = 0, v = 3000 (u). Step 2: id 0 drives to 3000 (2 numbers);
    # 3000 < 3000 + 750 blocks the main entrance; the ramp is not due yet. Step 3: id 0 → 6000
    # (2 numbers); main id 1 enters at max(0, 6000 − max(3000, 3750)) = 2250 (u), then ramp id 2
    # at x_on − L_r with v = v_free,on = 2220 (u).
    sc = Scenario(q_in=3600.0, q_on=3600.0, warmup=2.0)
    rng = ScriptedRNG([0.5,                   # step 1: u of main id 0
                       0.99, 0.5,             # step 2: main id 0 (a_n = 0, ξ = 0: stays 3000)
                       0.99, 0.5,             # step 3: main id 0
                       0.5,                   # step 3: u of main id 1
                       0.5])                  # step 3: u of ramp id 2
    sim = ReferenceSimulation(sc, rng)
    sim.run(2)
    assert sim.snapshot()["entered"].tolist() == [1, 0]
    assert sim.snapshot()["queued"].tolist() == [1, 0]
    sim.step()
    snap = sim.snapshot()
    assert lane(snap, "main") == [(6000, 3000, 0, 0, 0, 3000), (2250, 3000, 0, 0, 1, 2250)]
    assert lane(snap, "ramp") == [(RAMP_START, 2220, 0, 0, 2, RAMP_START)]
    assert snap["entered"].tolist() == [2, 1]
    assert snap["queued"].tolist() == [1, 0]
    assert rng.exhausted


def test_noise_count_per_step_with_numpy_generator():
    # The reference draws exactly 2 numbers per vehicle on the road plus 1 per entering vehicle.
    class Counting:
        def __init__(self):
            self.gen = np.random.default_rng(5)
            self.calls = 0

        def random(self):
            self.calls += 1
            return self.gen.random()

    rng = Counting()
    sim = ReferenceSimulation(Scenario(q_in=2000.0, q_on=800.0, warmup=20.0), rng)
    for _ in range(200):
        before = sim.snapshot()
        calls = rng.calls
        sim.step()
        after = sim.snapshot()
        n_road = len(before["main"]) + len(before["ramp"])
        n_entered = int((after["entered"] - before["entered"]).sum())
        assert rng.calls - calls == 2 * n_road + n_entered


def test_same_seed_same_trajectory():
    a = ReferenceSimulation(Scenario(q_in=2000.0, q_on=800.0, warmup=20.0),
                            np.random.default_rng(11))
    b = ReferenceSimulation(Scenario(q_in=2000.0, q_on=800.0, warmup=20.0),
                            np.random.default_rng(11))
    a.run(150)
    b.run(150)
    sa, sb = a.snapshot(), b.snapshot()
    assert np.array_equal(sa["main"], sb["main"]) and np.array_equal(sa["ramp"], sb["ramp"])


def test_start_state():
    sim = ReferenceSimulation(Scenario(), np.random.default_rng(0))
    snap = sim.snapshot()
    assert snap["t"] == 0
    assert snap["main"].shape == (0, 6) and snap["ramp"].shape == (0, 6)
    assert snap["main"].dtype == np.int64
    assert snap["entered"].tolist() == [0, 0] and snap["queued"].tolist() == [0, 0]
    assert snap["exited"] == 0 and snap["merges"] == 0 and snap["capped"] == 0


# ---------------------------------------------------------------------------------------------
# Invariants of a seeded run
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def long_run():
    """2000 steps at q_in = 2000, q_on = 800 veh/h (default warm-up 800 s), checking every step."""
    sc = Scenario(q_in=2000.0, q_on=800.0)
    p = sc.kernel_params()
    sim = ReferenceSimulation(sc, np.random.default_rng(2024))
    records = []
    for _ in range(2000):
        sim.step()
        snap = sim.snapshot()
        main, ramp = snap["main"], snap["ramp"]
        records.append({
            "conserved": int(snap["entered"].sum()) == snap["exited"] + len(main) + len(ramp),
            "queue_ok": bool((snap["queued"] >= 0).all()),
            "min_gap_main": int((main[:-1, 0] - main[1:, 0] - p.d).min()) if len(main) > 1
            else INF,
            "min_gap_ramp": int((ramp[:-1, 0] - ramp[1:, 0] - p.d).min()) if len(ramp) > 1
            else INF,
            "ramp_end_ok": bool((ramp[:, 0] <= p.merge_end).all()),
            "ramp_start_ok": bool((ramp[:, 0] >= p.ramp_start).all()),
            "main_inside": bool(((main[:, 0] >= 0) & (main[:, 0] <= p.length)).all()),
            "v_main_ok": bool(((main[:, 1] >= 0) & (main[:, 1] <= p.v_free)).all()),
            "v_ramp_ok": bool(((ramp[:, 1] >= 0) & (ramp[:, 1] <= p.v_free_on)).all()),
            "ids_unique": len(set(main[:, 4].tolist()) | set(ramp[:, 4].tolist()))
            == len(main) + len(ramp),
        })
    return sim, records


def test_long_run_conserves_vehicles(long_run):
    _, records = long_run
    assert all(r["conserved"] for r in records)
    assert all(r["queue_ok"] for r in records)
    assert all(r["ids_unique"] for r in records)


def test_long_run_has_no_negative_gaps(long_run):
    _, records = long_run
    assert min(r["min_gap_main"] for r in records) >= 0
    assert min(r["min_gap_ramp"] for r in records) >= 0
    assert all(r["ramp_end_ok"] and r["ramp_start_ok"] and r["main_inside"] for r in records)


def test_long_run_speeds_within_bounds(long_run):
    _, records = long_run
    assert all(r["v_main_ok"] and r["v_ramp_ok"] for r in records)


def test_long_run_merges_and_inflows(long_run):
    sim, _ = long_run
    snap = sim.snapshot()
    assert snap["t"] == 2000
    assert snap["merges"] > 0
    assert snap["entered"][1] > 0          # the on-ramp inflow started after the warm-up
    assert snap["exited"] > 0
    # Every vehicle id 0..entered−1 is accounted for exactly once (ids count up on entry).
    assert sim.next_id == int(snap["entered"].sum())
