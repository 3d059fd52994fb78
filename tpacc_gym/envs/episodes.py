"""N ego episodes of TPACC-OnRamp-v0 over one `BatchSimulator`, one per realisation: what the
single env (N = 1) and the native vector env have in common.

Starting: a realisation is warmed up afresh (a new traffic stream) when asked to, when it has
never run, or when its traffic has run `traffic_horizon` s past the warm-up; otherwise the next
episode continues its traffic with a new ego (unless `fresh_road_probability` draws a fresh
road). With `warm_snapshots` = K > 0 a fresh road skips its warm-up: it is one of K warmed-up
roads (drawn uniformly, each warmed once and kept) continued with the new stream.
The ego is the vehicle nearest to `ego_start` m (a number, or drawn from [lo, hi]) upstream of
the merge on its lane (`ego_lane`; with "both" the on-ramp with probability
`ramp_probability`, measured from the on-ramp's end); the previous ego, if still on the road,
gets its own type back.

Stepping: one kernel call (`control.episode.ego_step`) applies every ego's request, advances all
realisations, finds the egos again, writes their observations and measures their reward terms.
Traffic at the detectors (breakdown flag and time) is recomputed when a minute completes.
"""

from __future__ import annotations

import numpy as np

from tpacc_gym.control import observation as obs_layout
from tpacc_gym.control.episode import (
    INFO_FLOATS,
    INFO_INTS,
    MERGE_ZONE_M,
    EgoParams,
    allocate_egos,
    begin_episodes,
    ego_step,
    info_columns,
)
from tpacc_gym.control.external import OBS_INDEX
from tpacc_gym.control.reward import (
    REWARD_TERMS,
    stretch_cm,
    weight_vector,
)
from tpacc_gym.core._jit import compiled_entry
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.runner import BatchSimulator
from tpacc_gym.core.state import MAIN, RAMP, VTYPE_EXTERNAL
from tpacc_gym.envs.config import ego_start_range, scenario
from tpacc_gym.metrics.breakdown import DEFAULT_CRITERION, detect_breakdowns
from tpacc_gym.metrics.detectors import detector_layout, detector_series

# Spawn index of the warm-up streams of the kept warmed-up roads (config warm_snapshots);
# traffic streams use index 0.
SNAPSHOT_INDEX = 1
# Map of the speeds kept for `plot_episode` (config record_episode): s x m per bin.
MAP_DT_S, MAP_DX_M = 10, 50.0


def make_simulator(config: dict, batch: int) -> BatchSimulator:
    """The shared simulator of `batch` realisations; records last long enough for an episode
    started at the end of the traffic horizon."""
    sc = scenario(config)
    duration = int(np.ceil(config["traffic_horizon"])) + config["max_steps"] + 60
    layout = detector_layout(sc, DEFAULT_CRITERION, on_road=False)
    return BatchSimulator(sc, [realisation_rng(0, i) for i in range(batch)], duration=duration,
                          detectors_m=layout.positions_m,
                          map_dt=MAP_DT_S if config["record_episode"] else 0, map_dx_m=MAP_DX_M)


def ego_params(config: dict, sc) -> EgoParams:
    """The ego kernels' constants of a config."""
    src, scale, low, high = obs_layout.plan(config["follower"])
    road = sc.road
    lo, hi, x_count = stretch_cm(sc.kernel_params())
    return EgoParams(
        weights=weight_vector(config["reward_weights"]),
        v_free=float(sc.kk.v_free), v_free_on=float(road.v_free_on),
        a_max=float(config["a_max"]),
        band_lo=float(config["headway_band"][0]), band_hi=float(config["headway_band"][1]),
        per_vehicle=3600.0 / sc.q_sum, stretch_lo=lo, stretch_hi=hi, x_count=x_count,
        n_followers=int(config["disturbance_followers"]), max_steps=int(config["max_steps"]),
        zone_lo=road.x_on - MERGE_ZONE_M, zone_hi=road.x_on + road.merge_length + MERGE_ZONE_M,
        x_on=float(road.x_on), src=src, scale=scale, low=low, high=high)


class EgoBatch:
    """The ego episodes of all realisations of one simulator (see the module docstring)."""

    def __init__(self, config: dict, n: int):
        self.config, self.n = config, n
        self.lanes = np.full(n, MAIN if config["ego_lane"] == "main" else RAMP)  # egos' lanes
        self.sim = make_simulator(config, n)
        self.scenario = self.sim.scenario
        self.params = ego_params(config, self.scenario)
        width = self.params.src.shape[0]
        self.egos = allocate_egos(n, width * config["frames"])
        self.streams: list[int | None] = [None] * n     # traffic stream of each realisation
        self.tracks: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        self._accel = np.zeros(n)
        self._active = np.ones(n, np.bool_)
        self._mask = np.ones(n, np.bool_)             # every sub-env has every info key
        self._entry = None
        self._info_entry = None
        self._traffic = TrafficInfo(self.sim)
        self._snapshots: dict[int, tuple] = {}          # warmed-up roads (warm_snapshots)
        self._warmup_steps = self.scenario.warmup_steps

    # ------------------------------------------------------------------ start ----------------

    def traffic_time(self, i: int) -> int:
        """s of traffic of realisation i since its warm-up ended."""
        return int(self.sim.state.t[i]) - self._warmup_steps

    def needs_warmup(self, i: int) -> bool:
        """Realisation i has never run or has run past the traffic horizon."""
        return self.streams[i] is None or self.traffic_time(i) >= self.config["traffic_horizon"]

    def start(self, indices, rngs, force: bool = False) -> None:
        """Start new episodes in the realisations `indices`; a realisation that is warmed up
        afresh (force, or `needs_warmup`) takes its traffic stream from rngs[i]."""
        sim, eg = self.sim, self.egos
        fresh = np.zeros(self.n, np.bool_)
        p_fresh = self.config["fresh_road_probability"]
        for i in indices:
            fresh_road = force or self.needs_warmup(i)
            if not fresh_road and p_fresh > 0:   # by chance, so that episodes start in free
                fresh_road = rngs[i].random() < p_fresh      # flow too
            if fresh_road:
                self.streams[i] = int(rngs[i].integers(0, 2**63 - 1))
                self._traffic.forget(i)
                n_snapshots = self.config["warm_snapshots"]
                if n_snapshots:
                    self._start_from_snapshot(i, int(rngs[i].integers(n_snapshots)))
                else:
                    sim.reset_realisation(i, realisation_rng(self.streams[i], 0))
                    fresh[i] = True
            elif eg.present[i]:                       # the last ego is a road user again
                sim.set_vehicle_type(i, int(eg.vid[i]), int(eg.vtype_orig[i]))
        if fresh.any():
            sim.advance(self.scenario.warmup_steps, fresh)
        if self.config["ego_lane"] == "both":        # on the on-ramp by chance: it must merge
            p_ramp = self.config["ramp_probability"]
            for i in indices:
                self.lanes[i] = RAMP if p_ramp > 0 and rngs[i].random() < p_ramp else MAIN
        self._wait_for_vehicles(indices)
        mask = np.zeros(self.n, np.bool_)
        lo, hi = ego_start_range(self.config)
        for i in indices:
            start_m = lo if hi == lo else float(rngs[i].uniform(lo, hi))
            eg.vid[i], eg.vtype_orig[i] = self._pick_ego(i, start_m)
            sim.set_vehicle_type(i, int(eg.vid[i]), VTYPE_EXTERNAL)
            self.tracks[i] = []
            mask[i] = True
        missing = begin_episodes(sim.state, sim.kp, eg, self.params, mask)
        if missing >= 0:
            raise RuntimeError(f"the ego of sub-env {missing} is not on the road")
        for i in indices:
            self._track(i)

    def _start_from_snapshot(self, i: int, k: int) -> None:
        """Realisation i becomes warmed-up road k (config warm_snapshots), continued with the
        noise stream `streams[i]`. Road k is the warm-up of stream realisation_rng(k,
        SNAPSHOT_INDEX), run once (in realisation i) the first time it is needed and kept, so
        it depends on k alone and a seeded reset is reproducible whatever ran before."""
        sim = self.sim
        if k not in self._snapshots:
            sim.reset_realisation(i, realisation_rng(k, SNAPSHOT_INDEX))
            only = np.zeros(self.n, np.bool_)
            only[i] = True
            sim.advance(self.scenario.warmup_steps, only)
            self._snapshots[k] = sim.save_realisation(i)
        sim.restore_realisation(i, self._snapshots[k], realisation_rng(self.streams[i], 0))

    def _wait_for_vehicles(self, indices) -> None:
        """Advance the realisations in `indices` whose ego lane is empty until a vehicle is on
        it: at most 1 h, as the lane's inflow is at least 1 veh/h (`config.validate`). A fresh
        road has no on-ramp vehicle (q_on starts with the observation), and a thin inflow on a
        short road leaves the lane empty between vehicles."""
        st = self.sim.state
        for _ in range(3601):
            empty = np.zeros(self.n, np.bool_)
            for i in indices:
                empty[i] = st.count[i, self.lanes[i]] == 0
            if not empty.any():
                return
            self.sim.advance(1, empty)

    def _pick_ego(self, i: int, start_m: float) -> tuple[int, int]:
        """(id, type) of the vehicle nearest to start_m m upstream of the merge (the end of the
        on-ramp for an ego on it)."""
        st, road, lane = self.sim.state, self.scenario.road, int(self.lanes[i])
        end = road.x_on if lane == MAIN else road.x_on + road.merge_length
        target = round((end - start_m) * 100)
        lo, n = int(st.head[i, lane]), int(st.count[i, lane])
        if n == 0:
            raise RuntimeError(f"no vehicle on the {('main', 'ramp')[lane]} lane to become the "
                               f"ego; raise q_in/q_on or the warm-up")
        k = lo + int(np.argmin(np.abs(st.x[i, lane, lo: lo + n] - target)))
        return int(st.vid[i, lane, k]), int(st.vtype[i, lane, k])

    def _track(self, i: int) -> None:
        if self.config["record_episode"] and self.egos.present[i]:
            x = self.scenario.road.x_on + float(self.egos.row[i, OBS_INDEX["x_rel_merge"]])
            self.tracks[i].append((self.traffic_time(i), x))

    # ------------------------------------------------------------------ step -----------------

    def step(self, accel: np.ndarray) -> None:
        """One step of every episode with requested accelerations accel (n,) m/s² (checked by
        the caller); results are in `egos` (terms, reward, terminated, truncated, obs)."""
        sim = self.sim
        self._accel[:] = accel
        args = (sim.state, sim.kp, sim.noise_for_one_step(), sim.recorders, self._active,
                self._accel, self.egos, self.params)
        if self._entry is None:
            self._entry = compiled_entry(ego_step, args)
        self._entry(*args)
        if self.config["record_episode"]:
            for i in range(self.n):
                self._track(i)

    # ------------------------------------------------------------------ info -----------------

    def _columns(self) -> tuple[np.ndarray, np.ndarray]:
        """The info scalars of every sub-env, (len(INFO_FLOATS), n) float64 and
        (len(INFO_INTS), n) int64, from one kernel call (`control.episode.info_columns`)."""
        floats = np.empty((len(INFO_FLOATS), self.n))
        ints = np.empty((len(INFO_INTS), self.n), np.int64)
        eg = self.egos
        args = (eg.row, eg.override, eg.measures, eg.min_merge, eg.capped, eg.interventions,
                eg.vid, eg.steps, self.sim.state.t, self._warmup_steps, self._traffic.n_warm,
                self._traffic.max_minutes, floats, ints)
        if self._info_entry is None:
            self._info_entry = compiled_entry(info_columns, args)
        self._info_entry(*args)
        return floats, ints

    def info(self, i: int) -> dict:
        """The info dict of sub-env i after its last reset or step (None where a value does not
        exist: no leader, not yet in the merge zone, no whole minute of traffic yet)."""
        floats, ints = self._columns()
        # by name (INFO_FLOATS, INFO_INTS: their one definition); NaN (undefined) as None
        f = {k: None if x != x else x
             for k, x in zip(INFO_FLOATS, floats[:, i].tolist(), strict=True)}
        n = dict(zip(INFO_INTS, ints[:, i].tolist(), strict=True))
        breakdown, t_b, speeds = self._traffic.of(i, n["minutes"])
        return {
            "rewards": dict(zip(REWARD_TERMS, self.egos.terms[i].tolist(), strict=True)),
            **_ego_info(f, n),
            "ego_observation": self.egos.row[i].copy(),
            "detectors": {"positions_m": self._traffic.positions_m,
                          "speed_mps": [None if s != s else s for s in speeds]},
            "breakdown": breakdown, "breakdown_time": None if t_b != t_b else t_b,
            "t": n["t"], "traffic_t": n["traffic_t"],
        }

    def batched_info(self) -> dict:
        """The infos of all sub-envs as Gymnasium's vector envs group them: arrays over sub-envs,
        each key with its mask "_key"; NaN where `info` has None."""
        floats, ints = self._columns()
        f = dict(zip(INFO_FLOATS, floats, strict=True))      # rows: fresh arrays each call
        n = dict(zip(INFO_INTS, ints, strict=True))
        terms = self.egos.terms.T.copy()
        breakdown, t_b, speeds = self._traffic.all(n["minutes"])
        return _masked({
            "rewards": dict(zip(REWARD_TERMS, terms, strict=True)),
            **_ego_info(f, n),
            "ego_observation": self.egos.row.copy(),
            "detectors": {"positions_m": self._traffic.positions_array(),
                          "speed_mps": speeds},
            "breakdown": breakdown, "breakdown_time": t_b, "t": n["t"],
            "traffic_t": n["traffic_t"],
        }, self._mask)


def _masked(info: dict, mask: np.ndarray) -> dict:
    """`info` with a mask "_key" beside every key, recursively (Gymnasium's vector info)."""
    out = {}
    for key, value in info.items():
        out[key] = _masked(value, mask) if type(value) is dict else value
        out["_" + key] = mask
    return out


class TrafficInfo:
    """Breakdown flag, breakdown time (s of traffic) and the last minute's detector speeds of
    each realisation, from the whole minutes so far; recomputed only when a minute completes."""

    def __init__(self, sim: BatchSimulator):
        self.sim = sim
        self.k_breakdown = detector_layout(sim.scenario, DEFAULT_CRITERION,
                                          on_road=False).breakdown
        n, d = sim.state.t.shape[0], sim.recorders.det_pos.size
        self.positions_m = (sim.recorders.det_pos / 100.0).tolist()
        self._positions = np.tile(np.array(self.positions_m), (n, 1))
        self.n_warm, self.max_minutes = int(sim.kp.n_warm), sim.recorders.det_count.shape[1]
        self.minutes = np.full(n, -1, np.int64)
        self.breakdown = np.zeros(n, np.bool_)
        self.t_b = np.full(n, np.nan)
        self.speeds = np.full((n, d), np.nan)

    def positions_array(self) -> np.ndarray:
        """Detector positions (n, D) of every realisation, m (a copy)."""
        return self._positions.copy()

    def forget(self, i: int) -> None:
        """Realisation i restarts: recompute its values next time."""
        self.minutes[i] = -1

    def _update(self, i: int, minutes: int) -> None:
        rec = self.sim.recorders
        self.minutes[i] = minutes
        if minutes == 0:
            self.breakdown[i], self.t_b[i], self.speeds[i] = False, np.nan, np.nan
            return
        _, speed = detector_series(rec.det_count[i: i + 1, :minutes],
                                   rec.det_vsum[i: i + 1, :minutes])
        flags, times = detect_breakdowns(speed[:, :, self.k_breakdown], DEFAULT_CRITERION)
        self.breakdown[i], self.t_b[i], self.speeds[i] = bool(flags[0]), times[0], speed[0, -1]

    def all(self, minutes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(breakdown (n,), T_B (n,) NaN if none, speeds (n, D) m/s NaN if no vehicle), given
        the whole minutes recorded per realisation (`control.episode.info_columns`)."""
        for i in np.flatnonzero(minutes != self.minutes).tolist():
            self._update(i, int(minutes[i]))
        return self.breakdown.copy(), self.t_b.copy(), self.speeds.copy()

    def of(self, i: int, minutes: int) -> tuple[bool, float, list[float]]:
        """The values of realisation i with `minutes` whole minutes recorded (T_B and speeds
        NaN where there are none)."""
        if minutes != self.minutes[i]:
            self._update(i, minutes)
        return bool(self.breakdown[i]), float(self.t_b[i]), self.speeds[i].tolist()


def _ego_info(f: dict, n: dict) -> dict:
    """The info entries read from the named tables: f by INFO_FLOATS' names, n by INFO_INTS'
    (scalars of one sub-env, or arrays over all of them)."""
    return {"safety_interventions": n["safety_interventions"],
            "safety_override_mps": f["safety_override_mps"],
            "road": {"passed": n["passed"], "queued": n["queued"],
                     "bottleneck_speed_mps": f["bottleneck_speed_mps"]},
            "safety_interventions_total": n["safety_interventions_total"],
            "ego": {"vid": n["vid"], "v": f["v"], "x_rel_merge": f["x_rel_merge"],
                    "lane": n["lane"], "time_headway": f["time_headway"],
                    "min_speed_merge": f["min_speed_merge"]}}
