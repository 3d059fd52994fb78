"""Native batched TPACC-OnRamp-v0: N ego episodes in one `BatchSimulator`, one kernel call per
step for all sub-envs (`gym.make_vec("TPACC-OnRamp-v0", num_envs=N, vectorization_mode=
"vector_entry_point")`).

Autoreset: SAME_STEP (declared in `metadata`). A sub-env whose episode ends in a step is reset in
that same step; the returned observation is its first observation of the new episode, and
`infos["final_obs"]`, `infos["final_info"]` (masked by `infos["_final_obs"]`) hold the last
ones, as Gymnasium's SyncVectorEnv does in SAME_STEP mode. Sub-env i seeded with seed + i runs
exactly as a single env seeded with seed + i (tested).
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from tpacc_gym.envs.config import default_config, merge_config
from tpacc_gym.envs.episode import EgoEpisode, ego_rows, row_index
from tpacc_gym.envs.onramp_env import make_simulator, parse_action, spaces


class TPACCOnRampVectorEnv(VectorEnv):
    """N sub-envs of TPACC-OnRamp-v0 stepped together."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, config: dict | None = None,
                 render_mode: str | None = None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r} must be an integer >= 1")
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r} is not supported yet; allowed: "
                             f"None")
        self.render_mode = render_mode
        self.num_envs = num_envs
        self.config = merge_config(default_config(), config)
        self.single_observation_space, self.single_action_space, self.observation_names = (
            spaces(self.config))
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.sim = make_simulator(self.config, num_envs)
        self.episodes = [EgoEpisode(self.sim, i, self.config) for i in range(num_envs)]
        self._rngs = [seeding.np_random(None)[0] for _ in range(num_envs)]
        self._started = False

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if options:
            raise ValueError(f"reset options: unknown key(s) {sorted(options)}; the vector env "
                             f"takes its config at construction")
        seeds = (seed if isinstance(seed, list) else
                 [None if seed is None else seed + i for i in range(self.num_envs)])
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset: {len(seeds)} seeds for {self.num_envs} sub-envs")
        for i, s in enumerate(seeds):
            if s is not None or not self._started:
                self._rngs[i] = seeding.np_random(s)[0]
        for i, ep in enumerate(self.episodes):
            ep.start(self._stream(i))
        index = ego_rows(self.sim)
        infos: dict = {}
        for i, ep in enumerate(self.episodes):
            infos = self._add_info(infos, ep.observe(index), i)
        self._started = True
        return self._observations(), infos

    def _stream(self, i: int) -> int:
        """The next traffic stream of sub-env i (as a single env draws it at reset)."""
        return int(self._rngs[i].integers(0, 2**63 - 1))

    def _observations(self) -> np.ndarray:
        return np.stack([ep.observation() for ep in self.episodes])

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape[0] != self.num_envs:
            raise ValueError(f"actions: got {actions.shape[0]} for {self.num_envs} sub-envs")
        accels = [parse_action(actions[i], self.config, self.single_action_space)
                  for i in range(self.num_envs)]
        requests = np.zeros(self.sim._n_ext)
        for ep, accel in zip(self.episodes, accels, strict=True):
            requests[ep.index] = accel
            ep.begin_step()
        _, where = self.sim.step_with_requests(requests)        # one kernel call for all
        index = row_index(where)
        rewards = np.zeros(self.num_envs)
        terms = np.zeros(self.num_envs, np.bool_)
        truncs = np.zeros(self.num_envs, np.bool_)
        infos: dict = {}
        ended = []
        # per sub-env: the step's info (for an ended episode its last one) and final observation
        self.step_infos: list[dict] = []
        self.final_obs: dict[int, np.ndarray] = {}
        for i, ep in enumerate(self.episodes):
            terms[i], truncs[i], terms_i, capped = ep.finish_step(index)
            rewards[i] = ep.reward(terms_i)
            info = ep.info(terms_i, capped)
            self.step_infos.append(info)
            if terms[i] or truncs[i]:
                self.final_obs[i] = ep.observation()
                infos = self._add_info(infos, {"final_obs": ep.observation(),
                                               "final_info": info}, i)
                ended.append(i)
            else:
                infos = self._add_info(infos, info, i)
        if ended:
            for i in ended:
                self.episodes[i].start(self._stream(i))
            index = ego_rows(self.sim)                            # rows moved: relocate all
            for i, ep in enumerate(self.episodes):
                if i in ended:
                    infos = self._add_info(infos, ep.observe(index), i)
                else:
                    ep.relocate(index)
        return self._observations(), rewards, terms, truncs, infos
