"""Drive the kernels: a batch of realisations through warm-up and observation, in chunks.

`BatchSimulator` owns the state, the noise streams and the recorders, tops the noise up before
each kernel call and grows the trajectory buffer as needed. It is pure numpy + numba.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from tpacc_gym.core.noise import NoiseStreams, draws_bound
from tpacc_gym.core.road import vehicles_due
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import MAIN, RAMP, TrafficState, allocate_state, lane_capacity, lane_table
from tpacc_gym.core.step import Recorders, advance

# Steps per kernel call: long enough to hide Python overhead, short enough for small noise buffers.
CHUNK_STEPS = 30


def default_detectors(scenario: Scenario) -> tuple[float, ...]:
    """MODEL_SPEC.md section 5: x_on − 500 m, middle of the merging region, end + 500 m (m)."""
    road = scenario.road
    return (road.x_on - 500.0, road.x_on + road.merge_length / 2.0,
            road.x_on + road.merge_length + 500.0)


def make_recorders(batch: int, scenario: Scenario, duration: int, detectors_m: Sequence[float],
                   map_dt: int, map_dx_m: float, trajectories: bool) -> Recorders:
    """Zeroed recorders for `duration` s of observation (map_dt = 0 switches the map off)."""
    det = np.array(sorted(int(round(p * 100)) for p in detectors_m), np.int64)
    minutes = math.ceil(duration / 60)
    if map_dt > 0:
        shape = (batch, math.ceil(duration / map_dt),
                 math.ceil(scenario.road.length / map_dx_m))
    else:
        shape = (batch, 0, 0)
    return Recorders(
        det_pos=det, det_count=np.zeros((batch, minutes, det.size), np.int64),
        det_vsum=np.zeros((batch, minutes, det.size), np.int64), map_dt=int(map_dt),
        map_dx=max(1, int(round(map_dx_m * 100))), map_vsum=np.zeros(shape, np.int64),
        map_count=np.zeros(shape, np.int64),
        traj=np.zeros((4096 if trajectories else 0, 6), np.int64),
        traj_n=np.zeros(1, np.int64),
    )


class BatchSimulator:
    """A batch of independent realisations of one scenario, each with its own generator."""

    def __init__(self, scenario: Scenario, rngs: Sequence[np.random.Generator], *,
                 duration: int, detectors_m: Sequence[float] | None = None, map_dt: int = 0,
                 map_dx_m: float = 100.0, trajectories: bool = False):
        self.scenario = scenario
        self.kp = scenario.kernel_params()
        self.duration = int(duration)
        batch = len(rngs)
        self.state: TrafficState = allocate_state(
            batch, lane_capacity(self.kp.length, self.kp.d))
        self.noise = NoiseStreams(rngs)
        if detectors_m is None:
            detectors_m = default_detectors(scenario)
        self.recorders = make_recorders(batch, scenario, self.duration, detectors_m, map_dt,
                                        map_dx_m, trajectories)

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

    def advance(self, n_steps: int) -> None:
        """Run n_steps steps of every realisation."""
        needed = np.array([draws_bound(int(n), n_steps) for n in self.vehicles()], np.int64)
        buffers = self.noise.ensure(needed)
        self._grow_trajectories(n_steps)
        advance(self.state, self.kp, buffers, self.recorders, n_steps)

    def run(self, progress: Callable[[int], None] | None = None) -> None:
        """Run from the current step to warm-up + duration; progress(n) after each chunk."""
        left = self.total_steps - int(self.state.t[0])
        while left > 0:
            n = min(CHUNK_STEPS, left)
            self.advance(n)
            left -= n
            if progress is not None:
                progress(n)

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
        "merges": int(st.merges[b]),
    }
