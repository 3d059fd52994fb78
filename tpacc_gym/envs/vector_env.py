"""Native batched TPACC-OnRamp-v0: N ego episodes in one `BatchSimulator`, one kernel call per
step for all sub-envs (`gym.make_vec("TPACC-OnRamp-v0", num_envs=N, vectorization_mode=
"vector_entry_point")`).

Autoreset: SAME_STEP (declared in `metadata`). A sub-env whose episode ends in a step is reset in
that same step; the returned observation is its first observation of the new episode, and
`infos["final_obs"]`, `infos["final_info"]` (masked by `infos["_final_obs"]`) hold the last
ones, as Gymnasium's SyncVectorEnv does in SAME_STEP mode. Sub-env i seeded with seed + i runs
exactly as a single env seeded with seed + i whose later resets pass no seed (tested).

The vectorization modes differ at an episode's end (tested in tests/envs/test_vector_env.py):
- "vector_entry_point" (this class): SAME_STEP, no step is spent on resets;
- "sync" / "async" (Gymnasium's SyncVectorEnv / AsyncVectorEnv around single envs): NEXT_STEP
  by default, so the step after an episode's last one resets that sub-env, ignores its action
  and returns the first observation with reward 0 and terminated = truncated = False (one step
  per episode that learners must mask, as `infos` does not flag it); pass
  `vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}` to get this class's semantics.

Infos are grouped as Gymnasium's vector envs group them (an array over sub-envs per key, with a
mask "_key"); where the single env's info has None the vector info has NaN.
`info_of(i)` gives sub-env i's info as the single env returns it.
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from tpacc_gym.envs.actions import parse_actions
from tpacc_gym.envs.config import default_config, merge_config
from tpacc_gym.envs.episodes import EgoBatch
from tpacc_gym.envs.onramp_env import spaces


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
        self.episodes = EgoBatch(self.config, num_envs)
        self._rngs = [seeding.np_random(None)[0] for _ in range(num_envs)]
        self._started = False
        self.final_obs: dict[int, np.ndarray] = {}
        self.final_infos: dict[int, dict] = {}

    @property
    def sim(self):
        """The simulator of all sub-envs (`core.runner.BatchSimulator`)."""
        return self.episodes.sim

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
        self.episodes.start(range(self.num_envs), self._rngs, force=True)
        self._started = True
        self.final_obs, self.final_infos = {}, {}
        return self.episodes.egos.obs.copy(), self.episodes.batched_info()

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        accel = parse_actions(actions, self.config, self.single_action_space, self.num_envs)
        ep = self.episodes
        ep.step(accel)                                     # one kernel call for all
        eg = ep.egos
        rewards, terms, truncs = eg.reward.copy(), eg.terminated.copy(), eg.truncated.copy()
        ended = np.flatnonzero(terms | truncs)
        self.final_obs, self.final_infos = {}, {}
        final: dict = {}
        for i in ended.tolist():
            self.final_obs[i], self.final_infos[i] = eg.obs[i].copy(), ep.info(i)
            final = self._add_info(final, {"final_obs": self.final_obs[i],
                                           "final_info": self.final_infos[i]}, i)
        if ended.size:
            ep.start(ended.tolist(), self._rngs)           # SAME_STEP autoreset
        infos = ep.batched_info()
        infos.update(final)
        return eg.obs.copy(), rewards, terms, truncs, infos

    def info_of(self, i: int) -> dict:
        """Sub-env i's info after the last step (after its reset if it ended) as a dict like
        the single env's."""
        return self.episodes.info(i)
