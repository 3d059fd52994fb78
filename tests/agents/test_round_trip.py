"""Round trip of every preset through the real path (issue "Honest scoring", item 3): policy ->
`PolicyController` (as simulate and the sweeps wrap it) -> the core's (C2)-(C3). The speed the
core gives an external follower must be the one the policy's own law asks for, clipped to the
law's limits, on the core's 0.01 m/s² grid, capped only by v_free and the safe speed."""

import itertools

import numpy as np
import pytest

from tpacc_gym.agents import PRESETS, IDMPolicy, PolicyController, make_policy
from tpacc_gym.control.external import N_OBS, OBS_INDEX
from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.acc_tpacc import grid_acceleration
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.params import RoadParams
from tpacc_gym.core.runner import snapshot
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import MAIN, VTYPE_EXTERNAL, VTYPE_HUMAN

G, V, VL, VS = (OBS_INDEX[n] for n in ("gap", "v", "v_leader", "v_safe"))
# The grid of states: gap (m), own speed v and leader speed v_leader = v + dv (m/s, within
# [0, v_free = 30]); gaps within the observation's bounds (<= 512 m), some near the ACC/TPACC
# headways 1.3-2 s so that their laws are not all at the clip.
GAPS = (8.0, 15.0, 25.0, 35.0, 50.0, 90.0, 160.0, 300.0)
SPEEDS = (0.0, 6.0, 13.5, 21.0, 27.0)
DV = (-10.0, -1.5, 0.0, 1.5, 10.0)
STATES = tuple((g, v, min(max(v + dv, 0.0), 30.0))
               for g, v, dv in itertools.product(GAPS, SPEEDS, DV))
X_FOLLOWER_M = 500.0          # far upstream of the merging region (x_on = 2500 m)


def one_step(policy):
    """Place one (human leader, external follower) pair per state (one realisation each), drive
    the followers one step with `policy` through PolicyController. Returns (rows before the
    step (K, N_OBS), the followers' new speeds (K,) cm/s, kernel params)."""
    sc = Scenario(q_in=0.0, q_on=0.0, warmup=0.0, road=RoadParams(length=3000.0, x_on=2500.0))
    sim = ControlledSimulator(sc, [realisation_rng(0, b) for b in range(len(STATES))], duration=5)
    d = sc.kk.d
    for b, (gap, v, v_leader) in enumerate(STATES):
        sim.place_vehicle(b, MAIN, X_FOLLOWER_M + d + gap, v_leader, VTYPE_HUMAN)
        sim.place_vehicle(b, MAIN, X_FOLLOWER_M, v, VTYPE_EXTERNAL)
    rows, where = sim.external_observations()
    assert np.array_equal(where[:, 0], np.arange(len(STATES)))
    rows = rows.copy()
    controller = PolicyController(policy, sc.external.a_max, sc.external.b_max)
    sim.set_external_accelerations(controller(rows))
    sim.advance(1)
    v_new = np.array([snapshot(sim, b)["main"][1, 1] for b in range(len(STATES))])
    return rows, v_new, sim.kp


# every preset but the noisy diagnostics, which are a law plus noise (tests/agents/test_noisy.py)
LAWS = sorted(n for n in PRESETS if not n.startswith("tpacc-noise-"))


@pytest.mark.parametrize("name", LAWS)
def test_the_core_applies_each_presets_own_law_clipped_to_its_limits(name):
    policy = make_policy(name)
    rows, v_new, kp = one_step(policy)
    gap, v, v_leader = rows[:, G], rows[:, V], rows[:, VL]
    assert np.allclose(np.c_[gap, v, v_leader], np.array(STATES))         # the placed states
    law = policy.law_accelerations(gap, v, v_leader, rows[:, VS])          # m/s², own clip
    a_grid = np.array([grid_acceleration(a, kp.ext_a_max, kp.ext_b_max) for a in law])  # (C2)
    v_cm, v_safe_cm = np.round(v * 100).astype(int), np.round(rows[:, VS] * 100)
    expected = np.maximum(0, np.minimum(np.minimum(kp.v_free, v_cm + a_grid), v_safe_cm))
    # The request reaches the core as action_to_accel(accel_to_action(a)): equal to a up to
    # float rounding (~1e-15 m/s²), which the grid floor's tolerance (GRID_FLOOR_TOL) absorbs
    # unless a lies within that rounding of a grid step: then ⌊a⌋ may differ by one step.
    diff = v_new - expected
    assert np.abs(diff).max() <= 1, (name, np.array(STATES)[np.abs(diff) > 1][:5])
    assert (diff == 0).mean() >= 0.95
    free = (v_cm + a_grid < np.minimum(kp.v_free, v_safe_cm)) & (v_cm + a_grid > 0)
    assert free.sum() >= 40, "too few states where the law, not v_free / v_safe, sets the speed"
    inside = free & (np.abs(a_grid) < kp.ext_a_max)
    assert inside.sum() >= 10 or name == "floor-it", "the law is at its clip almost everywhere"


def idm_by_hand():
    """(gap m, v m/s, v_leader m/s, IDM acceleration m/s²) with the defaults v0 = 33.33 m/s,
    T = 1.5 s, a = 1, b = 1.5 m/s², s0 = 2 m, δ = 4; s = gap + s0, 2√(ab) = 2√1.5 = 2.44949."""
    return [
        (98.0, 0.0, 0.0, 1.0 - (2.0 / 100.0) ** 2),              # s = 100, s* = s0 = 2
        (48.0, 10.0, 10.0, 1.0 - (10 / 33.33) ** 4 - (17.0 / 50.0) ** 2),    # s* = 2 + 15
        (38.0, 15.0, 16.0,                                       # s* = 2 + 22.5 − 15/2.44949
         1.0 - (15 / 33.33) ** 4 - ((24.5 - 15.0 / (2 * 1.5 ** 0.5)) / 40.0) ** 2),
        (28.0, 15.0, 15.0, 1.0 - (15 / 33.33) ** 4 - (24.5 / 30.0) ** 2),   # s* = 2 + 22.5
        (40.0, 20.0, 20.0, 1.0 - (20 / 33.33) ** 4 - (32.0 / 42.0) ** 2),   # s* = 2 + 30
        (18.0, 20.0, 15.0, -3.0),          # s* = 32 + 100/2.44949 = 72.8 m, s = 20: clipped
        (510.0, 0.0, 0.0, 1.0 - (2.0 / 512.0) ** 2),   # nearly free road at rest: a ≈ 1, not 3
    ]


def test_idm_predict_through_policy_controller_gives_the_idm_acceleration():
    cases = idm_by_hand()
    rows = np.zeros((len(cases), N_OBS))
    rows[:, G], rows[:, V], rows[:, VL] = np.array([c[:3] for c in cases]).T
    got = PolicyController(IDMPolicy())(rows)
    want = np.array([c[3] for c in cases])
    assert got == pytest.approx(want, abs=1e-12)
    assert -0.6 < want[3] < 0.6 < want[1] < 1.0        # both signs, well inside [-3, 1]


def test_law_limits_and_action_limits_are_kept_apart():
    idm = IDMPolicy(a=1.0, b_max=3.0)
    assert (idm.law_a_max, idm.law_b_max) == (1.0, 3.0)
    assert (idm.limits.a_max, idm.limits.b_max) == (3.0, 3.0)   # what PolicyController uses
    for name in PRESETS:
        limits = make_policy(name).limits
        assert (limits.a_max, limits.b_max) == (3.0, 3.0), name
    with pytest.raises(ValueError, match=r"IDMPolicy\.a = 0 .*\(0, 10\]"):
        IDMPolicy(a=0)
