"""The ego's observation: named layout, scales and bounds, shared by the env and
`tpacc_gym/agents/`.

Built from the external-control row of the ego (`tpacc_gym.control.external.OBS_FIELDS`, float64 SI)
by dividing by fixed scales and clipping to finite bounds; float32. Scales are powers of two so
that an agent that multiplies back gets the float64 value exactly (before the float32 cast).
"""

from __future__ import annotations

import numpy as np

from tpacc_gym.control.episode import SRC_DV, SRC_FOLLOWER_GAP, SRC_FOLLOWER_V, SRC_HAS_FOLLOWER
from tpacc_gym.control.external import OBS_INDEX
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


def plan(follower: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(source, scale, low, high) of each feature of one frame, for the core's ego kernels:
    the source is a column of the control row or one of `control.episode.SRC_*`."""
    feats = layout(follower)
    extra = {"dv": SRC_DV, "follower_gap": SRC_FOLLOWER_GAP, "follower_v": SRC_FOLLOWER_V,
             "has_follower": SRC_HAS_FOLLOWER}
    src = np.array([OBS_INDEX[f[1]] if f[1] in OBS_INDEX else extra[f[1]] for f in feats],
                   np.int64)
    return (src, np.array([f[2] for f in feats], np.float64),
            np.array([f[3] for f in feats], np.float64), np.array([f[4] for f in feats],
                                                                  np.float64))
