"""Wilson intervals for P(B) and the maximum-likelihood logistic fit of P(B)(q_sum)."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tpacc_gym.metrics import (
    Interval,
    LogisticFit,
    fit_logistic,
    proportion_interval,
    wilson_interval,
)

Z95 = 1.959963984540054          # two-sided 95 % normal quantile
Z2_OVER_10 = Z95 ** 2 / 10.0     # z²/n for n = 10: 0.38414588...


def test_wilson_half_of_ten_known_values():
    low, high = wilson_interval(5, 10)
    assert (round(low, 4), round(high, 4)) == (0.2366, 0.7634)
    # By hand: centre = 0.5, half = z/(1 + z²/n) * sqrt(0.25/10 + z²/(4 n²)).
    half = Z95 / (1 + Z2_OVER_10) * math.sqrt(0.025 + Z2_OVER_10 / 40.0)
    assert low == pytest.approx(0.5 - half, abs=1e-12)
    assert high == pytest.approx(0.5 + half, abs=1e-12)


def test_wilson_zero_and_all_of_ten():
    # p̂ = 0: centre = half = (z²/(2n)) / (1 + z²/n), so high = (z²/n) / (1 + z²/n) = 0.27753.
    high0 = Z2_OVER_10 / (1 + Z2_OVER_10)
    assert high0 == pytest.approx(0.27753, abs=1e-5)
    assert wilson_interval(0, 10) == (0.0, pytest.approx(high0, abs=1e-12))
    assert wilson_interval(10, 10) == (pytest.approx(1 - high0, abs=1e-12), 1.0)


def test_wilson_no_trials_and_confidence():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo90, hi90 = wilson_interval(5, 10, confidence=0.90)
    lo95, hi95 = wilson_interval(5, 10)
    assert lo95 < lo90 < 0.5 < hi90 < hi95
    assert wilson_interval(np.int64(3), np.int64(10)) == wilson_interval(3, 10)


def test_proportion_interval():
    iv = proportion_interval(37, 100)
    assert isinstance(iv, Interval) and iv.p == 0.37
    assert (iv.low, iv.high) == wilson_interval(37, 100)
    empty = proportion_interval(0, 0)
    assert math.isnan(empty.p) and (empty.low, empty.high) == (0.0, 1.0)


@given(st.integers(0, 2000).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))),
       st.floats(0.5, 0.999))
def test_wilson_contains_p_and_lies_in_unit_interval(kn, confidence):
    k, n = kn
    low, high = wilson_interval(k, n, confidence)
    assert 0.0 <= low <= high <= 1.0
    if n:
        assert low <= k / n <= high
        mirrored = wilson_interval(n - k, n, confidence)
        assert mirrored[0] == pytest.approx(1 - high, abs=1e-12)
        assert mirrored[1] == pytest.approx(1 - low, abs=1e-12)


@pytest.mark.parametrize("args, exc, match", [
    ((11, 10), ValueError, "successes = 11"),
    ((-1, 10), ValueError, "successes = -1"),
    ((1, -2), ValueError, "trials = -2"),
    ((1.5, 10), TypeError, "successes = 1.5"),
    ((1, "10"), TypeError, "trials"),
    ((1, 10, 1.0), ValueError, r"confidence = 1.0 is outside the allowed range \(0, 1\)"),
    ((1, 10, 0), ValueError, "confidence = 0"),
])
def test_wilson_errors_name_the_argument(args, exc, match):
    with pytest.raises(exc, match=match):
        wilson_interval(*args)


FLOWS = np.linspace(2150.0, 2450.0, 8)
RUNS = np.full(8, 40)


def logistic(q, q_p, beta):
    return 1.0 / (1.0 + np.exp(beta * (q_p - q)))


def test_fit_recovers_parameters_from_binomial_samples():
    # Seeded draw; the sampling s.d. of q_p here is about 8 veh/h and of beta about 0.002.
    rng = np.random.default_rng(20240601)
    k = rng.binomial(RUNS, logistic(FLOWS, 2300.0, 0.02))
    fit = fit_logistic(FLOWS, k, RUNS)
    assert fit.converged and fit.note == "" and fit.n_points == 8
    assert abs(fit.q_p - 2300.0) < 20.0
    assert abs(fit.beta - 0.02) < 0.007
    assert fit.probability(fit.q_p) == pytest.approx(0.5)


def test_fit_is_exact_on_noise_free_data_and_solves_the_score_equations():
    runs = np.full(8, 10**7)
    k = np.round(runs * logistic(FLOWS, 2300.0, 0.02))
    fit = fit_logistic(FLOWS, k, runs)
    assert fit.converged
    assert fit.q_p == pytest.approx(2300.0, abs=0.01)
    assert fit.beta == pytest.approx(0.02, rel=1e-4)
    # Maximum likelihood: sum(k - n P) = 0 and sum((k - n P) q) = 0 at the estimate.
    resid = (k - runs * fit.probability(FLOWS)) / runs.sum()
    assert abs(resid.sum()) < 1e-8 and abs((resid * (FLOWS - 2300.0)).sum()) < 1e-5


def test_fit_ignores_flows_without_runs_and_accepts_lists():
    k = [2, 6, 14, 20, 27, 33, 37, 39]
    base = fit_logistic(FLOWS, k, RUNS)
    padded = fit_logistic([*FLOWS, 9999.0], [*k, 0], [*RUNS, 0])
    assert padded.n_points == 8
    assert padded.q_p == pytest.approx(base.q_p) and padded.beta == pytest.approx(base.beta)


def test_fit_decreasing_data_gives_negative_beta():
    fit = fit_logistic(FLOWS, [39, 37, 33, 27, 20, 14, 6, 2], RUNS)
    assert fit.converged and fit.beta < 0 and 2150.0 < fit.q_p < 2450.0


@pytest.mark.parametrize("k, q_p, why", [
    ([0, 0, 0, 0, 40, 40, 40, 40], (FLOWS[3] + FLOWS[4]) / 2, "separated"),
    ([0, 0, 0, 17, 40, 40, 40, 40], FLOWS[3], "separated"),            # quasi-complete
    ([0] * 8, FLOWS[-1], "no breakdown"),
    ([40] * 8, FLOWS[0], "every run"),
])
def test_separated_data_returns_finite_estimate_not_converged(k, q_p, why):
    fit = fit_logistic(FLOWS, k, RUNS)
    assert isinstance(fit, LogisticFit) and not fit.converged and why in fit.note
    assert fit.q_p == pytest.approx(q_p)
    # beta: P rises from 1 % to 99 % over one flow spacing.
    spacing = FLOWS[1] - FLOWS[0]
    assert fit.beta == pytest.approx(2 * math.log(99) / spacing)
    assert fit.probability(fit.q_p + spacing / 2) == pytest.approx(0.99)


def test_separated_decreasing_and_flat_data():
    fit = fit_logistic(FLOWS, [40] * 4 + [0] * 4, RUNS)
    assert not fit.converged and fit.beta < 0
    flat = fit_logistic([2000.0, 2100.0], [5, 5], [10, 10])
    assert not flat.converged and math.isnan(flat.q_p) and flat.beta == 0.0


@pytest.mark.parametrize("args, match", [
    (([1, 2, 3], [0, 1], [2, 2, 2]), "equal lengths"),
    (([1, 2], [0, 3], [2, 2]), r"breakdowns\[1\] = 3 is outside the allowed range \[0, runs"),
    (([1, 2], [0, -1], [2, 2]), "breakdowns"),
    (([1, 2], [0, 1], [2, -2]), "runs"),
    (([1, 2], [0, 0.5], [2, 2]), "breakdowns must hold integers"),
    (([1, np.nan], [0, 1], [2, 2]), "q_sum"),
    (([[1, 2]], [0, 1], [2, 2]), "q_sum must be 1-D"),
    (([2000, 2000], [0, 1], [2, 2]), "2 distinct flows"),
    (([2000, 2100], [0, 0], [2, 0]), "2 distinct flows"),
])
def test_fit_errors_name_the_argument(args, match):
    with pytest.raises(ValueError, match=match):
        fit_logistic(*args)
