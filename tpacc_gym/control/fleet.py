"""Every automated vehicle (AV) of a batch of roads driven from outside, one kernel call per step
for all AVs of all roads: the traffic of the fleet env (`tpacc_gym.envs.fleet`).

A share γ of both inflows are AVs (the scenario's `av_share`). During the warm-up they drive
TPACC (docs/model.md#tpacc, the scenario's own AV law); when it ends every AV on the road becomes an
externally controlled vehicle (docs/model.md#external-vehicles) and so does every AV that enters
later, so from the first step on one policy drives them all. An AV is known by its road and vehicle
id (`keys`: road · 2³² + id).

Each step (`FleetRoads.step`): the requests of the AVs of the last rows are applied (their safety
override measured first, `reward.override_mps`), every road advances one step, the system
measures of each road are taken (`reward.road_measures`) and the AVs gathered again; then, in
numpy, each AV of the old rows is found in the new ones (or has left the road) and its reward
terms (`reward.FLEET_TERMS`) and reward are computed. Units: SI; rows are `external.OBS_FIELDS`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tpacc_gym.control.external import N_OBS, apply_external, gather_external
from tpacc_gym.control.reward import (
    M_QUEUED,
    N_MEASURES,
    REWARD_TERMS,
    fleet_terms,
    road_measures,
    row_override_mps,
    stretch_cm,
)
from tpacc_gym.core._jit import compiled_entry, kernel
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.runner import BatchSimulator
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import MAIN, RAMP, VTYPE_EXTERNAL, VTYPE_TPACC
from tpacc_gym.core.step import advance

KEY_SHIFT = 32                 # key of an AV = road << KEY_SHIFT | vehicle id


class FleetParams(NamedTuple):
    """Constants of the fleet's reward (SI units)."""

    weights: np.ndarray        # (10,) float64, reward weights in REWARD_TERMS order
    v_free: float              # m/s, scale of efficiency and bottleneck
    v_free_on: float           # m/s, free speed of the on-ramp (the headway band's exemption)
    a_max: float               # m/s², scale of comfort and safety
    band_lo: float             # s, headway band [band_lo, band_hi]
    band_hi: float
    per_vehicle: float         # s/veh, 3600 / q_sum


class FleetStep(NamedTuple):
    """What one step did to the AVs of the rows it was given (K old rows, K' new rows)."""

    terms: np.ndarray          # (K, 10) float64, reward terms of each old row's AV
    reward: np.ndarray         # (K,) float64
    override: np.ndarray       # (K,) float64, m/s the safe speed cut each request by
    next_index: np.ndarray     # (K,) int64, the AV's row in the new rows, -1 if it left
    entered: np.ndarray        # (K',) bool, new rows of AVs that were not in the old ones


@kernel
def retype(st, from_type, to_type):
    """Every vehicle of type from_type on every road becomes to_type."""
    for b in range(st.x.shape[0]):
        for lane in (MAIN, RAMP):
            h = st.head[b, lane]
            for j in range(h, h + st.count[b, lane]):
                if st.vtype[b, lane, j] == from_type:
                    st.vtype[b, lane, j] = to_type


@kernel
def measure_roads(st, kp, lo, hi, x_count, measures):
    """`reward.road_measures` of every road into measures (B, N_MEASURES)."""
    for b in range(st.x.shape[0]):
        road_measures(st, kp, b, lo, hi, x_count, measures[b])


@kernel
def fleet_step(st, kp, noise, rec, active, rows, where, accel, n, override, lo, hi, x_count,
               measures, rows_out, where_out):
    """One step of every road: the safety override (m/s) of each of the n requests accel (m/s²)
    from its row, the requests applied, one `advance`, the roads measured, the AVs gathered
    again into rows_out / where_out. Returns what `gather_external` returns."""
    for k in range(n):
        override[k] = row_override_mps(rows[k], accel[k], kp)
    apply_external(st, where, accel, n)
    advance(st, kp, noise, rec, 1, active)
    measure_roads(st, kp, lo, hi, x_count, measures)
    return gather_external(st, kp, rows_out, where_out)


def keys_of(where: np.ndarray) -> np.ndarray:
    """Keys (road << KEY_SHIFT | vehicle id) of rows' `where` (K, 4)."""
    return (where[:, 0] << KEY_SHIFT) | where[:, 3]


class FleetRoads:
    """N roads whose AVs one controller drives (see the module docstring)."""

    def __init__(self, scenario: Scenario, n_roads: int, params: FleetParams, max_steps: int):
        if scenario.av_model != "tpacc":
            raise ValueError(f"FleetRoads: the scenario's AVs warm up as 'tpacc', not "
                             f"{scenario.av_model!r}")
        self.scenario, self.n, self.params = scenario, int(n_roads), params
        self.max_steps = int(max_steps)
        self.sim = BatchSimulator(scenario, [realisation_rng(0, i) for i in range(self.n)],
                                  duration=self.max_steps + 1)
        self.kp_warm = self.sim.kp
        self.kp_fleet = self.sim.kp._replace(av_type=VTYPE_EXTERNAL)
        self.stretch = stretch_cm(self.kp_warm)
        self.measures = np.zeros((self.n, N_MEASURES))
        self.queued_before = np.zeros(self.n)
        self._buffers(max(16, 8 * self.n))
        self.n_rows = 0
        self.steps = 0
        self._override = np.zeros(self._rows[0].shape[0])
        self._entry = None

    def _buffers(self, size: int) -> None:
        self._rows = [np.zeros((size, N_OBS)), np.zeros((size, N_OBS))]
        self._where = [np.zeros((size, 4), np.int64), np.zeros((size, 4), np.int64)]
        self._override = np.zeros(size)
        self._cur = 0

    @property
    def rows(self) -> np.ndarray:
        """Control rows (K, N_OBS) of the AVs now on the roads (view, valid until the next step)."""
        return self._rows[self._cur][: self.n_rows]

    @property
    def where(self) -> np.ndarray:
        """(K, 4) [road, lane, slot, vehicle id] of each row (view)."""
        return self._where[self._cur][: self.n_rows]

    @property
    def keys(self) -> np.ndarray:
        return keys_of(self.where)

    def reset(self, streams) -> None:
        """Fresh roads: road i with the noise stream `core.noise.realisation_rng(streams[i],
        0)`, warmed up with TPACC AVs, which then become externally controlled."""
        sim = self.sim
        for i, stream in enumerate(streams):
            sim.reset_realisation(i, realisation_rng(int(stream), 0))
        sim.kp = self.kp_warm
        sim.advance(self.scenario.warmup_steps)
        retype(sim.state, VTYPE_TPACC, VTYPE_EXTERNAL)
        sim.kp = self.kp_fleet
        measure_roads(sim.state, sim.kp, *self.stretch, self.measures)
        self.queued_before[:] = self.measures[:, M_QUEUED]
        self.steps = 0
        self._gather()

    def _gather(self) -> None:
        rows, where = self._rows[self._cur], self._where[self._cur]
        n = gather_external(self.sim.state, self.sim.kp, rows, where)
        if n < 0:
            self._buffers(2 * -n)
            n = gather_external(self.sim.state, self.sim.kp, self._rows[0], self._where[0])
        self.n_rows = n

    def step(self, accel: np.ndarray) -> FleetStep:
        """Apply accel (K,) m/s² (one per row, checked by the caller) and advance every road one
        step; returns the old rows' rewards and where their AVs are now."""
        sim, k_old = self.sim, self.n_rows
        old_rows = self.rows               # a view: the step writes the other buffer
        old_keys = self.keys
        accel = np.ascontiguousarray(accel, np.float64)
        nxt = 1 - self._cur
        args = (sim.state, sim.kp, sim.noise_for_one_step(), sim.recorders, sim._all,
                self._rows[self._cur], self._where[self._cur], accel, k_old, self._override,
                *self.stretch, self.measures, self._rows[nxt], self._where[nxt])
        if self._entry is None:
            self._entry = compiled_entry(fleet_step, args)
        n = self._entry(*args)
        override = self._override[:k_old].copy()
        self._cur = nxt
        if n < 0:
            self._buffers(2 * -n)
            self._gather()
            self._entry = None
        else:
            self.n_rows = n
        self.steps += 1
        return self._outcome(old_rows, old_keys, override)

    def _outcome(self, old_rows, old_keys, override) -> FleetStep:
        """Match the old rows' AVs in the new rows and compute their reward terms."""
        p = self.params
        new_keys = self.keys
        next_index = np.full(old_keys.size, -1, np.int64)
        if new_keys.size:
            order = np.argsort(new_keys, kind="stable")
            pos = np.minimum(np.searchsorted(new_keys[order], old_keys), new_keys.size - 1)
            hit = new_keys[order][pos] == old_keys
            next_index[hit] = order[pos][hit]
        found = next_index >= 0
        entered = np.ones(new_keys.size, bool)
        entered[next_index[found]] = False

        terms = np.zeros((old_keys.size, len(REWARD_TERMS)))
        reward = np.zeros(old_keys.size)
        roads = (old_keys >> KEY_SHIFT).astype(np.int64)
        fleet_terms(old_rows, self.rows, next_index, override, roads, self.measures,
                    self.queued_before, p.weights, p.v_free, p.v_free_on, p.a_max, p.band_lo,
                    p.band_hi, p.per_vehicle, terms, reward)
        self.queued_before[:] = self.measures[:, M_QUEUED]
        return FleetStep(terms=terms, reward=reward, override=override,
                         next_index=next_index, entered=entered)
