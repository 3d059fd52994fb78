"""Actions of TPACC-OnRamp-v0: the action spaces, their map to requested accelerations and the
checks of what an agent passes in (NaN/inf are errors, continuous actions are clipped)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from tpacc_gym.control.policy import accel_to_action, action_to_accel

__all__ = ["accel_to_action", "action_space", "action_to_accel", "parse_action",
           "parse_actions"]


def action_space(config: dict) -> gym.Space:
    """`Box(-1, 1, (1,))`, or `Discrete(len(discrete_actions))` with action="discrete"."""
    if config["action"] == "continuous":
        return gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
    return gym.spaces.Discrete(len(config["discrete_actions"]))


def parse_action(action, config: dict, space) -> float:
    """The requested acceleration (m/s²) of one action; ValueError for NaN/inf or an invalid
    discrete action. Continuous actions outside [-1, 1] are clipped."""
    if config["action"] == "discrete":
        a = np.asarray(action)
        if a.size != 1 or not np.issubdtype(a.dtype, np.integer) or not (
                0 <= int(a.reshape(-1)[0]) < space.n):
            raise ValueError(f"action = {action!r} is not in {space}")
        return float(config["discrete_actions"][int(a.reshape(-1)[0])])
    a = np.asarray(action).reshape(-1)
    if a.size != 1:
        raise ValueError(f"action must have shape (1,), got {np.shape(action)}")
    value = float(a[0])
    if not math.isfinite(value):
        raise ValueError(f"action = {value!r} must be finite; the state is unchanged")
    return action_to_accel(min(max(value, -1.0), 1.0), config["a_max"], config["b_max"])


def parse_actions(actions, config: dict, space, n: int) -> np.ndarray:
    """Requested accelerations (n,) m/s² of a batch of n actions (as `parse_action` each)."""
    a = np.asarray(actions)
    if a.shape[:1] != (n,):
        raise ValueError(f"actions: got {a.shape[0] if a.ndim else 'a scalar'} for {n} "
                         f"sub-envs")
    if config["action"] == "discrete":
        a = a.reshape(n, -1)
        if a.shape[1] != 1 or not np.issubdtype(a.dtype, np.integer) or (
                a.min() < 0 or a.max() >= space.n):
            raise ValueError(f"actions must be integers in {space}, got {actions!r}")
        return np.asarray(config["discrete_actions"], np.float64)[a[:, 0]]
    a = a.astype(np.float64).reshape(n, -1)
    if a.shape[1] != 1:
        raise ValueError(f"actions must have shape ({n}, 1), got {np.shape(actions)}")
    a = a[:, 0]
    if not np.isfinite(a).all():
        bad = np.flatnonzero(~np.isfinite(a))
        raise ValueError(f"actions of sub-envs {bad.tolist()} are {a[bad].tolist()}: they must "
                         f"be finite; the state is unchanged")
    return action_to_accel(np.clip(a, -1.0, 1.0), config["a_max"], config["b_max"])
