"""String stability of a controller (MODEL_SPEC.md section 6): a platoon behind a scripted leader.

The platoon runs in the core itself (same safe speed, same grid, same (C2)–(C3) as in traffic) on
a long empty road: the leader is an externally controlled vehicle that follows the script, the
followers are ACC or TPACC vehicles of the core, or external vehicles driven by any batched
controller `obs (K, N_OBS) -> accel (K,)` in m/s² (`tpacc_gym.core.control.OBS_FIELDS`) or by
any policy with SB3's `predict` (`tpacc_gym.core.policy`, one predict per step for all).

- Sine sweep: leader v_0(t) = v* + A sin(ωt) for each ω (one realisation per ω, one batch);
  per vehicle the steady-state amplitude from a least-squares fit over whole periods, the ratio
  |V_i| / |V_{i−1}|, its maximum over the platoon per ω, and `gain`, the maximum over ω (an H∞
  estimate). `stable` is `gain <= 1 + tolerance`.
- Braking pulse: leader from v_p down at b_p, hold, back up at a_p; min speed per vehicle (L∞)
  and L2 norms of the speed errors v_i − v_p, consecutive ratios and head-to-tail.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from tpacc_gym.core.control import OBS_INDEX
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.params import ACCParams, ExternalParams, RoadParams, TPACCParams, check_number
from tpacc_gym.core.policy import Policy, PolicyController
from tpacc_gym.core.runner import BatchSimulator
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import MAIN, VTYPE_ACC, VTYPE_EXTERNAL, VTYPE_TPACC

DEFAULT_OMEGAS = (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0)   # rad/s
ROAD_MARGIN_M = 2000.0        # road beyond the farthest point the leader can reach, m
SETTLE_S = 60                 # constant-speed run before any probe starts, s
# Amplitudes below 0.05 m/s (5 grid steps) are attenuated into the grid: a request K·Δv is then
# below a few 0.01 m/s² steps and the floor of (C2) dominates, so no ratio is formed there.
AMPLITUDE_FLOOR = 0.05
# TPACC's band of operating points τ_safe ≤ g/v ≤ τ_G (seed paper, eq. TPACC_main_range) with
# τ_safe = τ = 1 s: the platoon starts in its middle unless time_gap is given.
TAU_SAFE_S = 1.0


@dataclasses.dataclass(frozen=True, eq=False)
class StringStabilityReport:
    """Figures of one controller. Speeds in m/s, ω in rad/s; vehicle 0 is the scripted leader.

    amplitudes (n_ω, N+1); ratios (n_ω, N) = |V_i|/|V_{i−1}| (NaN where |V_{i−1}| is below
    AMPLITUDE_FLOOR = 0.05 m/s: attenuated into the grid); gain_per_omega (n_ω,) = the largest
    ratio along the platoon (NaN if none was formed); gain = the largest over ω;
    stable = gain <= 1 + tolerance.
    pulse_min_speed (N+1,) L∞; pulse_l2 (N+1,) = ||v_i − v_p||_2 (m/s·√s);
    pulse_l2_ratios (N,) consecutive; pulse_head_to_tail = ||e_N|| / ||e_0||.
    interventions: safe-speed caps of externally driven followers (always 0 for "acc"/"tpacc",
    whose cap is part of their law; the leader never has a leader, so is never capped).
    """

    controller: str
    omegas: np.ndarray
    amplitudes: np.ndarray
    ratios: np.ndarray
    gain_per_omega: np.ndarray
    gain: float
    tolerance: float
    stable: bool
    pulse_min_speed: np.ndarray
    pulse_l2: np.ndarray
    pulse_l2_ratios: np.ndarray
    pulse_head_to_tail: float
    interventions: int
    settings: dict

    def summary(self) -> dict:
        """JSON-ready figures."""
        return {
            "controller": self.controller, "gain": round(self.gain, 4),
            "stable": self.stable, "tolerance": self.tolerance,
            "gain_per_omega": dict(zip((f"{w:g}" for w in self.omegas),
                                       np.round(self.gain_per_omega, 4).tolist(), strict=True)),
            "pulse_min_speed_mps": np.round(self.pulse_min_speed, 3).tolist(),
            "pulse_head_to_tail": round(self.pulse_head_to_tail, 4),
            "interventions": self.interventions, **self.settings,
        }


def linear_gain(controller: str, params, omegas) -> np.ndarray:
    """|H(e^{iω})| of the linearised discrete-time law (τ = 1 s), no grid, no safe speed.

    ACC (C1)-(C3): v_{n+1} = v_n + K1 (g_n − τ_d v_n) + K2 (u_n − v_n), g_{n+1} = g_n + u_{n+1} −
    v_{n+1} give H(z) = (K1 z + K2 (z − 1)) / ((z − c)(z − 1) + K1 z), c = 1 − K1 τ_d − K2.
    TPACC inside its band: H(z) = K_Δv / (z − 1 + K_Δv) (MODEL_SPEC.md 4.4), never above 1 for
    0 < K_Δv τ ≤ 1 (a larger gain overshoots in one step).
    """
    z = np.exp(1j * np.asarray(omegas, float))
    if controller == "acc":
        c = 1.0 - params.k1 * params.tau_d - params.k2
        h = (params.k1 * z + params.k2 * (z - 1.0)) / ((z - c) * (z - 1.0) + params.k1 * z)
    elif controller == "tpacc":
        h = params.k_dv / (z - 1.0 + params.k_dv)
    else:
        raise ValueError(f"linear_gain: controller = {controller!r} is not one of "
                         f"['acc', 'tpacc']")
    return np.abs(h)


def continuous_acc_gain(params: ACCParams, omegas) -> np.ndarray:
    """|G(iω)| of continuous-time linear ACC, G(s) = (K2 s + K1) / (s² + (K2 + K1 τ_d) s + K1);
    string-stable iff K2 ≥ (2 − K1 τ_d²) / (2 τ_d) (MODEL_SPEC.md 4.4)."""
    s = 1j * np.asarray(omegas, float)
    k1, k2, td = params.k1, params.k2, params.tau_d
    return np.abs((k2 * s + k1) / (s ** 2 + (k2 + k1 * td) * s + k1))


def _sine_amplitude(v: np.ndarray, omega: float, t: np.ndarray) -> float:
    """Amplitude of the ω component of v(t) by least squares (constant, cos, sin)."""
    basis = np.stack([np.ones_like(t), np.cos(omega * t), np.sin(omega * t)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, v, rcond=None)
    return float(math.hypot(coef[1], coef[2]))


def _leader_request(v_now: np.ndarray, v_next: np.ndarray) -> np.ndarray:
    """Acceleration (m/s²) that takes the leader from v_now to the scripted v_next in one step."""
    return v_next - v_now


def _resolve(controller, params):
    """(name, follower vtype, scenario kwargs, follower controller or None)."""
    if isinstance(controller, str):
        if controller == "acc":
            p = ACCParams() if params is None else params
            if not isinstance(p, ACCParams):
                raise TypeError(f"string_stability: params = {p!r} must be an ACCParams")
            return "acc", VTYPE_ACC, {"acc": p}, None
        if controller == "tpacc":
            p = TPACCParams() if params is None else params
            if not isinstance(p, TPACCParams):
                raise TypeError(f"string_stability: params = {p!r} must be a TPACCParams")
            return "tpacc", VTYPE_TPACC, {"tpacc": p}, None
        raise ValueError(f"string_stability: controller = {controller!r} is not one of "
                         f"['acc', 'tpacc'] or a callable")
    if isinstance(controller, Policy):
        limits = ExternalParams()
        controller = PolicyController(controller, limits.a_max, limits.b_max)
    if not callable(controller):
        raise TypeError(f"string_stability: controller = {controller!r} must be 'acc', "
                        f"'tpacc', a policy with predict() or a callable obs -> acceleration")
    name = getattr(controller, "__name__", type(controller).__name__)
    return name, VTYPE_EXTERNAL, {}, controller


class _Platoons:
    """B platoons (one per probe) of N + 1 vehicles on an empty road, leader first."""

    def __init__(self, n_probes: int, n_vehicles: int, v0: float, time_gap: float,
                 follower_type: int, scenario_kwargs: dict, duration: int, v_max: float):
        length = min(100_000.0, (n_vehicles + 1) * (7.5 + v0 * time_gap) + duration * v_max
                     + ROAD_MARGIN_M)
        if length >= 100_000.0:
            raise ValueError(f"string_stability: a probe of {duration} s at up to {v_max} m/s "
                             f"needs more than 100 km of road; use higher omegas or fewer "
                             f"periods")
        road = RoadParams(length=length, x_on=length - 400.0, merge_length=300.0,
                          ramp_length=0.0)
        scenario = Scenario(q_in=0.0, q_on=0.0, road=road, warmup=0.0, **scenario_kwargs)
        self.sim = BatchSimulator(scenario, [realisation_rng(0, i) for i in range(n_probes)],
                                  duration=duration, detectors_m=[length - 1.0])
        d = scenario.kk.d
        x0 = (n_vehicles + 1) * (d + v0 * time_gap) + 10.0
        for b in range(n_probes):
            for i in range(n_vehicles + 1):
                vtype = VTYPE_EXTERNAL if i == 0 else follower_type
                self.sim.place_vehicle(b, MAIN, x0 - i * (d + v0 * time_gap), v0, vtype)
        self.n = n_vehicles + 1

    def _column(self, values: np.ndarray) -> np.ndarray:
        st = self.sim.state
        idx = st.head[:, MAIN][:, None] + np.arange(self.n)[None, :]
        return np.take_along_axis(values[:, MAIN, :], idx, axis=1) / 100.0

    def speeds(self) -> np.ndarray:
        """(B, N+1) speeds in m/s, leader first."""
        return self._column(self.sim.state.v)

    def time_gaps(self) -> np.ndarray:
        """(B, N) net time headways g / v of the followers, s."""
        x = self._column(self.sim.state.x)
        with np.errstate(divide="ignore", invalid="ignore"):
            return (x[:, :-1] - x[:, 1:] - self.sim.kp.d / 100.0) / self.speeds()[:, 1:]

    def run(self, script: np.ndarray, follower: Callable | None) -> np.ndarray:
        """Drive the leaders through script (T+1, B) m/s; returns speeds (T+1, B, N+1) and
        keeps the followers' time headways in `self.headways` (T+1, B, N)."""
        out = np.empty((script.shape[0],) + (script.shape[1], self.n))
        self.headways = np.empty((script.shape[0], script.shape[1], self.n - 1))
        out[0] = self.speeds()
        self.headways[0] = self.time_gaps()
        for k in range(script.shape[0] - 1):
            obs, where = self.sim.external_observations()
            leader = where[:, 1] == MAIN
            leader &= where[:, 2] == self.sim.state.head[where[:, 0], MAIN]
            accel = np.zeros(obs.shape[0])
            accel[leader] = _leader_request(obs[leader, OBS_INDEX["v"]],
                                            script[k + 1, where[leader, 0]])
            if follower is not None and (~leader).any():
                accel[~leader] = np.asarray(follower(obs[~leader]), float)
            self.sim.set_external_accelerations(accel)
            self.sim.advance(1)
            out[k + 1] = self.speeds()
            self.headways[k + 1] = self.time_gaps()
        if not (self.sim.state.count[:, MAIN] == self.n).all():
            raise RuntimeError("string_stability: a platoon vehicle left the road")
        return out


def string_stability(controller="acc", params=None, *, n_vehicles: int = 8,
                     v_star: float = 20.0, amplitude: float = 1.0,
                     omegas=DEFAULT_OMEGAS, periods: int = 4, time_gap: float | None = None,
                     pulse_speed: float = 30.0, pulse_low: float = 20.0,
                     pulse_decel: float = 1.0, pulse_hold: float = 10.0,
                     pulse_accel: float = 0.5, tolerance: float = 0.02) -> StringStabilityReport:
    """Probe a controller's string stability (MODEL_SPEC.md 6). See the module docstring.

    controller: "acc" or "tpacc" (then params = ACCParams / TPACCParams, default the paper's), or
    a batched callable obs -> accel (m/s²). n_vehicles followers; v_star (m/s) and amplitude
    (m/s) of the sine probes at `omegas` (rad/s), each fitted over the last `periods` periods of
    2 * periods; time_gap (s): initial gap / speed of the platoon (default: τ_d for ACC, the
    middle of TPACC's band (τ_safe + τ_G)/2, 1.3 s for a callable); the pulse: pulse_speed ->
    pulse_low (m/s) at pulse_decel (m/s²), hold pulse_hold s, back at pulse_accel (m/s²).
    """
    name, follower_type, kwargs, follower = _resolve(controller, params)
    if time_gap is None:
        time_gap = (kwargs["acc"].tau_d if "acc" in kwargs else
                    (TAU_SAFE_S + kwargs["tpacc"].tau_g) / 2 if "tpacc" in kwargs else 1.3)
    check_number("string_stability", "time_gap", time_gap, 0.5, 10.0)
    check_number("string_stability", "n_vehicles", n_vehicles, 1, 100, integer=True)
    check_number("string_stability", "v_star", v_star, 1.0, 60.0)
    check_number("string_stability", "amplitude", amplitude, 0.0, v_star, low_open=True)
    check_number("string_stability", "periods", periods, 1, 100, integer=True)
    check_number("string_stability", "tolerance", tolerance, 0.0, 1.0)
    v_free = Scenario().kk.v_free
    check_number("string_stability", "v_star + amplitude", v_star + amplitude, 0.0, v_free)
    check_number("string_stability", "pulse_speed", pulse_speed, 1.0, v_free)
    check_number("string_stability", "pulse_low", pulse_low, 0.0, pulse_speed, low_open=True)
    for field, value in (("pulse_decel", pulse_decel), ("pulse_accel", pulse_accel)):
        check_number("string_stability", field, value, 0.0, 3.0, low_open=True)
    check_number("string_stability", "pulse_hold", pulse_hold, 0.0, 3600.0)
    omegas = np.asarray(omegas, float)
    if omegas.ndim != 1 or omegas.size == 0 or not ((omegas > 0) & (omegas <= 3.2)).all():
        raise ValueError(f"string_stability: omegas = {omegas.tolist()} must be a non-empty "
                         f"list of frequencies in (0, 3.2] rad/s")
    settings = {"n_vehicles": n_vehicles, "v_star_mps": v_star, "amplitude_mps": amplitude,
                "periods": periods, "time_gap_s": time_gap}

    # --- sine sweep: one platoon per ω, run for the slowest probe's length ---------------------
    probe_s = [int(math.ceil(2 * periods * 2 * math.pi / w)) for w in omegas]
    steps = SETTLE_S + max(probe_s)
    t = np.arange(steps + 1, dtype=float)
    tau = np.clip(t - SETTLE_S, 0.0, None)
    script = v_star + amplitude * np.sin(omegas[None, :] * tau[:, None])
    platoons = _Platoons(omegas.size, n_vehicles, v_star, time_gap, follower_type, kwargs, steps,
                         v_star + amplitude)
    v = platoons.run(script, follower)
    amplitudes = np.empty((omegas.size, n_vehicles + 1))
    for k, w in enumerate(omegas):
        end = SETTLE_S + probe_s[k]
        start = end - int(round(periods * 2 * math.pi / w))
        sl = slice(start, end + 1)
        for i in range(n_vehicles + 1):
            amplitudes[k, i] = _sine_amplitude(v[sl, k, i], w, tau[sl])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(amplitudes[:, :-1] >= AMPLITUDE_FLOOR,
                          amplitudes[:, 1:] / amplitudes[:, :-1], np.nan)
    gain_per_omega = np.array([np.nanmax(r) if np.isfinite(r).any() else np.nan
                               for r in ratios])
    if not np.isfinite(gain_per_omega).any():
        raise RuntimeError("string_stability: no amplitude ratio could be formed (every "
                           "follower's amplitude is below 0.05 m/s); use a larger amplitude")
    gain = float(np.nanmax(gain_per_omega))
    capped = int(platoons.sim.state.capped.sum())
    headway = platoons.headways[SETTLE_S:]
    settings["time_gap_range_s"] = [round(float(np.nanmin(headway)), 3),
                                    round(float(np.nanmax(headway)), 3)]
    if "tpacc" in kwargs:                   # share of follower-steps outside TPACC's band
        settings["outside_band_share"] = round(float(np.mean(
            headway > kwargs["tpacc"].tau_g)), 4)

    # --- braking pulse ----------------------------------------------------------------------
    down = (pulse_speed - pulse_low) / pulse_decel
    up = (pulse_speed - pulse_low) / pulse_accel
    steps_p = int(SETTLE_S + down + pulse_hold + up + 40 * n_vehicles)
    tp = np.arange(steps_p + 1, dtype=float) - SETTLE_S
    prof = np.where(tp < 0, pulse_speed, np.maximum(pulse_low, pulse_speed - pulse_decel * tp))
    rise = tp - down - pulse_hold
    prof = np.where(rise > 0, np.minimum(pulse_speed, pulse_low + pulse_accel * rise), prof)
    pulse = _Platoons(1, n_vehicles, pulse_speed, time_gap, follower_type, kwargs, steps_p,
                      pulse_speed)
    vp = pulse.run(prof[:, None], follower)[:, 0, :]
    err = vp - pulse_speed
    l2 = np.sqrt((err ** 2).sum(axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        l2_ratios = l2[1:] / l2[:-1]
    capped += int(pulse.sim.state.capped.sum())

    return StringStabilityReport(
        controller=name, omegas=omegas, amplitudes=amplitudes, ratios=ratios,
        gain_per_omega=gain_per_omega, gain=gain, tolerance=float(tolerance),
        stable=gain <= 1.0 + tolerance, pulse_min_speed=vp.min(axis=0), pulse_l2=l2,
        pulse_l2_ratios=l2_ratios, pulse_head_to_tail=float(l2[-1] / l2[0]),
        interventions=capped, settings=settings,
    )
