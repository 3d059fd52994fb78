"""String-stability probe (MODEL_SPEC.md 6): the paper's parameter sets and the linear theory."""

import numpy as np
import pytest

from tpacc_gym.core.control import OBS_INDEX
from tpacc_gym.core.params import ACCParams, TPACCParams
from tpacc_gym.metrics import continuous_acc_gain, linear_gain, string_stability

TOL = 0.02
ACC_03 = ACCParams(k2=0.3)
ACC_06 = ACCParams(k2=0.6)
TP_03 = TPACCParams(k_dv=0.3, k2=0.3)
TP_06 = TPACCParams(k_dv=0.6, k2=0.6)


@pytest.fixture(scope="module")
def reports():
    return {name: string_stability(ctrl, p, tolerance=TOL)
            for name, ctrl, p in [("acc03", "acc", ACC_03), ("acc06", "acc", ACC_06),
                                  ("tp03", "tpacc", TP_03), ("tp06", "tpacc", TP_06)]}


def test_acc_k2_03_is_string_unstable(reports):
    r = reports["acc03"]
    assert r.gain > 1.0 + TOL and not r.stable
    assert np.all(np.diff(r.pulse_min_speed[1:]) < 0)        # the pulse deepens along the platoon


def test_acc_k2_06_and_tpacc_are_string_stable(reports):
    for name in ("acc06", "tp03", "tp06"):
        assert reports[name].stable, (name, reports[name].gain)
        assert reports[name].gain <= 1.0 + TOL
    # TPACC K_dv = 0.3's small excess over 1 (grid floor, band edge: docs/string_stability.md)
    # stays well below ACC K2 = 0.3's
    assert reports["tp03"].gain < reports["acc03"].gain - 0.015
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
    assert r.summary()["stable"] is True and r.tolerance == TOL


def test_a_batched_callable_is_probed_like_the_built_in_law():
    g, v, vl = OBS_INDEX["gap"], OBS_INDEX["v"], OBS_INDEX["v_leader"]

    def acc_policy(obs):
        return ACC_03.k1 * (obs[:, g] - obs[:, v] * ACC_03.tau_d) + ACC_03.k2 * (
            obs[:, vl] - obs[:, v])

    kw = dict(n_vehicles=3, omegas=(0.1, 0.3))
    built_in = string_stability("acc", ACC_03, **kw)
    probed = string_stability(acc_policy, time_gap=ACC_03.tau_d, **kw)
    assert np.array_equal(built_in.amplitudes, probed.amplitudes)
    assert np.array_equal(built_in.pulse_l2, probed.pulse_l2)
    assert probed.controller == "acc_policy"


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"controller": "cacc"}, ["controller", "'cacc'"]),
    ({"controller": "acc", "params": TPACCParams()}, ["params", "ACCParams"]),
    ({"controller": 3}, ["controller", "callable"]),
    ({"n_vehicles": 0}, ["n_vehicles", "0"]),
    ({"omegas": (0.0, 0.1)}, ["omegas", "(0, 3.2]"]),
    ({"amplitude": -1.0}, ["amplitude", "-1.0"]),
    ({"v_star": 45.0}, ["v_star + amplitude", "46", "30"]),
    ({"pulse_decel": 0.0}, ["pulse_decel", "(0, 3]"]),
    ({"omegas": (0.005,)}, ["100 km"]),
])
def test_bad_arguments(kwargs, words):
    with pytest.raises((ValueError, TypeError)) as info:
        string_stability(**kwargs)
    for w in words:
        assert w in str(info.value)
