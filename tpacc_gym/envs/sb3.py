"""Bridge from the native vector env to stable-baselines3's `VecEnv` (imports SB3).

SB3 resets finished sub-envs itself and expects the last observation of an ended episode in
`infos[i]["terminal_observation"]` and `infos[i]["TimeLimit.truncated"]` for truncations; the
native vector env's SAME_STEP autoreset gives exactly that information.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from tpacc_gym.envs.vector_env import TPACCOnRampVectorEnv


class OneObjectVecEnv(VecEnv):
    """An SB3 VecEnv whose sub-envs are slots of one object (`_target()`), not env objects of
    their own: attributes are read from and written to that object for every index, and
    per-sub-env methods do not exist."""

    def _target(self):
        return self

    def get_attr(self, attr_name, indices=None):
        return [getattr(self._target(), attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self._target(), attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise NotImplementedError(f"{type(self).__name__} has no per-sub-env objects")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._indices(indices)]

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices


class TPACCOnRampSB3VecEnv(OneObjectVecEnv):
    """`TPACCOnRampVectorEnv` as an SB3 VecEnv (one kernel call per step for all sub-envs)."""

    def __init__(self, num_envs: int = 1, config: dict | None = None, seed: int | None = None):
        self.venv = TPACCOnRampVectorEnv(num_envs=num_envs, config=config)
        super().__init__(num_envs, self.venv.single_observation_space,
                         self.venv.single_action_space)
        self._seed = seed
        self._actions = None

    def reset(self) -> np.ndarray:
        obs, _ = self.venv.reset(seed=self._seed)
        self._seed = None
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)
        if self._actions.ndim == 1 and self.venv.config["action"] == "continuous":
            self._actions = self._actions.reshape(-1, 1)

    def step_wait(self):
        obs, rewards, terms, truncs, _ = self.venv.step(self._actions)
        dones = terms | truncs
        out = []
        for i in range(self.num_envs):
            if dones[i]:                  # the last step's info, as SB3 expects
                info = dict(self.venv.final_infos[i])
                info["terminal_observation"] = self.venv.final_obs[i]
                info["TimeLimit.truncated"] = bool(truncs[i] and not terms[i])
            else:
                info = self.venv.info_of(i)
            out.append(info)
        return obs, rewards.astype(np.float32), dones, out

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def close(self) -> None:
        pass

    def _target(self):
        return self.venv

