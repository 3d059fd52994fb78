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

## Rendering
`render_mode="rgb_array"`: the ego's neighbourhood with highway-env's road and vehicle graphics,
headless (`envs.render`; human blue, ACC red, TPACC yellow, ego green); works with
Gymnasium's `RecordVideo` (needs moviepy, in the `highway` extra).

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

from tpacc_gym.core.runner import BatchSimulator, default_detectors
from tpacc_gym.envs import observation as obs_layout
from tpacc_gym.envs.config import default_config, merge_config, scenario
from tpacc_gym.envs.episode import (
    EgoEpisode,
    accel_to_action,
    action_to_accel,
    ego_rows,
    row_index,
)

__all__ = ["TPACCOnRampEnv", "accel_to_action", "action_to_accel", "make_simulator",
           "parse_action"]


def make_simulator(config: dict, batch: int) -> BatchSimulator:
    """The shared simulator of `batch` ego episodes (streams are set when each one starts)."""
    from tpacc_gym.core.noise import realisation_rng

    sc = scenario(config)
    return BatchSimulator(sc, [realisation_rng(0, i) for i in range(batch)],
                          duration=config["max_steps"] + 60, detectors_m=default_detectors(sc),
                          map_dt=10 if config["record_episode"] else 0, map_dx_m=50.0)


def parse_action(action, config: dict, action_space) -> float:
    """The requested acceleration (m/s²) of one action; ValueError for NaN/inf or an invalid
    discrete action. Continuous actions outside [-1, 1] are clipped."""
    if config["action"] == "discrete":
        a = np.asarray(action)
        if a.size != 1 or not np.issubdtype(a.dtype, np.integer) or not (
                0 <= int(a.reshape(-1)[0]) < action_space.n):
            raise ValueError(f"action = {action!r} is not in {action_space}")
        return float(config["discrete_actions"][int(a.reshape(-1)[0])])
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.size != 1:
        raise ValueError(f"action must have shape (1,), got {np.shape(action)}")
    if not np.isfinite(a[0]):
        raise ValueError(f"action = {a[0]!r} must be finite; the state is unchanged")
    return action_to_accel(np.clip(a[0], -1.0, 1.0), config["a_max"], config["b_max"])


def spaces(config: dict):
    """(observation space, action space, observation names) of a config."""
    low, high = obs_layout.bounds(config["follower"], config["frames"])
    obs_space = gym.spaces.Box(low, high, dtype=np.float32)
    if config["action"] == "continuous":
        act_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
    else:
        act_space = gym.spaces.Discrete(len(config["discrete_actions"]))
    return obs_space, act_space, obs_layout.feature_names(config["follower"], config["frames"])


class TPACCOnRampEnv(gym.Env):
    """See the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(self, config: dict | None = None, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode = {render_mode!r} is not one of [None, 'rgb_array']")
        self.render_mode = render_mode
        self._renderer = None
        self.config = merge_config(default_config(), config)
        self.observation_space, self.action_space, self.observation_names = spaces(self.config)
        self.sim: BatchSimulator | None = None
        self.episode: EgoEpisode | None = None

    @staticmethod
    def default_config() -> dict:
        return default_config()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            unknown = sorted(set(options) - {"config"})
            if unknown:
                raise ValueError(f"reset options: unknown key(s) {unknown}; allowed: ['config']")
            if "config" in options:
                self.config = merge_config(self.config, options["config"])
                self.observation_space, self.action_space, self.observation_names = spaces(
                    self.config)
                self.sim = None
                self._renderer = None
        if self.sim is None:
            self.sim = make_simulator(self.config, 1)
            self.episode = EgoEpisode(self.sim, 0, self.config)
        # the traffic's noise stream: drawn from the env's seeded generator (reset(seed=...))
        self.stream = int(self.np_random.integers(0, 2**63 - 1))
        self.episode.start(self.stream)
        info = self.episode.observe(ego_rows(self.sim))
        self._done = False
        return self.episode.observation(), info

    def render(self):
        """An rgb_array of the ego's neighbourhood (highway-env graphics; `envs.render`)."""
        if self.render_mode != "rgb_array":
            return None
        if self.episode is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from tpacc_gym.envs.render import Renderer

            self._renderer = Renderer(self.scenario)
        return self._renderer.frame(self.sim, 0, self.episode.ego)

    def plot_episode(self, path=None):
        """Speed time-space diagram of the episode so far with the ego's trajectory (white);
        needs config record_episode=True. Saved to `path` if given; returns the Axes."""
        if not self.config["record_episode"]:
            raise RuntimeError("plot_episode needs config {'record_episode': True}")
        from tpacc_gym.metrics.detectors import speed_map
        from tpacc_gym.plots import plot_speed_map, save_figure

        rec, road = self.sim.recorders, self.scenario.road
        t_now = int(self.sim.state.t[0]) - self.scenario.warmup_steps
        bins = max(1, t_now // rec.map_dt)                 # whole bins only
        m = speed_map(rec.map_vsum[0, :bins], rec.map_count[0, :bins])
        ax = plot_speed_map(m, rec.map_dt * np.arange(bins), 50.0 * np.arange(m.shape[1]),
                            title=f"episode, ego {self.ego}", x_on_m=road.x_on,
                            merge_end_m=road.x_on + road.merge_length, time_bin_s=rec.map_dt,
                            space_bin_m=50.0)
        track = np.array(self.episode.track)
        ax.plot(track[:, 0] / 60.0, track[:, 1] / 1000.0, "w-", lw=2, label="ego")
        ax.legend(loc="upper left")
        if path is not None:
            save_figure(ax.figure, path)
        return ax

    @property
    def scenario(self):
        return self.sim.scenario

    @property
    def ego(self) -> int:
        return self.episode.ego

    def step(self, action):
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode has ended: call reset()")
        accel = parse_action(action, self.config, self.action_space)
        ep = self.episode
        requests = np.zeros(self.sim._n_ext)
        requests[ep.index] = accel
        ep.begin_step()
        _, where = self.sim.step_with_requests(requests)        # one kernel call
        terminated, truncated, rewards, capped = ep.finish_step(row_index(where))
        self._done = terminated or truncated
        return (ep.observation(), ep.reward(rewards), terminated, truncated,
                ep.info(rewards, capped))
