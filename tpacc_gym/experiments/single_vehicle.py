"""One automated vehicle in human traffic (seed paper Fig. 3 b-g): does its passage of the merge
trigger a breakdown that the same traffic without it does not have?

At the start of the observation, the main-road human driver nearest to `x_on + offset` becomes an
ACC or TPACC vehicle. Every vehicle draws its noise whatever its type (docs/model.md), so the run
without the conversion, with the same seed, is an exact control: the humans see the same random
numbers, and any difference comes from that one vehicle.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.runner import BatchSimulator
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import AV_MODELS, MAIN
from tpacc_gym.metrics.breakdown import DEFAULT_CRITERION, BreakdownCriterion, detect_breakdowns
from tpacc_gym.metrics.detectors import detector_layout, detector_series


@dataclasses.dataclass(frozen=True)
class SingleVehicleRuns:
    """Per seed: the converted vehicle's id, breakdown flags and times (s, NaN = none) with
    the vehicle ("treated") and without it ("control")."""

    model: str
    seeds: np.ndarray
    vids: np.ndarray
    treated: np.ndarray
    treated_time: np.ndarray
    control: np.ndarray
    control_time: np.ndarray

    @property
    def triggered(self) -> np.ndarray:
        """Seeds whose breakdown happens only with the vehicle (bool per seed)."""
        return self.treated & ~self.control

    def summary(self) -> dict:
        n = self.seeds.size
        return {"model": self.model, "seeds": int(n),
                "breakdown_with_vehicle": int(self.treated.sum()),
                "breakdown_without_vehicle": int(self.control.sum()),
                "triggered_by_vehicle": int(self.triggered.sum()),
                "fraction_triggered": float(self.triggered.sum() / n)}


def _batch(scenario: Scenario, seed_key: int, seeds, duration: int, criterion, model,
           offset_m: float, trajectories: bool):
    layout = detector_layout(scenario, criterion)
    sim = BatchSimulator(scenario, [realisation_rng(seed_key, int(s)) for s in seeds],
                         duration=duration, detectors_m=layout.positions_m, map_dt=10,
                         map_dx_m=50.0, trajectories=trajectories)
    sim.advance(scenario.warmup_steps)
    vids = np.full(len(seeds), -1)
    target = round((scenario.road.x_on + offset_m) * 100)
    for b in range(len(seeds)):
        st = sim.state
        lo, n = int(st.head[b, MAIN]), int(st.count[b, MAIN])
        k = lo + int(np.argmin(np.abs(st.x[b, MAIN, lo: lo + n] - target)))
        vids[b] = st.vid[b, MAIN, k]
        if model is not None:
            sim.set_vehicle_type(b, int(vids[b]), AV_MODELS[model])
    sim.run()
    _, speed = detector_series(sim.recorders.det_count, sim.recorders.det_vsum)
    flags, times = detect_breakdowns(speed[:, :, layout.breakdown], criterion)
    return sim, vids, flags, times


def single_vehicle_runs(scenario: Scenario, model: str, seeds, *, seed_key: int = 0,
                        duration: int = 900, offset_m: float = -2000.0,
                        criterion: BreakdownCriterion = DEFAULT_CRITERION) -> SingleVehicleRuns:
    """Breakdowns with one `model` vehicle ("acc" or "tpacc") starting at x_on + offset_m, and
    without it, for each seed (realisation index of `seed_key`); scenario: human-only traffic."""
    if model not in ("acc", "tpacc"):
        raise ValueError(f"single_vehicle_runs: model = {model!r} is not one of "
                         f"['acc', 'tpacc']")
    seeds = np.asarray(list(seeds), int)
    _, vids, treated, t_time = _batch(scenario, seed_key, seeds, duration, criterion, model,
                                      offset_m, False)
    _, _, control, c_time = _batch(scenario, seed_key, seeds, duration, criterion, None,
                                   offset_m, False)
    return SingleVehicleRuns(model=model, seeds=seeds, vids=vids, treated=treated,
                             treated_time=t_time, control=control, control_time=c_time)


def single_vehicle_run(scenario: Scenario, model: str | None, seed: int, *, seed_key: int = 0,
                       duration: int = 900, offset_m: float = -2000.0):
    """One seed with trajectories and speed map: (BatchSimulator, converted vehicle id)."""
    sim, vids, _, _ = _batch(scenario, seed_key, [seed], duration, DEFAULT_CRITERION, model,
                             offset_m, True)
    return sim, int(vids[0])
