"""One KK rule per test, with the hand-computed values of docs/model.md#values-to-unit-test (integer
cm, cm/s)."""

import pytest

from tpacc_gym.core.kk import (
    INF,
    anticipated_leader_speed,
    braking_distance,
    kk_new_speed,
    p0_of_speed,
    p2_of_speed,
    safe_speed,
    speed_fluctuation,
    sync_gap,
)
from tpacc_gym.core.scenario import Scenario

KP = Scenario().kernel_params()


def test_sync_gap_equal_speeds():        # (A6) G(30, 30) = 3 s * 30 m/s = 90 m
    assert sync_gap(3000, 3000, KP.k, KP.a) == 9000


def test_sync_gap_faster_follower():     # (A6) G(30, 25) = 90 m + 30 * 5 / 0.5 m = 390 m
    assert sync_gap(3000, 2500, KP.k, KP.a) == 39000


def test_sync_gap_slower_follower_is_floored_at_zero():   # (A6) G(25, 30) = max(0, 75 - 250) = 0
    assert sync_gap(2500, 3000, KP.k, KP.a) == 0


def test_sync_gap_floors_negative_fraction_down():        # ⌊-0.5⌋ = -1, not 0 (docs/model.md#units)
    # u = 1, w = 26: k*u + ⌊1 * (-25) / 50⌋ = 3 - 1 = 2
    assert sync_gap(1, 26, KP.k, KP.a) == 2


def test_braking_distance_at_30():       # (A10) X_d(30 m/s) = 1 m/s² * 29 * 30 / 2 s² = 435 m
    assert braking_distance(3000, KP.b) == 43500


def test_braking_distance_fractional_part():   # (A10) u = 2.5 m/s: α = 2, β = 0.5 -> 1 + 1 = 2 m
    assert braking_distance(250, KP.b) == 200


@pytest.mark.parametrize(("gap", "v_leader", "expected"), [
    (3000, 3000, 3000),    # v_safe(30 m, 30 m/s) = 30 m/s
    (100, 0, 100),         # v_safe(1 m, 0) = 1 m/s
    (0, 0, 0),             # v_safe(0, 0) = 0
])
def test_safe_speed_spec_values(gap, v_leader, expected):   # (A8, A9)
    assert safe_speed(gap, v_leader, KP.b) == expected


def test_safe_speed_solves_a9_on_the_grid():   # (A9): the largest grid speed not exceeding the root
    for gap in range(0, 20000, 137):
        for v_l in range(0, 3001, 250):
            v = safe_speed(gap, v_l, KP.b)
            rhs = gap + braking_distance(v_l, KP.b)
            assert v + braking_distance(v, KP.b) <= rhs
            assert (v + 1) + braking_distance(v + 1, KP.b) > rhs


@pytest.mark.parametrize("b", [KP.b, 37, 250])
def test_safe_speed_equals_the_integer_formula(b):
    """The kernel's float-assisted arithmetic gives the plain integer formula's result
    (core.reference) on a dense grid of gaps and leader speeds, and on huge gaps (no leader)."""
    import numpy as np

    from tpacc_gym.core import reference

    cases = [(g, v) for g in range(0, 30000, 61) for v in range(0, 4200, 53)]
    rng = np.random.default_rng(b)
    cases += list(zip(rng.integers(0, INF, 2000).tolist(), rng.integers(0, 10**5, 2000).tolist(),
                      strict=True))
    cases += [(INF, 0), (INF, 4000), (1, 0), (b - 1, 0), (b, 0), (0, b), (0, b - 1)]
    for g, v in cases:
        assert braking_distance(v, b) == reference.braking_distance(v, b), (v, b)
        assert safe_speed(g, v, b) == reference.safe_speed(g, v, b), (g, v, b)


def test_anticipated_leader_speed():     # (A11)
    assert anticipated_leader_speed(INF, 2000, INF, KP.a) == 1950
    assert anticipated_leader_speed(1200, 2000, 5000, KP.a) == 1150
    assert anticipated_leader_speed(INF, 2000, 30, KP.a) == 0


def test_p0_of_speed():                  # (A15)
    assert p0_of_speed(0, KP) == 0.575
    assert p0_of_speed(1000, KP) == pytest.approx(0.7, abs=1e-15)
    assert p0_of_speed(2500, KP) == pytest.approx(0.7, abs=1e-15)
    assert p0_of_speed(500, KP) == pytest.approx(0.6375)


def test_p2_of_speed():                  # (A15)
    assert p2_of_speed(1499, KP) == 0.48
    assert p2_of_speed(1500, KP) == 0.8
    assert p2_of_speed(3000, KP) == 0.8


def test_speed_fluctuation():            # (A16)-(A18)
    assert speed_fluctuation(1, 2000, 0.17, KP) == 50      # ξ_a = a^(a) when r <= p_a
    assert speed_fluctuation(1, 2000, 0.18, KP) == 0
    assert speed_fluctuation(-1, 2000, 0.1, KP) == -50     # -ξ_b when r <= p_b
    assert speed_fluctuation(-1, 2000, 0.11, KP) == 0
    assert speed_fluctuation(0, 2000, 0.005, KP) == -10    # ξ^(0) = -a^(0)
    assert speed_fluctuation(0, 2000, 0.009, KP) == 10     # +a^(0) for p0 < r <= 2 p0, v > 0
    assert speed_fluctuation(0, 0, 0.009, KP) == 0         # ... but not at standstill
    assert speed_fluctuation(0, 2000, 0.5, KP) == 0


def test_kk_acceleration_lottery():      # (A12, A13): a_n = a iff r1 <= P_0
    # free road, v = 20 m/s: P_0 = p_0(20) = 0.7 (S = 0); r = 0.5 gives ξ = 0 for S_new = 1
    assert kk_new_speed(2000, INF, 3000, INF, 0, 3000, 0.69, 0.5, KP) == (2050, 1)
    assert kk_new_speed(2000, INF, 3000, INF, 0, 3000, 0.71, 0.5, KP) == (2000, 0)
    # S = 1 makes P_0 = 1: always accelerates
    assert kk_new_speed(2000, INF, 3000, INF, 1, 3000, 0.99, 0.5, KP) == (2050, 1)


def test_kk_speed_adaptation_in_the_synchronization_gap():   # (A4, A5)
    # g = 200 m <= G(20, 15) = 60 + 200 = 260 m: adapt towards the leader by at most b_n = a.
    # v_safe(200 m, 15 m/s) = 24.2 m/s does not bind.
    # r1 = 0.2 <= P_1 = 0.3 -> b_n = a = 0.5 m/s²; v_tilde = 19.5 m/s, S = -1; r = 0.5: ξ_b = 0
    v_s = safe_speed(20000, 1500, KP.b)
    assert v_s == 2420
    assert kk_new_speed(2000, 20000, 1500, v_s, 0, 3000, 0.2, 0.5, KP) == (1950, -1)
    # r1 = 0.8 > P_1: b_n = 0 and > P_0: a_n = 0, speed kept
    assert kk_new_speed(2000, 20000, 1500, v_s, 0, 3000, 0.8, 0.5, KP) == (2000, 0)
    # g = 270 m > G = 260 m: acceleration branch instead (r1 = 0.2 <= P_0 -> a_n = a)
    assert kk_new_speed(2000, 27000, 1500, INF, 0, 3000, 0.2, 0.5, KP) == (2050, 1)


def test_kk_safe_speed_caps_the_new_speed():   # (A1), (A3): v_s binds regardless of the noise
    # v_s = 300 caps ṽ; r = 0 then gives S = -1 and ξ_b = -a^(b): 300 - 50 = 250
    assert kk_new_speed(2000, 500, 0, 300, 0, 3000, 0.0, 0.0, KP) == (250, -1)
    # without the random deceleration (r = 0.5 > p_b) the new speed is v_s itself
    assert kk_new_speed(2000, 500, 0, 300, 0, 3000, 0.0, 0.5, KP) == (300, -1)


def test_noise_free_steady_states_fill_the_2d_band():
    # docs/model.md#values-to-unit-test: vτ <= g <= 3vτ
    for v in (500, 1500, 2000, 2900):
        for g in range(0, 4 * v, 7):
            v_a = anticipated_leader_speed(INF, v, INF, KP.a)
            v_s = min(safe_speed(g, v, KP.b), g + v_a)
            # r1 = 0: a_n = b_n = a; r = 0.99: no random fluctuation
            v_next, _ = kk_new_speed(v, g, v, v_s, 0, 3000, 0.0, 0.99, KP)
            assert (v_next == v) == (v <= g <= 3 * v), (v, g, v_next)


@pytest.mark.parametrize("a", [KP.a, 1, 37])
def test_sync_gap_equals_the_integer_formula(a):
    """The kernel's float floor gives the integer formula's ⌊u(u − w)/a⌋ (core.reference), for
    slower and faster leaders alike (negative numerators)."""
    from tpacc_gym.core import reference

    for u in range(0, 4500, 23):
        for w in range(0, 4500, 31):
            assert sync_gap(u, w, KP.k, a) == reference.sync_gap(u, w, KP.k, a), (u, w, a)
