"""Breakdown detection (docs/model.md#observables): edge cases of the >= 5-min slow-run rule."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tpacc_gym.metrics import (
    DEFAULT_CRITERION,
    BreakdownCriterion,
    detect_breakdown,
    detect_breakdowns,
)

FREE, SLOW = 29.0, 12.0


def series(*parts):
    """Concatenate (speed, minutes) pairs into a 1-D speed series (m/s)."""
    return np.concatenate([np.full(m, v, dtype=float) for v, m in parts])


def test_default_criterion_matches_spec():
    c = BreakdownCriterion()
    assert (c.detector_offset, c.speed_threshold, c.min_minutes) == (-500.0, 20.0, 5)
    assert DEFAULT_CRITERION == c
    assert c.detector_position(9500.0) == 9000.0


def test_free_flow_gives_no_breakdown():
    assert detect_breakdown(series((FREE, 30))) == (False, None)


def test_dip_of_four_minutes_is_not_a_breakdown():
    assert detect_breakdown(series((FREE, 10), (SLOW, 4), (FREE, 16))) == (False, None)


def test_dip_of_five_minutes_is_a_breakdown_at_its_first_minute():
    found, t_b = detect_breakdown(series((FREE, 10), (SLOW, 5), (FREE, 15)))
    assert found and t_b == 600.0


def test_first_long_run_wins_over_earlier_short_dips():
    s = series((FREE, 3), (SLOW, 4), (FREE, 2), (SLOW, 7), (FREE, 14))
    assert detect_breakdown(s) == (True, 9 * 60.0)


def test_short_run_reaching_the_end_counts():
    assert detect_breakdown(series((FREE, 28), (SLOW, 2))) == (True, 28 * 60.0)
    assert detect_breakdown(series((FREE, 29), (SLOW, 1))) == (True, 29 * 60.0)


def test_short_dip_then_tail_run_reports_the_tail():
    s = series((FREE, 5), (SLOW, 3), (FREE, 20), (SLOW, 2))
    assert detect_breakdown(s) == (True, 28 * 60.0)


def test_empty_minutes_take_the_state_of_the_last_measured_minute():
    # inside congestion an empty minute is standing traffic ...
    s = series((FREE, 10), (SLOW, 2), (math.nan, 3), (FREE, 15))
    assert detect_breakdown(s) == (True, 600.0)
    # ... in free flow (or before anything was measured) it is just an empty minute
    assert detect_breakdown(series((FREE, 10), (math.nan, 6), (FREE, 14))) == (False, None)
    assert detect_breakdown(series((math.nan, 8), (FREE, 22))) == (False, None)
    # light traffic at the end of the period: no breakdown (a tail of empty minutes)
    assert detect_breakdown(series((FREE, 28), (math.nan, 2))) == (False, None)


def test_speed_equal_to_threshold_is_not_slow():
    s = series((FREE, 5), (20.0, 10), (FREE, 5))
    assert detect_breakdown(s) == (False, None)
    assert detect_breakdown(series((FREE, 5), (19.999, 5), (FREE, 5))) == (True, 300.0)


def test_breakdown_at_the_first_minute_and_empty_series():
    assert detect_breakdown(series((SLOW, 30))) == (True, 0.0)
    assert detect_breakdown(np.array([])) == (False, None)


def test_custom_criterion_and_minute_length():
    c = BreakdownCriterion(speed_threshold=15.0, min_minutes=3)
    s = series((FREE, 4), (16.0, 5), (FREE, 2), (SLOW, 3), (FREE, 6))
    assert detect_breakdown(s, c, minute_s=30.0) == (True, 11 * 30.0)
    assert detect_breakdown(s) == (True, 4 * 60.0)


def test_batch_flags_and_times():
    batch = np.stack([
        series((FREE, 10), (SLOW, 5), (FREE, 15)),
        series((FREE, 30)),
        series((FREE, 28), (SLOW, 1), (math.nan, 1)),
    ])
    flags, times = detect_breakdowns(batch)
    assert flags.dtype == bool and flags.tolist() == [True, False, True]
    assert times[0] == 600.0 and math.isnan(times[1]) and times[2] == 28 * 60.0


def reference(speed, threshold, m):
    """Direct reading of the rule: first i slow for min(m, n - i) minutes from i on."""
    n = len(speed)
    slow, last = [], False
    for v in speed:                  # an empty minute is what the last measured one was
        if not math.isnan(v):
            last = v < threshold
        slow.append(last)
    for i in range(n):
        if all(slow[i:min(n, i + m)]):
            return i
    return None


speeds = st.lists(st.sampled_from([FREE, 25.0, 20.0, 19.0, SLOW, 0.0, math.nan]), max_size=40)


@given(st.lists(speeds.filter(bool), min_size=1, max_size=6).map(
    lambda rows: [r[: min(map(len, rows))] for r in rows]), st.integers(1, 7))
def test_matches_reference_and_batch_agrees(rows, m):
    c = BreakdownCriterion(min_minutes=m)
    flags, times = detect_breakdowns(np.array(rows, dtype=float), c)
    for row, flag, t in zip(rows, flags, times, strict=True):
        idx = reference(row, 20.0, m)
        single = detect_breakdown(row, c)
        if idx is None:
            assert single == (False, None) and not flag and math.isnan(t)
        else:
            assert single == (True, idx * 60.0) and flag and t == idx * 60.0


@pytest.mark.parametrize("kwargs, name", [
    ({"speed_threshold": 0.0}, "speed_threshold"),
    ({"speed_threshold": math.nan}, "speed_threshold"),
    ({"min_minutes": 0}, "min_minutes"),
    ({"detector_offset": math.inf}, "detector_offset"),
])
def test_criterion_value_errors_name_the_field(kwargs, name):
    with pytest.raises(ValueError, match=name):
        BreakdownCriterion(**kwargs)


@pytest.mark.parametrize("kwargs, name", [
    ({"min_minutes": 2.5}, "min_minutes"),
    ({"min_minutes": True}, "min_minutes"),
    ({"speed_threshold": "20"}, "speed_threshold"),
])
def test_criterion_type_errors_name_the_field(kwargs, name):
    with pytest.raises(TypeError, match=name):
        BreakdownCriterion(**kwargs)


def test_bad_inputs_name_the_argument():
    with pytest.raises(ValueError, match="speed_mps"):
        detect_breakdown(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="speed_mps_2d"):
        detect_breakdowns(np.zeros(3))
    with pytest.raises(ValueError, match="speed_mps"):
        detect_breakdown([30.0, math.inf])
    with pytest.raises(ValueError, match=r"minute_s = 0"):
        detect_breakdown([30.0], minute_s=0)
    with pytest.raises(TypeError, match="criterion"):
        detect_breakdown([30.0], criterion=20.0)
    with pytest.raises(TypeError, match="speed_mps"):
        detect_breakdown(["fast", "slow"])


def test_a_spell_cut_short_by_the_window_counts_only_under_count():
    """Hand case: 10 minutes, slow from minute 7 to the end (3 slow minutes < 5)."""
    speed = [25.0] * 7 + [10.0] * 3
    assert detect_breakdown(speed) == (True, 420.0)
    full = BreakdownCriterion(at_window_end="require_full")
    assert detect_breakdown(speed, full) == (False, None)
    # a full 5-minute spell ending with the window is a breakdown under both
    speed = [25.0] * 5 + [10.0] * 5
    assert detect_breakdown(speed, full) == (True, 300.0)


def test_at_window_end_must_be_a_known_convention():
    with pytest.raises(ValueError, match="at_window_end = 'end' is not one of"):
        BreakdownCriterion(at_window_end="end")


def test_full_breakdowns_restates_count_results_exactly():
    """`full_breakdowns` on the "count" flags and times equals `detect_breakdowns` under
    "require_full", on random series with gaps (NaN) and several min_minutes."""
    from tpacc_gym.metrics.breakdown import full_breakdowns

    rng = np.random.default_rng(0)
    for _ in range(300):
        m, n = int(rng.integers(1, 8)), int(rng.integers(0, 40))
        speed = np.where(rng.random((6, n)) < 0.5, 10.0, 25.0)
        speed[rng.random((6, n)) < 0.1] = np.nan
        count = BreakdownCriterion(min_minutes=m)
        full = BreakdownCriterion(min_minutes=m, at_window_end="require_full")
        flags, times = detect_breakdowns(speed, count)
        want_flags, want_times = detect_breakdowns(speed, full)
        got_flags, got_times = full_breakdowns(flags, times, n * 60.0, m)
        assert np.array_equal(got_flags, want_flags)
        assert np.array_equal(got_times, want_times, equal_nan=True)
