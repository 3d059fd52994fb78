"""The ego's observation: named layout, scales and bounds, shared by the env and `agents/`.

Built from the external-control row of the ego (`tpacc_gym.core.control.OBS_FIELDS`, float64 SI)
by dividing by fixed scales and clipping to finite bounds; float32. Scales are powers of two so
that an agent that multiplies back gets the float64 value exactly (before the float32 cast).
"""

from __future__ import annotations

import numpy as np

from tpacc_gym.core.control import OBS_INDEX
from tpacc_gym.core.state import HISTORY_STEPS

SPEED_SCALE = 32.0      # m/s per unit
GAP_SCALE = 128.0       # m per unit
POS_SCALE = 1024.0      # m per unit

# (name, source field of the control row or a derived quantity, scale, low, high)
BASE_FEATURES = (
    ("v", "v", SPEED_SCALE, 0.0, 2.0),
    ("v_leader", "v_leader", SPEED_SCALE, 0.0, 2.0),
    ("gap", "gap", GAP_SCALE, -1.0, 4.0),
    ("dv", "dv", SPEED_SCALE, -2.0, 2.0),
) + tuple((f"v_leader_lag{k}", f"v_leader_lag{k}", SPEED_SCALE, 0.0, 2.0)
          for k in range(1, HISTORY_STEPS)) + (
    ("v_safe", "v_safe", SPEED_SCALE, 0.0, 2.0),
    ("x_rel_merge", "x_rel_merge", POS_SCALE, -8.0, 8.0),
    ("in_merge", "in_merge", 1.0, 0.0, 1.0),
    ("other_dx", "other_dx", GAP_SCALE, -4.0, 4.0),
    ("other_v", "other_v", SPEED_SCALE, 0.0, 2.0),
    ("has_other", "has_other", 1.0, 0.0, 1.0),
)
FOLLOWER_FEATURES = (
    ("follower_gap", "follower_gap", GAP_SCALE, -1.0, 4.0),
    ("follower_v", "follower_v", SPEED_SCALE, 0.0, 2.0),
    ("has_follower", "has_follower", 1.0, 0.0, 1.0),
)


def layout(follower: bool) -> tuple:
    """The feature tuples of one frame."""
    return BASE_FEATURES + (FOLLOWER_FEATURES if follower else ())


def feature_names(follower: bool, frames: int) -> tuple[str, ...]:
    """Names of the observation vector's entries, oldest frame first when stacked."""
    one = tuple(f[0] for f in layout(follower))
    if frames == 1:
        return one
    return tuple(f"{n}@t-{frames - 1 - k}" for k in range(frames) for n in one)


def bounds(follower: bool, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 arrays of the observation vector."""
    feats = layout(follower)
    low = np.tile(np.array([f[3] for f in feats], np.float32), frames)
    high = np.tile(np.array([f[4] for f in feats], np.float32), frames)
    return low, high


def _plan(follower: bool):
    """Source columns of the control row (or -1: dv, -2.. follower terms), scales, bounds."""
    feats = layout(follower)
    extra = {"dv": -1, "follower_gap": -2, "follower_v": -3, "has_follower": -4}
    src = np.array([OBS_INDEX.get(f[1], extra.get(f[1], 0)) for f in feats])
    return (src, np.array([f[2] for f in feats]), np.array([f[3] for f in feats]),
            np.array([f[4] for f in feats]))


_PLANS = {False: _plan(False), True: _plan(True)}


def frame(row: np.ndarray, follower_state: tuple[float, float, bool] | None,
          follower: bool) -> np.ndarray:
    """One frame (float32) from the ego's control row and (gap m, speed m/s, exists)."""
    src, scale, low, high = _PLANS[follower]
    values = row[np.maximum(src, 0)].astype(np.float64)
    values[src == -1] = row[OBS_INDEX["v_leader"]] - row[OBS_INDEX["v"]]
    if follower:
        gap, v, exists = follower_state if follower_state is not None else (0.0, 0.0, False)
        values[src == -2] = gap if exists else 0.0
        values[src == -3] = v if exists else 0.0
        values[src == -4] = 1.0 if exists else 0.0
    return np.clip(values / scale, low, high).astype(np.float32)
