"""Gymnasium adapters: TPACC-OnRamp-v0 (single env).

Registered on `import tpacc_gym` (idempotently); usable as "tpacc_gym:TPACC-OnRamp-v0" from a
spawned process, where gymnasium imports the package first.
"""

from tpacc_gym.envs.config import REWARD_TERMS, default_config
from tpacc_gym.envs.onramp_env import TPACCOnRampEnv, accel_to_action, action_to_accel

ENV_ID = "TPACC-OnRamp-v0"


def register() -> None:
    """Register TPACC-OnRamp-v0 with gymnasium (no-op if already registered)."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="tpacc_gym.envs.onramp_env:TPACCOnRampEnv")


__all__ = ["ENV_ID", "REWARD_TERMS", "TPACCOnRampEnv", "accel_to_action", "action_to_accel",
           "default_config", "register"]
