"""Public API: Scenario validation, simulate / breakdown_probability results, determinism."""

import dataclasses
import math

import numpy as np
import pytest

import tpacc_gym as tg
from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.runner import snapshot

SHORT_ROAD = tg.RoadParams(length=3000.0, x_on=2000.0, merge_length=300.0, ramp_length=500.0)


# ---------------------------------------------------------------- Scenario ----------------------

def test_scenario_defaults_are_the_papers():
    sc = tg.Scenario()
    assert (sc.road.length, sc.road.x_on, sc.road.merge_length, sc.road.ramp_length) == (
        15000.0, 10000.0, 300.0, 500.0)
    assert (sc.kk.v_free, sc.kk.a, sc.kk.b, sc.kk.k, sc.kk.p1) == (30.0, 0.5, 1.0, 3, 0.3)
    assert (sc.road.v_free_on, sc.road.lambda_b, sc.road.dv_r1, sc.road.dv_r2) == (
        22.2, 0.75, 10.0, 5.0)
    assert sc.warmup_steps == 800          # L / v_free + 5 min
    kp = sc.kernel_params()
    assert (kp.d, kp.v_free, kp.a, kp.b, kp.a_zero, kp.merge_end, kp.ramp_start) == (
        750, 3000, 50, 100, 10, 1_030_000, 950_000)


def test_scenario_is_frozen_and_its_repr_names_every_field():
    sc = tg.Scenario(q_in=1900, q_on=300)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.q_in = 1
    text = repr(sc)
    for f in dataclasses.fields(sc):
        assert f"{f.name}=" in text
    for f in dataclasses.fields(sc.kk):
        assert f"{f.name}=" in text
    assert dataclasses.replace(sc, q_on=400).q_on == 400


@pytest.mark.parametrize(("kwargs", "exc", "words"), [
    ({"q_in": -1.0}, ValueError, ["q_in", "-1.0", "[0, 3600]"]),
    ({"q_on": float("nan")}, ValueError, ["q_on", "nan", "[0, 3600]"]),
    ({"q_in": 4000}, ValueError, ["q_in", "4000", "[0, 3600]"]),
    ({"q_in": "2000"}, TypeError, ["q_in", "'2000'", "number"]),
    ({"q_in": True}, TypeError, ["q_in", "True"]),
    ({"kk": {"a": 0.5}}, TypeError, ["kk", "KKParams"]),
    ({"q_ramp": 10}, TypeError, ["q_ramp", "allowed fields", "q_on"]),
    ({"warmup": -5}, ValueError, ["warmup", "-5"]),
])
def test_bad_scenario_fields_name_field_value_and_range(kwargs, exc, words):
    with pytest.raises(exc) as info:
        tg.Scenario(**kwargs)
    for w in words:
        assert w in str(info.value)


@pytest.mark.parametrize(("group", "kwargs", "words"), [
    (tg.KKParams, {"p1": 1.5}, ["p1", "1.5", "[0, 1]"]),
    (tg.KKParams, {"pa": -0.1}, ["pa", "-0.1", "[0, 1]"]),
    (tg.KKParams, {"k": 2.5}, ["k", "integer"]),
    (tg.KKParams, {"v_free": 0.0}, ["v_free", "[1, 60]"]),
    (tg.KKParams, {"d": 0.001}, ["d", "0.001", "[1, 50]"]),
    (tg.KKParams, {"b": 0.004}, ["b", "[0.01, 10]"]),
    (tg.KKParams, {"a_zero": 0.6}, ["a_zero", "0.6", "[0, 0.5]"]),
    (tg.KKParams, {"a": 0.2, "a_decel": 0.5}, ["a_decel", "[0, 0.2]"]),
    (tg.ACCParams, {"b_max": 0.0}, ["b_max", "[0.01, 10]"]),
    (tg.RoadParams, {"x_on": 14900.0}, ["x_on", "14900", "[500, 14700]"]),
    (tg.RoadParams, {"x_on": 100.0}, ["x_on", "100", "[500, 14700]"]),
    (tg.RoadParams, {"merge_length": 20000.0}, ["merge_length", "20000"]),
    (tg.RoadParams, {"lenght": 1.0}, ["lenght", "allowed fields", "length"]),
])
def test_bad_parameter_groups(group, kwargs, words):
    with pytest.raises((ValueError, TypeError)) as info:
        group(**kwargs)
    for w in words:
        assert w in str(info.value)


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"duration": 0}, ["duration", "0"]),
    ({"duration": 10.5}, ["duration", "integer"]),
    ({"seed": -1}, ["seed", "-1"]),
    ({"detectors": [16000.0]}, ["detectors[0]", "16000", "[0, 15000]"]),
    ({"map_dx": 0.0}, ["map_dx", "0"]),
])
def test_bad_simulate_arguments_fail_before_simulating(kwargs, words):
    with pytest.raises((ValueError, TypeError)) as info:
        tg.simulate(tg.Scenario(), progress=False, **kwargs)
    for w in words:
        assert w in str(info.value)


def test_simulate_rejects_a_non_scenario():
    with pytest.raises(TypeError, match="scenario"):
        tg.simulate({"q_in": 2000}, duration=60)


def test_breakdown_probability_bad_runs():
    with pytest.raises(ValueError, match=r"runs = 0 .*\[1, 100000\]"):
        tg.breakdown_probability(tg.Scenario(), runs=0)


# ---------------------------------------------------------------- SimResult ---------------------

@pytest.fixture(scope="module")
def short_result():
    sc = tg.Scenario(q_in=2000, q_on=600, road=SHORT_ROAD, warmup=120)
    return tg.simulate(sc, duration=600, seed=3, trajectories=True, progress=False)


def test_sim_result_shapes_and_units(short_result):
    r = short_result
    assert r.detector_speed.shape == r.detector_flow.shape == (10, 3)
    assert np.array_equal(r.detector_times, 60.0 * np.arange(10))
    assert r.detector_positions.tolist() == [1500.0, 2150.0, 2800.0]
    assert r.speed_map.shape == (60, 60)                 # 10 s x 50 m bins of 600 s x 3 km
    assert r.map_times[1] == 10.0 and r.map_positions[1] == 50.0
    finite = r.speed_map[np.isfinite(r.speed_map)]
    assert finite.size > 0 and finite.min() >= 0 and finite.max() <= 30.0
    flows = r.detector_flow[:, 0]
    assert 1500 < flows.mean() < 2500                    # about q_in upstream
    assert isinstance(r.breakdown, bool)
    assert (r.breakdown_time is None) == (not r.breakdown)


def test_sim_result_counts_are_conserved(short_result):
    c = short_result.counts
    assert c.entered == c.exited + c.on_road
    assert c.due == c.entered + c.queued
    assert c.due_main == math.floor(2000 * (120 + 600) / 3600.0)
    assert c.due_ramp == math.floor(600 * 600 / 3600.0)
    assert c.merges > 0


def test_trajectories_follow_vehicles(short_result):
    tr = short_result.trajectories
    n = len(tr["t"])
    assert n > 1000 and all(len(v) == n for v in tr.values())
    one = tr["vid"] == tr["vid"][0]
    t, x, v = tr["t"][one], tr["x"][one], tr["v"][one]
    assert np.all(np.diff(t) == 1.0)
    assert np.allclose(np.diff(x), v[1:])                # (A2) x_{n+1} = x_n + v_{n+1}


def test_summary_is_json_ready(short_result):
    import json

    text = json.dumps(short_result.summary())
    assert '"breakdown"' in text and '"counts"' in text


# ---------------------------------------------------------------- determinism -------------------

def test_same_seed_same_result_different_seed_differs():
    sc = tg.Scenario(q_in=2000, q_on=500, road=SHORT_ROAD, warmup=60)
    a = tg.simulate(sc, duration=300, seed=5, progress=False)
    b = tg.simulate(sc, duration=300, seed=5, progress=False)
    c = tg.simulate(sc, duration=300, seed=6, progress=False)
    assert a == b
    assert a != c
    assert not np.array_equal(a.final_state["main"], c.final_state["main"])


def test_realisation_does_not_depend_on_batch_or_chunking():
    sc = tg.Scenario(q_in=2100, q_on=700, road=SHORT_ROAD, warmup=30)
    batch = ControlledSimulator(sc, [realisation_rng(9, i) for i in range(3)], duration=400)
    batch.advance(430)
    alone = ControlledSimulator(sc, [realisation_rng(9, 2)], duration=400)
    for _ in range(43):
        alone.advance(10)
    for key, value in snapshot(batch, 2).items():
        assert np.array_equal(value, snapshot(alone, 0)[key]), key


def test_breakdown_probability_run_zero_is_simulate():
    sc = tg.Scenario(q_in=2000, q_on=900, road=SHORT_ROAD, warmup=60)
    est = tg.breakdown_probability(sc, runs=4, duration=600, seed=2, progress=False)
    one = tg.simulate(sc, duration=600, seed=2, progress=False)
    assert est.runs == 4 and 0 <= est.breakdowns <= 4
    assert est.low <= est.p <= est.high
    assert one.breakdown == (not math.isnan(est.breakdown_times[0]))
    if one.breakdown:
        assert one.breakdown_time == est.breakdown_times[0]


# ---------------------------------------------------------------- automated vehicles ------------

def test_automated_defaults_are_the_papers():
    sc = tg.Scenario()
    assert (sc.acc.k1, sc.acc.k2, sc.acc.tau_d, sc.acc.a_max, sc.acc.b_max) == (
        0.3, 0.6, 1.3, 3.0, 3.0)
    t = sc.tpacc
    assert (t.k1, t.k2, t.k_dv, t.tau_p, t.tau_g, t.a_max, t.b_max) == (
        0.3, 0.6, 0.6, 1.3, 1.4, 3.0, 3.0)
    assert sc.av_share == 0.0 and sc.av_model == "tpacc"


def test_av_share_applies_to_both_inflows_unless_overridden():
    sc = tg.Scenario(av_share=0.2)
    assert (sc.share_in, sc.share_on) == (0.2, 0.2)
    sc = tg.Scenario(av_share=0.2, av_share_on=0.0)
    assert (sc.share_in, sc.share_on) == (0.2, 0.0)
    kp = tg.Scenario(av_share=0.5, av_model="acc").kernel_params()
    assert (kp.share_in, kp.share_on, kp.av_type) == (0.5, 0.5, 1)


@pytest.mark.parametrize(("make", "words"), [
    (lambda: tg.ACCParams(k1=-0.1), ["ACCParams.k1", "-0.1", "[0, 10]"]),
    (lambda: tg.ACCParams(k2=-1), ["ACCParams.k2", "-1"]),
    (lambda: tg.ACCParams(a_max=0.0), ["ACCParams.a_max", "[0.01, 10]"]),
    (lambda: tg.TPACCParams(tau_g=-1.0), ["TPACCParams.tau_g", "-1.0", "[0, 10]"]),
    (lambda: tg.TPACCParams(k_dv=-0.3), ["TPACCParams.k_dv"]),
    (lambda: tg.TPACCParams(b_max=0), ["TPACCParams.b_max", "[0.01, 10]"]),
    (lambda: tg.Scenario(av_share=1.5), ["av_share", "1.5", "[0, 1]"]),
    (lambda: tg.Scenario(av_share_on=-0.1), ["av_share_on", "-0.1", "[0, 1]"]),
    (lambda: tg.Scenario(av_model="cacc"), ["av_model", "'cacc'", "acc", "tpacc"]),
    (lambda: tg.Scenario(acc=tg.TPACCParams()), ["acc", "ACCParams"]),
    (lambda: tg.TPACCParams(tau_d=1.3), ["tau_d", "allowed fields", "tau_p"]),
])
def test_bad_automated_parameters(make, words):
    with pytest.raises((ValueError, TypeError)) as info:
        make()
    for w in words:
        assert w in str(info.value)


def test_shares_give_the_expected_mix_of_types():
    sc = tg.Scenario(q_in=2000, q_on=400, av_share=0.2, av_model="acc", road=SHORT_ROAD,
                     warmup=60)
    r = tg.simulate(sc, duration=900, seed=1, trajectories=True, progress=False)
    vt = {}
    for vid, t in zip(r.trajectories["vid"], r.trajectories["vtype"], strict=True):
        vt[vid] = t
    types = np.array(list(vt.values()))
    assert set(types) == {0, 1}
    assert 0.12 < (types == 1).mean() < 0.28


def test_external_model_needs_a_controller():
    sc = tg.Scenario(av_share=0.1, av_model="external")
    with pytest.raises(ValueError, match="controller"):
        tg.simulate(sc, duration=60, progress=False)


def test_recorders_agree_with_an_independent_count_from_trajectories(short_result):
    """Detector counts and the speed map, recomputed from the recorded trajectories."""
    r, tr = short_result, short_result.trajectories
    main = tr["lane"] == 0
    order = np.lexsort((tr["t"], tr["vid"]))
    t, vid, x, v = (tr[k][order] for k in ("t", "vid", "x", "v"))
    lane = tr["lane"][order]
    same = (vid[1:] == vid[:-1]) & (t[1:] == t[:-1] + 1)
    for k, pos in enumerate(r.detector_positions):
        crossed = same & (x[:-1] < pos) & (x[1:] >= pos) & (lane[1:] == 0)
        minute = ((t[1:][crossed] - 1) // 60).astype(int)
        counts = np.bincount(minute, minlength=10)[:10]
        # minute 0 also holds crossings in the first step, before the first recorded row
        assert np.array_equal(counts[1:], (r.detector_flow[1:, k] / 60).astype(int))
    cell_t = ((tr["t"][main] - 1) // 10).astype(int)
    cell_x = np.minimum((tr["x"][main] // 50).astype(int), r.speed_map.shape[1] - 1)
    n = np.zeros(r.speed_map.shape)
    s = np.zeros(r.speed_map.shape)
    np.add.at(n, (cell_t, cell_x), 1)
    np.add.at(s, (cell_t, cell_x), tr["v"][main])
    with np.errstate(invalid="ignore"):
        assert np.allclose(s / n, r.speed_map, equal_nan=True)


def test_a_partial_last_minute_is_dropped_and_light_traffic_never_breaks_down():
    road = SHORT_ROAD
    r = tg.simulate(tg.Scenario(q_in=2000, q_on=0, road=road, warmup=60), duration=601,
                    seed=0, progress=False)
    assert r.detector_speed.shape[0] == 10 and not r.breakdown
    light = tg.breakdown_probability(tg.Scenario(q_in=20, q_on=0, road=road, warmup=60),
                                     runs=5, duration=1200, seed=0, progress=False)
    assert light.breakdowns == 0
    with pytest.raises(ValueError, match="confidence"):
        tg.breakdown_probability(tg.Scenario(), runs=2, duration=60, confidence=1.0)
