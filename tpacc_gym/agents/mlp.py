"""A deterministic MLP actor stored as plain arrays (.npz): the format models trained outside
stable-baselines3 (RLlib: `tpacc_gym.training.rllib_fleet`) are exported to, so that the leaderboard
scores them through the same observation/action contract (the default observation layout of
`tpacc_gym.control.observation`, one action in [-1, 1]).

An .npz file holds W0, b0, W1, b1, ... (layer k maps x to x @ W_k.T + b_k; `activation` between
layers, none after the last) and `meta`, a JSON string: {"format": "tpacc-mlp-1",
"activation": "tanh" | "relu", "source": ...}. It is read with numpy's allow_pickle=False, so
loading one runs no code (unlike an SB3 zip, docs/security.md).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tpacc_gym.control.policy import check_policy, expected_shape

FORMAT = "tpacc-mlp-1"
ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}


class MLPPolicy:
    """y = clip(W_n f(... f(W_0 x + b_0) ...) + b_n, -1, 1) per observation row."""

    def __init__(self, weights: list[tuple[np.ndarray, np.ndarray]], activation: str = "tanh",
                 name: str = "mlp", source: str = ""):
        import gymnasium as gym

        if activation not in ACTIVATIONS:
            raise ValueError(f"MLPPolicy.activation = {activation!r} is not one of "
                             f"{sorted(ACTIVATIONS)}")
        check_layers(weights, name)
        self.weights = [(np.asarray(w, np.float64), np.asarray(b, np.float64))
                        for w, b in weights]
        self.activation, self.name, self.source = activation, name, source
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, expected_shape(), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        x = np.asarray(observation, np.float64)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        f = ACTIVATIONS[self.activation]
        for k, (w, b) in enumerate(self.weights):
            x = x @ w.T + b
            if k < len(self.weights) - 1:
                x = f(x)
        action = np.clip(x, -1.0, 1.0).astype(np.float32)
        return (action[0] if single else action), state

    def __repr__(self) -> str:
        return f"MLPPolicy({self.name!r}, {len(self.weights)} layers)"


def check_layers(weights, where: str) -> None:
    """ValueError unless the layers chain from the observation size to one action."""
    if not weights:
        raise ValueError(f"{where}: no layers")
    n_in = expected_shape()[0]
    for k, (w, b) in enumerate(weights):
        w, b = np.asarray(w), np.asarray(b)
        if w.ndim != 2 or w.shape[1] != n_in or b.shape != (w.shape[0],):
            raise ValueError(f"{where}: layer {k} has W {w.shape} and b {b.shape}; expected W "
                             f"(n, {n_in}) and b (n,)")
        if not (np.isfinite(w).all() and np.isfinite(b).all()):
            raise ValueError(f"{where}: layer {k} holds NaN or inf")
        n_in = w.shape[0]
    if n_in != 1:
        raise ValueError(f"{where}: the last layer has {n_in} outputs; expected 1 (the action)")


def save_mlp(path, weights, activation: str = "tanh", source: str = "") -> Path:
    """Write layers [(W, b), ...] as an .npz actor (checked first); returns the path."""
    path = Path(path)
    check_layers(weights, f"save_mlp: {path}")
    arrays = {}
    for k, (w, b) in enumerate(weights):
        arrays[f"W{k}"], arrays[f"b{k}"] = np.asarray(w, np.float32), np.asarray(b, np.float32)
    meta = json.dumps({"format": FORMAT, "activation": activation, "source": source})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, meta=np.array(meta), **arrays)
    tmp.replace(path)
    return path


def load_mlp(path) -> MLPPolicy:
    """The MLPPolicy of an .npz actor; ValueError naming the file if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"load_policy: model file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            n = sum(1 for k in z.files if k.startswith("W"))
            weights = [(z[f"W{k}"], z[f"b{k}"]) for k in range(n)]
    except (KeyError, ValueError, OSError, EOFError) as exc:
        raise ValueError(f"load_policy: {path} is not an MLP actor (.npz with W0, b0, ... and "
                         f"meta): {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"load_policy: {path}: meta format is not {FORMAT!r}")
    name = f"{path.parent.name}/{path.stem}" if path.parent.name else path.stem
    policy = MLPPolicy(weights, meta.get("activation", "tanh"), name=name,
                       source=str(meta.get("source", "")))
    check_policy(policy, where=f"load_policy: {path}")
    return policy
