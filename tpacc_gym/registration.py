"""Registration of TPACC-OnRamp-v0 with gymnasium (idempotent; imports only gymnasium)."""

from __future__ import annotations

ENV_ID = "TPACC-OnRamp-v0"
HIGHWAY_ENV_ID = "TPACC-HighwayMerge-v0"       # highway-env's world (extra `highway`)


def register() -> None:
    """Register TPACC-OnRamp-v0 (single and vector entry points) and TPACC-HighwayMerge-v0;
    no-op for what is already there."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="tpacc_gym.envs.onramp_env:TPACCOnRampEnv",
                     vector_entry_point="tpacc_gym.envs.vector_env:TPACCOnRampVectorEnv")
    if HIGHWAY_ENV_ID not in gym.registry:
        gym.register(id=HIGHWAY_ENV_ID,
                     entry_point="tpacc_gym.envs.highway_merge:TPACCHighwayMergeEnv")
