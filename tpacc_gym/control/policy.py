"""The policy protocol shared by the core side (scenario runs, string-stability probes, sweeps)
and `tpacc_gym/agents/`: stable-baselines3's `predict`, batched, on the env's observation layout.

A policy maps observations (K, F) of the layout `control.observation` (by default one frame
without the follower: `DEFAULT_LAYOUT`) to actions (K, 1) in [-1, 1], which map linearly to
accelerations in [-b_max, a_max] m/s² (`action_to_accel`). `PolicyController` turns a policy into
the core's batched controller (control rows (K, N_OBS) -> accelerations (K,)), so one `predict`
drives every externally controlled vehicle of every realisation in a step.

The observations handed to a policy here are float64 (scaled by powers of two, so a policy that
multiplies back gets the control row exactly); the env hands out float32.
"""

from __future__ import annotations

import functools
from typing import Any, Protocol, runtime_checkable

import numpy as np

from tpacc_gym.control import observation as obs_layout
from tpacc_gym.control.episode import frames_from_rows
from tpacc_gym.control.external import N_OBS

# The observation layout a policy driving vehicles in traffic sees: (follower, frames).
DEFAULT_LAYOUT = (False, 1)


@runtime_checkable
class Policy(Protocol):
    """stable-baselines3's prediction interface, batched over the first axis."""

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        ...


def action_to_accel(action, a_max: float, b_max: float):
    """Linear map of actions in [-1, 1] to accelerations in [-b_max, a_max] m/s² (scalar or
    array; the ends map exactly to -b_max and a_max)."""
    if type(action) is float or np.ndim(action) == 0:
        return -b_max + (float(action) + 1.0) * 0.5 * (a_max + b_max)
    return -b_max + (np.asarray(action, np.float64) + 1.0) * 0.5 * (a_max + b_max)


def accel_to_action(accel, a_max: float, b_max: float):
    """Inverse of `action_to_accel` (not clipped); scalar or array."""
    if np.ndim(accel) == 0:
        return 2.0 * (float(accel) + b_max) / (a_max + b_max) - 1.0
    return 2.0 * (np.asarray(accel, np.float64) + b_max) / (a_max + b_max) - 1.0


@functools.lru_cache(maxsize=2)
def _plan(follower: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`control.observation.plan` of a layout (computed once)."""
    return obs_layout.plan(follower)


def observations_from_rows(rows: np.ndarray, follower: bool = DEFAULT_LAYOUT[0],
                           followers=None) -> np.ndarray:
    """Observations (K, F) float64 of one frame from control rows (K, N_OBS), built by the
    env's own builder (`control.episode.frame_from_row`), without the float32 cast.
    follower: the layout with the vehicle behind; then followers = (gap m, speed m/s, present)
    arrays (K,) of that vehicle, which a control row does not carry."""
    rows = np.ascontiguousarray(rows, np.float64)
    if rows.ndim != 2 or rows.shape[1] != N_OBS:
        raise ValueError(f"observations_from_rows: rows must have shape (K, {N_OBS}); got "
                         f"{rows.shape}")
    k = rows.shape[0]
    if follower and followers is None:
        raise ValueError("observations_from_rows: the follower layout needs followers = (gap, "
                         "speed, present) of the vehicle behind each row")
    gap, v, has = followers if follower else (np.zeros(k), np.zeros(k), np.zeros(k, np.bool_))
    src, scale, low, high = _plan(bool(follower))
    out = np.empty((k, src.size), np.float64)
    frames_from_rows(rows, np.asarray(gap, np.float64), np.asarray(v, np.float64),
                     np.asarray(has, np.bool_), src, scale, low, high, out)
    return out


def expected_shape() -> tuple[int]:
    """Shape of one observation of the default layout."""
    return (len(obs_layout.feature_names(*DEFAULT_LAYOUT)),)


def check_policy(policy, where: str = "policy") -> None:
    """TypeError unless `policy` has `predict`; ValueError if it declares an observation or
    action space that does not fit the default layout / Box(-1, 1, (1,))."""
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(f"{where}: {policy!r} has no predict(observation, state, "
                        f"episode_start, deterministic) method")
    space = getattr(policy, "observation_space", None)
    shape = getattr(space, "shape", None)
    if space is not None and tuple(shape or ()) != expected_shape():
        raise ValueError(f"{where}: its observation space has shape {shape}, the layout "
                         f"{obs_layout.feature_names(*DEFAULT_LAYOUT)} has "
                         f"{expected_shape()}")
    act = getattr(policy, "action_space", None)
    if act is not None and tuple(getattr(act, "shape", None) or ()) != (1,):
        raise ValueError(f"{where}: its action space {act} is not Box(-1, 1, (1,))")


class PolicyController:
    """A policy as the core's batched controller: rows (K, N_OBS) -> accelerations (K,) m/s²,
    one `predict` per call. Actions outside [-1, 1] are clipped, NaN/inf are errors."""

    def __init__(self, policy, a_max: float = 3.0, b_max: float = 3.0):
        check_policy(policy)
        self.policy, self.a_max, self.b_max = policy, float(a_max), float(b_max)
        self.__name__ = getattr(policy, "name", type(policy).__name__)

    def __call__(self, rows: np.ndarray) -> np.ndarray:
        rows = np.asarray(rows)
        if rows.ndim != 2 or rows.shape[1] != N_OBS:
            raise ValueError(f"PolicyController: rows must have shape (K, {N_OBS})")
        if rows.shape[0] == 0:
            return np.zeros(0)
        actions, _ = self.policy.predict(observations_from_rows(rows), deterministic=True)
        a = np.asarray(actions, np.float64).reshape(rows.shape[0], -1)[:, 0]
        if not np.isfinite(a).all():
            raise ValueError(f"PolicyController: {self.__name__} returned non-finite actions")
        return action_to_accel(np.clip(a, -1.0, 1.0), self.a_max, self.b_max)


def as_controller(controller, a_max: float, b_max: float):
    """A policy (has `predict`) as a `PolicyController` with the limits [-b_max, a_max] m/s²;
    a plain batched controller (callable rows -> accelerations) or None as it is."""
    if controller is not None and callable(getattr(controller, "predict", None)):
        return PolicyController(controller, a_max, b_max)
    return controller
