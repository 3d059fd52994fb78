"""TPACC-OnRamp-v0: one controllable vehicle in Kerner–Klenov mixed traffic at an on-ramp.

## Description
A single-lane road with an on-ramp bottleneck (seed paper; MODEL_SPEC.md 3): human drivers follow
the stochastic KK model, a share of automated vehicles classical ACC or TPACC. After the warm-up
the vehicle nearest to `ego_start` m upstream of the merge (main road, or on-ramp with
`ego_lane="ramp"`) becomes the ego, an externally controlled vehicle whose acceleration the agent
sets each 1-s step.

## Action Space
`Box(-1, 1, (1,), float32)`, mapped linearly to [-b_max, a_max] m/s² (`action_to_accel`);
outside the box it is clipped. NaN or inf raise ValueError and change nothing. The request then
goes through the core's (C2)–(C3): floored to 0.01 m/s², clipped, capped by the safe speed (a
cap is a safety intervention). With `action="discrete"`: `Discrete(n)` over `discrete_actions`.

## Observation Space
float32 `Box` with finite bounds, layout `envs.observation.feature_names(follower, frames)`:

| name | meaning | unit / scale |
|---|---|---|
| v, v_leader | own and leader speed | m/s / 32 |
| gap | the law's gap to the leader (on-ramp, merge region: B1's g⁺) | m / 128, in [-1, 4] |
| dv | v_leader − v | m/s / 32 |
| v_leader_lag1..7 | the leader's speed 1..7 s ago | m/s / 32 |
| v_safe | safe speed that caps the next speed (A7) | m/s / 32 |
| x_rel_merge | x − x_on | m / 1024 |
| in_merge | inside the merging region | 0/1 |
| other_dx, other_v, has_other | nearest vehicle of the other lane | m / 128, m/s / 32, 0/1 |
| follower_gap, follower_v, has_follower | (follower=True) the one behind | m / 128, m/s / 32 |

## Rewards
Weighted sum (weights `reward_weights`) of named terms, each in `info["rewards"]`:
- efficiency = v / v_free: moving is the point;
- comfort = −(Δv / a_max)², Δv the speed change of the step: no needless jerks;
- speed_dip = −max(0, v_ref − v) / v_free inside the merge zone (x_on − 500 m … end + 500 m),
  v_ref the ego's speed on entering it: the paper's criterion, dips at the bottleneck;
- disturbance = −Σ max(0, −Δv_f) / v_free over the next `disturbance_followers` followers: the
  disturbance the ego passes upstream (string stability in traffic);
- headway = −max(0, g/v − headway_max) / headway_max: hanging back is not free;
- safety = −1 per safety intervention (the safe speed had to cap the request).

## Starting State
Warm-up with q_in only (L/v_free + 5 min), then q_on on and the ego chosen as above.

## Episode End
Terminated when the ego leaves the road downstream; truncated after `max_steps` steps.

## Arguments
`gym.make("TPACC-OnRamp-v0", config={...})`, `reset(seed=..., options={"config": {...}})`;
`default_config()` lists every key. Unknown keys and bad values raise at make/reset.

## Version History
- v0: first version.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tpacc_gym.core.control import NO_LEADER_GAP_M, OBS_INDEX
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.runner import BatchSimulator, default_detectors
from tpacc_gym.core.state import MAIN, RAMP, VTYPE_EXTERNAL
from tpacc_gym.envs import observation as obs_layout
from tpacc_gym.envs.config import REWARD_TERMS, default_config, merge_config, scenario
from tpacc_gym.metrics.breakdown import DEFAULT_CRITERION, detect_breakdowns
from tpacc_gym.metrics.detectors import detector_series

MERGE_ZONE_M = 500.0


def action_to_accel(action: float, a_max: float, b_max: float) -> float:
    """Linear map of an action in [-1, 1] to an acceleration in [-b_max, a_max] m/s²."""
    return -b_max + (float(action) + 1.0) * 0.5 * (a_max + b_max)


def accel_to_action(accel: float, a_max: float, b_max: float) -> float:
    """Inverse of `action_to_accel` (not clipped)."""
    return 2.0 * (float(accel) + b_max) / (a_max + b_max) - 1.0


class TPACCOnRampEnv(gym.Env):
    """See the module docstring."""

    metadata = {"render_modes": [], "render_fps": 1}

    def __init__(self, config: dict | None = None, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r} is not supported yet; allowed: "
                             f"None")
        self.render_mode = render_mode
        self.config = merge_config(default_config(), config)
        self._spaces()
        self.sim: BatchSimulator | None = None

    @staticmethod
    def default_config() -> dict:
        return default_config()

    def _spaces(self) -> None:
        c = self.config
        low, high = obs_layout.bounds(c["follower"], c["frames"])
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        if c["action"] == "continuous":
            self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        else:
            self.action_space = gym.spaces.Discrete(len(c["discrete_actions"]))
        self.observation_names = obs_layout.feature_names(c["follower"], c["frames"])

    # ------------------------------------------------------------------ reset ---------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            unknown = sorted(set(options) - {"config"})
            if unknown:
                raise ValueError(f"reset options: unknown key(s) {unknown}; allowed: ['config']")
            if "config" in options:
                self.config = merge_config(self.config, options["config"])
                self._spaces()
        c = self.config
        self.scenario = scenario(c)
        # the traffic's noise stream: drawn from the env's seeded generator (reset(seed=...))
        self.stream = int(self.np_random.integers(0, 2**63 - 1))
        self.sim = BatchSimulator(self.scenario, [realisation_rng(self.stream, 0)],
                                  duration=c["max_steps"] + 60,
                                  detectors_m=default_detectors(self.scenario))
        self.sim.advance(self.scenario.warmup_steps)
        self.ego = self._pick_ego()
        self.sim.set_vehicle_type(0, self.ego, VTYPE_EXTERNAL)
        self.steps = 0
        self.interventions = 0
        self.min_merge_speed = np.inf
        self.v_ref = None
        self._follower_speeds: dict[int, float] = {}
        row, where = self._ego_row()
        self._row, self._where = row, where
        self._frames = [self._frame(row)] * c["frames"]
        self._remember_followers()
        return self._observation(), self._info(row, {t: 0.0 for t in REWARD_TERMS}, 0)

    def _pick_ego(self) -> int:
        st, road = self.sim.state, self.scenario.road
        lane = MAIN if self.config["ego_lane"] == "main" else RAMP
        end = road.x_on if lane == MAIN else road.x_on + road.merge_length
        target = round((end - self.config["ego_start"]) * 100)
        lo, n = int(st.head[0, lane]), int(st.count[0, lane])
        if n == 0:
            raise RuntimeError(f"no vehicle on the {self.config['ego_lane']} lane to become the "
                               f"ego after the warm-up; raise q_in/q_on or the warm-up")
        k = lo + int(np.argmin(np.abs(st.x[0, lane, lo: lo + n] - target)))
        return int(st.vid[0, lane, k])

    # ------------------------------------------------------------------ step ----------------

    def step(self, action):
        if self.sim is None:
            raise RuntimeError("call reset() before step()")
        if self._row is None:
            raise RuntimeError("the episode has ended: call reset()")
        accel = self._accel(action)
        rows, where = self._rows_cache
        requests = np.zeros(rows.shape[0])
        requests[self._ego_index] = accel
        self.sim.set_external_accelerations(requests)
        capped_before = int(self.sim.state.capped[0])
        v_before = self._row[OBS_INDEX["v"]]
        self.sim.advance(1)
        self.steps += 1
        capped = int(self.sim.state.capped[0]) - capped_before
        self.interventions += capped
        row, where = self._ego_row()
        terminated = row is None
        truncated = not terminated and self.steps >= self.config["max_steps"]
        if terminated:
            rewards = {t: 0.0 for t in REWARD_TERMS}
            rewards["safety"] = -float(capped)
            obs = self._observation()
        else:
            rewards = self._rewards(row, v_before, capped)
            self._frames = self._frames[1:] + [self._frame(row)]
            obs = self._observation()
        reward = float(sum(self.config["reward_weights"][t] * v for t, v in rewards.items()))
        info = self._info(row if row is not None else self._row, rewards, capped)
        self._row, self._where = row, where
        if row is not None:
            self._remember_followers()
        return obs, reward, terminated, truncated, info

    def _accel(self, action) -> float:
        c = self.config
        if c["action"] == "discrete":
            a = np.asarray(action)
            if a.size != 1 or not np.issubdtype(a.dtype, np.integer) or not (
                    0 <= int(a.reshape(-1)[0]) < self.action_space.n):
                raise ValueError(f"action = {action!r} is not in {self.action_space}")
            return float(c["discrete_actions"][int(a.reshape(-1)[0])])
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.size != 1:
            raise ValueError(f"action must have shape (1,), got {np.shape(action)}")
        if not np.isfinite(a[0]):
            raise ValueError(f"action = {a[0]!r} must be finite; the state is unchanged")
        return action_to_accel(np.clip(a[0], -1.0, 1.0), c["a_max"], c["b_max"])

    def _ego_row(self):
        rows, where = self.sim.external_observations()
        hit = np.flatnonzero(where[:, 3] == self.ego)
        self._rows_cache = (rows, where)
        if hit.size == 0:
            return None, None
        self._ego_index = int(hit[0])
        return rows[hit[0]].copy(), where[hit[0]].copy()

    def _followers(self, k: int) -> list[tuple[int, int]]:
        """(slot, vid) of up to k vehicles behind the ego in its lane."""
        st = self.sim.state
        b, lane, slot = int(self._where[0]), int(self._where[1]), int(self._where[2])
        end = int(st.head[b, lane] + st.count[b, lane])
        return [(s, int(st.vid[b, lane, s])) for s in range(slot + 1, min(slot + 1 + k, end))]

    def _remember_followers(self) -> None:
        st = self.sim.state
        lane = int(self._where[1])
        self._follower_speeds = {vid: st.v[0, lane, s] / 100.0 for s, vid in
                                 self._followers(self.config["disturbance_followers"])}

    def _follower_state(self):
        if not self.config["follower"]:
            return None
        st = self.sim.state
        f = self._followers(1)
        if not f:
            return (0.0, 0.0, False)
        s, _ = f[0]
        lane, slot = int(self._where[1]), int(self._where[2])
        gap = (st.x[0, lane, slot] - st.x[0, lane, s] - self.sim.kp.d) / 100.0
        return (gap, st.v[0, lane, s] / 100.0, True)

    def _frame(self, row) -> np.ndarray:
        return obs_layout.frame(row, self._follower_state(), self.config["follower"])

    def _observation(self) -> np.ndarray:
        return np.concatenate(self._frames).astype(np.float32)

    def _rewards(self, row, v_before: float, capped: int) -> dict:
        c, road = self.config, self.scenario.road
        v_free = self.scenario.kk.v_free
        v = row[OBS_INDEX["v"]]
        x = road.x_on + row[OBS_INDEX["x_rel_merge"]]
        in_zone = road.x_on - MERGE_ZONE_M <= x <= road.x_on + road.merge_length + MERGE_ZONE_M
        if in_zone and self.v_ref is None:
            self.v_ref = v_before
        dip = max(0.0, self.v_ref - v) / v_free if in_zone and self.v_ref is not None else 0.0
        if in_zone:
            self.min_merge_speed = min(self.min_merge_speed, v)
        st = self.sim.state
        drops = 0.0
        for vid, v_old in self._follower_speeds.items():
            slot = self._slot_of(vid)
            if slot is not None:
                drops += max(0.0, v_old - st.v[0, slot[0], slot[1]] / 100.0)
        gap = row[OBS_INDEX["gap"]]
        headway = gap / v if v > 1.0 and gap < NO_LEADER_GAP_M / 2 else 0.0   # no leader: free
        return {
            "efficiency": v / v_free,
            "comfort": -((v - v_before) / c["a_max"]) ** 2,
            "speed_dip": -dip,
            "disturbance": -drops / v_free,
            "headway": -max(0.0, headway - c["headway_max"]) / c["headway_max"],
            "safety": -float(capped),
        }

    def _slot_of(self, vid: int):
        st = self.sim.state
        for lane in (MAIN, RAMP):
            lo, n = int(st.head[0, lane]), int(st.count[0, lane])
            hit = np.flatnonzero(st.vid[0, lane, lo: lo + n] == vid)
            if hit.size:
                return lane, lo + int(hit[0])
        return None

    def _info(self, row, rewards: dict, capped: int) -> dict:
        rec = self.sim.recorders
        minutes = max(0, int(self.sim.state.t[0]) - self.scenario.warmup_steps) // 60
        _, speed = detector_series(rec.det_count[:, :minutes], rec.det_vsum[:, :minutes])
        if minutes:
            flags, times = detect_breakdowns(speed[:, :, 0], DEFAULT_CRITERION)
            breakdown, t_b = bool(flags[0]), (None if np.isnan(times[0]) else float(times[0]))
            last = [None if np.isnan(s) else float(s) for s in speed[0, -1]]
        else:
            breakdown, t_b, last = False, None, [None] * rec.det_pos.size
        v, gap = row[OBS_INDEX["v"]], row[OBS_INDEX["gap"]]
        headway = gap / v if v > 0.1 and gap < NO_LEADER_GAP_M / 2 else None
        return {
            "rewards": dict(rewards), "safety_interventions": capped,
            "safety_interventions_total": self.interventions,
            "ego": {"vid": self.ego, "v": v, "x_rel_merge": row[OBS_INDEX["x_rel_merge"]],
                    "lane": int(row[OBS_INDEX["lane"]]),
                    "time_headway": headway,
                    "min_speed_merge": (None if np.isinf(self.min_merge_speed)
                                        else float(self.min_merge_speed))},
            "ego_observation": row.copy(),
            "detectors": {"positions_m": (rec.det_pos / 100.0).tolist(), "speed_mps": last},
            "breakdown": breakdown, "breakdown_time": t_b, "t": int(self.steps),
        }
