"""Drive the kernels: a batch of realisations through warm-up and observation, in chunks.

`BatchSimulator` owns the state, the noise streams and the recorders, tops the noise up before
each kernel call and grows the trajectory buffer as needed. It is pure numpy + numba.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence

import numpy as np

from tpacc_gym.core.noise import NoiseStreams, draws_bound
from tpacc_gym.core.params import to_grid
from tpacc_gym.core.road import open_slot, set_vehicle, vehicles_due
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import MAIN, RAMP, TrafficState, allocate_state, lane_capacity, lane_table
from tpacc_gym.core.step import T_QSTART, TRAFFIC_FIELDS, Recorders, advance

# Ids of vehicles put on the road by `place_vehicle` (entering vehicles count up from 0).
PLACED_ID_BASE = 1 << 40

# Steps per kernel call: long enough to hide Python overhead, short enough for small noise buffers.
CHUNK_STEPS = 30
# Step-by-step callers (envs) top the noise up for this many steps at a time.
NOISE_AHEAD_STEPS = 32


def empty_traffic(batch: int) -> np.ndarray:
    """Zeroed `Recorders.traffic` (B, len(TRAFFIC_FIELDS)); queue starts −1 (no queue yet)."""
    traffic = np.zeros((batch, len(TRAFFIC_FIELDS)), np.int64)
    traffic[:, T_QSTART:T_QSTART + 2] = -1
    return traffic


def physical_memory_bytes() -> int:
    """This machine's physical memory, bytes (16 GiB where the OS does not say)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 16 * 2**30


def check_map_memory(shape: tuple[int, int, int]) -> None:
    """Refuse, before anything is allocated, a speed map (two int64 arrays of `shape`) that
    needs more than half of this machine's memory; the message gives the estimate."""
    need = 2 * 8 * math.prod(shape)
    have = physical_memory_bytes()
    if need > have / 2:
        raise ValueError(
            f"the speed map needs {need / 2**30:.1f} GiB ({shape[0]} realisation(s) x "
            f"{shape[1]:,} time bins x {shape[2]:,} space bins x 16 B), more than half of this "
            f"machine's {have / 2**30:.1f} GiB; raise map_dt or map_dx, or shorten the run")


def make_recorders(batch: int, scenario: Scenario, duration: int, detectors_m: Sequence[float],
                   map_dt: int, map_dx_m: float, trajectories: bool) -> Recorders:
    """Zeroed recorders for `duration` s of observation (map_dt = 0 switches the map off)."""
    det = np.array(sorted(int(round(p * 100)) for p in detectors_m), np.int64)
    minutes = duration // 60              # whole minutes only (docs/model.md, "Observables")
    if map_dt > 0:
        shape = (batch, math.ceil(duration / map_dt),
                 math.ceil(scenario.road.length / map_dx_m))
        check_map_memory(shape)
    else:
        shape = (batch, 0, 0)
    return Recorders(
        det_pos=det, det_count=np.zeros((batch, minutes, det.size), np.int64),
        det_vsum=np.zeros((batch, minutes, det.size), np.int64), map_dt=int(map_dt),
        map_dx=max(1, int(round(map_dx_m * 100))), map_vsum=np.zeros(shape, np.int64),
        map_count=np.zeros(shape, np.int64),
        traj=np.zeros((4096 if trajectories else 0, 6), np.int64),
        traj_n=np.zeros(1, np.int64),
        traffic=empty_traffic(batch),
    )


class BatchSimulator:
    """A batch of independent realisations of one scenario, each with its own generator."""

    def __init__(self, scenario: Scenario, rngs: Sequence[np.random.Generator], *,
                 duration: int, detectors_m: Sequence[float] = (), map_dt: int = 0,
                 map_dx_m: float = 100.0, trajectories: bool = False):
        self.scenario = scenario
        self.kp = scenario.kernel_params()
        self.duration = int(duration)
        batch = len(rngs)
        self.state: TrafficState = allocate_state(
            batch, lane_capacity(self.kp.length, self.kp.d))
        self.noise = NoiseStreams(rngs)
        self.recorders = make_recorders(batch, scenario, self.duration, detectors_m, map_dt,
                                        map_dx_m, trajectories)
        self._placed = 0
        self._all = np.ones(batch, np.bool_)
        self._noise_ahead = 0          # steps the noise buffers are guaranteed to cover

    @property
    def total_steps(self) -> int:
        """Warm-up plus observation, s."""
        return self.kp.n_warm + self.duration

    def vehicles(self) -> np.ndarray:
        """Vehicles on the road per realisation (both lanes), shape (B,)."""
        return self.state.count.sum(axis=1)

    def _grow_trajectories(self, n_steps: int) -> None:
        rec = self.recorders
        if rec.traj.shape[0] == 0:
            return
        need = int(rec.traj_n[0]) + draws_bound(int(self.vehicles()[0]), n_steps) // 2
        if need > rec.traj.shape[0]:
            traj = np.zeros((max(need, 2 * rec.traj.shape[0]), 6), np.int64)
            traj[: rec.traj_n[0]] = rec.traj[: rec.traj_n[0]]
            self.recorders = rec._replace(traj=traj)

    def advance(self, n_steps: int, active: np.ndarray | None = None) -> None:
        """Run n_steps steps of every realisation, or only of those with active[b] True, in
        kernel calls of at most CHUNK_STEPS steps: the noise buffers are sized for one chunk
        (a few hundred kB per realisation), not for the whole call (an 800-step warm-up would
        need ~10 MB each). The trajectory is the same at any chunk length."""
        if active is None:
            active = self._all
        self._noise_ahead = 0
        left = int(n_steps)
        while left > 0:
            n = min(CHUNK_STEPS, left)
            buffers = self.noise.ensure(draws_bound(self.vehicles(), n) * active)
            self._grow_trajectories(n)
            advance(self.state, self.kp, buffers, self.recorders, n, active)
            left -= n

    def reset_realisation(self, b: int, rng: np.random.Generator) -> None:
        """Empty realisation b's road and records and give it the generator `rng`: it then runs
        exactly as realisation 0 of a fresh simulator with that generator would."""
        st, rec = self.state, self.recorders
        for arr in (st.head, st.count, st.entered):
            arr[b] = 0
        for arr in (st.t, st.exited, st.merges, st.capped):
            arr[b] = 0
        for arr in (rec.det_count, rec.det_vsum, rec.map_vsum, rec.map_count):
            arr[b] = 0
        rec.traffic[b] = empty_traffic(1)[0]
        if b == 0:
            rec.traj_n[0] = 0
        self.noise.replace(b, rng)
        self._noise_ahead = 0

    def save_realisation(self, b: int) -> tuple:
        """A copy of realisation b's traffic (every `TrafficState` field) and served-traffic
        counters, for `restore_realisation`; not its noise stream, detector or map records."""
        return (tuple(arr[b].copy() for arr in self.state), self.recorders.traffic[b].copy())

    def restore_realisation(self, b: int, saved: tuple, rng: np.random.Generator) -> None:
        """Put a `save_realisation` copy into realisation b with empty detector and map records
        and the generator `rng`: it runs on as the saved realisation would with rng's numbers."""
        self.reset_realisation(b, rng)
        fields, traffic = saved
        for arr, value in zip(self.state, fields, strict=True):
            arr[b] = value
        self.recorders.traffic[b] = traffic

    def noise_for_one_step(self):
        """Noise buffers with enough numbers for one more step of every realisation; tops them
        up for NOISE_AHEAD_STEPS steps at a time (the stream is the same either way)."""
        if self._noise_ahead <= 0:
            self.noise.ensure(draws_bound(self.vehicles(), NOISE_AHEAD_STEPS))
            self._noise_ahead = NOISE_AHEAD_STEPS
        self._noise_ahead -= 1
        return self.noise.buffers

    def run(self, progress: Callable[[int], None] | None = None,
            step: Callable[[], None] | None = None) -> None:
        """Run from the current step to warm-up + duration; progress(n) after each chunk.

        step: makes one step when given (the control layer's drivers, `control.simulator`);
        without it the kernels run CHUNK_STEPS steps per call.
        """
        left = self.total_steps - int(self.state.t[0])
        while left > 0:
            n = min(CHUNK_STEPS, left)
            if step is None:
                self.advance(n)
            else:
                for _ in range(n):
                    step()
            left -= n
            if progress is not None:
                progress(n)

    def place_vehicle(self, b: int, lane: int, x_m: float, v_mps: float, vtype: int) -> int:
        """Put a vehicle upstream of all others of a lane of realisation b (tests, platoons).

        x_m (m) and v_mps (m/s) are rounded to the grid. Placed vehicles get ids from
        PLACED_ID_BASE on and are not counted as entered. Returns the id.
        """
        st = self.state
        x, v = to_grid(x_m), to_grid(v_mps)
        c = int(st.count[b, lane])
        if c and x > st.x[b, lane, st.head[b, lane] + c - 1] - self.kp.d:
            raise ValueError(f"place_vehicle: x = {x_m} m overlaps the last vehicle of lane {lane}")
        vid = PLACED_ID_BASE + self._placed
        self._placed += 1
        self._noise_ahead = 0          # more vehicles than draws_bound allowed for
        set_vehicle(st, b, lane, open_slot(st, b, lane, c), x, v, vtype, vid)
        return vid

    def set_vehicle_type(self, b: int, vid: int, vtype: int) -> None:
        """Give the vehicle `vid` of realisation b another type (e.g. VTYPE_EXTERNAL)."""
        st = self.state
        for lane in (MAIN, RAMP):
            lo = int(st.head[b, lane])
            hit = np.flatnonzero(st.vid[b, lane, lo: lo + int(st.count[b, lane])] == vid)
            if hit.size:
                st.vtype[b, lane, lo + hit[0]] = vtype
                st.a_ext[b, lane, lo + hit[0]] = 0.0
                return
        raise KeyError(f"no vehicle {vid} on the road of realisation {b}")

    def trajectories(self) -> np.ndarray:
        """Recorded rows [t (s of observation), vid, lane, x (cm), v (cm/s), vtype] of run 0."""
        return self.recorders.traj[: self.recorders.traj_n[0]].copy()


def snapshot(sim: BatchSimulator, b: int) -> dict:
    """Integer state of realisation b, laid out as `ReferenceSimulation.snapshot()` lays it."""
    st, kp = sim.state, sim.kp
    n = int(st.t[b])
    due = np.array([vehicles_due(kp.q_in, n), vehicles_due(kp.q_on, n - kp.n_warm)], np.int64)
    entered = st.entered[b].copy()
    return {
        "t": n, "main": lane_table(st, b, MAIN), "ramp": lane_table(st, b, RAMP),
        "entered": entered, "exited": int(st.exited[b]), "queued": due - entered,
        "merges": int(st.merges[b]), "capped": int(st.capped[b]),
    }
