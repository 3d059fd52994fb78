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


def _numeric(action, what: str, kinds: str, allowed: str) -> np.ndarray:
    """`action` as an array of one of the numpy dtype kinds `kinds`; TypeError naming `what`
    (strings, booleans, complex numbers and None are not actions)."""
    if action is None:
        raise TypeError(f"{what} = None: pass {allowed}")
    a = np.asarray(action)
    if a.dtype.kind not in kinds:
        raise TypeError(f"{what} = {action!r} (dtype {a.dtype}) is not {allowed}")
    return a


def parse_action(action, config: dict, space) -> float:
    """The requested acceleration (m/s²) of one action: a real number of shape (1,) (or a
    scalar) for the continuous space, an integer in [0, n) for the discrete one. TypeError for
    other types and shapes, ValueError for NaN/inf or an invalid discrete action. Continuous
    actions outside [-1, 1] are clipped."""
    if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f" and (
            config["action"] == "continuous"):       # the common case, checked cheaply
        value = float(action[0])
    elif config["action"] == "discrete":
        a = _numeric(action, "action", "iu", f"an integer in {space}")
        if a.size != 1 or a.ndim > 1 or not (0 <= int(a.reshape(-1)[0]) < space.n):
            raise ValueError(f"action = {action!r} is not in {space}")
        return float(config["discrete_actions"][int(a.reshape(-1)[0])])
    else:
        a = _numeric(action, "action", "fiu", "a real number of shape (1,)")
        if a.shape not in ((), (1,)):
            raise ValueError(f"action must have shape (1,), got {a.shape}")
        value = float(a.reshape(-1)[0])
    if not math.isfinite(value):
        raise ValueError(f"action = {value!r} must be finite; the state is unchanged")
    return action_to_accel(min(max(value, -1.0), 1.0), config["a_max"], config["b_max"])


def parse_actions(actions, config: dict, space, n: int) -> np.ndarray:
    """Requested accelerations (n,) m/s² of a batch of n actions, shape (n, 1) or (n,) (as
    `parse_action` each)."""
    discrete = config["action"] == "discrete"
    a = _numeric(actions, "actions", "iu" if discrete else "fiu",
                 f"integers in {space}" if discrete else f"real numbers of shape ({n}, 1)")
    if a.shape[:1] != (n,):
        raise ValueError(f"actions: got {a.shape[0] if a.ndim else 'a scalar'} for {n} "
                         f"sub-envs")
    if a.shape[1:] not in ((), (1,)):
        raise ValueError(f"actions must have shape ({n}, 1), got {a.shape}")
    a = a.reshape(n)
    if discrete:
        if a.min() < 0 or a.max() >= space.n:
            raise ValueError(f"actions must be integers in {space}, got {actions!r}")
        return np.asarray(config["discrete_actions"], np.float64)[a]
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        bad = np.flatnonzero(~np.isfinite(a))
        raise ValueError(f"actions of sub-envs {bad.tolist()} are {a[bad].tolist()}: they must "
                         f"be finite; the state is unchanged")
    return action_to_accel(np.clip(a, -1.0, 1.0), config["a_max"], config["b_max"])
