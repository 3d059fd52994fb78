"""The typed configuration of a training run and the rl-zoo3-format hyperparameter files.

A hyperparameter file (training/hyperparams/<algo>.yml) maps the env id to rl-zoo3's keys:
n_envs, n_timesteps, policy, policy_kwargs (a "dict(...)" string), env_kwargs and the
algorithm's own constructor arguments. Everything is checked before any training starts: an
unknown algorithm, a malformed file, unknown keys, a resume folder without a checkpoint.
"""

from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path

import yaml

from tpacc_gym.core.params import check_number

ENV_ID = "TPACC-OnRamp-v0"
ALGORITHMS = {"ppo": "PPO", "sac": "SAC", "td3": "TD3"}
HYPERPARAMS = Path(__file__).resolve().parent / "hyperparams"
ZOO_KEYS = {"n_envs", "n_timesteps", "policy", "policy_kwargs", "env_kwargs", "normalize"}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run. Steps are env steps (all sub-envs together)."""

    algo: str
    out: Path                                 # the run folder
    seed: int = 0
    total_timesteps: int | None = None        # None: the file's n_timesteps
    hyperparams_file: Path | None = None      # None: training/hyperparams/<algo>.yml
    checkpoint_every: int = 50_000
    eval_every: int = 50_000
    eval_seeds: int = 8
    reward_weights: dict | None = None        # overrides of the env's reward weights
    env_config: dict | None = None            # overrides of the file's env config
    resume: bool = False                      # continue from the newest checkpoint in out

    def __post_init__(self):
        if self.algo not in ALGORITHMS:
            raise ValueError(f"TrainConfig.algo = {self.algo!r} is not one of "
                             f"{sorted(ALGORITHMS)}")
        object.__setattr__(self, "out", Path(self.out))
        check_number("TrainConfig", "seed", self.seed, 0, 2**31 - 1, integer=True)
        if self.total_timesteps is not None:
            check_number("TrainConfig", "total_timesteps", self.total_timesteps, 1, 10**10,
                         integer=True)
        for f in ("checkpoint_every", "eval_every"):
            check_number("TrainConfig", f, getattr(self, f), 1, 10**10, integer=True)
        check_number("TrainConfig", "eval_seeds", self.eval_seeds, 1, 1000, integer=True)

    @property
    def hyperparams_path(self) -> Path:
        return (Path(self.hyperparams_file) if self.hyperparams_file is not None
                else HYPERPARAMS / f"{self.algo}.yml")


def algorithm_class(algo: str):
    """The SB3 class of an algorithm name."""
    import stable_baselines3

    return getattr(stable_baselines3, ALGORITHMS[algo])


def load_hyperparams(path: Path, algo: str) -> dict:
    """The hyperparameters of ENV_ID in an rl-zoo3 file, checked against the algorithm."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"hyperparameter file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"hyperparameter file {path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get(ENV_ID), dict):
        raise ValueError(f"hyperparameter file {path} must map {ENV_ID!r} to its "
                         f"hyperparameters (rl-zoo3 format)")
    hp = dict(data[ENV_ID])
    allowed = set(inspect.signature(algorithm_class(algo).__init__).parameters) - {
        "self", "env", "policy", "seed", "device", "tensorboard_log", "verbose"}
    unknown = sorted(set(hp) - allowed - ZOO_KEYS)
    if unknown:
        raise ValueError(f"hyperparameter file {path}: unknown key(s) {unknown} for "
                         f"{ALGORITHMS[algo]}; allowed: {sorted(allowed | ZOO_KEYS)}")
    if hp.get("normalize"):
        raise ValueError(f"hyperparameter file {path}: normalize is not supported (the "
                         f"observations are already scaled to O(1))")
    hp.pop("normalize", None)
    for key in ("n_envs", "n_timesteps"):
        if key in hp:
            check_number(str(path), key, hp[key], 1, 10**10)
            hp[key] = int(hp[key])
    if isinstance(hp.get("policy_kwargs"), str):
        hp["policy_kwargs"] = _policy_kwargs(hp["policy_kwargs"], path)
    env_kwargs = hp.get("env_kwargs", {}) or {}
    if not isinstance(env_kwargs, dict) or set(env_kwargs) - {"config"}:
        raise ValueError(f"hyperparameter file {path}: env_kwargs may only hold 'config'")
    hp["env_kwargs"] = env_kwargs
    return hp


def _policy_kwargs(text: str, path: Path) -> dict:
    """rl-zoo3's "dict(...)" string, evaluated with only dict and torch.nn in scope."""
    import torch.nn as nn

    try:
        value = eval(text, {"__builtins__": {}}, {"dict": dict, "nn": nn})   # noqa: S307
    except Exception as exc:                                             # noqa: BLE001
        raise ValueError(f"hyperparameter file {path}: policy_kwargs {text!r} does not "
                         f"evaluate: {exc}") from exc
    if not isinstance(value, dict):
        raise ValueError(f"hyperparameter file {path}: policy_kwargs must be a dict")
    return value


def latest_checkpoint(out: Path) -> Path:
    """The newest checkpoint (most steps) of a run folder; FileNotFoundError if none."""
    ckpts = sorted(Path(out).glob("checkpoints/model_*_steps.zip"),
                   key=lambda p: int(p.stem.split("_")[-2]))
    if not ckpts:
        raise FileNotFoundError(f"resume: no checkpoint in {Path(out) / 'checkpoints'} "
                                f"(expected model_<steps>_steps.zip)")
    return ckpts[-1]
