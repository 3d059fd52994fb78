"""The fleet env: a share γ of the traffic are automated vehicles, all driven by one shared
policy (`parallel_env`: PettingZoo `ParallelEnv`, one road; `FleetVecEnv`: stable-baselines3
`VecEnv`, one slot per AV over many roads). Both need an extra: "fleet" (PettingZoo) and
"train" (stable-baselines3); importing this package needs neither until a name is used.
"""

from __future__ import annotations

from tpacc_gym.envs.fleet.config import PRESETS, default_config, merge_config, preset_config

__all__ = ["PRESETS", "FleetParallelEnv", "FleetVecEnv", "default_config", "merge_config",
           "parallel_env", "preset_config"]


def __getattr__(name: str):
    from tpacc_gym.extras import require

    if name in ("parallel_env", "FleetParallelEnv"):
        require("pettingzoo", "fleet", "the fleet env's ParallelEnv")
        from tpacc_gym.envs.fleet import parallel

        return getattr(parallel, name)
    if name == "FleetVecEnv":
        require("stable_baselines3", "train", "FleetVecEnv")
        from tpacc_gym.envs.fleet.sb3 import FleetVecEnv

        return FleetVecEnv
    raise AttributeError(f"module 'tpacc_gym.envs.fleet' has no attribute {name!r}")
