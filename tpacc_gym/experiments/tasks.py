"""The unit of work of a sweep: some realisations of one scenario, run as one batch.

`run_task` is a plain function of plain data, importable by spawned processes and Ray workers;
its rows depend only on (scenario, seed key, run indices), not on where or with what it ran.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from tpacc_gym.agents.specs import resolve_policy
from tpacc_gym.control.policy import as_controller
from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.metrics.breakdown import BreakdownCriterion, detect_breakdowns
from tpacc_gym.metrics.detectors import default_detectors, detector_layout, detector_series
from tpacc_gym.metrics.served import (
    SERVED_FIELDS,
    demand_downstream,
    served_traffic,
    vehicles_due_in_observation,
)

# Columns of one realisation's row, in order: the point, the breakdown, and what traffic the
# run saw and served (metrics.served).
ROW_FIELDS = ("curve", "flow_index", "run", "q_in", "q_on", "q_sum", "av_share_in",
              "av_share_on", "av_model", "seed_key", "breakdown", "breakdown_time_s",
              *SERVED_FIELDS)


@dataclasses.dataclass(frozen=True)
class Task:
    """Runs `runs` (realisation indices) of `scenario`, flow `flow_index` of curve `curve`."""

    curve: str
    flow_index: int
    scenario: Scenario
    seed_key: int
    runs: tuple[int, ...]
    duration: int
    criterion: BreakdownCriterion
    policy: str | None = None
    trusted: tuple[str, ...] = ()        # code the policy may name (the command line's)


@functools.lru_cache(maxsize=8)
def _policy(spec: str, trusted: tuple[str, ...]):
    """A policy spec resolved once per process (an SB3 model is loaded once per worker)."""
    return resolve_policy(spec, trusted)


def _value(x):
    """A numpy scalar as a Python number; NaN (nothing to divide by) as None, like a missing
    breakdown time (an empty CSV cell)."""
    x = x.item()
    return None if isinstance(x, float) and math.isnan(x) else x


def run_task(task: Task) -> list[dict]:
    """One batch: rows (ROW_FIELDS) of every realisation of the task, in run order; the
    external vehicles (if any) are driven by the task's policy, one predict per step."""
    sc = task.scenario
    layout = detector_layout(sc, task.criterion)
    sim = ControlledSimulator(sc, [realisation_rng(task.seed_key, i) for i in task.runs],
                              duration=task.duration, detectors_m=layout.positions_m)
    controller = None
    if task.policy is not None:
        controller = as_controller(_policy(task.policy, task.trusted), sc.external.a_max,
                                   sc.external.b_max)
    sim.run(controller=controller)
    rec = sim.recorders
    _, speed = detector_series(rec.det_count, rec.det_vsum)
    flags, times = detect_breakdowns(speed[:, :, layout.breakdown], task.criterion)
    served = served_traffic(
        rec.det_count, rec.det_vsum, rec.traffic, layout.breakdown, layout.downstream,
        vehicles_due_in_observation(sc.q_in, sc.q_on, sim.kp.n_warm, task.duration),
        demand_downstream(sc, task.duration, default_detectors(sc)[-1]))
    rows = []
    for k, run in enumerate(task.runs):
        rows.append({
            "curve": task.curve, "flow_index": task.flow_index, "run": int(run),
            "q_in": sc.q_in, "q_on": sc.q_on, "q_sum": sc.q_sum,
            "av_share_in": sc.share_in, "av_share_on": sc.share_on, "av_model": sc.av_model,
            "seed_key": task.seed_key, "breakdown": bool(flags[k]),
            "breakdown_time_s": None if np.isnan(times[k]) else float(times[k]),
            **{f: _value(served[f][k]) for f in SERVED_FIELDS},
        })
    return rows
