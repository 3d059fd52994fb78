"""Detector series and speed maps from integer accumulators (counts, speed sums in cm/s)."""

import math

import numpy as np
import pytest

from tpacc_gym.metrics import detector_series, speed_map


def test_detector_series_hand_values():
    counts = np.array([[30, 0], [1, 45]])             # (minutes=2, detectors=2)
    speed_sum = np.array([[30 * 2500, 0], [1234, 45 * 800]])
    flow, speed = detector_series(counts, speed_sum)
    np.testing.assert_array_equal(flow, [[1800.0, 0.0], [60.0, 2700.0]])
    assert speed[0, 0] == 25.0 and math.isnan(speed[0, 1])
    assert speed[1, 0] == pytest.approx(12.34) and speed[1, 1] == 8.0


def test_detector_series_batch_shape_and_minute_length():
    rng = np.random.default_rng(1)
    counts = rng.integers(0, 5, size=(3, 30, 4))
    speed_sum = counts * 2000 + rng.integers(0, 100, size=counts.shape) * (counts > 0)
    flow, speed = detector_series(counts, speed_sum, minute_s=30.0)
    assert flow.shape == speed.shape == (3, 30, 4)
    np.testing.assert_allclose(flow, counts * 120.0)
    np.testing.assert_array_equal(np.isnan(speed), counts == 0)
    assert np.all((speed[counts > 0] >= 20.0) & (speed[counts > 0] < 21.0))


def test_detector_series_does_not_overflow_large_sums():
    counts = np.array([[60]], dtype=np.int32)
    speed_sum = np.array([[60 * 3000]], dtype=np.int32)
    assert detector_series(counts, speed_sum)[1][0, 0] == 30.0


def test_speed_map_hand_values():
    sums = np.array([[3000, 0, 4500], [100, 200, 0]])
    counts = np.array([[1, 0, 3], [2, 4, 0]])
    out = speed_map(sums, counts)
    expected = np.array([[30.0, np.nan, 15.0], [0.5, 0.5, np.nan]])
    np.testing.assert_array_equal(out, expected)


@pytest.mark.parametrize("call, match", [
    (lambda: detector_series(np.ones((2, 2)), np.ones((2, 3))), "speed_sum_cm shape"),
    (lambda: detector_series(np.ones(3), np.ones(3)), r"counts must have shape \(\.\.\., "),
    (lambda: detector_series(-np.ones((2, 2)), np.ones((2, 2))), "counts"),
    (lambda: detector_series(np.full((2, 2), 1.5), np.ones((2, 2))), "counts must hold integer"),
    (lambda: detector_series(np.ones((2, 2)), np.ones((2, 2)), minute_s=0.0), "minute_s = 0.0"),
    (lambda: speed_map(np.ones((2, 2)), np.ones((3, 2))), "speed_sum_cm shape"),
    (lambda: speed_map(np.full((1, 1), np.nan), np.ones((1, 1))), "speed_sum_cm"),
])
def test_value_errors_name_the_argument(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_type_errors_name_the_argument():
    with pytest.raises(TypeError, match="counts"):
        speed_map(np.ones((2, 2)), np.ones((2, 2), dtype=bool))
    with pytest.raises(TypeError, match="minute_s"):
        detector_series(np.ones((2, 2)), np.ones((2, 2)), minute_s="60")
