"""Public simulation API: `simulate` one realisation, `breakdown_probability` over a batch.

Both validate their arguments before anything runs, run the numba core through warm-up and
observation, and turn the recorded sums into observables with `tpacc_gym.metrics`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from tpacc_gym.control.policy import Policy, as_controller
from tpacc_gym.control.simulator import ControlledSimulator, Controller
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.params import check_group, check_number
from tpacc_gym.core.runner import snapshot
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.step import T_AV_FLOORED
from tpacc_gym.metrics.breakdown import DEFAULT_CRITERION, BreakdownCriterion, detect_breakdowns
from tpacc_gym.metrics.detectors import (
    DetectorLayout,
    default_detectors,
    detector_layout,
    detector_series,
    speed_map,
)
from tpacc_gym.metrics.probability import wilson_interval
from tpacc_gym.metrics.served import (
    DEFAULT_THROTTLE,
    ThrottleRule,
    demand_downstream,
    served_traffic,
    summarise_point,
    vehicles_due_in_observation,
)
from tpacc_gym.progress import progress_bar

MAX_DURATION_S = 7 * 24 * 3600
MAX_RUNS = 100_000
# Default time bin of the speed map, s.
MAP_DT_S = 10


@dataclasses.dataclass(frozen=True)
class VehicleCounts:
    """Vehicle bookkeeping at the end of a run (both inflows): due = entered + queued,
    entered = exited + on road."""

    due_main: int
    due_ramp: int
    entered_main: int
    entered_ramp: int
    queued_main: int
    queued_ramp: int
    on_road_main: int
    on_road_ramp: int
    exited: int
    merges: int

    @property
    def entered(self) -> int:
        return self.entered_main + self.entered_ramp

    @property
    def queued(self) -> int:
        return self.queued_main + self.queued_ramp

    @property
    def on_road(self) -> int:
        return self.on_road_main + self.on_road_ramp

    @property
    def due(self) -> int:
        return self.due_main + self.due_ramp


@dataclasses.dataclass(frozen=True, eq=False)
class SimResult:
    """One realisation: breakdown, detector series, speed map, counts, optional trajectories.

    detector_flow (veh/h) and detector_speed (m/s, NaN in minutes without vehicles) have shape
    (minutes, detectors), minute starts in `detector_times` (s of observation) and positions in
    `detector_positions` (m). speed_map (m/s, NaN in empty cells) has shape (time bins, space bins)
    with bin starts `map_times` (s of observation) and `map_positions` (m). trajectories, if
    recorded, is a dict of equal-length arrays: t (s of observation), vid, lane (0 main, 1 ramp),
    x (m), v (m/s), vtype. served: what the run saw and served over the observation
    (`metrics.served.SERVED_FIELDS`: realised flows, entrance queues and delay, safe-speed caps
    of the automated vehicles; and "av_floored": the AV-steps the follower floor of S1 =
    "a_floor" lifted, docs/model.md#human-rules-integer).
    """

    scenario: Scenario
    seed: int
    duration: int
    breakdown: bool
    breakdown_time: float | None
    detector_positions: np.ndarray
    detector_times: np.ndarray
    detector_flow: np.ndarray
    detector_speed: np.ndarray
    speed_map: np.ndarray
    map_times: np.ndarray
    map_positions: np.ndarray
    counts: VehicleCounts
    final_state: dict
    trajectories: dict | None = None
    served: dict = dataclasses.field(default_factory=dict)   # metrics.served.SERVED_FIELDS

    def __eq__(self, other) -> bool:
        if not isinstance(other, SimResult):
            return NotImplemented
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if not _same(a, b):
                return False
        return True

    def summary(self) -> dict:
        """JSON-ready summary: scenario flows, breakdown, counts, mean detector speeds (m/s)."""
        with np.errstate(all="ignore"):
            mean_speed = np.nanmean(self.detector_speed, axis=0)
        return {
            "q_in": self.scenario.q_in, "q_on": self.scenario.q_on, "seed": self.seed,
            "duration_s": self.duration, "breakdown": self.breakdown,
            "breakdown_time_s": self.breakdown_time,
            "counts": dataclasses.asdict(self.counts),
            "detectors_m": self.detector_positions.tolist(),
            "mean_speed_mps": [None if math.isnan(s) else round(float(s), 3) for s in mean_speed],
        }


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b


@dataclasses.dataclass(frozen=True)
class BreakdownEstimate:
    """P(B) over `runs` realisations with its Wilson interval [low, high]
    (docs/model.md#observables), and what traffic the point saw and served
    (`tpacc_gym.metrics.served`).

    breakdown_times: s of observation per run, NaN where no breakdown occurred.
    served: per-run arrays (runs,) of `metrics.served.SERVED_FIELDS` (realised flows veh/h,
        entrance queues, delays, safe-speed caps of the automated vehicles).
    realised_q_sum: veh/h downstream of the merge, mean over runs; queue_max: the largest
        entrance queue of any run (vehicles); cap_share: share of AV-steps whose speed the safe
        speed capped (NaN without AVs); throttled: a starved bottleneck (`ThrottleRule`).
    """

    scenario: Scenario
    p: float
    low: float
    high: float
    runs: int
    breakdowns: int
    breakdown_times: np.ndarray
    seed: int
    duration: int
    served: dict = dataclasses.field(default_factory=dict)
    realised_q_sum: float = math.nan
    queue_max: int = 0
    cap_share: float = math.nan
    throttled: bool = False
    point: dict = dataclasses.field(default_factory=dict)   # all of metrics.served.POINT_FIELDS


def _check_run_args(scenario, duration, seed, criterion, controller) -> None:
    check_group("simulate", "scenario", scenario, Scenario)
    check_number("simulate", "duration", duration, 1, MAX_DURATION_S, integer=True)
    check_number("simulate", "seed", seed, 0, 2**63 - 1, integer=True)
    check_group("simulate", "criterion", criterion, BreakdownCriterion)
    external = scenario.av_model == "external" and max(scenario.share_in, scenario.share_on) > 0
    if external and controller is None:
        raise ValueError("simulate: scenario.av_model = 'external' needs a controller "
                         "(obs rows (K, N_OBS) -> accelerations (K,) in m/s²)")
    if controller is not None and not (callable(controller) or isinstance(controller, Policy)):
        raise TypeError(f"simulate: controller = {controller!r} must be callable or a policy "
                        f"with predict()")


def _controller(controller, scenario: Scenario):
    """A policy as a controller within the scenario's external limits (control.policy)."""
    return as_controller(controller, scenario.external.a_max, scenario.external.b_max)


def _run(sim: ControlledSimulator, progress, desc: str, controller=None) -> None:
    bar = progress_bar(sim.total_steps, progress, desc, "s", unit_scale=True, leave=False)
    try:
        sim.run(bar.update if bar is not None else None, controller=controller)
    finally:
        if bar is not None:
            bar.close()


def _breakdowns(sim: ControlledSimulator, layout: DetectorLayout, criterion):
    """Breakdown flags and times (s) of every realisation from its detector speeds."""
    rec = sim.recorders
    _, speed = detector_series(rec.det_count, rec.det_vsum)
    return detect_breakdowns(speed[:, :, layout.breakdown], criterion)


def simulate(scenario: Scenario, duration: int = 1800, seed: int = 0, *,
             detectors: Sequence[float] | None = None, map_dt: int = MAP_DT_S,
             map_dx: float = 50.0, trajectories: bool = False,
             criterion: BreakdownCriterion = DEFAULT_CRITERION,
             controller: Controller | None = None,
             progress: bool | None = None, run: int = 0) -> SimResult:
    """Simulate one realisation: warm-up, then `duration` s of observation.

    scenario: the experiment; duration: observation time after the warm-up, s; seed: the noise
    seed and run: the realisation of that seed (the same as run `run` of
    `breakdown_probability`, and of a sweep's point whose seed key is `seed`);
    detectors: main-road detector positions, m (default docs/model.md#observables; the breakdown
    detector is always added); map_dt (s) and map_dx (m): speed-map bin sizes; trajectories: record
    every vehicle every step; criterion: the breakdown rule; controller: drives the externally
    controlled vehicles (batched: observation rows -> accelerations in m/s², see
    `tpacc_gym.control.external`, or a policy with SB3's `predict`, `tpacc_gym.control.policy`),
    needed when av_model = "external"; progress: show a progress bar (None: only on a terminal).
    """
    _check_run_args(scenario, duration, seed, criterion, controller)
    check_number("simulate", "map_dt", map_dt, 1, MAX_DURATION_S, integer=True)
    check_number("simulate", "map_dx", map_dx, 0.01, scenario.road.length)
    layout = detector_layout(scenario, criterion, detectors, owner="simulate")
    check_number("simulate", "run", run, 0, MAX_RUNS - 1, integer=True)
    sim = ControlledSimulator(scenario, [realisation_rng(int(seed), int(run))],
                              duration=int(duration),
                              detectors_m=layout.positions_m, map_dt=int(map_dt),
                              map_dx_m=float(map_dx), trajectories=bool(trajectories))
    _run(sim, progress, "simulate", _controller(controller, scenario))
    flags, times = _breakdowns(sim, layout, criterion)
    rec = sim.recorders
    flow, speed = detector_series(rec.det_count[0], rec.det_vsum[0])
    final = snapshot(sim, 0)
    served = _served(sim, layout, scenario, duration)
    return SimResult(
        scenario=scenario, seed=int(seed), duration=int(duration), breakdown=bool(flags[0]),
        breakdown_time=None if math.isnan(times[0]) else float(times[0]),
        detector_positions=np.array(layout.positions_m),
        detector_times=60.0 * np.arange(flow.shape[0]),
        detector_flow=flow, detector_speed=speed,
        speed_map=speed_map(rec.map_vsum[0], rec.map_count[0]),
        map_times=float(map_dt) * np.arange(rec.map_count.shape[1]),
        map_positions=float(map_dx) * np.arange(rec.map_count.shape[2]),
        counts=_counts(final), final_state=final,
        trajectories=_trajectory_dict(sim.trajectories()) if trajectories else None,
        served={**{k: v[0].item() for k, v in served.items()},
                "av_floored": int(rec.traffic[0, T_AV_FLOORED])},
    )


def _served(sim: ControlledSimulator, layout: DetectorLayout, scenario: Scenario,
            duration: int) -> dict:
    """`metrics.served.served_traffic` of every realisation of a finished simulator; the
    downstream figures need the detector at x_on + L_m + 500 m (NaN without it)."""
    rec, down = sim.recorders, default_detectors(scenario)[-1]
    return served_traffic(
        rec.det_count, rec.det_vsum, rec.traffic, layout.breakdown, layout.downstream,
        vehicles_due_in_observation(scenario.q_in, scenario.q_on, sim.kp.n_warm, int(duration)),
        demand_downstream(scenario, int(duration), down))


def _counts(snap: dict) -> VehicleCounts:
    entered, queued = snap["entered"], snap["queued"]
    return VehicleCounts(
        due_main=int(entered[0] + queued[0]), due_ramp=int(entered[1] + queued[1]),
        entered_main=int(entered[0]), entered_ramp=int(entered[1]),
        queued_main=int(queued[0]), queued_ramp=int(queued[1]),
        on_road_main=len(snap["main"]), on_road_ramp=len(snap["ramp"]),
        exited=snap["exited"], merges=snap["merges"],
    )


def _trajectory_dict(rows: np.ndarray) -> dict:
    return {"t": rows[:, 0].astype(float), "vid": rows[:, 1], "lane": rows[:, 2],
            "x": rows[:, 3] / 100.0, "v": rows[:, 4] / 100.0, "vtype": rows[:, 5]}


def breakdown_probability(scenario: Scenario, runs: int = 100, duration: int = 1800,
                          seed: int = 0, *, criterion: BreakdownCriterion = DEFAULT_CRITERION,
                          confidence: float = 0.95, controller: Controller | None = None,
                          throttle: ThrottleRule = DEFAULT_THROTTLE,
                          progress: bool | None = None) -> BreakdownEstimate:
    """P(B): the share of `runs` realisations (one batch) that break down within `duration` s.

    Realisation i uses the noise stream (seed, i). Returns the estimate with its Wilson interval
    and the traffic served (realised flows, entrance queues, safe-speed caps, `throttled` by
    the rule `throttle`). controller: as in `simulate`, called once per step for the external
    vehicles of all runs.
    """
    _check_run_args(scenario, duration, seed, criterion, controller)
    check_group("breakdown_probability", "throttle", throttle, ThrottleRule)
    check_number("breakdown_probability", "runs", runs, 1, MAX_RUNS, integer=True)
    check_number("breakdown_probability", "confidence", confidence, 0.0, 0.999999,
                 low_open=True)
    layout = detector_layout(scenario, criterion, owner="breakdown_probability")
    rngs = [realisation_rng(int(seed), i) for i in range(int(runs))]
    sim = ControlledSimulator(scenario, rngs, duration=int(duration),
                              detectors_m=layout.positions_m)
    _run(sim, progress, f"P(B) q_sum={scenario.q_sum:g}", _controller(controller, scenario))
    flags, times = _breakdowns(sim, layout, criterion)
    n_b = int(flags.sum())
    low, high = wilson_interval(n_b, int(runs), confidence)
    served = _served(sim, layout, scenario, duration)
    point = summarise_point(served, flags, scenario.q_sum, throttle, breakdown_time=times)
    return BreakdownEstimate(scenario=scenario, p=n_b / int(runs), low=float(low),
                             high=float(high), runs=int(runs), breakdowns=n_b,
                             breakdown_times=np.asarray(times, float), seed=int(seed),
                             duration=int(duration), served=served,
                             realised_q_sum=point["realised_q_sum"],
                             queue_max=point["queue_max"], cap_share=point["cap_share"],
                             throttled=point["throttled"], point=point)
