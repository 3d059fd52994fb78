"""The two model switches (docs/model.md#decisions): S1 `KKParams.av_leader_drop`, S2
`RoadParams.av_merge_adaptation`. Each variant keeps parity with the plain reference, each changes
the traffic it should change, and neither touches human-only traffic."""

import dataclasses

import numpy as np
import pytest
from test_parity import assert_same_state, assert_same_traffic  # tests/core on sys.path

from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.params import KKParams, RoadParams
from tpacc_gym.core.reference import ReferenceSimulation
from tpacc_gym.core.runner import BatchSimulator, snapshot
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import VTYPE_ACC, VTYPE_EXTERNAL, VTYPE_HUMAN, VTYPE_TPACC
from tpacc_gym.core.step import leader_speed_drop
from tpacc_gym.experiments.spec import _plain, scenario_seed

# the defaults first
VARIANTS = [("a_floor", "b1"), ("b_max", "b1"), ("a", "b1"), ("a_floor", "lane"),
            ("b_max", "lane"), ("a", "lane")]
SHORT = RoadParams(length=3000.0, x_on=2000.0, merge_length=300.0, ramp_length=500.0)


def scenario(drop: str, merge: str, **kw) -> Scenario:
    base = dict(q_in=2000, q_on=700, warmup=120, av_share=0.3, av_model="tpacc")
    base.update(kw)
    return Scenario(kk=KKParams(av_leader_drop=drop),
                    road=dataclasses.replace(SHORT, av_merge_adaptation=merge), **base)


def test_bad_choices_name_the_field_and_the_choices():
    with pytest.raises(ValueError, match=r"KKParams.av_leader_drop = 'x' is not one of "
                                         r"\['a_floor', 'b_max', 'a'\]"):
        KKParams(av_leader_drop="x")
    with pytest.raises(ValueError, match=r"RoadParams.av_merge_adaptation = 'B1'"):
        RoadParams(av_merge_adaptation="B1")


def test_leader_drop_by_type_under_both_choices():
    """Hand values: a = 50 cm/s², b_max = 300 cm/s² for ACC, TPACC and external."""
    for drop, expected in (("b_max", (50, 300, 300, 300)), ("a", (50, 50, 50, 50)),
                           ("a_floor", (50, 50, 50, 50))):
        kp = Scenario(kk=KKParams(av_leader_drop=drop)).kernel_params()
        got = tuple(leader_speed_drop(t, kp)
                    for t in (VTYPE_HUMAN, VTYPE_ACC, VTYPE_TPACC, VTYPE_EXTERNAL))
        assert got == expected, drop


def test_legacy_values_leave_the_identity_of_stored_sweeps_alone():
    """A scenario at the switches' legacy values (S1 "b_max", S2 "b1": what every sweep stored
    before the switches existed ran under) has the JSON and seed it had then; any other value,
    the new default S1 "a_floor" included, is in the identity, so no stored sweep of the old
    model is ever taken for one of the new."""
    legacy = Scenario(q_in=2000, q_on=320, kk=KKParams(av_leader_drop="b_max"))
    plain = _plain(legacy)
    assert "av_leader_drop" not in plain["kk"] and "av_merge_adaptation" not in plain["road"]
    for drop in ("a_floor", "a"):
        switched = Scenario(q_in=2000, q_on=320, kk=KKParams(av_leader_drop=drop))
        assert _plain(switched)["kk"]["av_leader_drop"] == drop
        assert scenario_seed(0, legacy) != scenario_seed(0, switched)
    assert Scenario(q_in=2000, q_on=320).kk.av_leader_drop == "a_floor"        # the default


@pytest.mark.parametrize("drop, merge", VARIANTS[1:])
def test_parity_under_each_variant(drop, merge):
    """Fast path and plain reference agree state for state with the switches set (30 % TPACC
    on a short road with a strong on-ramp inflow: AVs merge and follow AVs)."""
    sc = scenario(drop, merge)
    fast = BatchSimulator(sc, [realisation_rng(3, 0)], duration=600)
    ref = ReferenceSimulation(sc, realisation_rng(3, 0))
    for k in range(12):
        fast.advance(60)
        ref.run(60)
        assert_same_state(snapshot(fast, 0), ref.snapshot(), f"{drop}/{merge} step {60 * k}")
        assert_same_traffic(fast, ref, f"{drop}/{merge}")
    assert ref.snapshot()["merges"] > 20


def _final(sc: Scenario, seed: int = 5, steps: int = 720) -> dict:
    sim = BatchSimulator(sc, [realisation_rng(seed, 0)], duration=steps)
    sim.advance(steps)
    return snapshot(sim, 0)


def test_human_only_traffic_is_the_same_under_every_variant():
    runs = [_final(scenario(d, m, av_share=0.0)) for d, m in VARIANTS]
    for other in runs[1:]:
        assert np.array_equal(other["main"], runs[0]["main"])
        assert np.array_equal(other["ramp"], runs[0]["ramp"])


@pytest.mark.parametrize("switch", ["drop", "merge"])
def test_each_switch_changes_mixed_traffic(switch):
    """With automated vehicles each switch changes the run (same noise)."""
    base = _final(scenario("a_floor", "b1", av_share=0.5))
    other = _final(scenario("b_max", "b1", av_share=0.5) if switch == "drop"
                   else scenario("a_floor", "lane", av_share=0.5))
    assert not (np.array_equal(base["main"], other["main"])
                and np.array_equal(base["ramp"], other["ramp"]))
