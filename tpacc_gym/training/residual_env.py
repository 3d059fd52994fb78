"""Training a residual policy: a VecEnv wrapper whose actions are corrections to TPACC's.

The model being trained outputs a correction c in [−1, 1] per sub-env; the wrapped env receives
clip(TPACC(obs) + scale · c, −1, 1) (`tpacc_gym.agents.residual.ResidualPolicy.combine`), computed
on the
observation the model saw. SB3 stores c in its buffers, so the model learns the correction only.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from tpacc_gym.agents.residual import ResidualPolicy


class ResidualVecEnv(VecEnvWrapper):
    """See the module docstring. `policy`: the `ResidualPolicy` whose `model` is trained."""

    def __init__(self, venv, policy: ResidualPolicy):
        super().__init__(venv)
        self.policy = policy
        self._obs = None

    def reset(self):
        self._obs = self.venv.reset()
        return self._obs

    def step_async(self, actions) -> None:
        c = self.policy.scale * np.clip(np.asarray(actions, np.float64).reshape(-1), -1, 1)
        self.venv.step_async(self.policy.combine(self._obs, c))

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self._obs = obs
        return obs, rewards, dones, infos
