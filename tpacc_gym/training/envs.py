"""The envs a training run can use, one spec each: the key in the hyperparameter files, the
env_kwargs a file may set, how its config is checked and how its SB3 `VecEnv` is built.

`train`, `throughput`, the clone's data collection and the study all go through
`TRAIN_ENVS[name]`, so an env is added here and nowhere else.
- `"onramp"`: `TPACC-OnRamp-v0`, one ego per sub-env, the native vector env under
  `VecMonitor`.
- `"fleet"`: `FleetVecEnv`, one slot per automated vehicle over several roads, one shared
  policy. It keeps its own episode statistics (no `VecMonitor`), and the AVs that find no
  slot are driven by the same policy (`driver`).
Envs are imported when a spec builds one, so this module imports without SB3.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable


def _onramp_defaults() -> tuple[dict, Callable]:
    from tpacc_gym.envs import default_config
    from tpacc_gym.envs.config import merge_config

    return default_config(), merge_config


def _fleet_defaults() -> tuple[dict, Callable]:
    from tpacc_gym.envs.fleet.config import default_config, merge_config

    return default_config(), merge_config


def _onramp_vec_env(config: dict, seed: int, n_envs: int, **_):
    from tpacc_gym.envs.sb3 import TPACCOnRampSB3VecEnv

    return TPACCOnRampSB3VecEnv(num_envs=n_envs, config=config, seed=seed)


def _fleet_vec_env(config: dict, seed: int, n_envs: int, **env_kwargs):
    from tpacc_gym.envs.fleet import FleetVecEnv

    return FleetVecEnv(config=config, seed=seed, **env_kwargs)   # n_envs: roads x slots


@dataclasses.dataclass(frozen=True)
class TrainEnv:
    """One env a run can train on.

    `zoo_id`: its key in the rl-zoo3-format hyperparameter files; `env_kwargs`: the
    env_kwargs those files may set; `monitored`: SB3's `VecMonitor` keeps its episode
    statistics; `has_driver`: the env drives vehicles outside SB3's slots with a policy that
    must be the one being trained; `file_suffix`: the default hyperparameter file is
    `<algo><file_suffix>.yml`; `logger`: the name of its TensorBoard callback in
    `tpacc_gym.training.callbacks`."""

    name: str
    zoo_id: str
    env_kwargs: frozenset
    monitored: bool
    has_driver: bool
    file_suffix: str
    logger: str
    defaults: Callable[[], tuple[dict, Callable]]
    vec_env: Callable

    def check_config(self, env_config: dict) -> None:
        """Merge `env_config` over the env's defaults: ValueError naming a bad key or value."""
        defaults, merge = self.defaults()
        merge(defaults, env_config)

    def make_vec_env(self, config: dict, seed: int, n_envs: int, env_kwargs: dict):
        """The env SB3 trains on (before `VecMonitor`): `n_envs` sub-envs (onramp) or the
        file's roads and slots (fleet), seeded with `seed`."""
        return self.vec_env(config, seed, n_envs, **env_kwargs)

    def wrap(self, venv):
        """`venv` as SB3 sees it: under `VecMonitor` unless the env keeps its own episode
        statistics."""
        if not self.monitored:
            return venv
        from stable_baselines3.common.vec_env import VecMonitor

        return VecMonitor(venv)


TRAIN_ENVS = {
    "onramp": TrainEnv("onramp", "TPACC-OnRamp-v0", frozenset({"config"}), monitored=True,
                       has_driver=False, file_suffix="", logger="TrafficLogger",
                       defaults=_onramp_defaults, vec_env=_onramp_vec_env),
    # "TPACC-Fleet-v0" is no Gymnasium id: rl-zoo3 cannot build the fleet env.
    "fleet": TrainEnv("fleet", "TPACC-Fleet-v0",
                      frozenset({"config", "n_roads", "slots_per_road"}), monitored=False,
                      has_driver=True, file_suffix="_fleet", logger="FleetLogger",
                      defaults=_fleet_defaults, vec_env=_fleet_vec_env),
}
