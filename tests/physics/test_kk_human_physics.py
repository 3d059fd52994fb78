"""The paper's qualitative physics for human-only traffic (slow: about a minute on 2 cores)."""

import numpy as np
import pytest

import tpacc_gym as tg
from tpacc_gym.metrics import fit_logistic

pytestmark = pytest.mark.slow

Q_IN = 2000.0


def test_free_flow_without_on_ramp_stays_free_in_every_seed():
    est = tg.breakdown_probability(tg.Scenario(q_in=Q_IN, q_on=0.0), runs=10, duration=1800,
                                   seed=100, progress=False)
    assert est.breakdowns == 0
    r = tg.simulate(tg.Scenario(q_in=Q_IN, q_on=0.0), duration=1800, seed=100, progress=False)
    assert np.nanmin(r.detector_speed) > 27.0          # free flow near v_free everywhere


def congested_front_m(result: tg.SimResult, threshold: float = 20.0) -> float:
    """Upstream end (m) of the region slower than `threshold` upstream of x_on, last 5 min."""
    x_on = result.scenario.road.x_on
    last = result.map_times >= result.duration - 300
    with np.errstate(all="ignore"):
        profile = np.nanmean(result.speed_map[last], axis=0)
    x = result.map_positions
    slow = (profile < threshold) & (x < x_on)
    if not slow.any():
        return x_on
    # walk upstream from the merge while the flow stays slow (allowing 250 m gaps for jams' exits)
    front = x_on
    for xi in sorted(x[(x < x_on)], reverse=True):
        if slow[x == xi][0]:
            front = xi
        elif front - xi > 250.0:
            break
    return float(front)


@pytest.mark.parametrize("seed", range(10))
def test_strong_on_ramp_breaks_down_and_congestion_spreads_upstream(seed):
    r = tg.simulate(tg.Scenario(q_in=Q_IN, q_on=800.0), duration=1800, seed=seed,
                    progress=False)
    assert r.breakdown, f"seed {seed}: no breakdown at q_on = 800 veh/h"
    assert r.breakdown_time < 900.0
    front = congested_front_m(r)
    assert front < r.scenario.road.x_on - 2000.0, f"front only at {front} m"
    downstream = r.detector_speed[-10:, 2]               # x_on + L_m + 500 m: free again
    assert np.nanmean(downstream) > 20.0


def test_breakdown_probability_rises_from_zero_to_one_with_q_on():
    q_on = np.array([260.0, 290.0, 310.0, 330.0, 350.0, 380.0])
    p, n_b = [], []
    for q in q_on:
        est = tg.breakdown_probability(tg.Scenario(q_in=Q_IN, q_on=float(q)), runs=40,
                                       duration=1800, seed=0, progress=False)
        p.append(est.p)
        n_b.append(est.breakdowns)
    assert p[0] <= 0.1 and p[-1] >= 0.9, p
    rises = [b >= a - 0.15 for a, b in zip(p[:-1], p[1:], strict=True)]
    assert all(rises), f"not monotone within noise: {p}"
    fit = fit_logistic(Q_IN + q_on, n_b, [40] * len(q_on))
    assert fit.converged
    assert Q_IN + q_on[0] < fit.q_p < Q_IN + q_on[-1]
    assert fit.beta > 0
