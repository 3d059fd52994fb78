"""RLlib on the fleet env: PPO with one shared policy for every automated vehicle, and the
export of its actor to the observation/action contract (`tpacc_gym.agents.mlp`), so the leaderboard
scores it like any other model.

    python -m tpacc_gym.training.rllib_fleet --out runs/rllib-fleet [--iterations 20] [--preset
    20pct]
        [--max-steps 600] [--batch 4000] [--seed 0]       # needs the "rllib" extra

The fleet env's PettingZoo `ParallelEnv` (`tpacc_gym.envs.fleet.parallel_env`) is given to
RLlib's multi-agent API through `FleetMultiAgentEnv` (RLlib's own `ParallelPettingZooEnv`
takes the spaces of the agents of the first reset only, and ends an episode only when every
agent of the last step is truncated, while in this env AVs enter and leave all the time).
Every agent maps to the module "shared" (`SHARED`). The run folder holds the RLlib
checkpoint (checkpoint/), progress.json (per iteration: agent-steps, env-steps, episode
return, time) and policy.npz: the shared module's deterministic actor (the mean of its
Gaussian, clipped to [-1, 1]) as plain arrays, which `tpacc_gym.agents.load_policy` reads without
unpickling anything:

    tpacc-gym evaluate runs/rllib-fleet/policy.npz --out results/leaderboard/...
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from tpacc_gym.extras import MissingExtra, require
from tpacc_gym.files import write_json_atomic
from tpacc_gym.processes import started_processes_end_with_us

ENV_NAME = "tpacc_fleet"                   # the name RLlib's registry knows the env by
SHARED = "shared"                          # the one module every agent maps to
FEATURE = "training on RLlib"


def multi_agent_env_class():
    """`FleetMultiAgentEnv` (built on first use: RLlib is an optional extra)."""
    global _ENV_CLASS
    if _ENV_CLASS is None:
        _ENV_CLASS = _make_env_class()
    return _ENV_CLASS


_ENV_CLASS = None


def _make_env_class():
    multi_agent = require("ray.rllib.env.multi_agent_env", "rllib", FEATURE)

    from tpacc_gym.envs.fleet import parallel_env

    class FleetMultiAgentEnv(multi_agent.MultiAgentEnv):
        """The fleet env's ParallelEnv as an RLlib MultiAgentEnv: the spaces of every possible
        agent; "__all__" is True once the road's episode is over (no agent left)."""

        def __init__(self, config: dict | None = None):
            super().__init__()
            self.par_env = parallel_env(dict(config or {}))
            self.possible_agents = list(self.par_env.possible_agents)
            self.agents = []
            space, act = (self.par_env.observation_space(self.possible_agents[0]),
                          self.par_env.action_space(self.possible_agents[0]))
            self.observation_spaces = dict.fromkeys(self.possible_agents, space)
            self.action_spaces = dict.fromkeys(self.possible_agents, act)

        def reset(self, *, seed=None, options=None):
            obs, infos = self.par_env.reset(seed=seed, options=options)
            self.agents = list(self.par_env.agents)
            return obs, infos

        def step(self, action_dict):
            obs, rewards, terms, truncs, infos = self.par_env.step(action_dict)
            self.agents = list(self.par_env.agents)
            over = not self.agents
            terms["__all__"] = over and all(terms.values())
            truncs["__all__"] = over and not terms["__all__"]
            return obs, rewards, terms, truncs, infos

    return FleetMultiAgentEnv


def ppo_config(preset: str = "20pct", max_steps: int = 600, batch: int = 4000,
               seed: int = 0, hidden=(64, 64)):
    """RLlib's PPOConfig: the fleet env with one shared module, sampled in the driver (no
    env-runner processes), one learner on the CPU."""
    require("ray.rllib", "rllib", FEATURE)
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    register_env(ENV_NAME, lambda cfg: multi_agent_env_class()(cfg))
    module = RLModuleSpec(model_config=DefaultModelConfig(fcnet_hiddens=list(hidden),
                                                          fcnet_activation="tanh"))
    return (PPOConfig()
            .environment(ENV_NAME, env_config={"preset": preset, "max_steps": max_steps})
            .env_runners(num_env_runners=0, rollout_fragment_length="auto")
            .multi_agent(policies={SHARED}, policy_mapping_fn=_to_shared)
            .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={SHARED: module}))
            .training(train_batch_size_per_learner=batch, minibatch_size=min(512, batch),
                      num_epochs=5, lr=1e-4, gamma=0.99, lambda_=0.95, clip_param=0.1)
            .learners(num_learners=0)
            .debugging(seed=seed))


def _to_shared(agent_id, episode=None, **kwargs) -> str:
    return SHARED


def train(out: Path, iterations: int, **kwargs) -> list[dict]:
    """Train for `iterations` RLlib iterations; writes progress.json, checkpoint/ and
    policy.npz into out; returns the per-iteration rows."""
    ray = require("ray", "rllib", FEATURE)
    out = Path(out)
    if (out / "progress.json").exists():
        raise ValueError(f"{out} already holds an RLlib run (progress.json); choose another "
                         f"--out")
    out.mkdir(parents=True, exist_ok=True)
    started = not ray.is_initialized()
    if started:
        started_processes_end_with_us(lambda: ray.init(      # local Ray ends with us
            include_dashboard=False, log_to_driver=False, logging_level="ERROR", num_cpus=1))
    try:
        algo = ppo_config(**kwargs).build_algo()
        rows = run_iterations(algo, out, iterations)
        algo.stop()
    finally:
        if started:
            ray.shutdown()
    return rows


def run_iterations(algo, out: Path, iterations: int) -> list[dict]:
    """Train a built algorithm; progress.json after every iteration, then checkpoint/ and
    policy.npz."""
    rows, t0 = [], time.perf_counter()
    for i in range(iterations):
        result = algo.train()
        rows.append(progress_row(i + 1, result, time.perf_counter() - t0))
        write_json_atomic(Path(out) / "progress.json", rows, indent=1)
        print(f"rllib: iteration {i + 1}/{iterations}: {rows[-1]['agent_steps']} "
              f"agent-steps, return {rows[-1]['episode_return_mean']}, "
              f"{rows[-1]['wall_s']:.0f} s", file=sys.stderr, flush=True)
    algo.save_to_path(str((Path(out) / "checkpoint").resolve()))
    export_actor(algo.get_module(SHARED), Path(out) / "policy.npz")
    return rows


def progress_row(iteration: int, result: dict, wall_s: float) -> dict:
    """What progress.json keeps of one of RLlib's result dicts."""
    runners = result.get("env_runners", {})
    ret = runners.get("episode_return_mean")
    return {"iteration": iteration,
            "agent_steps": int(runners.get("num_module_steps_sampled_lifetime", {}).get(
                SHARED, 0)),
            "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)),
            "episodes": int(runners.get("num_episodes_lifetime", 0)),
            "episode_return_mean": None if ret is None or ret != ret else round(ret, 2),
            "wall_s": round(wall_s, 1)}


def export_actor(module, path: Path) -> Path:
    """The deterministic actor of RLlib's default PPO torch module as `tpacc_gym.agents.mlp` arrays:
    the actor's encoder MLP (shared with the critic by default), then the pi head, whose
    first half of outputs is the Gaussian's mean."""
    import torch

    from tpacc_gym.agents.mlp import save_mlp

    encoder = module.encoder
    actor = getattr(encoder, "actor_encoder", None) or encoder.encoder   # separate or shared
    layers = [m for part in (actor, module.pi)
              for m in part.modules() if isinstance(m, torch.nn.Linear)]
    if not layers:
        raise ValueError("export_actor: the module has no linear layers (not RLlib's default "
                         "PPO MLP module)")
    weights = [(layer.weight.detach().numpy(), layer.bias.detach().numpy())
               for layer in layers]
    n_act = weights[-1][0].shape[0] // 2                 # [mean, log_std] per action dim
    weights[-1] = (weights[-1][0][:n_act], weights[-1][1][:n_act])
    return save_mlp(path, weights, activation="tanh",
                    source=f"RLlib PPO module {SHARED!r} (tpacc_gym/training/rllib_fleet.py)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tpacc_gym.training.rllib_fleet",
    description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="run folder")
    p.add_argument("--iterations", type=int, default=20, help="RLlib training iterations")
    p.add_argument("--preset", choices=["20pct", "2pct"], default="20pct")
    p.add_argument("--max-steps", type=int, default=600, help="s of a road's episode")
    p.add_argument("--batch", type=int, default=4000, help="agent-steps per iteration")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    from tpacc_gym.core.params import check_number

    try:
        check_number("--iterations", "iterations", args.iterations, 1, 10**6, integer=True)
        check_number("--max-steps", "max_steps", args.max_steps, 10, 7200, integer=True)
        check_number("--batch", "batch", args.batch, 64, 10**7, integer=True)
        check_number("--seed", "seed", args.seed, 0, 2**31 - 1, integer=True)
        rows = train(args.out, args.iterations, preset=args.preset, max_steps=args.max_steps,
                     batch=args.batch, seed=args.seed)
    except (MissingExtra, ValueError, TypeError) as exc:
        print(f"rllib_fleet: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"out": str(args.out), **rows[-1]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
