"""What one fleet agent sees and does (the same as TPACC-OnRamp-v0's default layout), shared by
the PettingZoo env and `FleetVecEnv` (this module needs neither PettingZoo nor SB3)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tpacc_gym.control import observation as obs_layout
from tpacc_gym.control.policy import DEFAULT_LAYOUT, action_to_accel, observations_from_rows


def observation_space() -> gym.spaces.Box:
    """One agent's observation space (the default layout of TPACC-OnRamp-v0)."""
    low, high = obs_layout.bounds(*DEFAULT_LAYOUT)
    return gym.spaces.Box(low, high, dtype=np.float32)


def action_space() -> gym.spaces.Box:
    """One agent's action space."""
    return gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


def observations(rows: np.ndarray) -> np.ndarray:
    """Observations (K, F) float32 of control rows (K, N_OBS), as TPACC-OnRamp-v0 builds them."""
    return observations_from_rows(rows).astype(np.float32)


def accelerations(actions: np.ndarray, config: dict) -> np.ndarray:
    """Accelerations (K,) m/s² of actions (K,) in [-1, 1] (clipped); ValueError on NaN/inf."""
    a = np.asarray(actions, np.float64).reshape(-1)
    if not np.isfinite(a).all():
        bad = np.flatnonzero(~np.isfinite(a))[:5]
        raise ValueError(f"actions must be finite numbers in [-1, 1]; got {a[bad].tolist()}")
    return action_to_accel(np.clip(a, -1.0, 1.0), config["a_max"], config["b_max"])
