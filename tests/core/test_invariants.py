"""Invariants (`core.invariants`) on the paper's road, and the checker itself on a
hand-made road. Random and extreme scenarios with adversarial control: tests/reliability."""

import numpy as np
import pytest

from tpacc_gym.core.invariants import KINDS, count_violations, describe
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.params import ACCParams
from tpacc_gym.core.road import vehicles_due
from tpacc_gym.core.runner import BatchSimulator
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import MAIN, RAMP, lane_table


def check_invariants(sim: BatchSimulator, b: int) -> None:
    counts = count_violations(sim.state, sim.kp)[b: b + 1]
    assert not counts.any(), describe(counts)


@pytest.mark.parametrize("model", ["acc", "tpacc"])
@pytest.mark.parametrize("share", [0.02, 0.2, 1.0])
def test_invariants_with_automated_vehicles_on_the_papers_road(model, share):
    sim = BatchSimulator(Scenario(q_in=2000, q_on=700, av_share=share, av_model=model,
                                  acc=ACCParams(k2=0.3)),
                         [realisation_rng(5, 0)], duration=1200)
    while int(sim.state.t[0]) < sim.total_steps:
        sim.advance(50)
        check_invariants(sim, 0)
    vtypes = np.concatenate([lane_table(sim.state, 0, lane)[:, 3] for lane in (MAIN, RAMP)])
    assert 0 < (vtypes > 0).sum() and (share < 1.0) == (vtypes == 0).any()


def test_invariants_hold_in_a_long_congested_run():
    """Paper's road with a strong on-ramp: merges, queues and jams all happen."""
    sim = BatchSimulator(Scenario(q_in=2000, q_on=900), [realisation_rng(3, 0)], duration=1800)
    while int(sim.state.t[0]) < sim.total_steps:
        sim.advance(60)
        check_invariants(sim, 0)
    assert sim.state.merges[0] > 300
    kp = sim.kp
    assert vehicles_due(kp.q_on, int(sim.state.t[0]) - kp.n_warm) > sim.state.entered[0, RAMP]


def test_count_violations_finds_each_kind_on_a_hand_made_road():
    sim = BatchSimulator(Scenario(q_in=3600, q_on=0, warmup=0), [realisation_rng(0, 0)] * 2,
                         duration=60)
    kp, st = sim.kp, sim.state
    for x in (5000.0, 4000.0, 3000.0):
        sim.place_vehicle(0, MAIN, x, 20.0, 0)
    sim.place_vehicle(1, MAIN, 5000.0, 20.0, 0)
    st.t[:] = 10                                  # 10 vehicles due on the main road
    st.entered[:, MAIN] = (3, 1)                  # count the placed ones as entered
    assert not count_violations(st, kp).any()
    lo = int(st.head[0, MAIN])
    st.x[0, MAIN, lo + 1] = st.x[0, MAIN, lo] - kp.d + 1        # 1 cm into its leader
    st.v[0, MAIN, lo + 2] = kp.v_free + 1
    st.x[1, MAIN, int(st.head[1, MAIN])] = kp.length + 1
    st.entered[1, MAIN] = 11                                     # one more than due, vanished
    counts = count_violations(st, kp)
    expected = {"collision": (1, 0), "speed": (1, 0), "bounds": (0, 1),
                "conservation": (0, 1), "overdue": (0, 1), "order": (0, 0),
                "duplicate": (0, 0)}
    for kind, (b0, b1) in expected.items():
        assert counts[:, KINDS.index(kind)].tolist() == [b0, b1], kind
    assert "collision: 1 in realisations [0]" in describe(counts)
    st.x[0, MAIN, lo + 1] = st.x[0, MAIN, lo]                    # side by side
    assert count_violations(st, kp)[0, KINDS.index("order")] == 1
    st.vid[0, MAIN, lo + 2] = st.vid[0, MAIN, lo]                # one id twice
    assert count_violations(st, kp)[:, KINDS.index("duplicate")].tolist() == [1, 0]
