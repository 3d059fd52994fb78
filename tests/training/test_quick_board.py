"""The quick board that picks best_model.zip: hand-built measurements ranked by the verdict
rule, bad settings refused, and one real (short) measurement of TPACC and of human only."""

import math

import pytest

from tpacc_gym.training.eval_runs import make_agent
from tpacc_gym.training.quick_board import (
    VERDICT_RANK,
    QuickBoard,
    judge,
    measure,
    scores,
    selection_key,
)


def point(share, k, n=24, throttled=False, cap=0.05, q_sum=2320.0):
    return {"share": share, "q_sum": q_sum, "breakdowns": k, "runs": n, "p": k / n,
            "throttled": throttled, "realised_q_sum": 2300.0, "queue_max": 0,
            "cap_share": cap}


def measurement(k2, k20, throughput=2314.0, gain=1.0, low=0.99, high=1.01, cap=0.05,
                throttled=False):
    return {"agent": "x", "points": [point(0.02, k2, cap=cap, throttled=throttled),
                                     point(0.2, k20, cap=cap, throttled=throttled)],
            "throughput_veh_h": throughput, "gain": gain, "gain_low": low, "gain_high": high,
            "stable": low <= 1.0}


REFS = {"tpacc": measurement(10, 8)}


def test_scores_read_points_cap_share_and_gain():
    s = scores(measurement(3, 5, cap=0.04))
    assert s.points == {(0.02, 2320.0): (3, 24, False), (0.2, 2320.0): (5, 24, False)}
    assert s.cap_share == pytest.approx(0.04) and s.throughput == 2314.0 and s.stable


def test_the_verdicts_order_the_checkpoints():
    beats = judge(measurement(10, 1), REFS)          # 1/24 against 8/24 at 20 %: better
    ties = judge(measurement(10, 8), REFS)
    loses = judge(measurement(10, 20), REFS)
    leans = judge(measurement(10, 1, cap=0.3), REFS)
    starves = judge(measurement(0, 0, throttled=True), REFS)
    assert [j["verdicts"]["tpacc"] for j in (beats, ties, loses, leans, starves)] == [
        "beats", "ties", "loses", "leans_on_safety", "throttles"]
    keys = [j["key"] for j in (beats, ties, loses, leans, starves)]
    assert keys[0] > keys[1] > keys[2] > keys[3]
    # a starved road with P(B) 0 never outranks an honest loss, whatever its P(B)
    assert keys[4][0] == VERDICT_RANK["throttles"] * 1 < keys[2][0]


def test_equal_verdicts_prefer_the_lower_pb_then_the_lower_gain():
    a = measurement(9, 8, gain=1.0)
    b = measurement(11, 8, gain=0.99)
    c = measurement(9, 8, gain=0.98)
    va, vb, vc = ({"tpacc": "ties"},) * 3
    assert selection_key(a, va) > selection_key(b, vb)
    assert selection_key(c, vc) > selection_key(a, va)


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"runs": 0}, "runs"), ({"shares": ()}, "shares must hold"), ({"shares": (1.5,)}, "shares"),
    ({"q_ons": (-1.0,)}, "q_ons"), ({"platoon": 1}, "platoon"), ({"duration": 10}, "duration"),
])
def test_bad_settings_are_refused_naming_the_field(kwargs, words):
    with pytest.raises(ValueError, match=words):
        QuickBoard(**kwargs)


def test_a_real_measurement_of_tpacc_and_of_human_only():
    qb = QuickBoard(runs=2, duration=120, q_ons=(320.0,))
    tpacc = measure(make_agent("tpacc-kdv-0.6"), qb)
    human = measure(make_agent("human"), qb)
    assert [p["share"] for p in tpacc["points"]] == [0.02, 0.2]
    assert all(p["runs"] == 2 and not p["throttled"] for p in tpacc["points"])
    assert tpacc["throughput_veh_h"] > 1000 and tpacc["stable"] is True
    assert 0.0 <= tpacc["points"][1]["cap_share"] < 0.2
    # human only: one set of runs scored at both shares, no gain, no cap share
    assert human["points"][0]["breakdowns"] == human["points"][1]["breakdowns"]
    assert human["gain"] is None and human["points"][0]["cap_share"] is None
    assert math.isnan(scores(human).cap_share)
    assert judge(tpacc, {"human": human})["verdicts"]["human"] in ("beats", "ties")
    assert qb.key()["shares"] == [0.02, 0.2]                 # JSON-shaped: lists
