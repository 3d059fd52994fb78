"""`ControlledSimulator`: the core's `BatchSimulator` with its externally controlled vehicles
driven from outside, for every realisation of a batch at once (docs/model.md#external-vehicles).

Each step the external vehicles' observation rows (`external.OBS_FIELDS`, float64 SI) are
gathered, a controller maps them to requested accelerations (m/s²), and the next step puts the
requests through (C2)–(C3). The physics stays in the core; this layer only reads rows and writes
requests.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from tpacc_gym.control.external import N_OBS, apply_external, control_advance, gather_external
from tpacc_gym.core.runner import BatchSimulator
from tpacc_gym.core.scenario import Scenario

# A batched controller: observation rows (K, N_OBS) -> accelerations (K,), m/s².
Controller = Callable[[np.ndarray], np.ndarray]


class ControlledSimulator(BatchSimulator):
    """A `BatchSimulator` whose external vehicles (VTYPE_EXTERNAL) a controller drives."""

    def __init__(self, scenario: Scenario, rngs: Sequence[np.random.Generator], **options):
        super().__init__(scenario, rngs, **options)
        batch = len(rngs)
        self._obs = np.zeros((max(4, batch), N_OBS))
        self._where = np.zeros((max(4, batch), 4), np.int64)
        self._n_ext = 0

    def run(self, progress: Callable[[int], None] | None = None,
            controller: Controller | None = None) -> None:
        """Run to warm-up + duration; progress(n) after each chunk. controller: maps the rows
        (K, N_OBS) of the external vehicles to their accelerations (K,) in m/s², called once per
        step for the whole batch; without it external vehicles keep their last requests."""
        if controller is None:
            super().run(progress)
        else:
            super().run(progress, step=lambda: self.control_step(controller))

    def external_observations(self) -> tuple[np.ndarray, np.ndarray]:
        """Rows (K, N_OBS) float64 of `external.OBS_FIELDS` for every external vehicle of every
        realisation, and where each is (K, 4) int64 [batch, lane, slot, vid]. Views into reused
        buffers: valid until the next step."""
        n = gather_external(self.state, self.kp, self._obs, self._where)
        if n < 0:
            self._obs = np.zeros((2 * -n, N_OBS))
            self._where = np.zeros((2 * -n, 4), np.int64)
            n = gather_external(self.state, self.kp, self._obs, self._where)
        self._n_ext = n
        return self._obs[:n], self._where[:n]

    def _checked_requests(self, accel) -> np.ndarray:
        a = np.asarray(accel, dtype=np.float64).reshape(-1)
        if a.shape[0] != self._n_ext:
            raise ValueError(f"accelerations: got {a.shape[0]} values for {self._n_ext} "
                             f"externally controlled vehicles")
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a))
            raise ValueError(f"accelerations must be finite m/s²; got {a[bad[:5]].tolist()} at "
                             f"rows {bad[:5].tolist()}")
        return a

    def set_external_accelerations(self, accel) -> None:
        """Requested accelerations (m/s²) for the rows of the last `external_observations()`;
        used by the next step. NaN or inf raises ValueError and changes nothing."""
        a = self._checked_requests(accel)
        apply_external(self.state, self._where, a, a.shape[0])

    def step_with_requests(self, accel) -> tuple[np.ndarray, np.ndarray]:
        """Set the requests (m/s²) of the last `external_observations()` rows, advance one step
        and gather again, in one kernel call; returns the new (rows, where) like
        `external_observations()`. NaN or inf raises ValueError and changes nothing."""
        a = self._checked_requests(accel)
        buffers = self.noise_for_one_step()
        self._grow_trajectories(1)
        n = control_advance(self.state, self.kp, buffers, self.recorders, self._all,
                            self._where, a, a.shape[0], self._obs, self._where)
        if n < 0:
            return self.external_observations()
        self._n_ext = n
        return self._obs[:n], self._where[:n]

    def control_step(self, controller: Controller) -> None:
        """One step with the external vehicles driven by `controller` (batched)."""
        obs, _ = self.external_observations()
        if obs.shape[0]:
            self.set_external_accelerations(controller(obs))
        self.advance(1)
