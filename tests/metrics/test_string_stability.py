"""String-stability probe (docs/model.md#string-stability): the paper's parameter sets and the
linear theory, the gain's interval over the ensemble of probe set-ups and the followers' safe-speed
caps."""

import json
import math

import numpy as np
import pytest

from tpacc_gym.agents.baselines import ACCPolicy, TPACCPolicy
from tpacc_gym.control.external import OBS_INDEX
from tpacc_gym.core.params import ACCParams, TPACCParams
from tpacc_gym.metrics import continuous_acc_gain, linear_gain, string_stability

ACC_03 = ACCParams(k2=0.3)
ACC_06 = ACCParams(k2=0.6)
TP_03 = TPACCParams(k_dv=0.3, k2=0.3)
TP_06 = TPACCParams(k_dv=0.6, k2=0.6)
SMALL = dict(n_vehicles=3, omegas=(0.1, 0.3))


@pytest.fixture(scope="module")
def reports():
    return {name: string_stability(ctrl, p)
            for name, ctrl, p in [("acc03", "acc", ACC_03), ("acc06", "acc", ACC_06),
                                  ("tp03", "tpacc", TP_03), ("tp06", "tpacc", TP_06)]}


def test_acc_k2_03_is_string_unstable_by_its_interval(reports):
    r = reports["acc03"]
    assert r.gain_low > 1.0 and not r.stable and r.verdict == "unstable"
    assert np.all(np.diff(r.pulse_min_speed[1:]) < 0)        # the pulse deepens along the platoon


def test_the_interval_contains_the_nominal_gain_and_every_member(reports):
    for name, r in reports.items():
        assert r.gain_low <= r.gain <= r.gain_high, name
        assert r.member_gains["nominal, grid"] == r.gain
        assert len(r.member_gains) == 12                      # 6 set-ups x (grid, midpoints)
        assert max(r.member_gains.values()) == r.gain_high
        assert r.stable == (r.gain_low <= 1.0)


def test_acc_k2_06_and_tpacc_are_not_distinguishably_unstable(reports):
    for name in ("acc06", "tp06"):
        assert reports[name].stable, (name, reports[name].gain_low)
    assert reports["acc06"].verdict == "stable"               # every member at or below 1
    # TPACC K_dv = 0.3 amplifies mildly at low ω, where the gaps leave its band
    # (docs/string_stability.md): beyond its fit error, but its worst member stays below
    # ACC K2 = 0.3's lower bound
    assert reports["tp03"].verdict == "unstable" and reports["tp03"].gain_low < 1.01
    assert reports["tp03"].gain_high < reports["acc03"].gain_low
    for name in ("tp03", "tp06"):                               # TPACC damps the pulse
        assert np.all(reports[name].pulse_min_speed[1:] >= reports[name].pulse_min_speed[0])


def test_acc_sweep_follows_the_linear_discrete_time_theory(reports):
    """Away from the grid's resolution the measured ratios are the law's |H(e^{iω})|."""
    for name, p in (("acc03", ACC_03), ("acc06", ACC_06)):
        r = reports[name]
        theory = linear_gain("acc", p, r.omegas)
        low = r.omegas <= 0.5
        assert np.allclose(r.gain_per_omega[low], theory[low], atol=0.006), name


def test_continuous_criterion_of_model_spec():
    # K2 >= (2 - K1 τ_d²) / (2 τ_d) = 0.574 s⁻¹ for K1 = 0.3, τ_d = 1.3 s
    w = np.linspace(0.01, 2.0, 400)
    assert continuous_acc_gain(ACC_03, w).max() > 1.05
    assert continuous_acc_gain(ACC_06, w).max() <= 1.0 + 1e-9
    assert linear_gain("tpacc", TP_03, w).max() <= 1.0 + 1e-12


def test_report_has_per_frequency_and_per_vehicle_figures(reports):
    r = reports["tp06"]
    n = r.settings["n_vehicles"]
    assert r.amplitudes.shape == (r.omegas.size, n + 1)
    assert r.ratios.shape == (r.omegas.size, n)
    assert r.pulse_min_speed.shape == r.pulse_l2.shape == (n + 1,)
    assert r.pulse_l2_ratios.shape == (n,)
    assert np.allclose(r.amplitudes[:, 0], 1.0, atol=0.01)     # the leader follows the script
    s = r.summary()
    assert s["stable"] is True and s["verdict"] == r.verdict
    assert s["gain_low"] <= s["gain"] <= s["gain_high"]
    assert s["interventions"] == r.interventions > 0 and 0 < s["cap_share"] < 1
    json.dumps(s, allow_nan=False)
    none = reports["acc06"]                                     # no cap: no override either
    assert none.interventions == 0 and none.cap_share == 0.0
    assert math.isnan(none.override_mean_mps) and none.summary()["override_mean_mps"] is None


def test_a_batched_callable_is_probed_like_the_built_in_law():
    g, v, vl = OBS_INDEX["gap"], OBS_INDEX["v"], OBS_INDEX["v_leader"]

    def acc_policy(obs):
        return ACC_03.k1 * (obs[:, g] - obs[:, v] * ACC_03.tau_d) + ACC_03.k2 * (
            obs[:, vl] - obs[:, v])

    built_in = string_stability("acc", ACC_03, **SMALL)
    probed = string_stability(acc_policy, time_gap=ACC_03.tau_d, **SMALL)
    assert np.array_equal(built_in.amplitudes, probed.amplitudes)
    assert np.array_equal(built_in.pulse_l2, probed.pulse_l2)
    assert probed.member_gains == built_in.member_gains
    assert probed.controller == "acc_policy"


@pytest.mark.parametrize(("native", "params", "policy"), [
    ("acc", ACC_03, ACCPolicy), ("tpacc", TP_03, TPACCPolicy)])
def test_caps_of_native_followers_equal_those_of_the_same_law_driven_externally(native, params,
                                                                                 policy):
    """The core's ACC/TPACC followers are counted exactly like external ones."""
    built_in = string_stability(native, params, **SMALL)
    external = string_stability(policy(params), time_gap=built_in.settings["time_gap_s"],
                                **SMALL)
    assert built_in.interventions > 0
    for field in ("interventions", "follower_steps", "cap_share", "override_mean_mps", "gain"):
        assert getattr(built_in, field) == getattr(external, field), field


def test_a_follower_that_always_closes_in_is_capped():
    """+3 m/s² whatever the gap: once up to its leader the safe speed caps nearly every step,
    each by about the 3 m/s asked for beyond it."""
    r = string_stability(lambda obs: np.full(obs.shape[0], 3.0), **SMALL)
    assert 0.5 < r.cap_share <= 1.0
    assert r.follower_steps == 3 * (sum(np.ceil(16 * np.pi / w) + 60 for w in (0.1, 0.3))
                                    + (60 + 10 + 10 + 20 + 120))
    assert 2.5 < r.override_mean_mps < 3.1


def test_without_the_ensemble_the_nominal_probe_is_unchanged():
    full = string_stability("acc", ACC_03, **SMALL)
    alone = string_stability("acc", ACC_03, ensemble=False, **SMALL)
    assert alone.gain == full.gain and list(alone.member_gains) == ["nominal, grid"]
    assert alone.gain_low <= alone.gain == alone.gain_high
    assert alone.interventions == full.interventions
    wider = string_stability("acc", ACC_03, ensemble=False, fit_sigmas=5.0, **SMALL)
    assert wider.gain_low < alone.gain_low
    assert full.gain_low >= alone.gain_low        # the ensemble's best-fitted amplification


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"controller": "cacc"}, ["controller", "'cacc'"]),
    ({"controller": "acc", "params": TPACCParams()}, ["params", "ACCParams"]),
    ({"controller": 3}, ["controller", "callable"]),
    ({"n_vehicles": 0}, ["n_vehicles", "0"]),
    ({"omegas": (0.0, 0.1)}, ["omegas", "(0, 3.2]"]),
    ({"amplitude": -1.0}, ["amplitude", "-1.0"]),
    ({"amplitude": 17.0}, ["amplitude", "(0, 16]"]),
    ({"v_star": 45.0}, ["v_star + 1.25 * amplitude", "46.25", "30"]),
    ({"v_star": 29.5, "ensemble": False}, ["v_star + amplitude", "30.5", "30"]),
    ({"pulse_decel": 0.0}, ["pulse_decel", "(0, 3]"]),
    ({"omegas": (0.005,)}, ["100 km"]),
    ({"ensemble": "yes"}, ["ensemble", "'yes'", "True or False"]),
    ({"fit_sigmas": -1.0}, ["fit_sigmas", "-1.0", "[0, 5]"]),
    ({"fit_sigmas": 6}, ["fit_sigmas", "6", "[0, 5]"]),
    ({"fit_sigmas": "2"}, ["fit_sigmas", "'2'", "a number"]),
    ({"tolerance": 0.02}, ["tolerance"]),                      # gone: stable is the interval's
])
def test_bad_arguments(kwargs, words):
    with pytest.raises((ValueError, TypeError)) as info:
        string_stability(**kwargs)
    for w in words:
        assert w in str(info.value)
