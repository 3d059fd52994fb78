"""The verdict rule: Fisher's exact test by hand, and every verdict from hand-made scores."""

import math

import numpy as np
import pytest

from tpacc_gym.metrics.verdict import (
    Scores,
    VerdictRule,
    compare_point,
    fisher_exact,
    q_p_difference,
    reasons,
    verdict,
)


def test_fisher_exact_by_hand():
    # Lady tasting tea, [[3, 1], [1, 3]]: tables with k = 0, 1, 3, 4 ... two-sided p = 34/70
    assert fisher_exact(3, 4, 1, 4) == pytest.approx(34 / 70)
    # [[1, 9], [11, 3]]: the textbook two-sided value 0.002759 (Agresti)
    assert fisher_exact(1, 10, 11, 14) == pytest.approx(0.0027594562, rel=1e-8)
    assert fisher_exact(5, 5, 5, 5) == 1.0 and fisher_exact(0, 100, 0, 100) == 1.0
    assert fisher_exact(2, 10, 8, 10) == pytest.approx(fisher_exact(8, 10, 2, 10))


def test_compare_point_direction():
    assert compare_point((5, 100, False), (40, 100, False), 0.05) == -1     # better
    assert compare_point((40, 100, False), (5, 100, False), 0.05) == 1      # worse
    assert compare_point((37, 100, False), (44, 100, False), 0.05) == 0     # can't tell


def _s(counts, throttled=False, cap=0.05, flow=2314.0, gain=1.0, lo=0.995, hi=1.005,
       stable=True):
    pts = {(0.2, 2300.0 + 20 * i): (k, 100, throttled) for i, k in enumerate(counts)}
    return Scores(points=pts, cap_share=cap, throughput=flow, gain=gain, gain_low=lo,
                  gain_high=hi, stable=stable)


TPACC = _s([6, 37, 83])


def test_every_verdict():
    assert verdict(_s([0, 0, 0], throttled=True, cap=0.009), TPACC) == "throttles"
    assert verdict(_s([0, 0, 0], cap=0.132), TPACC) == "leans_on_safety"
    assert verdict(_s([0, 0, 0], cap=0.084), TPACC) == "beats"    # <= 1.5 · 0.05 + 0.01
    assert verdict(_s([0, 0, 0], cap=0.086), TPACC) == "leans_on_safety"
    assert verdict(_s([0, 0, 0], cap=0.065), TPACC, VerdictRule(cap_ratio=0.0)) == \
        "leans_on_safety"
    assert verdict(_s([6, 70, 83], cap=0.132), TPACC) == "loses"   # worse anyway
    assert verdict(_s([6, 37, 83]), TPACC) == "ties"
    assert verdict(_s([8, 40, 80]), TPACC) == "ties"               # indistinguishable
    assert verdict(_s([6, 70, 83]), TPACC) == "loses"
    assert verdict(_s([0, 10, 40], flow=2250.0), TPACC) == "loses"   # < 0.99 · 2314
    assert verdict(_s([0, 10, 40], gain=1.03, lo=1.02, hi=1.04), TPACC) == "loses"
    assert verdict(_s([0, 10, 40], gain=1.004, lo=1.001, hi=1.007), TPACC) == "beats"


def test_against_human_only_cap_share_and_gain_are_skipped_but_stability_counts():
    human = Scores(points={(0.2, 2300.0 + 20 * i): (k, 100, False)
                           for i, k in enumerate([11, 64, 91])})
    assert verdict(TPACC, human) == "beats"
    assert verdict(_s([6, 37, 83], stable=False, lo=1.02, hi=1.04, gain=1.03), human) == "loses"
    assert verdict(human, TPACC) == "loses"
    # against human only, the cap-share ceiling still catches the safety layer doing the work
    assert verdict(_s([0, 0, 0], cap=0.21), human) == "leans_on_safety"
    assert "the ceiling, 0.1" in reasons(_s([0, 0, 0], cap=0.21), human)[0]


def test_a_throttled_reference_gives_no_credit():
    starved = _s([30, 60, 90], throttled=True)
    assert verdict(_s([6, 37, 83]), starved) == "ties"      # better only where B is starved
    assert verdict(_s([6, 37, 83], cap=0.12), TPACC) == "leans_on_safety"  # above the ceiling


def test_reasons_say_why():
    why = reasons(_s([0, 0, 0], cap=0.132), TPACC)
    assert "cap share 0.132 > 0.085 allowed (1.5 × 0.050 + 0.01, at most 0.1)" in why[0]
    assert any(w.startswith("P(B) better at 20% @2320") for w in why)
    assert reasons(_s([6, 37, 83]), TPACC) == []


@pytest.mark.parametrize("field, value", [("alpha", 0.0), ("alpha", 0.7), ("cap_margin", -0.1),
                                          ("cap_ratio", -1.0), ("cap_ratio", math.nan),
                                          ("cap_ceiling", 0.0),
                                          ("throughput_tolerance", 1.0),
                                          ("cap_margin", math.inf)])
def test_bad_thresholds_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        VerdictRule(**{field: value})


def test_bad_input():
    with pytest.raises(TypeError, match="Scores"):
        verdict({"points": {}}, TPACC)
    with pytest.raises(ValueError, match="share no scored"):
        verdict(Scores(points={(0.02, 2300.0): (1, 10, False)}), TPACC)
    with pytest.raises(ValueError, match="k1"):
        fisher_exact(11, 10, 0, 10)


def _q(q_p, sd=3.0, n=400, seed=0):
    """A q_P with a normal bootstrap of standard deviation sd (veh/h)."""
    return (q_p, np.random.default_rng(seed).normal(q_p, sd, n))


def _with(scores, **kw):
    import dataclasses

    return dataclasses.replace(scores, **kw)


def test_beats_needs_a_higher_q_p_and_loses_with_a_lower_one():
    b = _with(TPACC, q_p={0.2: _q(2342.0, seed=1), 0.02: _q(2320.0, seed=2)})
    # the same fixed points: only q_P can tell them apart
    assert verdict(_with(TPACC, q_p={0.2: _q(2395.0), 0.02: _q(2322.0, seed=3)}), b) == "beats"
    assert verdict(_with(TPACC, q_p={0.2: _q(2344.0), 0.02: _q(2321.0, seed=3)}), b) == "ties"
    assert verdict(_with(TPACC, q_p={0.2: _q(2395.0), 0.02: _q(2300.0, seed=3)}), b) == "loses"
    # better P(B) at the fixed points is no win once q_P is measured
    assert verdict(_with(_s([0, 0, 0]), q_p={0.2: _q(2343.0)}), b) == "ties"
    why = reasons(_with(TPACC, q_p={0.2: _q(2395.0)}), b)
    assert any(w.startswith("q_P higher at 20% by 53.0 [") for w in why)


def test_q_p_difference_interval():
    d, low, high = q_p_difference(_q(2395.0, sd=3.0, n=4000), _q(2342.0, sd=4.0, n=4000, seed=1),
                                  0.95)
    assert d == 53.0 and low == pytest.approx(53 - 1.96 * 5, abs=0.6)
    assert high == pytest.approx(53 + 1.96 * 5, abs=0.6)
    nan = np.full(10, np.nan)
    assert math.isnan(q_p_difference((1.0, nan), (0.0, nan), 0.95)[1])


def test_unsafe_comes_after_throttles_and_before_everything_else():
    good = _with(TPACC, q_p={0.2: _q(2395.0)}, envelope_share=0.006)
    b = _with(TPACC, q_p={0.2: _q(2342.0, seed=1)}, envelope_share=0.006)
    assert verdict(good, b) == "beats"
    assert verdict(_with(good, collisions=1), b) == "unsafe"
    assert verdict(_with(good, envelope_share=0.0191), b) == "unsafe"    # > 1.5 · 0.006 + 0.01
    assert verdict(_with(good, envelope_share=0.0189), b) == "beats"
    assert verdict(_with(good, envelope_share=0.05, grid_throttled=True), b) == "throttles"
    assert "1 follower-steps in collision" in reasons(_with(good, collisions=1), b)
    with pytest.raises(ValueError, match="envelope_margin"):
        VerdictRule(envelope_margin=2.0)


def test_a_q_p_below_the_grid_loses_to_a_measured_one_and_beats_nothing():
    b = _with(TPACC, q_p={0.2: _q(2342.0, seed=1)})
    broken = _with(TPACC, q_p_below={0.2: 2100.0})
    assert verdict(broken, b) == "loses"
    assert verdict(_with(TPACC, q_p_below={0.2: 2400.0}), b) == "ties"   # bound above B's
    assert verdict(b, broken) == "beats"
    assert any("below 2100 veh/h" in w for w in reasons(broken, b))
