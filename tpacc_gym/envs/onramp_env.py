"""TPACC-OnRamp-v0: one controllable vehicle in Kerner–Klenov mixed traffic at an on-ramp.

The env is `TPACCOnRampEnv`; its docstring (`help(env.unwrapped)`) has Gymnasium's sections:
description, spaces, rewards, starting state, episode end, arguments with the config table.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tpacc_gym.control import observation as obs_layout
from tpacc_gym.envs.actions import (
    accel_to_action,
    action_space,
    action_to_accel,
    parse_action,
)
from tpacc_gym.envs.config import (
    config_table,
    default_config,
    merge_config,
    reset_config_update,
)
from tpacc_gym.envs.episodes import MAP_DT_S, MAP_DX_M, EgoBatch
from tpacc_gym.envs.render import check_render_mode

__all__ = ["TPACCOnRampEnv", "accel_to_action", "action_to_accel", "spaces"]


def spaces(config: dict):
    """(observation space, action space, observation names) of a config."""
    low, high = obs_layout.bounds(config["follower"], config["frames"])
    obs_space = gym.spaces.Box(low, high, dtype=np.float32)
    return (obs_space, action_space(config),
            obs_layout.feature_names(config["follower"], config["frames"]))


class TPACCOnRampEnv(gym.Env):
    """TPACC-OnRamp-v0: one controllable vehicle in Kerner–Klenov mixed traffic at an on-ramp.

    ## Description
    A single-lane road with an on-ramp bottleneck (seed paper; docs/model.md#road): human drivers
    follow the stochastic KK model, a share of automated vehicles classical ACC or TPACC. After the
    warm-up the vehicle nearest to `ego_start` m upstream of the merge (a distance, or drawn from
    [lo, hi]; default [200, 1000] m) becomes the ego, an externally controlled vehicle whose
    acceleration the agent sets each 1-s step. Its lane: `ego_lane` "main" (default), "ramp" or
    "both" (the on-ramp with `ramp_probability`, default 0.25: that share of the episodes begins
    with a merge). A reset continues the running traffic with a new ego unless `traffic_horizon` has
    passed or `fresh_road_probability` (0.25) draws a fresh road: episodes start in free flow,
    congestion and at the merge.

    ## Action Space
    `Box(-1, 1, (1,), float32)`, mapped linearly to [-b_max, a_max] m/s² (`action_to_accel`);
    outside the box it is clipped. NaN or inf raise ValueError and change nothing. The request then
    goes through the core's (C2)–(C3): floored to 0.01 m/s², clipped, capped by the safe speed (a
    cap is a safety intervention). With `action="discrete"`: `Discrete(n)` over `discrete_actions`.

    ## Observation Space
    float32 `Box` with finite bounds, layout
    `tpacc_gym.control.observation.feature_names(follower, frames)`:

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
    Weighted sum (weights `reward_weights`, defaults `control.reward.DEFAULT_WEIGHTS`) of named
    terms, each in `info["rewards"]`, every one a cost (≤ 0 on average); formulas and the choice of
    the weights: `tpacc_gym.control.reward`, docs/model.md#rewards:
    - efficiency = v / v_free − 1 (summed over the trip: minus its travel time, plus a constant);
    - comfort = −(Δv / a_max)²;
    - speed_dip: the dip below the entry speed in the merge zone (x_on − 500 m … end + 500 m);
    - disturbance: the speed drops of the next `disturbance_followers` followers;
    - headway: a band `headway_band` (default [1, 3] s) of free time headways; tailgating below it
      and hanging back above it (while slower than the lane's free speed − 1 m/s) cost;
    - safety = −override / a_max, the m/s by which the safe speed (A7) cut the request
      (`info["safety_override_mps"]`);
    - throughput, queue, bottleneck, breakdown: the road's (weight 0 by default; `info["road"]`).

    ## Starting State
    Warm-up with q_in only (L/v_free + 5 min), then q_on on and the ego chosen as above (if the
    ego's lane is empty, the traffic runs on until a vehicle is on it; the config guarantees one
    within 1 h: the lane's inflow is at least 1 veh/h, and an on-ramp ego needs a ramp of at least
    v_free,on · 1 s). Successive
    episodes share the traffic for `traffic_horizon` s (default 1800 s, the paper's T_ob): a reset
    without a seed picks a new ego in the running traffic (the last one, if still on the road,
    drives on as its own type), and after the horizon the road is warmed up afresh with a new
    noise stream. `reset(seed=...)` always starts a fresh road; `traffic_horizon=0` warms up at
    every reset (independent episodes, 10–15 ms each on the paper's road). `info["traffic_t"]`
    is the traffic's time since its warm-up; the breakdown flag and time refer to that traffic.
    `warm_snapshots=K` (default 0) skips the warm-up of fresh roads: each starts as one of K
    warmed-up roads kept by the env (docs/model.md#control-layer), continued with its own noise
    stream.

    ## Rendering
    `render_mode="rgb_array"`: the ego's neighbourhood with highway-env's road and vehicle graphics,
    headless (`envs.render`; human blue, ACC red, TPACC yellow, ego green; the merge zone shaded),
    with a band reading out t, the ego's speed, gap, x − x_on and the safe-speed caps. Gymnasium's
    `RecordVideo` saves one frame per 1-s step (render_fps = 1);
    `tpacc_gym.envs.video.RecordSmoothVideo` saves 10 frames per step, interpolated, at 10 fps
    (both need moviepy, in the `highway` extra).

    ## Episode End
    Terminated when the ego leaves the road downstream; truncated after `max_steps` steps.

    ## Arguments
    `gym.make("TPACC-OnRamp-v0", config={...})`, `reset(seed=..., options={"config": {...}})`;
    `tpacc_gym.envs.config.default_config()` (also `TPACCOnRampEnv.default_config()`) lists
    every key, in the table below. Unknown keys and bad values raise at make/reset.
    `env.unwrapped.configure({...})` (highway-env's habit) sets keys for the next reset.
    `gym.make_vec(..., vectorization_mode="vector_entry_point")` is the native vector env
    (`envs.vector_env`: autoreset SAME_STEP, the new episode starts in the ending step);
    "sync" and "async" add a reset step with reward 0 after each episode (NEXT_STEP).

    ## Version History
    - v0: first version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(self, config: dict | None = None, render_mode: str | None = None):
        self.render_mode = check_render_mode(render_mode)
        self._renderer = None
        self.config = merge_config(default_config(), config)
        self.observation_space, self.action_space, self.observation_names = spaces(self.config)
        self.episodes: EgoBatch | None = None
        self._done = False
        self._pending: dict = {}                     # configure()'s keys for the next reset

    @staticmethod
    def default_config() -> dict:
        """A fresh copy of the default config (every key: the class docstring's table)."""
        return default_config()

    def configure(self, config: dict) -> None:
        """Set config keys (validated now), taking effect at the next reset, as highway-env's
        `env.unwrapped.configure(...)` does; the same as reset(options={"config": config})
        except that the reset is yours to call."""
        merge_config(self.config, config)                  # raises naming a bad key
        self._pending = {**self._pending, **config}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        update = reset_config_update(options)
        if self._pending:                                  # keys set by configure()
            update, self._pending = {**self._pending, **(update or {})}, {}
        if update is not None:
            self.config = merge_config(self.config, update)
            self.observation_space, self.action_space, self.observation_names = spaces(
                self.config)
            self.episodes = None
            self._renderer = None
        if self.episodes is None:
            self.episodes = EgoBatch(self.config, 1)
        # a seed (or a new config) starts a fresh road; its noise stream comes from the env's
        # seeded generator, so reset(seed=s) is reproducible
        self.episodes.start([0], [self.np_random], force=seed is not None)
        self._done = False
        if self._renderer is not None:
            self._renderer.forget()                        # a new ego: no frames from the last
        return self.episodes.egos.obs[0].copy(), self.episodes.info(0)

    @property
    def sim(self):
        """The simulator (`core.runner.BatchSimulator`, one realisation)."""
        return None if self.episodes is None else self.episodes.sim

    @property
    def scenario(self):
        return self.sim.scenario

    @property
    def ego(self) -> int:
        """Id of the ego vehicle."""
        return int(self.episodes.egos.vid[0])

    @property
    def stream(self) -> int:
        """The noise stream of the current traffic (`core.noise.realisation_rng(stream, 0)`)."""
        return self.episodes.streams[0]

    @property
    def track(self) -> list[tuple[int, float]]:
        """(s of traffic, x m) of the ego at each step so far (config record_episode)."""
        return self.episodes.tracks[0]

    def step(self, action):
        if self.episodes is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode has ended: call reset()")
        accel = parse_action(action, self.config, self.action_space)
        ep = self.episodes
        ep.step(accel)
        eg = ep.egos
        terminated, truncated = bool(eg.terminated[0]), bool(eg.truncated[0])
        self._done = terminated or truncated
        return eg.obs[0].copy(), float(eg.reward[0]), terminated, truncated, ep.info(0)

    def render(self):
        """An rgb_array of the ego's neighbourhood (highway-env graphics; `envs.render`) with
        the readout band: t, ego speed, gap, x − x_on, safe-speed caps."""
        return self._draw(1)[-1] if self.render_mode == "rgb_array" else None

    def render_frames(self, n: int = 10) -> list:
        """The rgb_array frames since the last call: n of them, the vehicles interpolated
        between the previous 1-s step and this one, when the last call was one step ago; else
        one (after a reset). `envs.video.RecordSmoothVideo` saves them at n fps."""
        if self.render_mode != "rgb_array":
            raise RuntimeError('render_frames() needs render_mode="rgb_array"')
        return self._draw(int(n))

    def readout(self):
        """The frame's readout (`envs.render.Readout`) at the current step."""
        from tpacc_gym.control.external import NO_LEADER_GAP_M, OBS_INDEX
        from tpacc_gym.envs.render import Readout

        info = self.episodes.info(0)
        row = info["ego_observation"]
        gap = float(row[OBS_INDEX["gap"]])
        return Readout(t=float(info["t"]), v=float(row[OBS_INDEX["v"]]),
                       gap=None if gap >= NO_LEADER_GAP_M else gap,
                       x_rel=float(row[OBS_INDEX["x_rel_merge"]]),
                       caps=int(info["safety_interventions"]),
                       caps_total=int(info["safety_interventions_total"]),
                       cut=float(info["safety_override_mps"]))

    def _draw(self, n: int) -> list:
        """Renderer.frames at the current step (a list of n or 1 frames)."""
        if self.episodes is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from tpacc_gym.envs.render import Renderer

            self._renderer = Renderer(self.scenario)
        step = int(self.episodes.info(0)["traffic_t"])
        return self._renderer.frames(self.sim, 0, self.ego, step, self.readout(), n)

    def plot_episode(self, path=None):
        """Speed time-space diagram of the traffic so far with the ego's trajectory (white);
        needs config record_episode=True. Saved to `path` if given; returns the Axes."""
        if not self.config["record_episode"]:
            raise RuntimeError("plot_episode needs config {'record_episode': True}")
        if self.episodes is None:
            raise RuntimeError("call reset() before plot_episode()")
        from tpacc_gym.metrics.detectors import speed_map
        from tpacc_gym.plots import plot_speed_map, save_figure

        rec, road = self.sim.recorders, self.scenario.road
        bins = max(1, self.episodes.traffic_time(0) // rec.map_dt)        # whole bins only
        m = speed_map(rec.map_vsum[0, :bins], rec.map_count[0, :bins])
        ax = plot_speed_map(m, rec.map_dt * np.arange(bins), MAP_DX_M * np.arange(m.shape[1]),
                            title=f"episode, ego {self.ego}", x_on_m=road.x_on,
                            merge_end_m=road.x_on + road.merge_length, time_bin_s=MAP_DT_S,
                            space_bin_m=MAP_DX_M)
        track = np.array(self.track)
        ax.plot(track[:, 0] / 60.0, track[:, 1] / 1000.0, "w-", lw=2, label="ego")
        ax.legend(loc="upper left")
        if path is not None:
            save_figure(ax.figure, path)
        return ax


TPACCOnRampEnv.__doc__ += "\n    ## Config keys\n\n" + "\n".join(
    "    " + line if line else "" for line in config_table().splitlines()) + "\n"
