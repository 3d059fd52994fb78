"""Invariants over random rollouts with hypothesis-drawn flows and parameters (STYLE.md 9c)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.params import ACCParams, ExternalParams, KKParams, RoadParams, TPACCParams
from tpacc_gym.core.road import vehicles_due
from tpacc_gym.core.runner import BatchSimulator
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import MAIN, RAMP, lane_table

probability = st.floats(0.0, 1.0)


@st.composite
def scenarios(draw):
    """Short roads (2-6 km) so a rollout fills them; any flows and KK probabilities."""
    length = draw(st.sampled_from([2000.0, 4000.0, 6000.0]))
    merge_length = draw(st.sampled_from([50.0, 300.0, 600.0]))
    ramp_length = draw(st.sampled_from([0.0, 200.0, 500.0]))
    x_on = draw(st.floats(ramp_length, length - merge_length)).__round__(2)
    road = RoadParams(length=length, x_on=x_on, merge_length=merge_length,
                      ramp_length=ramp_length, v_free_on=draw(st.sampled_from([15.0, 22.2, 30.0])))
    kk = KKParams(p1=draw(probability), pa=draw(probability), pb=draw(probability),
                  p_zero=draw(st.floats(0.0, 0.5)), p0_low=draw(probability),
                  p0_high=draw(probability), p2_low=draw(probability), p2_high=draw(probability),
                  v_free=draw(st.sampled_from([20.0, 30.0, 40.0])))
    gain = st.floats(0.0, 10.0)
    limit = st.floats(0.01, 10.0)
    acc = ACCParams(k1=draw(gain), k2=draw(gain), tau_d=draw(st.floats(0.0, 10.0)),
                    a_max=draw(limit), b_max=draw(limit))
    tpacc = TPACCParams(k1=draw(gain), k2=draw(gain), k_dv=draw(gain),
                        tau_p=draw(st.floats(0.0, 10.0)), tau_g=draw(st.floats(0.0, 10.0)),
                        a_max=draw(limit), b_max=draw(limit))
    return Scenario(q_in=draw(st.floats(0.0, 3600.0)), q_on=draw(st.floats(0.0, 3600.0)),
                    av_share=draw(st.sampled_from([0.0, 0.02, 0.5, 1.0])),
                    av_share_on=draw(st.one_of(st.none(), probability)),
                    av_model=draw(st.sampled_from(["acc", "tpacc", "external"])),
                    acc=acc, tpacc=tpacc,
                    external=ExternalParams(a_max=draw(limit), b_max=draw(limit)),
                    kk=kk, road=road, warmup=draw(st.sampled_from([0.0, 60.0])))


def adversarial_controller(seed: int):
    """Random and extreme requests: full throttle, full braking, alternating, uniform noise."""
    rng = np.random.default_rng(seed)
    mode = rng.integers(4)

    def controller(obs):
        n = obs.shape[0]
        if mode == 0:
            return np.full(n, 50.0)
        if mode == 1:
            return np.full(n, -50.0)
        if mode == 2:
            return np.where(rng.random(n) < 0.5, 20.0, -20.0)
        return rng.uniform(-12.0, 12.0, n)

    return controller


def check_invariants(sim: BatchSimulator, b: int) -> None:
    kp, state = sim.kp, sim.state
    v_free = {MAIN: kp.v_free, RAMP: kp.v_free_on}
    ids = []
    for lane in (MAIN, RAMP):
        rows = lane_table(state, b, lane)
        x, v = rows[:, 0], rows[:, 1]
        gaps = x[:-1] - x[1:] - kp.d
        assert (gaps >= 0).all(), f"lane {lane}: negative gap {gaps.min()}"
        assert (np.diff(x) < 0).all(), f"lane {lane}: order broken"
        # merged vehicles keep the speed they had on the ramp lane (<= v̂ <= v_free)
        assert ((v >= 0) & (v <= max(v_free[lane], v_free[MAIN]))).all()
        if lane == RAMP:
            assert (v <= kp.v_free_on).all()
            assert ((x >= kp.ramp_start) & (x <= kp.merge_end)).all()
        else:
            assert (x >= 0).all() and (x <= kp.length).all()
        ids.extend(rows[:, 4].tolist())
    assert len(ids) == len(set(ids)), "duplicate vehicle ids"
    n = int(state.t[b])
    due = (vehicles_due(kp.q_in, n), vehicles_due(kp.q_on, n - kp.n_warm))
    entered = state.entered[b]
    on_road = int(state.count[b].sum())
    assert entered.sum() == state.exited[b] + on_road, "vehicles not conserved"
    assert (entered <= np.array(due)).all(), "more vehicles entered than were due"
    assert (np.array(due) - entered >= 0).all()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario=scenarios(), seed=st.integers(0, 2**32 - 1))
def test_rollout_invariants(scenario, seed):
    sim = BatchSimulator(scenario, [realisation_rng(seed, 0), realisation_rng(seed, 1)],
                         duration=600)
    steps = np.random.default_rng(seed)
    controller = adversarial_controller(seed)
    for _ in range(40):
        n = int(steps.integers(1, 30))
        if scenario.av_model == "external":
            for _ in range(n):
                sim.control_step(controller)
        else:
            sim.advance(n)
        for b in range(2):
            check_invariants(sim, b)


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
    from tpacc_gym.core.invariants import KINDS, count_violations, describe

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
                "conservation": (0, 1), "overdue": (0, 1), "order": (0, 0)}
    for kind, (b0, b1) in expected.items():
        assert counts[:, KINDS.index(kind)].tolist() == [b0, b1], kind
    assert "collision: 1 in realisations [0]" in describe(counts)
    st.x[0, MAIN, lo + 1] = st.x[0, MAIN, lo]                    # side by side
    assert count_violations(st, kp)[0, KINDS.index("order")] == 1
