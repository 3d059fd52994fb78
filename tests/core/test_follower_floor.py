"""S1 "a_floor" (docs/model.md#model-switches): (A11) as written behind every leader, and an
automated vehicle that never brakes by choice below what its follower can absorb. Hand-computed
values, the collision it prevents, and that it leaves alone what it should."""

import numpy as np
import pytest

from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.invariants import COLLISION, count_violations
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.params import KKParams
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import MAIN, VTYPE_EXTERNAL, VTYPE_HUMAN
from tpacc_gym.core.step import T_AV_FLOOR_LIFT, T_AV_FLOORED


def pair(drop: str, gap_m: float, request: float, follower: bool = True):
    """An external leader at 20 m/s with a human follower at 20 m/s `gap_m` m behind it, on an
    empty road with no inflow; the leader requests `request` m/s². Returns the simulator after
    one step and the follower's id."""
    sc = Scenario(q_in=0, q_on=0, warmup=0, av_model="external",
                  kk=KKParams(av_leader_drop=drop, pb=0.0, p_zero=0.0, pa=0.0))
    sim = ControlledSimulator(sc, [realisation_rng(1, 0)], duration=10)
    sim.place_vehicle(0, MAIN, 5000.0, 20.0, VTYPE_EXTERNAL)
    if follower:
        sim.place_vehicle(0, MAIN, 5000.0 - 7.5 - gap_m, 20.0, VTYPE_HUMAN)
    obs, _ = sim.external_observations()
    sim.set_external_accelerations(np.full(obs.shape[0], request))
    sim.advance(1)
    return sim


def leader_speed(sim) -> int:
    return int(sim.state.v[0, MAIN, sim.state.head[0, MAIN]])


def test_hand_computed_floor_behind_a_braking_leader():
    """Gap 1 m, both at 20 m/s (cm, cm/s; a = 50, b = 100): the leader has no leader, so
    v_ℓ^(a) = 2000 − 50 = 1950. The follower's v^(safe)(100, 2000): X_d(2000) = 20·2000 −
    100·20·21/2 = 19000, Y = 19100, α_s = 19 (100·19·20/2 = 19000 ≤ Y), v_safe = ⌊(19000 +
    19100)/20⌋ = 1905; v_s = min(1905, 100 + 1950) = 1905; its largest next speed min(3000,
    2000 + 50, 1905) = 1905, so the floor is 1905 − 100 = 1805 cm/s. A request of −3 m/s²
    (1700 cm/s) is lifted to 1805 under "a_floor" and kept under "a" and "b_max"."""
    floored = pair("a_floor", 1.0, -3.0)
    assert leader_speed(floored) == 1805
    traffic = floored.recorders.traffic[0]
    assert traffic[T_AV_FLOORED] == 1 and traffic[T_AV_FLOOR_LIFT] == 1805 - 1700
    for drop in ("a", "b_max"):
        sim = pair(drop, 1.0, -3.0)
        assert leader_speed(sim) == 1700
        assert sim.recorders.traffic[0][T_AV_FLOORED] == 0


@pytest.mark.parametrize("gap_m, accel, expected", [
    (1.0, -0.5, 1950),     # a gentle request is above the floor: kept
    (60.0, -3.0, 1700),    # a far follower: floor max(0, 2050 − 6000) = 0, braking kept
])
def test_the_floor_binds_only_where_the_follower_needs_it(gap_m, accel, expected):
    sim = pair("a_floor", gap_m, accel)
    assert leader_speed(sim) == expected
    assert sim.recorders.traffic[0][T_AV_FLOORED] == 0


def test_no_follower_no_floor():
    assert leader_speed(pair("a_floor", 1.0, -3.0, follower=False)) == 1700


def brake_check_run(drop: str, steps: int = 1800, batch: int = 4) -> tuple[int, int]:
    """20 % external AVs that follow their leader gently but brake at b_max whenever a
    follower is within 10 m, on the paper's road at q_in = 2000, q_on = 320 veh/h. Returns
    (vehicle-steps with a collision, AV-steps floored)."""
    sc = Scenario(q_in=2000, q_on=320, av_share=0.2, av_model="external", warmup=300,
                  kk=KKParams(av_leader_drop=drop))
    sim = ControlledSimulator(sc, [realisation_rng(7, i) for i in range(batch)],
                              duration=steps - 300)
    st, d = sim.state, sim.kp.d
    collisions = 0
    for _ in range(steps):
        obs, where = sim.external_observations()
        accel = 0.6 * (obs[:, 2] - obs[:, 0])
        for k, (b, lane, slot, _) in enumerate(where):
            last = st.head[b, lane] + st.count[b, lane] - 1
            if slot < last and st.x[b, lane, slot] - st.x[b, lane, slot + 1] - d < 1000:
                accel[k] = -3.0
        sim.set_external_accelerations(accel)
        sim.advance(1)
        collisions += int(count_violations(st, sim.kp)[:, COLLISION].sum())
    return collisions, int(sim.recorders.traffic[:, T_AV_FLOORED].sum())


def test_a_brake_checker_causes_collisions_under_a_and_none_under_the_default():
    """The case that rules out S1 "a" as the default: a brake-checking AV is hit from behind.
    Under the default the same attack is floored and nobody collides."""
    hit, _ = brake_check_run("a")
    assert hit > 0
    safe, floored = brake_check_run("a_floor")
    assert safe == 0 and floored > 0
