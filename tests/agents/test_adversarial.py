"""The adversarial presets (issue "Honest scoring", item 7): "floor-it" always requests +a_max,
"hang-back" is ACC with a long time headway that starves the bottleneck
(tpacc_gym/agents/README.md)."""

import numpy as np
import pytest

import tpacc_gym as tg
from tpacc_gym.agents import ACCPolicy, make_policy
from tpacc_gym.agents.baselines import ConstantPolicy
from tpacc_gym.agents.presets import HANG_BACK_TAU_D_S
from tpacc_gym.control.policy import expected_shape
from tpacc_gym.core.params import ACCParams, ExternalParams

DEMAND_VEH_H = 2000.0 + 320.0
SHORT_ROAD = {"length": 5000.0, "x_on": 3500.0}


def test_floor_it_requests_plus_one_everywhere_and_is_driven_externally():
    policy = make_policy("floor-it")
    assert isinstance(policy, ConstantPolicy) and policy.name == "floor-it"
    assert policy.native_model is None
    obs = np.random.default_rng(0).uniform(-1, 4, (50,) + expected_shape())
    actions, _ = policy.predict(obs)
    assert actions.shape == (50, 1) and (actions == 1.0).all()
    assert policy.predict(obs[0])[0].tolist() == [1.0]


def test_floor_it_leaves_the_car_following_to_the_safety_layer():
    sc = tg.Scenario(q_in=2000.0, q_on=320.0, av_share=0.2, av_model="external",
                     road=tg.RoadParams(**SHORT_ROAD))
    r = tg.simulate(sc, duration=300, seed=0, controller=make_policy("floor-it"),
                    progress=False)
    assert r.counts.on_road > 50 and r.final_state["capped"] > 0
    # on the paper's road, the safe speed caps floor-it more than twice as often as TPACC
    paper = {"q_in": 2000.0, "q_on": 320.0, "av_share": 0.2}
    floor = tg.simulate(tg.Scenario(**paper, av_model="external"), duration=300, seed=0,
                        controller=make_policy("floor-it"), progress=False)
    tpacc = tg.simulate(tg.Scenario(**paper, av_model="tpacc"), duration=300, seed=0,
                        progress=False)
    assert floor.served["cap_share"] > 2 * tpacc.served["cap_share"] > 0


def test_constant_policy_checks_its_request_against_the_action_contract():
    with pytest.raises(ValueError, match=r"ConstantPolicy\.accel = 5.0 .*\[-3, 3\]"):
        ConstantPolicy(5.0)
    with pytest.raises(ValueError, match=r"ConstantPolicy\.accel = -1.5 .*\[-1, 2\]"):
        ConstantPolicy(-1.5, limits=ExternalParams(a_max=2.0, b_max=1.0))
    half, _ = ConstantPolicy(-1.5).predict(np.zeros((3,) + expected_shape()))
    assert half.ravel().tolist() == [-0.5] * 3              # -1.5 m/s² on [-3, 3]


def test_hang_back_is_acc_with_the_long_headway():
    policy = make_policy("hang-back")
    assert isinstance(policy, ACCPolicy) and policy.name == "hang-back"
    assert policy.native_model == "acc"
    assert policy.params == ACCParams(k2=0.6, tau_d=HANG_BACK_TAU_D_S)


def test_hang_back_starves_the_bottleneck_where_the_paper_acc_does_not_queue():
    def run(params, seed):
        sc = tg.Scenario(q_in=2000, q_on=320, av_share=0.2, av_model="acc", acc=params)
        return tg.simulate(sc, duration=1800, seed=seed, progress=False)

    for seed in range(3):
        r = run(make_policy("hang-back").params, seed)
        assert r.counts.queued_main > 0.01 * r.counts.due, seed          # queue at the entrance
        assert r.detector_flow[:, -1].mean() < 0.99 * DEMAND_VEH_H, seed  # downstream, veh/h
        assert r.served["queue_start_main_s"] == 0.0     # queued before the observation began
        assert r.served["due"] > 1160                    # the warm-up left vehicles waiting
        assert run(ACCParams(k2=0.6), seed).counts.queued_main == 0, seed


def test_the_throttle_flag_catches_hang_back_and_not_the_papers_acc():
    def point(params):
        sc = tg.Scenario(q_in=2000, q_on=320, av_share=0.2, av_model="acc", acc=params)
        return tg.breakdown_probability(sc, runs=4, duration=1800, progress=False)

    hang_back, paper = point(make_policy("hang-back").params), point(ACCParams(k2=0.6))
    assert hang_back.throttled and hang_back.queue_max > 0.01 * 1160
    assert not paper.throttled and paper.queue_max == 0    # broken down, not starved


@pytest.mark.parametrize("accel", [2.7, 0.5])          # floor-it disguised: 0.9 a_max, gentle
def test_a_disguised_floor_it_still_leans_on_safety(accel):
    """A constant request below a_max still leaves every deceleration to the safe speed; its
    cap share in traffic exceeds what the verdict allows against TPACC."""
    from tpacc_gym.metrics.verdict import Scores, verdict

    def point(model, controller=None):
        sc = tg.Scenario(q_in=2000, q_on=320, av_share=0.2, av_model=model)
        est = tg.breakdown_probability(sc, runs=4, duration=1800, controller=controller,
                                       progress=False)
        return Scores(points={(0.2, 2320.0): (est.breakdowns, est.runs, est.throttled)},
                      cap_share=est.cap_share)

    disguised = point("external", ConstantPolicy(accel))
    tpacc = point("tpacc")
    assert disguised.cap_share > 2 * tpacc.cap_share
    assert verdict(disguised, tpacc) == "leans_on_safety"
