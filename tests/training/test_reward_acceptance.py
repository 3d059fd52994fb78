"""The reward's acceptance test (tpacc_gym.training.acceptance): on the same episodes the return
ranks
floor-it (the safety layer does the driving), hang-back (a starved road) and ACC K2 = 0.3 below
TPACC K_dv = 0.6, in the fleet env at 20 % and 2 % share and in TPACC-OnRamp-v0. The full table
(12 roads of 1800 s, 48 ego episodes) is results/reward_acceptance/table.md; this is a smaller
one with the same ranking."""

import pytest

pytest.importorskip("stable_baselines3")          # tpacc_gym/agents/ loads SB3 models

from tpacc_gym.training.acceptance import ranking_holds, table  # noqa: E402


@pytest.fixture(scope="module")
def rows():
    return table(fleet_seeds=range(3), ego_seeds=range(6), fleet_steps=900, ego_episodes=2)


@pytest.mark.slow
def test_the_return_ranks_every_rival_below_tpacc_in_both_envs(rows):
    assert {r["env"] for r in rows} == {"fleet 20pct", "fleet 2pct", "single ego"}
    assert ranking_holds(rows) == {"fleet 20pct": [], "fleet 2pct": [], "single ego": []}
    for r in rows:
        assert r["n"] == (3 if r["env"].startswith("fleet") else 12)


@pytest.mark.slow
def test_each_rival_loses_for_its_own_reason(rows):
    """What the board says about each rival shows in the terms: floor-it pays for the safety
    layer's overrides, hang-back for slow trips and long gaps, ACC K2 = 0.3 for the
    breakdowns it causes at 20 %."""
    by = {(r["env"], r["policy"]): r["terms"] for r in rows}
    ref = by[("fleet 20pct", "tpacc-kdv-0.6")]
    assert by[("fleet 20pct", "floor-it")]["safety"] < ref["safety"]
    assert by[("fleet 20pct", "hang-back")]["headway"] < ref["headway"]
    assert by[("fleet 20pct", "hang-back")]["efficiency"] < ref["efficiency"]
    assert by[("fleet 20pct", "acc-k2-0.3")]["breakdown"] < ref["breakdown"]
    assert by[("single ego", "floor-it")]["safety"] < by[("single ego", "tpacc-kdv-0.6")]["safety"]


def _row(env, policy, ret, safety):
    return {"env": env, "policy": policy, "return": ret, "terms": {"safety": safety}}


def test_safety_window_by_hand():
    from tpacc_gym.training.acceptance import safety_window

    # at w0 = 2: reference −10 (safety sum −1), floor-it −12 (safety −4), hang-back −11 (safety
    # 0), ACC −20 (safety −1). ref − floor-it = 2 + 3 (w − 2) > 0 ⇔ w > 2 − 2/3 = 1.333;
    # ref − hang-back = 1 − (w − 2) > 0 ⇔ w < 3; ref − ACC = 10 > 0 for every w
    rows = [_row("e", "tpacc-kdv-0.6", -10.0, -1.0), _row("e", "floor-it", -12.0, -4.0),
            _row("e", "hang-back", -11.0, 0.0), _row("e", "acc-k2-0.3", -20.0, -1.0)]
    lo, hi = safety_window(rows, {"e": 2.0})["e"]
    assert lo == pytest.approx(4.0 / 3.0) and hi == pytest.approx(3.0)
    # a rival with the same safety sum and a better return: no weight helps
    rows[3] = _row("e", "acc-k2-0.3", -5.0, -1.0)
    lo, hi = safety_window(rows, {"e": 2.0})["e"]
    assert lo > hi


def test_paired_wins_count_ties_apart():
    from tpacc_gym.training.acceptance import paired_wins

    ref = {"env": "e", "policy": "tpacc-kdv-0.6", "returns": [-1.0, -2.0, -3.0, -4.0], "n": 4}
    rival = {"env": "e", "policy": "floor-it", "returns": [-2.0, -2.0, -1.0, -5.0], "n": 4}
    # seed 0: −1 > −2 (win), seed 1: tie, seed 2: −3 < −1 (loss), seed 3: −4 > −5 (win)
    assert paired_wins([ref, rival]) == {("e", "floor-it"): (2, 1, 4)}
