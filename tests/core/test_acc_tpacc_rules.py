"""ACC, TPACC and external-request laws (docs/model.md#automated-vehicles), hand-computed values."""

import pytest

from tpacc_gym.core.acc_tpacc import (
    acc_acceleration,
    automated_new_speed,
    grid_acceleration,
    law_acceleration,
    tpacc_acceleration,
)
from tpacc_gym.core.params import ACCParams, ExternalParams, TPACCParams
from tpacc_gym.core.scenario import Scenario

KP = Scenario(acc=ACCParams(k2=0.3), tpacc=TPACCParams(k_dv=0.3, k2=0.3),
              external=ExternalParams(a_max=2.0, b_max=1.5)).kernel_params()


def test_acc_law():   # (C1) 0.3 (30 - 20 * 1.3) + 0.3 (18 - 20) = 1.2 - 0.6 = 0.6 m/s²
    assert acc_acceleration(30.0, 20.0, 18.0, 0.3, 0.3, 1.3) == pytest.approx(0.6)
    # at the desired headway and equal speeds: no acceleration
    assert acc_acceleration(26.0, 20.0, 20.0, 0.3, 0.6, 1.3) == pytest.approx(0.0, abs=1e-12)


def test_tpacc_inside_the_band_adapts_speed_only():   # (C4) g = 27 m <= 20 * 1.4 = 28 m
    assert tpacc_acceleration(27.0, 20.0, 18.0, 0.3, 0.3, 0.3, 1.3, 1.4) == pytest.approx(-0.6)
    # the gap does not matter inside the band: 21 m gives the same
    assert tpacc_acceleration(21.0, 20.0, 18.0, 0.3, 0.3, 0.3, 1.3, 1.4) == pytest.approx(-0.6)


def test_tpacc_band_edge_is_inclusive_and_not_floored():   # g = v τ_G exactly: inside
    assert tpacc_acceleration(28.0, 20.0, 19.0, 0.3, 0.6, 0.5, 1.3, 1.4) == pytest.approx(-0.5)
    # 28.01 m > 28 m: the gap branch 0.3 (28.01 - 26) + 0.6 (19 - 20) = 0.603 - 0.6
    assert tpacc_acceleration(28.01, 20.0, 19.0, 0.3, 0.6, 0.5, 1.3, 1.4) == pytest.approx(0.003)


def test_tpacc_outside_the_band_is_the_gap_law():   # 0.3 (40 - 26) + 0.3 (18 - 20) = 3.6
    assert tpacc_acceleration(40.0, 20.0, 18.0, 0.3, 0.3, 0.3, 1.3, 1.4) == pytest.approx(3.6)


@pytest.mark.parametrize(("a", "expected"), [
    (0.555, 55),      # ⌊55.5⌋ = 55 cm/s²
    (-0.555, -56),    # ⌊-55.5⌋ = -56: floor towards -∞, not truncation
    (-0.001, -1),     # ⌊-0.1⌋ = -1
    (0.3 * 0.1, 3),   # 0.030000000000000002 m/s² is the grid point 3 cm/s²
    (0.57, 57),       # 0.57 * 100 = 56.99999999999999 in float64: still 57 (docs/model.md)
    (5.0, 300),       # clipped to a_max = 3 m/s²
    (-7.2, -300),     # clipped to -b_max
])
def test_grid_acceleration_floors_then_clips(a, expected):   # (C2)
    assert grid_acceleration(a, 300, 300) == expected


def test_automated_new_speed():   # (C3) max(0, min(v_free, v + a, v_s))
    assert automated_new_speed(2000, 55, 3000, 3000) == 2055
    assert automated_new_speed(2000, 55, 2010, 3000) == 2010      # safe speed caps
    assert automated_new_speed(2990, 55, 9999, 3000) == 3000      # v_free caps
    assert automated_new_speed(20, -300, 9999, 3000) == 0         # no reversing


def test_law_dispatch_uses_each_types_parameters():
    # ACC (type 1): g = 30 m, v = 20, v_l = 18 m/s -> 0.6 m/s² with limits of ACCParams
    a, a_max, b_max = law_acceleration(1, 3000, 2000, 1800, 0.0, KP)
    assert a == pytest.approx(0.6) and (a_max, b_max) == (300, 300)
    a, *_ = law_acceleration(2, 2700, 2000, 1800, 0.0, KP)          # TPACC inside the band
    assert a == pytest.approx(-0.6)
    a, a_max, b_max = law_acceleration(3, 3000, 2000, 1800, -1.25, KP)   # external request
    assert a == -1.25 and (a_max, b_max) == (200, 150)
