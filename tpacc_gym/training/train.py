"""Train a car-following agent with stable-baselines3 (PPO, SAC or TD3) on TPACC-OnRamp-v0 or
on the fleet env (one shared policy drives every automated vehicle).

    python -m tpacc_gym.training.train --algo ppo --out runs/ppo-0 [--steps N] [--seed S] [--env
    fleet]
        [--hyperparams FILE] [--reward-weights JSON] [--env-config JSON] [--residual SCALE]
        [--resume]                                                 # also: tpacc-gym train ...

TPACC-OnRamp-v0 runs as the native vector env through the SB3 bridge (one kernel call per step
for all sub-envs); the fleet env as `FleetVecEnv` (one slot per AV, `--env-config '{"preset":
"2pct"}'` for the 2 % share; the AVs outside the slots are driven by the model too). --residual
SCALE trains a correction to TPACC's action (`tpacc_gym.agents.residual`), and the run folder's
residual.json makes every evaluation score TPACC plus the correction. The run folder holds
config.json (the resolved config, hyperparameters, commit, seed), tb/ (TensorBoard: SB3's
train/ and rollout/ tags plus reward_terms/, safety/, traffic/, eval/, time/, fleet/),
checkpoints/ (every --checkpoint-every steps, with the replay buffer for SAC/TD3),
eval_history.json and best_model.zip with best.json (the quick board,
`tpacc_gym.training.quick_board`: each checkpoint judged by the leaderboard's verdict rule
against human only, both ACCs and TPACC, on realisations the board does not score),
final_model.zip and train.json (env steps, real AV-steps, wall time, env throughput and its
share of the wall time). --resume continues from the newest checkpoint (step counter, optimizer
state, replay buffer). Ctrl-C saves interrupted_model.zip and a checkpoint before exiting.
Every file is written under a temporary name and then moved into place, so a run killed at
any moment leaves complete files (checkpoints: replay buffer first, model zip last); a damaged
newest checkpoint or run record is reported by --resume, naming the file.

Progress: SB3's bar on a terminal; when stderr is piped, a line every 10 % of the env steps
with the ETA (`tpacc_gym.progress`). At the end stderr gets a summary (where best_model.zip is,
what the quick board said of it, `tensorboard --logdir <out>/tb`) and stdout one JSON line,
train.json's content.

Needs the "train" extra (stable-baselines3, torch, tensorboard, pyyaml, rich); without it the
command says so in one line before it starts. This module imports without it (`--help`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from tpacc_gym.extras import MissingExtra, require, require_extra
from tpacc_gym.files import (
    DamagedFileError,
    damaged,
    read_json,
    write_json_atomic,
)
from tpacc_gym.progress import HelpFormatter, ProgressLines, duration_text, wanted
from tpacc_gym.training.config import (
    OFF_POLICY,
    SEARCH_ALGORITHMS,
    TrainConfig,
    add_config_arguments,
    algorithm_class,
    config_from_args,
    latest_checkpoint,
    load_hyperparams,
    replay_buffer_path,
)
from tpacc_gym.training.envs import TRAIN_ENVS

FEATURE = "tpacc-gym train"                 # what MissingExtra names without the train extra


def _env_config(cfg: TrainConfig, file_config: dict) -> dict:
    """The run's env config (file, then --env-config, then --reward-weights), checked against
    its env's defaults (ValueError naming the key)."""
    env_config = {**(file_config or {}), **(cfg.env_config or {})}
    if cfg.reward_weights:
        env_config["reward_weights"] = {**env_config.get("reward_weights", {}),
                                        **cfg.reward_weights}
    TRAIN_ENVS[cfg.env].check_config(env_config)        # bad env config fails here
    return env_config


def prepare(cfg: TrainConfig) -> dict:
    """Everything checked and resolved before training: hyperparameters, env config, resume
    checkpoint. Raises ValueError / FileNotFoundError naming what is wrong."""
    hp = load_hyperparams(cfg.hyperparams_path, cfg.algo, cfg.env, cfg.hyperparams)
    env_kwargs = hp.pop("env_kwargs")
    env_config = _env_config(cfg, env_kwargs.pop("config", {}))
    n_envs = hp.pop("n_envs", 8)
    total = cfg.total_timesteps or hp.pop("n_timesteps", 100_000)
    hp.pop("n_timesteps", None)
    policy = hp.pop("policy", "MlpPolicy")
    action_bias = float(hp.pop("action_bias", 0.0))
    checkpoint = (latest_checkpoint(cfg.out, off_policy=cfg.algo in OFF_POLICY)
                  if cfg.resume else None)
    if not cfg.resume and (cfg.out / "config.json").exists():
        raise FileExistsError(f"{cfg.out} already holds a run; pass --resume to continue it "
                              f"or choose another --out")
    if cfg.resume:
        from tpacc_gym.training.callbacks import read_best_key, read_eval_history

        read_best_key(cfg.out)                      # damaged run records fail here, not
        read_eval_history(cfg.out)                  # after the env and model are built
    return {"algo": cfg.algo, "env": cfg.env, "policy": policy, "hyperparams": hp,
            "env_config": env_config, "env_kwargs": env_kwargs, "n_envs": int(n_envs),
            "total_timesteps": int(total), "seed": cfg.seed, "residual": cfg.residual,
            "action_bias": action_bias, "clone": cfg.clone, "clone_samples": cfg.clone_samples,
            "checkpoint": None if checkpoint is None else str(checkpoint)}


def make_env(plan: dict, seed: int):
    """(the VecEnv SB3 trains on, the env timer inside it, the base env), built by the run's
    `TrainEnv` (`tpacc_gym.training.envs`). A residual run wraps the base env in
    `ResidualVecEnv` (inside the timer: the base law's work counts as env time)."""
    from tpacc_gym.training.callbacks import EnvTimer

    spec = TRAIN_ENVS[plan["env"]]
    base = spec.make_vec_env(plan["env_config"], seed, plan["n_envs"], plan["env_kwargs"])
    inner = base
    if plan["residual"]:
        from tpacc_gym.agents.residual import ResidualPolicy
        from tpacc_gym.training.residual_env import ResidualVecEnv

        inner = ResidualVecEnv(base, ResidualPolicy(None, scale=plan["residual"]))
    timer = EnvTimer(inner)
    return spec.wrap(timer), timer, base


# Env steps of a cloned run during which only the critic learns (`tpacc_gym.training.imitation`).
CLONE_WARMUP = 300_000


def clone_teacher(plan: dict, model, seed: int) -> dict:
    """Fit the new model's actor to the teacher law on a separate env of the run's kind
    (seed + 10⁶); returns what the run record keeps of it."""
    from tpacc_gym.agents import make_policy
    from tpacc_gym.training.imitation import CLONE_NOISE, collect, fit_actor

    t0 = time.perf_counter()
    teacher = make_policy(plan["clone"])
    env, _, _ = make_env({**plan, "residual": 0.0}, seed + 10**6)
    obs, actions = collect(env, teacher, samples=plan["clone_samples"], seed=seed)
    env.close()
    mse = fit_actor(model.policy, obs, actions, seed=seed)
    return {"teacher": plan["clone"], "samples": plan["clone_samples"], "noise": CLONE_NOISE,
            "mse": mse, "rms_mps2": 3.0 * mse ** 0.5, "critic_warmup_steps": CLONE_WARMUP,
            "seconds": round(time.perf_counter() - t0, 1)}


def scored_policy(plan: dict, model):
    """The policy a model is: itself, or TPACC plus its correction for a residual run."""
    if not plan["residual"]:
        return model
    from tpacc_gym.agents.residual import ResidualPolicy

    return ResidualPolicy(model, scale=plan["residual"])


def _model(cfg: TrainConfig, plan: dict, env):
    cls = algorithm_class(cfg.algo)
    tb = str(cfg.out / "tb")
    if plan["checkpoint"] is None:
        model = cls(plan["policy"], env, seed=cfg.seed, device="cpu", tensorboard_log=tb,
                    verbose=0, **plan["hyperparams"])
        if plan["action_bias"]:
            import torch

            with torch.no_grad():                   # PPO's mean action before training
                model.policy.action_net.bias.fill_(plan["action_bias"])
        return model
    model = cls.load(plan["checkpoint"], env=env, device="cpu", tensorboard_log=tb)
    if cfg.algo in OFF_POLICY:                  # latest_checkpoint checked that it exists
        buffer = replay_buffer_path(Path(plan["checkpoint"]))
        try:
            model.load_replay_buffer(buffer)
        except Exception as exc:                # pickle raises many kinds on a damaged file
            raise DamagedFileError(damaged(
                buffer, f"replay buffer of {Path(plan['checkpoint']).name}",
                f"could not be loaded ({type(exc).__name__}: {exc})",
                "delete this checkpoint's two files to resume from the previous one")) from exc
    return model


def train(cfg: TrainConfig, progress: bool | None = None) -> dict:
    """Run (or resume) one training; returns train.json's content."""
    require_extra("train", FEATURE)                 # SB3 also needs tensorboard and rich here
    torch = require("torch", "train", FEATURE)
    from stable_baselines3.common.callbacks import CallbackList

    from tpacc_gym.provenance import git_commit, machine_info
    from tpacc_gym.training.callbacks import (
        BEST_FILE,
        AtomicCheckpoint,
        FleetLogger,
        QuickEval,
        TrafficLogger,
        agent_steps,
        save_checkpoint,
        save_model_atomic,
    )
    from tpacc_gym.training.quick_board import QuickBoard

    plan = prepare(cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.torch_threads)       # default 1: the env and the nets share a core
    record = {**plan, "commit": git_commit(), "machine": machine_info(),
              "out": str(cfg.out), "checkpoint_every": cfg.checkpoint_every,
              "eval_every": cfg.eval_every, "eval_runs": cfg.eval_runs}
    name = "config.json" if plan["checkpoint"] is None else "config_resume.json"
    write_json_atomic(cfg.out / name, record, indent=1, default=str)
    if plan["residual"]:
        from tpacc_gym.agents.residual import write_residual_file

        write_residual_file(cfg.out, "tpacc-kdv-0.6", plan["residual"])
    env, timer, base = make_env(plan, cfg.seed)
    model = _model(cfg, plan, env)
    policy = scored_policy(plan, model)
    if plan["residual"]:
        timer.venv.policy = policy                 # the wrapper combines with this model
    if TRAIN_ENVS[plan["env"]].has_driver:
        base.driver = policy                       # the AVs outside the slots: the same policy
    off_policy = cfg.algo in OFF_POLICY
    per_call = env.num_envs
    checkpoints = AtomicCheckpoint(max(1, cfg.checkpoint_every // per_call),
                                   str(cfg.out / "checkpoints"), name_prefix="model",
                                   save_replay_buffer=off_policy)
    if plan["clone"] is not None and plan["checkpoint"] is None:
        record["clone"] = clone_teacher(plan, model, cfg.seed)
        write_json_atomic(cfg.out / name, record, indent=1, default=str)
    quick = QuickEval(cfg.out, cfg.eval_every,
                      QuickBoard(runs=cfg.eval_runs, duration=cfg.eval_duration),
                      wrap=lambda m: scored_policy(plan, m))
    logger = {"FleetLogger": FleetLogger, "TrafficLogger": TrafficLogger}[
        TRAIN_ENVS[plan["env"]].logger]()
    remaining = max(0, plan["total_timesteps"] - model.num_timesteps)
    lines = (ProgressLines(remaining, "train", "env step")      # piped: plain lines; on a
             if progress is None and not wanted(None) and remaining > 0 else None)  # terminal
    callbacks = CallbackList([checkpoints, logger, quick] +     # SB3's progress bar
                             ([progress_lines(lines, model.num_timesteps)] if lines else []))
    t0, start_steps = time.perf_counter(), model.num_timesteps
    interrupted = False
    try:
        fresh = plan["checkpoint"] is None
        warm = CLONE_WARMUP - model.num_timesteps if plan["clone"] is not None else 0
        if warm > 0 and remaining > 0:             # the critic learns the clone's values first
            from tpacc_gym.training.imitation import frozen_actor

            with frozen_actor(model.policy):
                model.learn(min(warm, remaining), callback=callbacks,
                            progress_bar=wanted(progress), reset_num_timesteps=fresh,
                            tb_log_name=cfg.algo)
            remaining, fresh = max(0, plan["total_timesteps"] - model.num_timesteps), False
        model.learn(remaining, callback=callbacks, progress_bar=wanted(progress),
                    reset_num_timesteps=fresh, tb_log_name=cfg.algo)
    except KeyboardInterrupt:
        interrupted = True
        save_model_atomic(model, cfg.out / "interrupted_model.zip")
        save_checkpoint(model, cfg.out / "checkpoints", replay_buffer=off_policy)
        print(f"train: interrupted at {model.num_timesteps} steps; saved "
              f"{cfg.out / 'interrupted_model.zip'} (resume with --resume)", file=sys.stderr)
    finally:
        if lines is not None:
            lines.close()
    wall = time.perf_counter() - t0
    if not interrupted:
        save_model_atomic(model, cfg.out / "final_model.zip")
        last = quick.history[-1]["timesteps"] if quick.history else None
        if last != model.num_timesteps:            # the final model is always judged too
            quick.evaluate()
    steps = agent_steps(env)
    learned = steps["slotted"] if steps["slotted"] is not None else (
        model.num_timesteps - start_steps)                    # in this session
    before = quick.steps_before()                             # a resumed run's earlier ones
    result = {"algo": cfg.algo, "env": cfg.env, "timesteps": int(model.num_timesteps),
              "agent_steps": int(learned + (before["slotted"] if steps["slotted"] is not None
                                            else start_steps)),
              "driven_steps": int(steps["driven"] + before["driven"]),
              "interrupted": interrupted, "wall_s": round(wall, 1),
              "steps_per_s": round((model.num_timesteps - start_steps) / max(wall, 1e-9), 1),
              "agent_steps_per_s": round(learned / max(wall, 1e-9), 1),
              "env_s": round(timer.seconds, 1),
              "env_share": round(timer.seconds / max(wall, 1e-9), 3),
              "quick_eval_s": round(quick.seconds, 1),
              "best": read_json(cfg.out / BEST_FILE, "record of the best model")
              if (cfg.out / BEST_FILE).exists() else None}
    write_json_atomic(cfg.out / "train.json", result, indent=1)
    env.close()
    return result


def progress_lines(lines: ProgressLines, start: int):
    """An SB3 callback that feeds the env steps since `start` to `lines` (the progress of a run
    whose stderr is no terminal; on a terminal SB3's own progress bar shows)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class ProgressLinesCallback(BaseCallback):
        def __init__(self):
            super().__init__()
            self.seen = start

        def _on_step(self) -> bool:
            lines.update(self.num_timesteps - self.seen)
            self.seen = self.num_timesteps
            return True

    return ProgressLinesCallback()


def summary(result: dict, out: Path) -> str:
    """What a finished (or interrupted) run tells a person, on stderr: the steps and time, where
    the best model is and what the quick board said of it, the final model, TensorBoard."""
    out = Path(out)
    head = (f"{'interrupted' if result['interrupted'] else 'trained'} {result['algo'].upper()} "
            f"on the {result['env']} env: {result['timesteps']:,} env steps, "
            f"{duration_text(result['wall_s'])} ({result['steps_per_s']:,} env steps/s)")
    lines = [head]
    best = result.get("best")
    if best:
        verdicts = ", ".join(f"{v} {k}" for k, v in best.get("verdicts", {}).items())
        pb = ", ".join(f"{best[k]:.2f} at {float(k[3:]) * 100:g} %" for k in best
                       if k.startswith("pb_") and best[k] is not None)
        lines.append(f"  best model:  {out / 'best_model.zip'} (after {best['timesteps']:,} "
                     f"env steps; quick board: {verdicts or 'no verdicts'}"
                     + (f"; P(B) {pb} share" if pb else "")
                     + (f"; throughput {best['throughput']:.0f} veh/h"
                        if best.get("throughput") is not None else "") + ")")
    else:
        lines.append(f"  best model:  none yet (no quick-board evaluation in {out})")
    final = out / ("interrupted_model.zip" if result["interrupted"] else "final_model.zip")
    lines.append(f"  {'last' if result['interrupted'] else 'final'} model: {final}"
                 + (" (continue with --resume)" if result["interrupted"] else ""))
    lines.append(f"  TensorBoard: tensorboard --logdir {out / 'tb'}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `tpacc-gym train`: one per TrainConfig field (`config.cli_fields`)."""
    p.set_defaults(prog=p.prog)               # the prefix of error lines, as argparse's own
    add_config_arguments(p)


def config_from(args) -> TrainConfig:
    """The TrainConfig of the command line (ValueError naming a malformed JSON option)."""
    return config_from_args(args)


def run(args) -> int:
    """The command; MissingExtra (an ImportError) if the train extra is not installed. Errors
    are one line "<prog>: error: ..." on stderr (prog: "tpacc-gym train", argparse's prefix of
    the command's own errors); the progress (when piped) and a summary go to stderr; stdout
    holds one JSON line, train.json's content."""
    require_extra("train", FEATURE)                 # before any check: one line, no traceback
    prog = getattr(args, "prog", "tpacc-gym train")
    try:
        cfg = config_from(args)
        if cfg.algo in SEARCH_ALGORITHMS:
            from tpacc_gym.training.policy_search import run_config

            result = run_config(cfg)                # checks everything before any work
            print(f"{prog}: {search_summary(result, cfg.out)}", file=sys.stderr, flush=True)
            print(json.dumps(result))
            return 0
        prepare(cfg)                                # every check before any training starts
    except (ValueError, TypeError, FileNotFoundError, FileExistsError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    try:
        result = train(cfg)
    except DamagedFileError as exc:                 # a damaged checkpoint found while loading
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    print(f"{prog}: {summary(result, cfg.out)}", file=sys.stderr, flush=True)
    print(json.dumps(result))
    return 0


def build_parser(prog: str = "train") -> argparse.ArgumentParser:
    """The script's parser (`tpacc-gym train` adds the same arguments to its subcommand)."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=HelpFormatter)
    add_arguments(p)
    return p


def search_summary(result: dict, out: Path) -> str:
    """The end of a policy search in one paragraph: what was found, where, and what next."""
    best = result["best"]
    return (f"{result['algo']} over the {result['policy']} ({result['dimension']} parameters): "
            f"{result['generations']} generations, {result['candidate_evaluations']} candidate "
            f"evaluations in {result['cpu_seconds'] / 3600:.2f} CPU-hours. The best mean "
            f"(generation {result['best_generation']}) has J = {best['objective']:.3f}, P(B) "
            f"{best['pb']:.2f} at the 20 % flows, cap share {best['cap_share']:.4f}; it is "
            f"{result['model']}. Score it on the board: tpacc-gym evaluate --agents "
            f"{result['model']} --out <board>; curves: tensorboard --logdir {out / 'tb'}")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except MissingExtra as exc:
        print(f"train: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
