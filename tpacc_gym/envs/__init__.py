"""Gymnasium adapters: TPACC-OnRamp-v0 (single env and native vector env).

Registered on `import tpacc_gym` (idempotently); usable as "tpacc_gym:TPACC-OnRamp-v0" from a
spawned process, where gymnasium imports the package first.
"""

from tpacc_gym.envs.actions import accel_to_action, action_to_accel
from tpacc_gym.envs.config import REWARD_TERMS, default_config
from tpacc_gym.envs.onramp_env import TPACCOnRampEnv
from tpacc_gym.envs.vector_env import TPACCOnRampVectorEnv
from tpacc_gym.registration import ENV_ID, register

__all__ = ["ENV_ID", "REWARD_TERMS", "TPACCOnRampEnv", "TPACCOnRampVectorEnv",
           "accel_to_action", "action_to_accel", "default_config", "register"]
