"""One ego episode in realisation b of a shared `BatchSimulator`: the part of TPACC-OnRamp-v0
that the single env and the vector env have in common (ego choice, observation frames, reward
terms, info). The env classes own the simulator and call `start`, `begin_step` and
`finish_step`.
"""

from __future__ import annotations

import numpy as np

from tpacc_gym.core.control import NO_LEADER_GAP_M, OBS_INDEX
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.runner import BatchSimulator
from tpacc_gym.core.state import MAIN, RAMP, VTYPE_EXTERNAL
from tpacc_gym.envs import observation as obs_layout
from tpacc_gym.envs.config import REWARD_TERMS
from tpacc_gym.metrics.breakdown import DEFAULT_CRITERION, detect_breakdowns
from tpacc_gym.metrics.detectors import detector_series

MERGE_ZONE_M = 500.0


def action_to_accel(action: float, a_max: float, b_max: float) -> float:
    """Linear map of an action in [-1, 1] to an acceleration in [-b_max, a_max] m/s²."""
    return -b_max + (float(action) + 1.0) * 0.5 * (a_max + b_max)


def accel_to_action(accel: float, a_max: float, b_max: float) -> float:
    """Inverse of `action_to_accel` (not clipped)."""
    return 2.0 * (float(accel) + b_max) / (a_max + b_max) - 1.0


def row_index(where: np.ndarray) -> dict[tuple[int, int], int]:
    """Map (realisation, vid) -> row of gathered external-vehicle rows."""
    return {(int(b), int(v)): k for k, (b, v) in enumerate(zip(where[:, 0], where[:, 3],
                                                                 strict=True))}


def ego_rows(sim: BatchSimulator) -> dict[tuple[int, int], int]:
    """Gather the external vehicles' rows; map (realisation, vid) -> row index."""
    return row_index(sim.external_observations()[1])


class EgoEpisode:
    """The ego of realisation `b`: chosen after the warm-up, followed until it leaves the road."""

    def __init__(self, sim: BatchSimulator, b: int, config: dict):
        self.sim, self.b, self.config = sim, b, config
        self.scenario = sim.scenario

    # ------------------------------------------------------------------ start ----------------

    def start(self, stream: int) -> None:
        """Restart realisation b with noise stream `stream`, warm up, choose the ego."""
        sim, b = self.sim, self.b
        active = np.zeros(sim.state.x.shape[0], np.bool_)
        active[b] = True
        sim.reset_realisation(b, realisation_rng(stream, 0))
        sim.advance(self.scenario.warmup_steps, active)
        self.ego = self._pick_ego()
        sim.set_vehicle_type(b, self.ego, VTYPE_EXTERNAL)
        self.stream = stream
        self.steps = 0
        self.interventions = 0
        self.min_merge_speed = np.inf
        self.v_ref = None
        self._traffic_minutes = None
        self.track: list[tuple[int, float]] = []

    def _pick_ego(self) -> int:
        st, road, b = self.sim.state, self.scenario.road, self.b
        lane = MAIN if self.config["ego_lane"] == "main" else RAMP
        end = road.x_on if lane == MAIN else road.x_on + road.merge_length
        target = round((end - self.config["ego_start"]) * 100)
        lo, n = int(st.head[b, lane]), int(st.count[b, lane])
        if n == 0:
            raise RuntimeError(f"no vehicle on the {self.config['ego_lane']} lane to become the "
                               f"ego after the warm-up; raise q_in/q_on or the warm-up")
        k = lo + int(np.argmin(np.abs(st.x[b, lane, lo: lo + n] - target)))
        return int(st.vid[b, lane, k])

    def observe(self, index: dict) -> dict:
        """After a gather: locate the ego's row; start frames; return the reset info."""
        self._locate(index)
        self._frames = [self._frame()] * self.config["frames"]
        self._remember_followers()
        return self.info({t: 0.0 for t in REWARD_TERMS}, 0)

    def relocate(self, index: dict) -> None:
        """After another gather in the same step: find the ego's row again (nothing else)."""
        self._locate(index)

    def _locate(self, index: dict) -> bool:
        k = index.get((self.b, self.ego))
        if k is None:
            self.row = None
            return False
        rows, where = self.sim._obs, self.sim._where
        self.index, self.row, self.where = k, rows[k].copy(), where[k].copy()
        t_ob = int(self.sim.state.t[self.b]) - self.scenario.warmup_steps
        x = self.scenario.road.x_on + self.row[OBS_INDEX["x_rel_merge"]]
        if not self.track or self.track[-1][0] != t_ob:
            self.track.append((t_ob, x))                   # s of observation, m
        return True

    # ------------------------------------------------------------------ step -----------------

    def begin_step(self) -> None:
        """Before `sim` steps: keep what this step's rewards compare with."""
        self._v_before = self.row[OBS_INDEX["v"]]
        self._capped_before = int(self.sim.state.capped[self.b])

    def finish_step(self, index: dict):
        """After `sim.advance`: (terminated, truncated, rewards, capped) of this step."""
        self.steps += 1
        capped = int(self.sim.state.capped[self.b]) - self._capped_before
        self.interventions += capped
        last_row = self.row
        terminated = not self._locate(index)
        truncated = not terminated and self.steps >= self.config["max_steps"]
        if terminated:
            rewards = {t: 0.0 for t in REWARD_TERMS}
            rewards["safety"] = -float(capped)
            self.row = last_row
        else:
            rewards = self._rewards(capped)
            self._frames = self._frames[1:] + [self._frame()]
            self._remember_followers()
        return terminated, truncated, rewards, capped

    def reward(self, rewards: dict) -> float:
        """The weighted sum of the reward terms."""
        w = self.config["reward_weights"]
        return float(sum(w[t] * v for t, v in rewards.items()))

    def observation(self) -> np.ndarray:
        return np.concatenate(self._frames).astype(np.float32)

    # ------------------------------------------------------------------ pieces ---------------

    def _followers(self, k: int) -> list[tuple[int, int]]:
        """(slot, vid) of up to k vehicles behind the ego in its lane."""
        st = self.sim.state
        b, lane, slot = self.b, int(self.where[1]), int(self.where[2])
        end = int(st.head[b, lane] + st.count[b, lane])
        return [(s, int(st.vid[b, lane, s])) for s in range(slot + 1, min(slot + 1 + k, end))]

    def _remember_followers(self) -> None:
        st, lane = self.sim.state, int(self.where[1])
        self._follower_speeds = {vid: st.v[self.b, lane, s] / 100.0 for s, vid in
                                 self._followers(self.config["disturbance_followers"])}

    def _follower_state(self):
        if not self.config["follower"]:
            return None
        f = self._followers(1)
        if not f:
            return (0.0, 0.0, False)
        st, b = self.sim.state, self.b
        s, lane, slot = f[0][0], int(self.where[1]), int(self.where[2])
        gap = (st.x[b, lane, slot] - st.x[b, lane, s] - self.sim.kp.d) / 100.0
        return (gap, st.v[b, lane, s] / 100.0, True)

    def _frame(self) -> np.ndarray:
        return obs_layout.frame(self.row, self._follower_state(), self.config["follower"])

    def _speed_of(self, vid: int) -> float | None:
        st, b = self.sim.state, self.b
        lane, slot = int(self.where[1]), int(self.where[2])
        end = int(st.head[b, lane] + st.count[b, lane])
        for s in range(slot + 1, min(slot + 1 + len(self._follower_speeds), end)):
            if st.vid[b, lane, s] == vid:                # usually still right behind the ego
                return st.v[b, lane, s] / 100.0
        for lane in (MAIN, RAMP):
            lo, n = int(st.head[b, lane]), int(st.count[b, lane])
            hit = np.flatnonzero(st.vid[b, lane, lo: lo + n] == vid)
            if hit.size:
                return st.v[b, lane, lo + int(hit[0])] / 100.0
        return None

    def _rewards(self, capped: int) -> dict:
        c, road, row = self.config, self.scenario.road, self.row
        v_free = self.scenario.kk.v_free
        v, v_before = row[OBS_INDEX["v"]], self._v_before
        x = road.x_on + row[OBS_INDEX["x_rel_merge"]]
        in_zone = road.x_on - MERGE_ZONE_M <= x <= road.x_on + road.merge_length + MERGE_ZONE_M
        if in_zone and self.v_ref is None:
            self.v_ref = v_before
        dip = max(0.0, self.v_ref - v) / v_free if in_zone and self.v_ref is not None else 0.0
        if in_zone:
            self.min_merge_speed = min(self.min_merge_speed, v)
        drops = 0.0
        for vid, v_old in self._follower_speeds.items():
            v_now = self._speed_of(vid)
            if v_now is not None:
                drops += max(0.0, v_old - v_now)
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

    def _traffic(self) -> tuple:
        """(breakdown, T_B, last 1-min detector speeds) from the whole minutes so far; only
        recomputed when a minute completes."""
        rec, b = self.sim.recorders, self.b
        minutes = max(0, int(self.sim.state.t[b]) - self.scenario.warmup_steps) // 60
        if getattr(self, "_traffic_minutes", None) == minutes:
            return self._traffic_cache
        _, speed = detector_series(rec.det_count[b: b + 1, :minutes],
                                   rec.det_vsum[b: b + 1, :minutes])
        if minutes:
            flags, times = detect_breakdowns(speed[:, :, 0], DEFAULT_CRITERION)
            breakdown, t_b = bool(flags[0]), (None if np.isnan(times[0]) else float(times[0]))
            last = [None if np.isnan(s) else float(s) for s in speed[0, -1]]
        else:
            breakdown, t_b, last = False, None, [None] * rec.det_pos.size
        self._traffic_minutes, self._traffic_cache = minutes, (breakdown, t_b, last)
        return self._traffic_cache

    def info(self, rewards: dict, capped: int) -> dict:
        rec, row = self.sim.recorders, self.row
        breakdown, t_b, last = self._traffic()
        v, gap = row[OBS_INDEX["v"]], row[OBS_INDEX["gap"]]
        headway = gap / v if v > 0.1 and gap < NO_LEADER_GAP_M / 2 else None
        return {
            "rewards": dict(rewards), "safety_interventions": capped,
            "safety_interventions_total": self.interventions,
            "ego": {"vid": self.ego, "v": v, "x_rel_merge": row[OBS_INDEX["x_rel_merge"]],
                    "lane": int(row[OBS_INDEX["lane"]]), "time_headway": headway,
                    "min_speed_merge": (None if np.isinf(self.min_merge_speed)
                                        else float(self.min_merge_speed))},
            "ego_observation": row.copy(),
            "detectors": {"positions_m": (rec.det_pos / 100.0).tolist(), "speed_mps": list(last)},
            "breakdown": breakdown, "breakdown_time": t_b, "t": int(self.steps),
        }
