"""The fleet env as a PettingZoo `ParallelEnv`: one road, every automated vehicle an agent.
Its documentation is the docstring of `FleetParallelEnv`.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from tpacc_gym.control.fleet import FleetRoads
from tpacc_gym.control.reward import FLEET_TERMS, M_PASSED, M_QUEUED, M_SPEED, REWARD_TERMS
from tpacc_gym.envs.fleet.config import (
    default_config,
    fleet_params,
    merge_config,
    scenario,
    vehicles_due,
)
from tpacc_gym.envs.fleet.spaces import (
    accelerations,
    action_space,
    observation_space,
    observations,
)

_TERM_COLUMNS = [REWARD_TERMS.index(t) for t in FLEET_TERMS]


def _one_action(agent: str, action) -> float:
    """The one number of an agent's action (shape (1,) or a scalar); ValueError otherwise."""
    a = np.asarray(action, np.float64)
    if a.size != 1:
        raise ValueError(f"actions[{agent!r}] has shape {a.shape}; expected (1,), a number in "
                         f"[-1, 1]")
    return float(a.reshape(-1)[0])


def agent_name(vid: int) -> str:
    return f"av_{vid}"


class FleetParallelEnv(ParallelEnv):
    """One road of the fleet env: every automated vehicle an agent, one shared policy.

    ## Agents
    A share γ of both inflows (config `av_share`; presets "2pct", "20pct") are automated vehicles
    (AVs). Each AV on the road is an agent named `"av_<vehicle id>"`, from the step it enters (or
    the reset, for those already there) until it leaves the road's end (terminated) or the road's
    episode ends after `max_steps` s (truncated). Agents appear as AVs enter: `env.agents` changes
    from step to step. During the warm-up the AVs drive TPACC; from the reset on, the policy.

    ## Observation and action (each agent; the same as TPACC-OnRamp-v0's defaults)
    Observation: `Box` float32 with the layout `control.observation.feature_names(False, 1)`.
    Action: `Box(-1, 1, (1,), float32)`, mapped linearly to [-b_max, a_max] m/s²; clipped outside
    the box; NaN or inf raise ValueError. The request goes through the core's (C2)-(C3) (grid,
    clip, cap by the safe speed). So every model drives this env, TPACC-OnRamp-v0 and the
    leaderboard alike.

    ## Reward
    Per agent and step, Σ_k w_k · term_k over `control.reward.FLEET_TERMS` (weights: config
    `reward_weights`, defaults `FLEET_DEFAULT_WEIGHTS`): the agent's own efficiency, comfort,
    headway band and safety override, plus the system terms of its road (throughput, queue growth,
    bottleneck speed drop, breakdown), which every agent of the road shares. `infos[agent]`
    holds every term (`"rewards"`), the override in m/s and the vehicle id; `infos[agent]["road"]`
    the road's measures.

    ## Steps without agents
    A step after which no AV is on the road (thin shares) simulates on until one enters or the
    episode ends; `infos[agent]["t"]` is the road's step count, so such steps show as a jump. The
    system terms of those steps reach no agent, and the `"road"` info of the agents that left in
    the step shows the last simulated step.

    ## Arguments
    `tpacc_gym.envs.fleet.parallel_env(config={...})` (PettingZoo's convention);
    `reset(seed=..., options={"config": {...}})`; other option keys are ignored with a warning
    (PettingZoo's API test passes some). Unknown config keys and bad values raise at construction.
    """

    metadata = {"name": "tpacc_fleet_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, config: dict | None = None, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r} is not supported; allowed: None")
        self.render_mode = None
        self._configure(merge_config(default_config(), config))
        self._rng = seeding.np_random(None)[0]
        self.agents: list[str] = []
        self._obs_space, self._act_space = observation_space(), action_space()

    def _configure(self, config: dict) -> None:
        self.config = config
        sc = scenario(config)
        self.roads = FleetRoads(sc, 1, fleet_params(config, sc), config["max_steps"])
        bound = vehicles_due(config) + 2          # vehicle ids are given in order of entry
        self.possible_agents = [agent_name(v) for v in range(int(bound) + 1)]

    @functools.cache  # noqa: B019  (PettingZoo: the same object each time)
    def observation_space(self, agent):
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent):
        return self._act_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        if options:
            other = sorted(set(options) - {"config"})
            if other:
                warnings.warn(f"reset options: key(s) {other} ignored; the fleet env takes only "
                              f"'config'", stacklevel=2)
            if options.get("config") is not None:
                self._configure(merge_config(self.config, options["config"]))
        if seed is not None:
            self._rng = seeding.np_random(seed)[0]
        self.roads.reset([int(self._rng.integers(0, 2**63 - 1))])
        self._wait_for_avs()
        self.agents = [agent_name(v) for v in self.roads.where[:, 3].tolist()]
        obs = self._last_obs = observations(self.roads.rows)
        return (dict(zip(self.agents, obs, strict=True)),
                {a: self._info(k, None) | {"vid": int(a[3:])} for k, a in enumerate(self.agents)})

    def _wait_for_avs(self) -> None:
        """Advance while no AV is on the road and the episode has not ended."""
        while self.roads.n_rows == 0 and self.roads.steps < self.config["max_steps"]:
            self.roads.step(np.zeros(0))

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("the episode has ended (no agents): call reset()")
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict agent -> action, not "
                            f"{type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        extra = sorted(set(actions) - set(self.agents))
        if missing or extra:
            raise ValueError(f"actions: missing for {missing[:5]}, for no live agent "
                             f"{extra[:5]} (live agents: {len(self.agents)})")
        values = np.array([_one_action(a, actions[a]) for a in self.agents])
        out = self.roads.step(accelerations(values, self.config))
        old = self.agents
        truncated = self.roads.steps >= self.config["max_steps"]
        if not truncated:
            self._wait_for_avs()
            truncated = self.roads.steps >= self.config["max_steps"]
        # the agents now on the road, in the order of the rows (the next step's actions)
        names = [agent_name(v) for v in self.roads.where[:, 3].tolist()]
        row_of = {a: j for j, a in enumerate(names)}
        obs_all = observations(self.roads.rows)
        last, self._last_obs = self._last_obs, obs_all
        obs, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for k, a in enumerate(old):
            j = row_of.get(a, -1)            # -1: it left the road in this step
            left = j < 0
            obs[a] = last[k] if left else obs_all[j]        # a leaver keeps its last one
            rewards[a] = float(out.reward[k])
            terms[a] = bool(left)
            truncs[a] = bool(truncated and not left)
            infos[a] = self._info(j, out, k) | {"vid": int(a[3:])}
        known = set(old)
        for j, a in enumerate(names):        # entered in this step (or while the road was empty)
            if a not in known:
                obs[a], rewards[a], terms[a], truncs[a] = obs_all[j], 0.0, False, bool(truncated)
                infos[a] = self._info(j, None) | {"vid": int(a[3:])}
        self.agents = [] if truncated else names
        return obs, rewards, terms, truncs, infos

    def _info(self, j: int, out, k: int | None = None) -> dict:
        """An agent's info: its reward terms and override (k: its old row), its speed (j: its
        new row, -1 if it left) and the road's measures; the caller adds the vehicle id."""
        m = self.roads.measures[0]
        info = {"t": self.roads.steps,
                "road": {"passed": int(m[M_PASSED]), "queued": int(m[M_QUEUED]),
                         "bottleneck_speed_mps": None if m[M_SPEED] != m[M_SPEED]
                         else float(m[M_SPEED])}}
        if j >= 0:
            info["v"] = float(self.roads.rows[j, 0])
        if out is not None and k is not None:
            info["rewards"] = dict(zip(FLEET_TERMS, out.terms[k, _TERM_COLUMNS].tolist(),
                                       strict=True))
            info["safety_override_mps"] = float(out.override[k])
        return info

    def close(self) -> None:
        pass


def parallel_env(config: dict | None = None, render_mode: str | None = None) -> FleetParallelEnv:
    """The fleet env (PettingZoo's `parallel_env` convention); config: see `default_config()`."""
    return FleetParallelEnv(config=config, render_mode=render_mode)
