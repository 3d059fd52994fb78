"""A structured car-following law of a few parameters: the safe-speed law plus terms that
TPACC, ACC and a merge-aware driver use. The policy search (`tpacc_gym.training.policy_search`)
tunes it; it is stored as plain arrays (.npz, format "tpacc-law-1"), read without unpickling.

a = k_safe (v_s − v − margin) + k_dv (v_ℓ − v) + k_gap (g − tau v) / 10 m
    + in_merge · has_other · (k_merge + k_merge_dx · dx_other / 100 m + k_merge_dv (v_other − v))
    + k_lead_accel (v_ℓ − v_ℓ,1)

in m/s² (speeds m/s, gap g m, τ = 1 s per step), clipped to [−3, 3] m/s². v_s is the safe
speed (A7) that caps the next speed, v_ℓ,1 the leader's speed one step ago, dx_other and
v_other the nearest vehicle on the other lane, in_merge whether the vehicle is in the merging
region. With k_safe = 1 and every other gain 0 it is `SafeSpeedPolicy(margin)`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tpacc_gym.agents.baselines import ACTION_LIMITS, _rows
from tpacc_gym.control import observation as obs_layout
from tpacc_gym.control.policy import (
    DEFAULT_LAYOUT,
    accel_to_action,
    check_policy,
    expected_shape,
)

FORMAT = "tpacc-law-1"
PARAMS = ("margin", "k_safe", "k_dv", "k_gap", "tau", "k_merge", "k_merge_dx", "k_merge_dv",
          "k_lead_accel")
# The safe-speed law (the search's start): k_safe 1, margin 0.01 m/s, tau 1 s, the rest 0.
SAFE_SPEED_START = {"margin": 0.01, "k_safe": 1.0, "k_dv": 0.0, "k_gap": 0.0, "tau": 1.0,
                    "k_merge": 0.0, "k_merge_dx": 0.0, "k_merge_dv": 0.0, "k_lead_accel": 0.0}
# Typical size of each parameter (the search's initial step per parameter, in its units).
PARAM_SCALES = {"margin": 0.2, "k_safe": 0.3, "k_dv": 0.3, "k_gap": 0.3, "tau": 0.5,
                "k_merge": 0.5, "k_merge_dx": 0.5, "k_merge_dv": 0.3, "k_lead_accel": 0.3}
_NAMES = obs_layout.feature_names(*DEFAULT_LAYOUT)
_SCALE = {f[0]: f[2] for f in obs_layout.layout(DEFAULT_LAYOUT[0])}
_COL = {n: _NAMES.index(n) for n in ("v", "v_leader", "gap", "v_safe", "v_leader_lag1",
                                     "in_merge", "other_dx", "other_v", "has_other")}


class LawPolicy:
    """The law above with `params` (a dict of every name of `PARAMS`, finite floats)."""

    native_model = None

    def __init__(self, params: dict, name: str = "law", source: str = ""):
        import gymnasium as gym

        missing = sorted(set(PARAMS) - set(params))
        extra = sorted(set(params) - set(PARAMS))
        if missing or extra:
            raise ValueError(f"LawPolicy.params: missing {missing}, unknown {extra}; expected "
                             f"{list(PARAMS)}")
        values = {k: float(params[k]) for k in PARAMS}
        bad = [k for k, v in values.items() if not np.isfinite(v)]
        if bad:
            raise ValueError(f"LawPolicy.params: {bad} not finite")
        self.params, self.name, self.source = values, name, source
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, expected_shape(), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def accelerations(self, observation) -> np.ndarray:
        """The law's accelerations (m/s², clipped to ±3) of observations (K, F)."""
        obs, _ = _rows(observation)
        x = {n: obs[:, c] * _SCALE[n] for n, c in _COL.items()}
        p = self.params
        merge = x["in_merge"] * x["has_other"] * (
            p["k_merge"] + p["k_merge_dx"] * x["other_dx"] / 100.0
            + p["k_merge_dv"] * (x["other_v"] - x["v"]))
        a = (p["k_safe"] * (x["v_safe"] - x["v"] - p["margin"])
             + p["k_dv"] * (x["v_leader"] - x["v"])
             + p["k_gap"] * (x["gap"] - p["tau"] * x["v"]) / 10.0
             + merge + p["k_lead_accel"] * (x["v_leader"] - x["v_leader_lag1"]))
        return np.clip(a, -ACTION_LIMITS.b_max, ACTION_LIMITS.a_max)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """Actions (K, 1) float64, as the baseline laws give them: the safe-speed law's requests
        lie on the core's 0.01 m/s² grid, and a float32 action rounds some of them one grid step
        down (the law at its start then drives like a margin of 0.02 m/s on those steps)."""
        batched = np.ndim(observation) == 2
        actions = accel_to_action(self.accelerations(observation), ACTION_LIMITS.a_max,
                                  ACTION_LIMITS.b_max)
        actions = np.clip(actions, -1.0, 1.0).reshape(-1, 1)
        return (actions if batched else actions[0]), state

    def __repr__(self) -> str:
        return f"LawPolicy({self.name!r})"


def save_law(path, params: dict, source: str = "") -> Path:
    """Write a law as .npz (plain arrays and a JSON meta); returns the path."""
    LawPolicy(params)                                      # checked first
    path = Path(path)
    meta = json.dumps({"format": FORMAT, "params": {k: float(params[k]) for k in PARAMS},
                       "source": source})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, meta=np.array(meta), values=np.array([params[k] for k in PARAMS], float))
    tmp.replace(path)
    return path


def npz_format(path) -> str | None:
    """The meta format of an .npz policy file (None if it has no readable meta)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return json.loads(str(z["meta"])).get("format")
    except (KeyError, ValueError, OSError, EOFError, AttributeError):
        return None


def load_law(path) -> LawPolicy:
    """The LawPolicy of a "tpacc-law-1" .npz; ValueError naming the file otherwise."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
    except (KeyError, ValueError, OSError, EOFError) as exc:
        raise ValueError(f"load_policy: {path} is not a law file: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"load_policy: {path}: meta format is not {FORMAT!r}")
    name = f"{path.parent.name}/{path.stem}" if path.parent.name else path.stem
    try:
        policy = LawPolicy(meta.get("params") or {}, name=name,
                           source=str(meta.get("source", "")))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"load_policy: {path}: {exc}") from None
    check_policy(policy, where=f"load_policy: {path}")
    return policy
