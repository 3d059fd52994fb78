"""String stability of a controller (docs/model.md#string-stability): a platoon behind a scripted
leader.

The platoon runs in the core itself (same safe speed, same grid, same (C2)–(C3) as in traffic) on
a long empty road: the leader is an externally controlled vehicle that follows the script, the
followers are ACC or TPACC vehicles of the core, or external vehicles driven by any batched
controller `obs (K, N_OBS) -> accel (K,)` in m/s² (`tpacc_gym.control.external.OBS_FIELDS`) or by
any policy with SB3's `predict` (`tpacc_gym.control.policy`, one predict per step for all).

- Sine sweep: leader v_0(t) = v* + A sin(ωt) for each ω (one realisation per ω, one batch);
  per vehicle the steady-state amplitude from a least-squares fit over whole periods, the ratio
  |V_i| / |V_{i−1}|, its maximum over the platoon per ω, and `gain`, the maximum over ω (an H∞
  estimate).
- Uncertainty: the same sweep for an ensemble of probe set-ups (nominal, amplitude A/1.25 and
  1.25 A, the leader slowing down first, time gap ∓ 0.05 s), each on the nominal ω grid and on
  the grid of the geometric midpoints between its frequencies: 12 members, run together with
  the nominal probe (batches grouped by length, GROUP_RATIO). gain_high = the largest member
  gain; gain_low = the largest member lower bound (each member's largest ratio less
  `fit_sigmas` standard errors of their fits), at most `gain`: an amplification that some
  set-up shows beyond its fit error. `stable` is `gain_low <= 1`: no set-up amplifies beyond
  its fits' error (docs/string_stability.md).
- Braking pulse: leader from v_p down at b_p, hold, back up at a_p; min speed per vehicle (L∞)
  and L2 norms of the speed errors v_i − v_p, consecutive ratios and head-to-tail.
- Safety reliance: the safe-speed caps (C3) of the followers of every type (core ACC/TPACC and
  external alike, `Recorders.traffic`) in the nominal probe (nominal sine platoons and pulse).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from tpacc_gym.control.external import OBS_INDEX
from tpacc_gym.control.policy import Policy, PolicyController
from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.params import ACCParams, ExternalParams, RoadParams, TPACCParams, check_number
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import MAIN, VTYPE_ACC, VTYPE_EXTERNAL, VTYPE_TPACC
from tpacc_gym.core.step import TRAFFIC_FIELDS
from tpacc_gym.metrics.safety import platoon_steps, step_safety

DEFAULT_OMEGAS = (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0)   # rad/s
ROAD_MARGIN_M = 2000.0        # road beyond the farthest point the leader can reach, m
MAX_ROAD_M = 100_000.0        # longest probe road, m
SETTLE_S = 60                 # constant-speed run before any probe starts, s
# Amplitudes below 0.05 m/s (5 grid steps) are attenuated into the grid: a request K·Δv is then
# below a few 0.01 m/s² steps and the floor of (C2) dominates, so no ratio is formed there.
AMPLITUDE_FLOOR = 0.05
# TPACC's band of operating points τ_safe ≤ g/v ≤ τ_G (seed paper, eq. TPACC_main_range) with
# τ_safe = τ = 1 s: the platoon starts in its middle unless time_gap is given.
TAU_SAFE_S = 1.0
# Ensemble of probe set-ups (docs/string_stability.md): amplitudes A / 1.25 and 1.25 A, the
# leader slowing down first, initial time gaps ∓ 0.05 s; each on the nominal and midpoint grids.
AMPLITUDE_FACTOR = 1.25
GAP_SPREAD_S = 0.05
# Probes run in groups of similar length, each on a road just long enough for its longest: the
# core allocates every realisation's lanes for the whole road, so one road for all would cost
# memory (and first-touch time) for the fast probes; a new group starts below 1/3 of the longest.
GROUP_RATIO = 3.0
_CAPPED, _OVERRIDE = TRAFFIC_FIELDS.index("av_capped"), TRAFFIC_FIELDS.index("av_override_cms")


@dataclasses.dataclass(frozen=True, eq=False)
class StringStabilityReport:
    """Figures of one controller. Speeds in m/s, ω in rad/s; vehicle 0 is the scripted leader.

    amplitudes (n_ω, N+1); ratios (n_ω, N) = |V_i|/|V_{i−1}| (NaN where |V_{i−1}| is below
    AMPLITUDE_FLOOR = 0.05 m/s: attenuated into the grid); gain_per_omega (n_ω,) = the largest
    ratio along the platoon (NaN if none was formed); gain = the largest over ω, nominal set-up.
    member_gains: label -> gain of every member of the ensemble ("nominal, grid" is `gain`);
    gain_high = the largest of them; gain_low = min(gain, the largest over the members of
    max(ratio − fit_sigmas · its standard error)); stable = gain_low <= 1; verdict "stable"
    (gain_high <= 1), "marginal" (gain_low <= 1 < gain_high: stable) or "unstable".
    pulse_min_speed (N+1,) L∞; pulse_l2 (N+1,) = ||v_i − v_p||_2 (m/s·√s);
    pulse_l2_ratios (N,) consecutive; pulse_head_to_tail = ||e_N|| / ||e_0||.
    interventions: safe-speed caps (C3) of the followers of every type in the nominal probe (the
    n_ω nominal sine platoons and the pulse; the leader has no leader, so is never capped);
    follower_steps: their follower-steps; cap_share = interventions / follower_steps (0..1);
    override_mean_mps: mean of min(v_free, v + a) − v_new over the capped steps (m/s; NaN if
    none).
    safety: `metrics.safety.step_safety` of the followers' steps in the nominal sine probes and
    the pulse (headways, TTC, DRAC, accelerations, jerk, the envelope share).
    """

    controller: str
    omegas: np.ndarray
    amplitudes: np.ndarray
    ratios: np.ndarray
    gain_per_omega: np.ndarray
    gain: float
    gain_low: float
    gain_high: float
    member_gains: dict
    stable: bool
    verdict: str
    pulse_min_speed: np.ndarray
    pulse_l2: np.ndarray
    pulse_l2_ratios: np.ndarray
    pulse_head_to_tail: float
    interventions: int
    follower_steps: int
    cap_share: float
    override_mean_mps: float
    settings: dict
    safety: dict = dataclasses.field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-ready figures (None for NaN: no override when nothing was capped)."""
        return {
            "controller": self.controller, "gain": round(self.gain, 4),
            "gain_low": round(self.gain_low, 4), "gain_high": round(self.gain_high, 4),
            "stable": self.stable, "verdict": self.verdict,
            "member_gains": {k: _rounded(g, 4) for k, g in self.member_gains.items()},
            "gain_per_omega": dict(zip((f"{w:g}" for w in self.omegas),
                                       np.round(self.gain_per_omega, 4).tolist(), strict=True)),
            "pulse_min_speed_mps": np.round(self.pulse_min_speed, 3).tolist(),
            "pulse_head_to_tail": round(self.pulse_head_to_tail, 4),
            "interventions": self.interventions, "follower_steps": self.follower_steps,
            "cap_share": round(self.cap_share, 6),
            "override_mean_mps": _rounded(self.override_mean_mps, 4),
            **self.settings,
        }


def _rounded(x: float, digits: int) -> float | None:
    """x rounded for JSON, None for NaN."""
    return None if math.isnan(x) else round(x, digits)


def linear_gain(controller: str, params, omegas) -> np.ndarray:
    """|H(e^{iω})| of the linearised discrete-time law (τ = 1 s), no grid, no safe speed.

    ACC (C1)-(C3): v_{n+1} = v_n + K1 (g_n − τ_d v_n) + K2 (u_n − v_n), g_{n+1} = g_n + u_{n+1} −
    v_{n+1} give H(z) = (K1 z + K2 (z − 1)) / ((z − c)(z − 1) + K1 z), c = 1 − K1 τ_d − K2.
    TPACC inside its band: H(z) = K_Δv / (z − 1 + K_Δv) (docs/model.md#useful-facts), never above 1
    for 0 < K_Δv τ ≤ 1 (a larger gain overshoots in one step).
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
    string-stable iff K2 ≥ (2 − K1 τ_d²) / (2 τ_d) (docs/model.md#useful-facts)."""
    s = 1j * np.asarray(omegas, float)
    k1, k2, td = params.k1, params.k2, params.tau_d
    return np.abs((k2 * s + k1) / (s ** 2 + (k2 + k1 * td) * s + k1))


def _sine_fit(v: np.ndarray, omega: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Amplitudes (m/s) of the ω component of the columns of v (n_t, M) by least squares
    (constant, cos, sin) and their standard errors sqrt(2/n_t) · residual rms (m/s)."""
    basis = np.stack([np.ones_like(t), np.cos(omega * t), np.sin(omega * t)], axis=1)
    coef = np.linalg.solve(basis.T @ basis, basis.T @ v)      # normal equations: 3 x 3
    resid = v - basis @ coef
    rms = np.sqrt((resid ** 2).sum(axis=0) / (t.size - 3))
    return np.hypot(coef[1], coef[2]), rms * math.sqrt(2.0 / t.size)


def _ratios(amplitudes: np.ndarray, se: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|V_i|/|V_{i−1}| (..., N) where |V_{i−1}| ≥ AMPLITUDE_FLOOR (NaN elsewhere), and their
    standard errors from those of the amplitudes (first-order propagation)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        up, low = amplitudes[..., 1:], amplitudes[..., :-1]
        ratios = np.where(low >= AMPLITUDE_FLOOR, up / low, np.nan)
        rel = np.hypot(se[..., 1:] / up, se[..., :-1] / low)
    return ratios, np.where(np.isfinite(ratios), ratios * np.nan_to_num(rel), np.nan)


def _peak(ratios: np.ndarray, ratio_se: np.ndarray, sigmas: float) -> tuple[float, float]:
    """(gain, lower bound) of a grid's ratios (n_ω, N): the largest ratio, and the largest of
    the ratios' lower bounds r − sigmas · se (the lower bound of the maximum when each ratio
    lies within its bounds); NaNs if no ratio was formed."""
    if not np.isfinite(ratios).any():
        return math.nan, math.nan
    return float(np.nanmax(ratios)), float(np.nanmax(ratios - sigmas * ratio_se))


def _midpoints(omegas: np.ndarray) -> np.ndarray:
    """Geometric midpoints (rad/s) between consecutive distinct frequencies of the grid."""
    w = np.unique(omegas)
    return np.sqrt(w[1:] * w[:-1])


def _set_ups(amplitude: float, time_gap: float, ensemble: bool) -> list[tuple[str, float, float]]:
    """(label, signed amplitude m/s, initial time gap s) of the probe set-ups, nominal first.
    A negative amplitude makes the leader slow down first."""
    nominal = [("nominal", amplitude, time_gap)]
    if not ensemble:
        return nominal
    f, dg = AMPLITUDE_FACTOR, GAP_SPREAD_S
    return nominal + [(f"A/{f:g}", amplitude / f, time_gap), (f"A*{f:g}", amplitude * f, time_gap),
                      ("slowing first", -amplitude, time_gap),
                      (f"gap-{dg:g}s", amplitude, time_gap - dg),
                      (f"gap+{dg:g}s", amplitude, time_gap + dg)]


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
    """B platoons (one per probe) of N + 1 vehicles on an empty road, leader first; probe b
    starts at speed v0[b] (m/s) with net time gaps time_gap[b] (s)."""

    def __init__(self, v0: np.ndarray, time_gap: np.ndarray, n_vehicles: int,
                 follower_type: int, scenario_kwargs: dict, duration: int, v_max: float):
        spacing = 7.5 + v0 * time_gap                                   # m, per probe
        x0 = (n_vehicles + 1) * float(spacing.max()) + 10.0
        length = x0 + duration * v_max + ROAD_MARGIN_M
        if length >= MAX_ROAD_M:
            raise ValueError(f"string_stability: a probe of {duration} s at up to {v_max} m/s "
                             f"needs more than 100 km of road; use higher omegas or fewer "
                             f"periods")
        road = RoadParams(length=length, x_on=length - 400.0, merge_length=300.0,
                          ramp_length=0.0)
        scenario = Scenario(q_in=0.0, q_on=0.0, road=road, warmup=0.0, **scenario_kwargs)
        self.sim = ControlledSimulator(scenario, [realisation_rng(0, i) for i in range(v0.size)],
                                  duration=duration, detectors_m=[length - 1.0])
        d = scenario.kk.d
        self.vids = np.empty((v0.size, n_vehicles + 1), np.int64)
        for b in range(v0.size):
            for i in range(n_vehicles + 1):
                vtype = VTYPE_EXTERNAL if i == 0 else follower_type
                self.vids[b, i] = self.sim.place_vehicle(
                    b, MAIN, x0 - i * (d + v0[b] * time_gap[b]), v0[b], vtype)
        self.n = n_vehicles + 1

    def _retire(self, rows: np.ndarray) -> None:
        """Make the vehicles of finished probes non-external: they no longer advance, and the
        core then gathers no observations for them."""
        for b in rows:
            for vid in self.vids[b]:
                self.sim.set_vehicle_type(int(b), int(vid), VTYPE_ACC)

    def _columns(self) -> tuple[np.ndarray, np.ndarray]:
        """(B, N+1) positions (cm) and speeds (cm/s) of the platoons, leader first."""
        st = self.sim.state
        idx = st.head[:, MAIN][:, None] + np.arange(self.n)[None, :]
        return (np.take_along_axis(st.x[:, MAIN, :], idx, axis=1),
                np.take_along_axis(st.v[:, MAIN, :], idx, axis=1))

    def _record(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, N+1) speeds (cm/s) and (len(rows), N) net time headways g / v (s) of the
        followers of the probes rows."""
        x, v = self._columns()
        x, vr = x[rows].astype(float), v[rows, 1:]
        with np.errstate(divide="ignore", invalid="ignore"):
            return v, (x[:, :-1] - x[:, 1:] - self.sim.kp.d) / vr

    def run(self, script: np.ndarray, ends: np.ndarray, follower: Callable | None,
            gap_rows: np.ndarray) -> np.ndarray:
        """Drive leader b through script[:, b] (T+1, B) m/s up to step ends[b] (then it stops);
        returns speeds (T+1, B, N+1) in m/s and keeps the time headways of the probes gap_rows
        in `self.headways` (T+1, len(gap_rows), N)."""
        speeds = np.empty(script.shape + (self.n,), np.int32)
        self.headways = np.empty((script.shape[0], gap_rows.size, self.n - 1))
        speeds[0], self.headways[0] = self._record(gap_rows)
        st = self.sim.state
        for k in range(script.shape[0] - 1):
            active = ends > k
            self._retire(np.flatnonzero(ends == k))
            obs, where = self.sim.external_observations()
            leader = where[:, 2] == st.head[where[:, 0], MAIN]
            accel = np.zeros(obs.shape[0])
            accel[leader] = _leader_request(obs[leader, OBS_INDEX["v"]],
                                            script[k + 1, where[leader, 0]])
            driven = ~leader & active[where[:, 0]]
            if follower is not None and driven.any():
                accel[driven] = np.asarray(follower(obs[driven]), float)
            self.sim.set_external_accelerations(accel)
            self.sim.advance(1, active)
            speeds[k + 1], self.headways[k + 1] = self._record(gap_rows)
        if not (st.count[:, MAIN] == self.n).all():
            raise RuntimeError("string_stability: a platoon vehicle left the road")
        return speeds / 100.0

    def caps(self) -> np.ndarray:
        """(B, 3) int64 per probe: caps, follower-steps and summed override (cm/s) of the
        followers (the leader has no leader: never capped)."""
        traffic = self.sim.recorders.traffic
        return np.stack([traffic[:, _CAPPED], self.sim.state.t * (self.n - 1),
                         traffic[:, _OVERRIDE]], axis=1)


def _check_arguments(a: dict, v_free: float) -> None:
    """Validate string_stability's numeric arguments (dict of name -> value)."""
    own = "string_stability"
    check_number(own, "time_gap", a["time_gap"], 0.5, 10.0)
    check_number(own, "n_vehicles", a["n_vehicles"], 1, 100, integer=True)
    check_number(own, "v_star", a["v_star"], 1.0, 60.0)
    if not isinstance(a["ensemble"], (bool, np.bool_)):
        raise TypeError(f"{own}.ensemble = {a['ensemble']!r} must be True or False")
    f = AMPLITUDE_FACTOR if a["ensemble"] else 1.0
    check_number(own, "amplitude", a["amplitude"], 0.0, a["v_star"] / f, low_open=True)
    check_number(own, "periods", a["periods"], 1, 100, integer=True)
    check_number(own, "fit_sigmas", a["fit_sigmas"], 0.0, 5.0)
    top = a["v_star"] + f * a["amplitude"]
    check_number(own, "v_star + amplitude" if f == 1.0 else f"v_star + {f:g} * amplitude",
                 top, 0.0, v_free)
    check_number(own, "pulse_speed", a["pulse_speed"], 1.0, v_free)
    check_number(own, "pulse_low", a["pulse_low"], 0.0, a["pulse_speed"], low_open=True)
    for field in ("pulse_decel", "pulse_accel"):
        check_number(own, field, a[field], 0.0, 3.0, low_open=True)
    check_number(own, "pulse_hold", a["pulse_hold"], 0.0, 3600.0)


def _pulse_profile(n_vehicles, speed, low, decel, hold, accel) -> np.ndarray:
    """Leader speeds (T+1,) m/s of the braking pulse: settle, down, hold, up, let it pass."""
    down, up = (speed - low) / decel, (speed - low) / accel
    steps = int(SETTLE_S + down + hold + up + 40 * n_vehicles)
    tp = np.arange(steps + 1, dtype=float) - SETTLE_S
    prof = np.where(tp < 0, speed, np.maximum(low, speed - decel * tp))
    rise = tp - down - hold
    return np.where(rise > 0, np.minimum(speed, low + accel * rise), prof)


def _checked_omegas(omegas) -> np.ndarray:
    """The probe frequencies as an array (rad/s); ValueError names the field and the range."""
    w = np.asarray(omegas, float)
    if w.ndim != 1 or w.size == 0 or not ((w > 0) & (w <= 3.2)).all():
        raise ValueError(f"string_stability: omegas = {w.tolist()} must be a non-empty "
                         f"list of frequencies in (0, 3.2] rad/s")
    return w


@dataclasses.dataclass(frozen=True)
class _Batch:
    """The probes of one call: sine probe b (b < B − 1) of set-up b // n_g at ω[b], then the pulse.
    Speeds in m/s, times in s (steps)."""

    omega: np.ndarray        # (B − 1,) rad/s
    v0: np.ndarray           # (B,) initial speeds
    time_gap: np.ndarray     # (B,) initial net time gaps
    ends: np.ndarray         # (B,) last step of each probe
    script: np.ndarray       # (T+1, B) leader speeds
    tau: np.ndarray          # (T+1,) time since the sine probes started (0 while settling)


def _batch(set_ups, grid, periods, v_star, prof, pulse_speed, time_gap) -> _Batch:
    """Every set-up on the whole grid (probe s * n_g + k), then the pulse."""
    w = np.tile(grid, len(set_ups))
    amp = np.repeat([s[1] for s in set_ups], grid.size)
    probe_s = np.ceil(2 * periods * 2 * np.pi / w).astype(int)
    ends = np.append(SETTLE_S + probe_s, prof.size - 1)
    steps = int(ends.max())
    tau = np.clip(np.arange(steps + 1, dtype=float) - SETTLE_S, 0.0, None)
    script = np.empty((steps + 1, w.size + 1))
    script[:, :-1] = v_star + amp[None, :] * np.sin(w[None, :] * tau[:, None])
    script[:, -1] = np.append(prof, np.full(steps + 1 - prof.size, pulse_speed))
    return _Batch(omega=w, v0=np.append(np.full(w.size, v_star), pulse_speed),
                  time_gap=np.append(np.repeat([s[2] for s in set_ups], grid.size), time_gap),
                  ends=ends, script=script, tau=tau)


def _groups(ends: np.ndarray) -> list[np.ndarray]:
    """Probe indices in groups of similar length: longest first, a new group wherever a probe
    is shorter than 1/GROUP_RATIO of its group's longest."""
    order = np.argsort(-ends, kind="stable")
    groups, start = [], 0
    for k in range(1, order.size + 1):
        if k == order.size or ends[order[k]] * GROUP_RATIO < ends[order[start]]:
            groups.append(np.sort(order[start:k]))
            start = k
    return groups


def _run_batch(batch: _Batch, n_vehicles: int, follower_type: int, kwargs: dict,
               follower, nominal: np.ndarray):
    """Run every probe of the batch (in groups, `_groups`): speeds (T+1, B, N+1) in m/s (each
    probe valid up to its end), the time headways (T+1, len(nominal), N) of the probes
    `nominal` (s; NaN after their group ended) and (B, 3) caps, follower-steps, override cm/s."""
    steps, n_probes = batch.script.shape[0] - 1, batch.v0.size
    speeds = np.zeros((steps + 1, n_probes, n_vehicles + 1))
    headways = np.full((steps + 1, nominal.size, n_vehicles), np.nan)
    caps = np.zeros((n_probes, 3), np.int64)
    for rows in _groups(batch.ends):
        end = int(batch.ends[rows].max())
        v_max = float(batch.script[:, rows].max())
        platoons = _Platoons(batch.v0[rows], batch.time_gap[rows], n_vehicles, follower_type,
                             kwargs, end, v_max)
        mine = np.flatnonzero(np.isin(nominal, rows))
        speeds[:end + 1, rows] = platoons.run(batch.script[:end + 1, rows], batch.ends[rows],
                                              follower, np.searchsorted(rows, nominal[mine]))
        headways[:end + 1, mine] = platoons.headways
        caps[rows] = platoons.caps()
    return speeds, headways, caps


def _sweep_fits(v: np.ndarray, batch: _Batch, periods: int) -> np.ndarray:
    """(2, B − 1, N+1): amplitudes and their standard errors (m/s) of every sine probe, fitted
    over its last `periods` periods."""
    fit = np.empty((2, batch.omega.size, v.shape[2]))
    for b, w in enumerate(batch.omega):
        end = batch.ends[b]
        sl = slice(end - int(round(periods * 2 * math.pi / w)), end + 1)
        fit[:, b] = _sine_fit(v[sl, b], w, batch.tau[sl])
    return fit


def _members(ratios, ratio_se, set_ups, n_w: int, fit_sigmas: float) -> dict:
    """label -> (gain, lower bound) of every set-up on the nominal grid (ratios[s, :n_w]) and on
    the midpoints (ratios[s, n_w:], if any)."""
    members = {}
    for s, (label, _, _) in enumerate(set_ups):
        members[f"{label}, grid"] = _peak(ratios[s, :n_w], ratio_se[s, :n_w], fit_sigmas)
        if ratios.shape[1] > n_w:
            members[f"{label}, midpoints"] = _peak(ratios[s, n_w:], ratio_se[s, n_w:],
                                                   fit_sigmas)
    return members


def _headway_settings(headways: np.ndarray, ends: np.ndarray, tpacc) -> dict:
    """Range of the time headways (T+1, P, N) of P sine platoons (s) while their probes ran
    (up to ends (P,)), and for TPACC the share of follower-steps outside its band (g > v τ_G)."""
    k = np.arange(headways.shape[0])[:, None]
    headway = headways[(k >= SETTLE_S) & (k <= ends[None, :])]
    out = {"time_gap_range_s": [round(float(np.nanmin(headway)), 3),
                                round(float(np.nanmax(headway)), 3)]}
    if tpacc is not None:
        out["outside_band_share"] = round(float(np.mean(headway > tpacc.tau_g)), 4)
    return out


def _pulse_figures(vp: np.ndarray, pulse_speed: float) -> dict:
    """L∞ (min speed) and L2 figures of the pulse run vp (T+1, N+1) m/s."""
    l2 = np.sqrt(((vp - pulse_speed) ** 2).sum(axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        l2_ratios = l2[1:] / l2[:-1]
    return {"pulse_min_speed": vp.min(axis=0), "pulse_l2": l2, "pulse_l2_ratios": l2_ratios,
            "pulse_head_to_tail": float(l2[-1] / l2[0])}


def _verdict(gain_low: float, gain_high: float) -> str:
    """'stable' (gain_high <= 1), 'marginal' (gain_low <= 1 < gain_high) or 'unstable'."""
    return "stable" if gain_high <= 1.0 else "marginal" if gain_low <= 1.0 else "unstable"


def string_stability(controller="acc", params=None, *, n_vehicles: int = 8,
                     v_star: float = 20.0, amplitude: float = 1.0,
                     omegas=DEFAULT_OMEGAS, periods: int = 4, time_gap: float | None = None,
                     pulse_speed: float = 30.0, pulse_low: float = 20.0,
                     pulse_decel: float = 1.0, pulse_hold: float = 10.0,
                     pulse_accel: float = 0.5, ensemble: bool = True,
                     fit_sigmas: float = 3.0) -> StringStabilityReport:
    """Probe a controller's string stability (docs/model.md#string-stability). See the module
    docstring.

    controller: "acc" or "tpacc" (then params = ACCParams / TPACCParams, default the paper's), or
    a batched callable obs -> accel (m/s²). n_vehicles followers; v_star (m/s) and amplitude
    (m/s) of the sine probes at `omegas` (rad/s), each fitted over the last `periods` periods of
    2 * periods; time_gap (s): initial gap / speed of the platoon (default: τ_d for ACC, the
    middle of TPACC's band (τ_safe + τ_G)/2, 1.3 s for a callable); the pulse: pulse_speed ->
    pulse_low (m/s) at pulse_decel (m/s²), hold pulse_hold s, back at pulse_accel (m/s²).
    ensemble: also probe the set-up variants (amplitude / 1.25 and * 1.25, so v_star + 1.25 A
    must not exceed v_free; the leader slowing first; time_gap ∓ 0.05 s) and the midpoint grid
    (False: the nominal probe only, so the interval is the fit's alone); fit_sigmas (0..5):
    standard errors of the fits below each ratio for the lower bound gain_low (3: the bound
    must hold for the ~80 ratios of a grid at once, ≈ 90 % by Bonferroni).
    """
    name, follower_type, kwargs, follower = _resolve(controller, params)
    if time_gap is None:
        time_gap = (kwargs["acc"].tau_d if "acc" in kwargs else
                    (TAU_SAFE_S + kwargs["tpacc"].tau_g) / 2 if "tpacc" in kwargs else 1.3)
    _check_arguments(dict(locals()), Scenario().kk.v_free)
    omegas = _checked_omegas(omegas)
    set_ups = _set_ups(amplitude, time_gap, ensemble)
    grid = np.concatenate([omegas, _midpoints(omegas) if ensemble else []])
    prof = _pulse_profile(n_vehicles, pulse_speed, pulse_low, pulse_decel, pulse_hold,
                          pulse_accel)
    batch = _batch(set_ups, grid, periods, v_star, prof, pulse_speed, time_gap)
    nominal = np.arange(omegas.size)                 # the nominal set-up on the nominal grid
    tracked = np.append(nominal, batch.v0.size - 1)   # ... and the pulse: headways recorded
    v, headways, caps = _run_batch(batch, n_vehicles, follower_type, kwargs, follower, tracked)
    k = np.arange(headways.shape[0])[:, None, None]
    live = np.where(k <= batch.ends[tracked][None, :, None], headways, np.nan)   # own ends
    safety = step_safety(platoon_steps(v[:, tracked], live))
    headways = headways[:, :nominal.size]

    fit = _sweep_fits(v, batch, periods)
    ratios, ratio_se = (r.reshape(len(set_ups), grid.size, n_vehicles)
                        for r in _ratios(fit[0], fit[1]))
    gain_per_omega = np.array([np.nanmax(r) if np.isfinite(r).any() else np.nan
                               for r in ratios[0, :omegas.size]])
    if not np.isfinite(gain_per_omega).any():
        raise RuntimeError("string_stability: no amplitude ratio could be formed (every "
                           "follower's amplitude is below 0.05 m/s); use a larger amplitude")
    members = _members(ratios, ratio_se, set_ups, omegas.size, fit_sigmas)
    bounds = np.array([m for m in members.values() if math.isfinite(m[0])])
    gain = members["nominal, grid"][0]
    gain_low = min(gain, float(bounds[:, 1].max()))   # the amplification surely present
    gain_high = float(bounds[:, 0].max())
    caps, follower_steps, override = (int(c) for c in caps[np.append(nominal, -1)].sum(axis=0))
    settings = {"n_vehicles": n_vehicles, "v_star_mps": v_star, "amplitude_mps": amplitude,
                "periods": periods, "time_gap_s": time_gap, "ensemble": bool(ensemble),
                "fit_sigmas": float(fit_sigmas),
                **_headway_settings(headways, batch.ends[nominal], kwargs.get("tpacc"))}
    return StringStabilityReport(
        controller=name, omegas=omegas, amplitudes=fit[0, nominal],
        ratios=ratios[0, :omegas.size], gain_per_omega=gain_per_omega,
        gain=gain, gain_low=gain_low, gain_high=gain_high,
        member_gains={k: m[0] for k, m in members.items()}, stable=gain_low <= 1.0,
        verdict=_verdict(gain_low, gain_high), interventions=caps,
        follower_steps=follower_steps, cap_share=caps / follower_steps,
        override_mean_mps=override / caps / 100.0 if caps else math.nan, settings=settings,
        safety=safety,
        **_pulse_figures(v[:prof.size, -1, :], pulse_speed),
    )
