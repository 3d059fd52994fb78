"""The measurements of one agent on the seed paper's criteria (issue "agents/ and the
evaluation
harness"): string stability, the Fig. 2 bottleneck test, P(B) at 2 % and 20 % share, throughput
and travel time, and episodes of TPACC-OnRamp-v0.

An agent is "human" (no automated vehicles), a preset of `tpacc_gym.agents.PRESETS` or an SB3 model
file.
Presets of the core's laws (ACC, TPACC) run as simulated ACC/TPACC vehicles, which is the same
physics as the policy driving them through the external-control path (tests/agents) and faster;
every other agent drives the automated vehicles as external ones, one batched predict per step.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

import tpacc_gym as tg
from tpacc_gym.agents import PRESETS, make_policy
from tpacc_gym.core.params import check_number
from tpacc_gym.experiments.spec import Curve, SweepSpec
from tpacc_gym.experiments.sweep import run_sweep
from tpacc_gym.metrics.disturbances import merge_speed_drops, moving_jams, travel_times
from tpacc_gym.metrics.safety import Envelope, concat_steps, step_safety, trajectory_steps
from tpacc_gym.metrics.served import POINT_FIELDS
from tpacc_gym.metrics.string_stability import string_stability

HUMAN = "human"
ROAD = tg.RoadParams()
# The stretch scored at the bottleneck: the merging region ± 500 m (as results/fig2).
WINDOW_M = (ROAD.x_on - 500.0, ROAD.x_on + ROAD.merge_length + 500.0)
JAM_SPEED_MPS = 5.0                   # a moving jam: the map speed below this ...
JAM_AT_M = ROAD.x_on - 1000.0         # ... passing 1 km upstream of the merge


@dataclasses.dataclass(frozen=True)
class Settings:
    """What an evaluation runs. Flows in veh/h, times in s."""

    runs: int = 100                        # realisations per P(B) point
    duration: int = 1800                   # T_ob of the P(B) runs
    shares: tuple[float, ...] = (0.02, 0.2)
    q_in: float = 2000.0
    q_ons: tuple[float, ...] = (300.0, 320.0, 340.0)   # q_sum 2300-2340 around q_P (2320),
                                                        # on the grid of results/fig3
    bottleneck_q: tuple[float, float] = (2002.6, 320.0)  # Fig. 2 flows, 100 % share
    bottleneck_duration: int = 1800
    env_seeds: int = 20                    # TPACC-OnRamp-v0 episodes (seeds 0 .. n-1)
    # A busier on-ramp than the env's default (320 veh/h), so that vehicles merge around the
    # ego: at the default every baseline drives the same free-flow episode (return 199.5 each).
    env_config: dict = dataclasses.field(default_factory=lambda: {"q_on": 600.0})
    platoon: int = 8                       # followers of the string-stability probes
    seed: int = 0
    workers: int | None = None
    backend: str = "local"
    # q_P per agent (tpacc_gym.training.qp_grid): the P(B) grid grows from q_ons in steps of
    # grid_step
    # (veh/h of q_on, at most 25) within grid_q_on until it brackets P(B) <= 0.1 to >= 0.9
    q_p: bool = True                       # False: no grid (tiny boards that never break down)
    grid_step: float = 20.0
    grid_q_on: tuple[float, float] = (100.0, 800.0)
    grid_rounds: int = 6
    # safety and comfort in traffic (metrics.safety): realisations with trajectories at the
    # middle P(B) point of each share; the envelope's fields (metrics.safety.Envelope)
    safety_runs: int = 10
    envelope: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        check_settings(self)


def check_settings(s: Settings) -> None:
    """ValueError naming the field and its allowed range for settings that cannot run."""
    check_number("Settings", "grid_step", s.grid_step, 0.0, 25.0, low_open=True)
    check_number("Settings", "grid_rounds", s.grid_rounds, 1, 50, integer=True)
    check_number("Settings", "safety_runs", s.safety_runs, 1, 100, integer=True)
    check_number("Settings", "seed", s.seed, 0, 2**31 - 1, integer=True)
    if len(s.grid_q_on) != 2 or not s.grid_q_on[0] < s.grid_q_on[1]:
        raise ValueError(f"Settings.grid_q_on = {s.grid_q_on!r} must be two on-ramp flows "
                         f"(veh/h) low < high")
    for q in s.q_ons:
        check_number("Settings", "q_ons", q, *s.grid_q_on)   # inside the grid's range
        steps = (q - s.q_ons[0]) / s.grid_step
        if abs(steps - round(steps)) > 1e-9:
            raise ValueError(f"Settings.q_ons = {list(s.q_ons)} do not lie on the q_P grid "
                             f"(steps of grid_step = {s.grid_step:g} veh/h from "
                             f"{s.q_ons[0]:g})")
    envelope_of(s)


def envelope_of(s: Settings) -> Envelope:
    """The settings' `metrics.safety.Envelope` (ValueError naming an unknown field)."""
    known = {f.name for f in dataclasses.fields(Envelope)}
    unknown = sorted(set(s.envelope) - known)
    if unknown:
        raise ValueError(f"Settings.envelope: unknown field(s) {unknown}; allowed: "
                         f"{sorted(known)}")
    return Envelope(**s.envelope)


@dataclasses.dataclass
class Agent:
    """One agent: its spec, display name, policy (None for human) and, for presets of the core's
    laws, the simulated vehicle type and parameters that are the same physics."""

    spec: str
    name: str
    policy: object | None
    native: tuple[str, object] | None

    @property
    def slug(self) -> str:
        """File-name form of the agent: the preset name, or the model file's stem."""
        path = Path(self.spec)
        name = self.spec if self.spec in PRESETS or self.spec == HUMAN else (
            f"{path.parent.name}_{path.stem}" if path.parent.name else path.stem)
        return "".join(c if c.isalnum() or c in "-._" else "_" for c in name)

    def scenario_kwargs(self) -> dict:
        """av_model and parameter group of this agent's automated vehicles."""
        if self.native is not None:
            model, params = self.native
            return {"av_model": model, model: params}
        return {"av_model": "external"}

    def policy_spec(self) -> str | None:
        """The sweep's policy spec (`tpacc_gym.agents.specs.resolve_policy`) when driven
        externally: the preset's name or the model file's absolute path."""
        if self.policy is None or self.native is not None:
            return None
        return self.spec if self.spec in PRESETS else str(Path(self.spec).resolve())


def make_agent(spec: str) -> Agent:
    """An `Agent` from "human", a preset name or an SB3 model path (errors name the spec)."""
    if spec == HUMAN:
        return Agent(HUMAN, "human only", None, None)
    policy = make_policy(spec)
    model = getattr(policy, "native_model", None)
    native = (model, policy.params) if model is not None else None
    return Agent(spec, getattr(policy, "name", spec), policy, native)


def run_string_stability(agent: Agent, s: Settings) -> dict | None:
    """Sine-sweep gain per ω and pulse figures of a platoon of the agent (None for human)."""
    if agent.policy is None:
        return None
    if agent.native is not None:
        rep = string_stability(agent.native[0], agent.native[1], n_vehicles=s.platoon)
    else:
        rep = string_stability(agent.policy, n_vehicles=s.platoon)
    return {"gain": rep.gain, "gain_low": rep.gain_low, "gain_high": rep.gain_high,
            "stable": bool(rep.stable),
            "omegas": rep.omegas.tolist(), "gain_per_omega": rep.gain_per_omega.tolist(),
            "pulse_head_to_tail": rep.pulse_head_to_tail,
            "pulse_min_speed_mps": float(rep.pulse_min_speed[-1]),
            "interventions": rep.interventions, "cap_share": rep.cap_share,
            "override_mean_mps": rep.override_mean_mps, "safety": rep.safety}


def run_bottleneck(agent: Agent, s: Settings) -> dict:
    """The Fig. 2 test (100 % share; human only: 0 %): speed drops at the merge, moving jams,
    downstream flow against the demand, and the travel time of everyone due: the time through
    the stretch plus the mean entrance delay (s, vehicles still waiting at the entrance count
    their wait so far), with the vehicles still waiting at the end."""
    q_in, q_on = s.bottleneck_q
    share = 0.0 if agent.policy is None else 1.0
    sc = tg.Scenario(q_in=q_in, q_on=q_on, av_share=share,
                     **(agent.scenario_kwargs() if share else {}))
    controller = agent.policy if share and agent.native is None else None
    r = tg.simulate(sc, duration=s.bottleneck_duration, seed=s.seed, trajectories=True,
                    controller=controller, progress=False)
    md = merge_speed_drops(r.trajectories, *WINDOW_M)
    main = md.drop[~md.merged]
    k_down = int(np.argmin(np.abs(r.detector_positions - WINDOW_M[1])))
    tt = travel_times(r.trajectories, *WINDOW_M)
    stretch = float(tt.mean()) if tt.size else float("nan")
    delay = r.served["entrance_delay_s"]
    throughput = float(np.nanmean(r.detector_flow[:, k_down]))
    return {
        "largest_drop_mps": md.largest_drop,
        "largest_drop_main_mps": float(main.max()) if main.size else 0.0,
        "mean_drop_main_mps": float(main.mean()) if main.size else 0.0,
        "moving_jams": moving_jams(r.speed_map, r.map_positions, JAM_AT_M, JAM_SPEED_MPS),
        "breakdown": r.breakdown,
        "throughput_veh_h": throughput,
        "demand_veh_h": q_in + q_on,
        "throughput_share": throughput / (q_in + q_on),
        "stretch_time_s": stretch,
        "entrance_delay_s": delay,
        "travel_time_s": stretch + delay,
        "free_travel_time_s": (WINDOW_M[1] - WINDOW_M[0]) / sc.kk.v_free,
        "waiting_at_end": int(r.counts.queued),
        "queue_max": int(max(r.served["queue_max_main"], r.served["queue_max_ramp"])),
        "cap_share": r.served["cap_share"],
        "vehicles_scored": int(md.vid.size),
    }


def agent_shares(agent: Agent, s: Settings) -> tuple[float, ...]:
    """The shares the agent's P(B) is measured at (human only: 0, standing for every share)."""
    return (0.0,) if agent.policy is None else tuple(s.shares)


def scenario_of(agent: Agent, s: Settings, share: float) -> tg.Scenario:
    """The P(B) scenario of the agent at `share` (q_on set by the sweep's axis)."""
    return tg.Scenario(q_in=s.q_in, av_share=share, **(agent.scenario_kwargs() if share else {}))


def breakdown_spec(agent: Agent, s: Settings, flows: dict | None = None) -> SweepSpec:
    """P(B) curves of the agent at each share over s.q_ons (human only: one curve), or over
    flows[share] (q_on, veh/h) for the shares in `flows`."""
    flows = flows or {share: tuple(s.q_ons) for share in agent_shares(agent, s)}
    curves = []
    for share, q_ons in flows.items():
        curves.append(Curve(label=f"share={share:g}", base=scenario_of(agent, s, share),
                            axis="q_on", flows=tuple(q_ons),
                            policy=agent.policy_spec() if share else None))
    # a policy driven externally: one task per point, so that each predict covers all of its
    # realisations (fewer, larger batches); simulated vehicles: the sweep's default chunks
    chunk = s.runs if agent.policy_spec() is not None else 25
    return SweepSpec(curves=tuple(curves), runs=s.runs, duration=s.duration, seed=s.seed,
                     chunk=chunk)


def run_breakdowns(agent: Agent, s: Settings, out: Path, progress) -> list[dict]:
    """P(B) with Wilson intervals per (share, flow), from a resumable sweep in out/."""
    result = run_sweep(breakdown_spec(agent, s), out, backend=s.backend, workers=s.workers,
                       progress=progress)
    rows = []
    for r in result.summary:
        shares = ([float(r["curve"].split("=")[1])] if agent.policy is not None
                  else list(s.shares))            # human only: the same runs for every share
        for share in shares:
            rows.append({"share": share, "q_sum": r["q_sum"], "p": r["p"], "low": r["low"],
                         "high": r["high"], "runs": r["runs"], "breakdowns": r["breakdowns"],
                         **{k: r[k] for k in POINT_FIELDS}})
    return rows


def run_safety(agent: Agent, s: Settings) -> dict:
    """Safety and comfort in traffic (`metrics.safety.step_safety`, with the settings'
    envelope): the AV-steps (human only: every vehicle's) of `s.safety_runs` realisations
    (seed s.seed, runs 0 ..) of each share's middle P(B) point, q_sum = q_in + the middle of
    q_ons, recorded with trajectories. Keyed by share ("0.2")."""
    envelope = envelope_of(s)
    q_on = s.q_ons[len(s.q_ons) // 2]
    out = {}
    for share in agent_shares(agent, s):
        sc = dataclasses.replace(scenario_of(agent, s, share), q_on=q_on)
        controller = agent.policy if share and agent.native is None else None
        vtypes = (0,) if not share else (1, 2, 3)           # VTYPE_HUMAN / the AV types
        steps, floored, av_steps = [], 0, 0
        for i in range(s.safety_runs):
            r = tg.simulate(sc, duration=s.duration, seed=s.seed, run=i, trajectories=True,
                            controller=controller, progress=False)
            steps.append(trajectory_steps(r.trajectories, sc.kk.d, vtypes))
            floored, av_steps = floored + r.served["av_floored"], av_steps + r.served["av_steps"]
        stats = step_safety(concat_steps(steps), envelope)
        out[f"{share:g}"] = {"q_sum": s.q_in + q_on, "runs": s.safety_runs, **stats,
                             "floored_share": floored / av_steps if share and av_steps
                             else None}
    return out


def run_env(agent: Agent, s: Settings) -> dict | None:
    """One TPACC-OnRamp-v0 episode per seed 0 .. env_seeds-1 with the agent driving the ego
    (None for human); see `env_episodes`."""
    if agent.policy is None:
        return None
    return env_episodes(agent.policy, s.env_seeds, s.env_config)


def env_episodes(policy, seeds: int, config: dict) -> dict:
    """One episode per seed 0 .. seeds-1 of TPACC-OnRamp-v0 (config) with `policy` driving the
    ego, all in one vector env: mean return (and sd), reward terms summed per episode, the ego's
    min speed at the merge (mean and lowest), safety interventions per episode."""
    from tpacc_gym.envs import REWARD_TERMS, TPACCOnRampVectorEnv

    n = seeds
    venv = TPACCOnRampVectorEnv(num_envs=n, config=config)
    obs, _ = venv.reset(seed=list(range(n)))
    done = np.zeros(n, np.bool_)
    ret = np.zeros(n)
    terms = {t: np.zeros(n) for t in REWARD_TERMS}
    min_merge, interventions, steps = np.full(n, np.nan), np.zeros(n, np.int64), np.zeros(n)
    while not done.all():
        actions, _ = policy.predict(obs, deterministic=True)
        obs, rewards, te, tr, info = venv.step(np.asarray(actions, np.float32).reshape(n, -1))
        ended = te | tr
        live = ~done
        ret[live] += rewards[live]
        for t in REWARD_TERMS:
            step_terms = info["rewards"][t].copy()
            if ended.any():
                step_terms[ended] = info["final_info"]["rewards"][t][ended]
            terms[t][live] += step_terms[live]
        for i in np.flatnonzero(ended & live):
            fin = venv.final_infos[int(i)]
            m = fin["ego"]["min_speed_merge"]
            min_merge[i] = np.nan if m is None else m
            interventions[i] = fin["safety_interventions_total"]
            steps[i] = fin["t"]
        done |= ended
    with warnings.catch_warnings():                   # no episode reached the merge zone
        warnings.simplefilter("ignore", RuntimeWarning)
        return {"episodes": n, "return_mean": float(ret.mean()), "return_std": float(ret.std()),
                "terms": {t: float(v.mean()) for t, v in terms.items()},
                "min_merge_speed_mps": float(np.nanmean(min_merge)),
                "min_merge_speed_lowest_mps": float(np.nanmin(min_merge)),
                "interventions_mean": float(interventions.mean()),
                "episode_steps_mean": float(steps.mean())}


def run_highway(agent: Agent, seeds: int, config: dict | None = None) -> dict | None:
    """The agent driving the ego of TPACC-HighwayMerge-v0 (highway-env's IDM/MOBIL world), one
    episode per seed 0 .. seeds-1: min speed at the merge, largest deceleration, speed drop
    passed to the 3 followers, time headways, safety caps, collisions (None for human)."""
    if agent.policy is None:
        return None
    from tpacc_gym.envs.highway_merge import TPACCHighwayMergeEnv

    env = TPACCHighwayMergeEnv(config=config)
    mins, decel, drops, headways, caps, ego_crash, other_crash = [], [], [], [], [], 0, 0
    for seed in range(seeds):
        obs, info = env.reset(seed=seed)
        done, worst, drop = False, 0.0, 0.0
        while not done:
            action, _ = agent.policy.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(
                np.asarray(action, np.float32).reshape(1))
            done = terminated or truncated
            worst = min(worst, info["ego"]["acceleration"])
            drop += info["follower_speed_drop"]
            other_crash += info["others_crashed"]
            if info["ego"]["time_headway"] is not None:
                headways.append(info["ego"]["time_headway"])
        m = info["ego"]["min_speed_merge"]
        mins.append(np.nan if m is None else m)
        decel.append(worst)
        drops.append(drop)
        caps.append(info["safety_interventions_total"])
        ego_crash += info["collisions_total"]
    h = np.array(headways) if headways else np.array([np.nan])
    return {"episodes": seeds, "min_merge_speed_mps": float(np.nanmean(mins)),
            "min_merge_speed_lowest_mps": float(np.nanmin(mins)),
            "largest_decel_mps2": float(-min(decel)), "follower_drop_mps": float(np.mean(drops)),
            "headway_mean_s": float(np.mean(h)), "headway_p10_s": float(np.percentile(h, 10)),
            "headway_p90_s": float(np.percentile(h, 90)),
            "safety_caps_per_episode": float(np.mean(caps)), "ego_collisions": int(ego_crash),
            "other_collisions": int(other_crash)}
