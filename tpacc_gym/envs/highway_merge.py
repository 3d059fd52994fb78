"""TPACC-HighwayMerge-v0: the ego of TPACC-OnRamp-v0 in highway-env's world (issue "highway-env
bridge"). Imports highway-env lazily (extra `highway`). The env's documentation, with its
config table, is the docstring of `TPACCHighwayMergeEnv`.
"""

from __future__ import annotations

import os
from collections import deque

import gymnasium as gym
import numpy as np

from tpacc_gym.control.external import C_GAP, C_V, C_X_REL, NO_LEADER_GAP_M, OBS_FIELDS
from tpacc_gym.control.policy import observations_from_rows
from tpacc_gym.control.reward import time_headway
from tpacc_gym.core.kk import safe_speed
from tpacc_gym.core.params import KKParams, check_number, to_grid
from tpacc_gym.core.state import HISTORY_STEPS
from tpacc_gym.envs.actions import parse_action
from tpacc_gym.envs.config import default_config as onramp_defaults
from tpacc_gym.envs.config import reset_config_update
from tpacc_gym.envs.onramp_env import spaces
from tpacc_gym.envs.render import check_render_mode
from tpacc_gym.extras import require

FEATURE = "TPACC-HighwayMerge-v0"       # what MissingExtra names when highway-env is missing

D_M = KKParams().d                      # m, the KK vehicle length incl. mean standing gap
LANE_W = 4.0                            # m


def default_config() -> dict:
    """Defaults of TPACC-HighwayMerge-v0 (lengths m, flows veh/h, speeds m/s)."""
    return {"q_in": 1800.0, "q_on": 500.0, "length": 1200.0, "x_on": 700.0,
            "merge_length": 150.0, "ramp_length": 250.0, "v_free": 30.0, "v_ramp": 25.0,
            "ego_start": 450.0, "warmup": 45, "max_steps": 200, "substeps": 5,
            "a_max": 3.0, "b_max": 3.0}


RANGES = {"q_in": (0.0, 3000.0), "q_on": (0.0, 2000.0), "length": (500.0, 20000.0),
          "x_on": (100.0, 19000.0), "merge_length": (20.0, 2000.0),
          "ramp_length": (20.0, 5000.0), "v_free": (1.0, 50.0), "v_ramp": (1.0, 50.0),
          "ego_start": (0.0, 19000.0), "warmup": (0, 3600), "max_steps": (1, 100000),
          "substeps": (1, 100), "a_max": (0.1, 10.0), "b_max": (0.1, 10.0)}


def merge_config(update: dict | None) -> dict:
    """Defaults with `update` applied; unknown keys and bad values name the key."""
    cfg = default_config()
    unknown = sorted(set(update or {}) - set(cfg))
    if unknown:
        raise ValueError(f"unknown config key(s) {unknown}; allowed keys: {sorted(cfg)}")
    cfg.update(update or {})
    for key, (lo, hi) in RANGES.items():
        check_number("TPACC-HighwayMerge-v0 config", key, cfg[key], lo, hi,
                     integer=key in ("warmup", "max_steps", "substeps"))
    if not cfg["ego_start"] < cfg["x_on"] < cfg["length"] - cfg["merge_length"] - 300.0:
        raise ValueError("TPACC-HighwayMerge-v0 config: need ego_start < x_on < length − "
                         "merge_length − 300 m")
    return cfg


class TPACCHighwayMergeEnv(gym.Env):
    """The ego of TPACC-OnRamp-v0 among highway-env's IDM/MOBIL vehicles.

    ## Description
    One main lane and an on-ramp whose last `merge_length` m run beside the main lane, built
    with highway-env's `RoadNetwork` and `StraightLane`; the other traffic is highway-env's
    IDM/MOBIL `IDMVehicle`s arriving as inflows q_in and q_on (veh/h), so the ego meets merging
    vehicles throughout an episode. The ego is a kinematic `Vehicle` that keeps the main lane;
    each 1-s step holds the agent's acceleration for `substeps` sub-steps of the road. Lanes
    carry speed limits v_free / v_ramp: with highway-env's default limit (20 m/s) the IDM
    vehicles spawned at 30 m/s braked into pile-ups at the entrance (59 collisions in 3
    episodes; none with the limits).

    ## Action Space
    `Box(-1, 1, (1,), float32)`, mapped linearly to [-b_max, a_max] m/s², as in
    TPACC-OnRamp-v0. The request goes through the KK world's safety layer: the next speed is
    capped by the safe speed (A8) of the gap at the start of the step, (C3), counted in
    `info["safety_interventions_total"]`. The cap intervenes on a TPACC ego about 12 times per
    episode: highway-env's IDM keeps gaps that the KK safe speed (b = 1 m/s²) deems too short.

    ## Observation Space
    TPACC-OnRamp-v0's default layout (`control.observation`, float32 scaled to O(1)), so every
    agent of `tpacc_gym/agents/` and every trained model drives it unchanged. The gap is
    front-to-front
    distance minus d = 7.5 m as in the KK world (the core's vehicle length holds the mean
    standing gap); v_safe is the KK safe speed (A8) of that gap.

    ## Rewards
    v / v_free per step, −1 per collision of the ego.

    ## Starting State
    After `warmup` s of highway-env traffic, the ego enters the main lane at `ego_start` m at
    no more than the safe speed of its gap.

    ## Episode End
    Terminated when the ego passes x_on + merge_length + 300 m or crashes; truncated after
    `max_steps` steps. `tpacc_gym.training.eval_runs.run_highway` counts caps and collisions.

    ## Arguments
    `gym.make("TPACC-HighwayMerge-v0", config={...}, render_mode="rgb_array")`;
    `reset(seed=..., options={"config": {...}})`. Unknown keys and bad values raise, naming
    the key and its range. Lengths m, flows veh/h, speeds m/s.

    ## Version History
    - v0: first version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(self, config: dict | None = None, render_mode: str | None = None):
        self.render_mode = check_render_mode(render_mode)
        self.config = merge_config(config)
        require("highway_env", "highway", FEATURE)    # one line naming the extra, not later
        # the spaces of TPACC-OnRamp-v0 with its default (continuous, one-frame) layout
        self.observation_space, self.action_space, self.observation_names = spaces(
            onramp_defaults())
        self.road = None
        self._b_grid = to_grid(KKParams().b)

    # ------------------------------------------------------------------ world ----------------

    def _make_road(self):
        from highway_env.road.lane import LineType, StraightLane
        from highway_env.road.road import Road, RoadNetwork
        from highway_env.vehicle.objects import Obstacle

        c = self.config
        x_on, end_m = c["x_on"], c["x_on"] + c["merge_length"]
        cl, st, no = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
        net = RoadNetwork()
        vf, vr = c["v_free"], c["v_ramp"]       # lane speed limits (highway-env's default: 20)
        net.add_lane("a", "b", StraightLane([0, 0], [x_on, 0], line_types=(cl, cl),
                                            width=LANE_W, speed_limit=vf))
        net.add_lane("b", "c", StraightLane([x_on, 0], [end_m, 0], line_types=(cl, st),
                                            width=LANE_W, speed_limit=vf))
        net.add_lane("c", "d", StraightLane([end_m, 0], [c["length"], 0],
                                            line_types=(cl, cl), width=LANE_W, speed_limit=vf))
        net.add_lane("j", "b", StraightLane([x_on - c["ramp_length"], LANE_W], [x_on, LANE_W],
                                            line_types=(cl, cl), width=LANE_W,
                                            forbidden=True, speed_limit=vr))
        net.add_lane("b", "c", StraightLane([x_on, LANE_W], [end_m, LANE_W],
                                            line_types=(no, cl), width=LANE_W,
                                            forbidden=True, speed_limit=vr))
        road = Road(network=net, np_random=self.np_random, record_history=False)
        road.objects.append(Obstacle(road, [end_m, LANE_W]))
        return road

    def _spawn(self, lane_index, speed: float) -> None:
        from highway_env.vehicle.behavior import IDMVehicle

        lane = self.road.network.get_lane(lane_index)
        for v in self.road.vehicles:
            if v.lane_index == lane_index and lane.local_coordinates(v.position)[0] < 20.0:
                return                                   # entry blocked: try next step
        v = IDMVehicle(self.road, lane.position(0.0, 0.0), heading=lane.heading_at(0.0),
                       speed=speed, target_lane_index=lane_index, target_speed=speed,
                       route=[("a", "b", 0), ("b", "c", 0), ("c", "d", 0)]
                       if lane_index[0] == "a" else [("j", "b", 0), ("b", "c", 1),
                                                     ("c", "d", 0)])
        self.road.vehicles.append(v)
        self._credit[lane_index[0]] -= 1.0

    def _advance(self, seconds: int, accel: float | None) -> None:
        """`seconds` 1-s steps of the road: inflows, sub-steps, exits, speed histories."""
        c = self.config
        dt = 1.0 / c["substeps"]
        for _ in range(seconds):
            self._credit["a"] += c["q_in"] / 3600.0
            self._credit["j"] += c["q_on"] / 3600.0
            if self._credit["a"] >= 1.0:
                self._spawn(("a", "b", 0), c["v_free"])
            if self._credit["j"] >= 1.0:
                self._spawn(("j", "b", 0), c["v_ramp"])
            for _ in range(c["substeps"]):
                if accel is not None and self.ego is not None:
                    self.ego.action = {"acceleration": accel, "steering": 0.0}
                self.road.act()
                if accel is not None and self.ego is not None:
                    self.ego.action = {"acceleration": accel, "steering": 0.0}
                self.road.step(dt)
                if self.ego is not None:
                    self.ego.speed = max(0.0, self.ego.speed)
            self.road.vehicles = [v for v in self.road.vehicles
                                  if v.position[0] < c["length"] or v is self.ego]
            for v in self.road.vehicles:
                self._hist.setdefault(id(v), deque(maxlen=HISTORY_STEPS)).appendleft(v.speed)
            self.t += 1

    # ------------------------------------------------------------------ gym API --------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        update = reset_config_update(options)
        if update is not None:
            self.config = merge_config({**self.config, **update})
        from highway_env.vehicle.kinematics import Vehicle

        self.road = self._make_road()
        self.ego, self.t, self.steps = None, 0, 0
        self._credit = {"a": float(self.np_random.uniform()), "j": float(
            self.np_random.uniform())}
        self._hist: dict[int, deque] = {}
        self._advance(self.config["warmup"], None)
        lane = self.road.network.get_lane(("a", "b", 0))
        x0 = self.config["ego_start"]
        near = [v for v in self.road.vehicles if v.lane_index == ("a", "b", 0)
                and abs(v.position[0] - x0) < 12.0]
        for v in near:                                   # make room: the ego takes its place
            self.road.vehicles.remove(v)
        speed = float(np.mean([v.speed for v in near])) if near else self.config["v_free"]
        self.ego = Vehicle(self.road, lane.position(x0, 0.0), heading=0.0, speed=speed)
        self.road.vehicles.append(self.ego)
        self.ego.speed = speed = min(speed, float(self._row()[3]))  # enter at a safe speed (A8)
        self._hist[id(self.ego)] = deque([speed], maxlen=HISTORY_STEPS)
        self.min_merge_speed = np.inf
        self.collisions = 0
        self.interventions = 0
        self._followers_before = self._follower_speeds()
        row = self._row()
        return self._obs(row), self._info(row, 0.0, 0.0)

    def step(self, action):
        if self.road is None:
            raise RuntimeError("call reset() before step()")
        c = self.config
        accel = parse_action(action, {"action": "continuous", "a_max": c["a_max"],
                                      "b_max": c["b_max"]}, self.action_space)
        v_before = self.ego.speed
        v_safe = float(self._row()[3])                  # (A8) of the current gap, m/s
        capped = v_before + accel > v_safe
        if capped:                                       # (C3): the safe speed caps the request
            accel = max(v_safe - v_before, -v_before)
        self.interventions += int(capped)
        others_crashed = sum(v.crashed for v in self.road.vehicles if v is not self.ego)
        self._advance(1, accel)
        self.steps += 1
        row = self._row()
        x = self.ego.position[0]
        if c["x_on"] - 500.0 <= x <= c["x_on"] + c["merge_length"] + 500.0:
            self.min_merge_speed = min(self.min_merge_speed, self.ego.speed)
        drop = self._follower_drop()
        crashed = bool(self.ego.crashed)
        self.collisions += crashed
        new_crashes = sum(v.crashed for v in self.road.vehicles if v is not self.ego)
        terminated = bool(crashed or x > c["x_on"] + c["merge_length"] + 300.0)
        truncated = bool(not terminated and self.steps >= c["max_steps"])
        reward = self.ego.speed / c["v_free"] - float(crashed)
        info = self._info(row, self.ego.speed - v_before, drop)
        info["others_crashed"] = int(new_crashes - others_crashed)
        info["safety_intervention"] = bool(capped)
        return self._obs(row), float(reward), terminated, truncated, info

    # ------------------------------------------------------------------ pieces ---------------

    def _leader(self):
        ahead = [v for v in self.road.vehicles if v is not self.ego and abs(v.position[1]) <
                 LANE_W / 2 and v.position[0] > self.ego.position[0]]
        return min(ahead, key=lambda v: v.position[0]) if ahead else None

    def _followers(self, k: int = 3):
        behind = [v for v in self.road.vehicles if v is not self.ego and abs(v.position[1]) <
                  LANE_W / 2 and v.position[0] < self.ego.position[0]]
        return sorted(behind, key=lambda v: -v.position[0])[:k]

    def _follower_speeds(self) -> dict:
        return {id(v): v.speed for v in self._followers()}

    def _follower_drop(self) -> float:
        """Sum of the speed drops (m/s) over the last step of the followers seen before it."""
        now = {id(v): v.speed for v in self.road.vehicles}
        drop = sum(max(0.0, v0 - now[i]) for i, v0 in self._followers_before.items() if i in now)
        self._followers_before = self._follower_speeds()
        return drop

    def _row(self) -> np.ndarray:
        """The ego's control row (control.external.OBS_FIELDS, SI)."""
        c, ego = self.config, self.ego
        row = np.zeros(len(OBS_FIELDS))
        lead = self._leader()
        v = ego.speed
        if lead is None:
            gap, v_l, hist = NO_LEADER_GAP_M, c["v_free"], [c["v_free"]] * HISTORY_STEPS
        else:
            gap = lead.position[0] - ego.position[0] - D_M
            v_l = lead.speed
            hist = list(self._hist.get(id(lead), [v_l]))
        x = ego.position[0]
        gap_cm = int(np.clip(round(gap * 100), 0, 10**9))
        v_safe = safe_speed(gap_cm, int(round(v_l * 100)), self._b_grid) / 100.0
        ramp = [u for u in self.road.vehicles if u.position[1] > LANE_W / 2]
        other = min(ramp, key=lambda u: abs(u.position[0] - x)) if ramp else None
        values = {"v": v, "gap": gap, "v_leader": v_l, "v_safe": min(v_safe, 1e3),
                  "x_rel_merge": x - c["x_on"], "lane": 0.0,
                  "in_merge": float(c["x_on"] <= x <= c["x_on"] + c["merge_length"]),
                  "other_dx": 0.0 if other is None else other.position[0] - x,
                  "other_v": 0.0 if other is None else other.speed,
                  "has_other": float(other is not None)}
        for k in range(1, HISTORY_STEPS):
            values[f"v_leader_lag{k}"] = hist[k] if k < len(hist) else hist[-1]
        for i, name in enumerate(OBS_FIELDS):
            row[i] = values[name]
        return row

    def _obs(self, row: np.ndarray) -> np.ndarray:
        return observations_from_rows(row[None])[0].astype(np.float32)

    def _info(self, row: np.ndarray, dv: float, drop: float) -> dict:
        v, gap = float(row[C_V]), float(row[C_GAP])
        h = time_headway(gap, v)
        return {"ego": {"v": v, "x_rel_merge": float(row[C_X_REL]), "acceleration": dv,
                        "time_headway": None if h != h else float(h),
                        "min_speed_merge": None if self.min_merge_speed == np.inf
                        else float(self.min_merge_speed)},
                "follower_speed_drop": drop, "collision": bool(self.ego.crashed),
                "collisions_total": self.collisions,
                "safety_interventions_total": self.interventions, "ego_observation": row.copy(),
                "vehicles": len(self.road.vehicles), "t": self.steps}

    def render(self):
        """An rgb_array of the ego's neighbourhood (highway-env graphics)."""
        if self.render_mode != "rgb_array":
            return None
        if self.road is None:
            raise RuntimeError("call reset() before render()")
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        from tpacc_gym.envs.render import COLORS, draw_road

        for v in self.road.vehicles:
            v.color = COLORS[3] if v is self.ego else COLORS[0]
        return draw_road(self.road, self.road.vehicles,
                         np.array([self.ego.position[0], LANE_W / 2]))


def config_table() -> str:
    """The markdown table of every config key with its default and allowed range."""
    rows = ["| key | default | allowed |", "|---|---|---|"]
    for key, value in default_config().items():
        lo, hi = RANGES[key]
        rows.append(f"| `{key}` | `{value!r}` | [{lo:g}, {hi:g}] |")
    return "\n".join(rows) + ("\n\nAlso ego_start < x_on < length − merge_length − 300 m.\n")


TPACCHighwayMergeEnv.__doc__ += "\n    ## Config keys\n\n" + "\n".join(
    "    " + line if line else "" for line in config_table().splitlines()) + "\n"
