"""`FleetVecEnv`: the fleet env as a stable-baselines3 `VecEnv`, one slot per automated vehicle.

Parameter sharing, as SuperSuit does for PettingZoo: `n_roads` roads, `slots_per_road` slots on
each; `num_envs` = n_roads · slots_per_road. A slot holds one AV of its road and is an SB3
"sub-env" whose episode is that AV's time in the slot. All AVs of all roads advance in one kernel
call per step (`control.fleet.FleetRoads`).

Slots:
- At a reset each road's slots take its AVs, the ones nearest the entrance first (they have the
  longest way ahead).
- When an AV leaves the road (terminated) its slot's episode ends, and the slot takes the next
  AV that enters its road; while none has entered, an AV already on the road without a slot
  (newest first); while there is none either, the slot is vacant.
- AVs without a slot are driven too, by `driver` (an object with SB3's `predict`, e.g. the model
  being trained: `env.driver = model`; `training` sets it), so one policy drives every AV.
  Without a driver, a road with more AVs than slots is an error at the step that needs it.
- When the roads' episode ends (`max_steps`), every slotted AV is truncated (SB3 bootstraps
  from `terminal_observation`) and all roads start afresh.

Vacant slots, and why SB3's statistics and advantages stay right:
- A vacant slot returns the observation of zeros, reward 0 and done = True every step, with
  `info["vacant"] = True` and no `terminal_observation`, so SB3 treats each vacant step as a
  one-step episode ending in a terminal state: GAE (`RolloutBuffer.compute_returns_and_advantage`)
  never bootstraps across the start or end of a real AV's episode (the AV's last step is done,
  the step before its first one is done), so each real AV's returns and advantages are exactly
  those of its own trajectory; recurrent policies restart their state at each AV.
- Episode statistics: `info["episode"] = {"r", "l", "t"}` is written only when a real AV's
  episode ends, which is what SB3's `ep_info_buffer` (rollout/ep_rew_mean, ep_len_mean) reads.
  Do not wrap this env in `VecMonitor`: it would count vacant steps as episodes.
- Vacant steps still enter the rollout buffer, with advantage −V(zeros), which goes to 0 as
  the value net learns V(zeros) = 0 (their only target). They are not weightless: PPO's
  default `normalize_advantage=True` maps an advantage of 0 to −mean/std of the batch, and
  vacant rows enter that mean and std, the entropy bonus and the clipping. Keep vacancy low by
  choosing slots_per_road near the mean number of AVs on a road (`mean_avs()`; the vacant share
  is `vacant_steps / slot_steps`).
- The AVs without a slot drive and share their road's system terms, but their rewards reach no
  slot: a road's system terms reach the rollouts only in the slotted AVs' shares.
"""

from __future__ import annotations

import time

import numpy as np

from tpacc_gym.control.fleet import FleetRoads
from tpacc_gym.control.policy import check_policy
from tpacc_gym.control.reward import BREAKDOWN_SPEED_MPS, M_SPEED, REWARD_TERMS
from tpacc_gym.envs.fleet.config import default_config, fleet_params, merge_config, scenario
from tpacc_gym.envs.fleet.spaces import accelerations, action_space, observation_space
from tpacc_gym.envs.fleet.spaces import observations as row_observations
from tpacc_gym.envs.sb3 import OneObjectVecEnv


class FleetVecEnv(OneObjectVecEnv):
    """See the module docstring."""

    def __init__(self, n_roads: int = 4, slots_per_road: int = 32, config: dict | None = None,
                 seed: int | None = None, driver=None):
        for name, value in (("n_roads", n_roads), ("slots_per_road", slots_per_road)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"FleetVecEnv: {name} = {value!r} must be an integer >= 1")
        self.config = merge_config(default_config(), config)
        sc = scenario(self.config)
        self.n_roads, self.slots = int(n_roads), int(slots_per_road)
        self.roads = FleetRoads(sc, self.n_roads, fleet_params(self.config, sc),
                                self.config["max_steps"])
        self.render_mode = None
        super().__init__(self.n_roads * self.slots, observation_space(), action_space())
        self.driver = driver
        self._seed = seed
        self._stream_rng = np.random.default_rng(seed)
        self._actions = None
        n = self.num_envs
        self.slot_row = np.full(n, -1, np.int64)     # row of each slot's AV, -1 vacant
        self.slot_vid = np.full(n, -1, np.int64)
        self.ep_return = np.zeros(n)
        self.ep_length = np.zeros(n, np.int64)
        self._t0 = time.time()
        self.vacant_steps = 0                         # slot-steps vacant / driven by `driver`
        self.driven_steps = 0
        self.slot_steps = 0
        self._clear_stats()

    # ------------------------------------------------------------------ driver ----------------

    @property
    def driver(self):
        return self._driver

    @driver.setter
    def driver(self, policy) -> None:
        if policy is not None:
            check_policy(policy, "FleetVecEnv.driver")
        self._driver = policy

    def mean_avs(self) -> float:
        """Mean AVs per road now."""
        return float(self.roads.n_rows) / self.n_roads

    def _clear_stats(self) -> None:
        self._term_sums = np.zeros(len(REWARD_TERMS))
        self._av_steps = 0
        self._capped = 0
        self._road_steps = 0
        self._broken = 0

    def stats(self) -> dict:
        """What every AV of every road did since the last call (then cleared): the mean of
        each reward term per AV-step ("terms"), the share of AV-steps capped by the safe speed
        ("cap_share"), the share of road-steps whose bottleneck stretch ran below the breakdown
        speed ("breakdown_share"), and the AV-steps counted ("av_steps"); NaN where nothing
        was counted."""
        n, roads = max(self._av_steps, 1), max(self._road_steps, 1)
        nan = float("nan")
        out = {"terms": {t: float(v) / n if self._av_steps else nan
                         for t, v in zip(REWARD_TERMS, self._term_sums, strict=True)},
               "cap_share": self._capped / n if self._av_steps else nan,
               "breakdown_share": self._broken / roads if self._road_steps else nan,
               "av_steps": self._av_steps}
        self._clear_stats()
        return out

    def _count(self, out) -> None:
        """Adds one step of the roads to `stats`."""
        if out.terms.size:
            self._term_sums += out.terms.sum(axis=0)
            self._av_steps += out.terms.shape[0]
            self._capped += int(np.count_nonzero(out.override > 0.0))
        speed = self.roads.measures[:, M_SPEED]
        self._road_steps += speed.size
        self._broken += int(np.count_nonzero(speed < BREAKDOWN_SPEED_MPS))

    # ------------------------------------------------------------------ reset -----------------

    def reset(self) -> np.ndarray:
        if self._seed is not None:
            self._stream_rng = np.random.default_rng(self._seed)
            self._seed = None
        self._new_roads()
        return self._observations()

    def _new_roads(self) -> None:
        self.roads.reset(self._stream_rng.integers(0, 2**63 - 1, self.n_roads).tolist())
        self.slot_row[:] = -1
        self.slot_vid[:] = -1
        self.ep_return[:] = 0.0
        self.ep_length[:] = 0
        self._fill_slots(np.zeros(self.roads.n_rows, bool))

    def _fill_slots(self, entered: np.ndarray) -> None:
        """Give vacant slots AVs without a slot: those that just entered first, then the others
        of their road, each group nearest the entrance (largest vehicle id) first."""
        where = self.roads.where
        taken = np.zeros(where.shape[0], bool)
        taken[self.slot_row[self.slot_row >= 0]] = True
        vacant = self.slot_row.reshape(self.n_roads, self.slots) < 0
        for r in np.flatnonzero(vacant.any(axis=1)).tolist():
            rows = np.flatnonzero((where[:, 0] == r) & ~taken)
            if rows.size == 0:
                continue
            rank = np.lexsort((-where[rows, 3], ~entered[rows]))   # entered first, then newest
            free = r * self.slots + np.flatnonzero(vacant[r])
            k = min(free.size, rows.size)
            self.slot_row[free[:k]] = rows[rank[:k]]
            self.slot_vid[free[:k]] = where[rows[rank[:k]], 3]
            self.ep_return[free[:k]] = 0.0
            self.ep_length[free[:k]] = 0

    def _observations(self, row_obs: np.ndarray | None = None) -> np.ndarray:
        """Each slot's observation (zeros when vacant); row_obs: those of every row, if known.
        Keeps the rows' observations for the next step's driver (`_row_obs`)."""
        if row_obs is None:
            row_obs = row_observations(self.roads.rows)
        self._row_obs = row_obs
        obs = np.zeros((self.num_envs,) + self.observation_space.shape, np.float32)
        held = self.slot_row >= 0
        obs[held] = row_obs[self.slot_row[held]]
        return obs

    # ------------------------------------------------------------------ step ------------------

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions, np.float64)
        if a.size != self.num_envs or a.ndim > 2:
            raise ValueError(f"FleetVecEnv: actions of shape {a.shape}; expected one per slot, "
                             f"({self.num_envs}, 1) or ({self.num_envs},)")
        self._actions = a.reshape(self.num_envs)

    def _requests(self) -> np.ndarray:
        """Accelerations (K,) m/s² for every AV row: slots' actions, the driver for the rest."""
        k = self.roads.n_rows
        actions = np.zeros(k)
        held = self.slot_row >= 0
        actions[self.slot_row[held]] = self._actions[held]
        free = np.ones(k, bool)
        free[self.slot_row[held]] = False
        if free.any():
            if self._driver is None:
                raise RuntimeError(
                    f"FleetVecEnv: {int(free.sum())} AVs have no slot and no driver is set; set "
                    f"env.driver = model (the policy being trained) or raise slots_per_road "
                    f"(now {self.slots}; mean AVs per road {self.mean_avs():.1f})")
            driven, _ = self._driver.predict(self._row_obs[free], deterministic=False)
            actions[free] = np.asarray(driven, np.float64).reshape(-1)
            self.driven_steps += int(free.sum())
        return accelerations(actions, self.config)

    def step_wait(self):
        out = self.roads.step(self._requests())
        self._count(out)
        held = self.slot_row >= 0
        if out.reward.size:
            rows = self.slot_row.clip(0)
            rewards = np.where(held, out.reward[rows], 0.0)
            next_row = np.where(held, out.next_index[rows], -1)
        else:
            rewards, next_row = np.zeros(self.num_envs), np.full(self.num_envs, -1)
        left = held & (next_row < 0)
        truncated = self.roads.steps >= self.config["max_steps"]
        self.ep_return[held] += rewards[held]
        self.ep_length[held] += 1
        self.slot_steps += self.num_envs
        self.vacant_steps += int((~held).sum())
        ended = left | (held & truncated)
        dones = ~held | ended
        row_obs = row_observations(self.roads.rows)
        infos = [{"vid": v} if v >= 0 else {"vacant": True} for v in self.slot_vid.tolist()]
        for i in np.flatnonzero(ended).tolist():
            infos[i].update(self._final_info(i, bool(left[i]), truncated, row_obs, next_row[i]))
        if truncated:
            self._new_roads()
            row_obs = None
        else:
            self.slot_row[:] = next_row
            self.slot_vid[left] = -1
            self._fill_slots(out.entered)
        return self._observations(row_obs), rewards.astype(np.float32), dones, infos

    def _final_info(self, i: int, left: bool, truncated: bool, row_obs, row: int) -> dict:
        """The info of slot i whose AV's episode ended in this step (SB3's keys)."""
        return {"episode": {"r": float(self.ep_return[i]), "l": int(self.ep_length[i]),
                            "t": round(time.time() - self._t0, 6)},
                "TimeLimit.truncated": bool(truncated and not left),
                # truncated: SB3 bootstraps from it; terminated: not used, zeros
                "terminal_observation": (np.zeros(self.observation_space.shape, np.float32)
                                         if left else row_obs[row])}

    # ------------------------------------------------------------------ VecEnv rest -----------

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [seed] * self.num_envs

    def close(self) -> None:
        pass
