"""Train a car-following agent on TPACC-OnRamp-v0 with stable-baselines3 (PPO, SAC or TD3).

    python training/train.py --algo ppo --out runs/ppo-0 [--steps N] [--seed S]
        [--hyperparams FILE] [--reward-weights JSON] [--resume]    # also: tpacc-gym train ...

The env runs as the native vector env through the SB3 bridge (one kernel call per step for all
sub-envs). The run folder holds config.json (the resolved config, hyperparameters, commit,
seed), tb/ (TensorBoard: SB3's train/ and rollout/ tags plus reward_terms/, safety/, traffic/,
eval/, time/), checkpoints/ (every --checkpoint-every steps, with the replay buffer for SAC/TD3),
best_model.zip (by the quick evaluation), final_model.zip and train.json (steps, wall time,
env throughput). --resume continues from the newest checkpoint (step counter, optimizer state,
replay buffer). Ctrl-C saves interrupted_model.zip and a checkpoint before exiting. Every file
is written under a temporary name and then moved into place, so a run killed at any moment
leaves complete files (checkpoints: replay buffer first, model zip last); a damaged newest
checkpoint or run record is reported by --resume, naming the file.

Needs the "train" extra (stable-baselines3, torch, tensorboard, pyyaml, rich); without it the
command says so in one line before it starts. This module imports without it (`--help`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):                     # run as a script: make `training` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tpacc_gym.extras import MissingExtra, require, require_extra  # noqa: E402
from tpacc_gym.files import (  # noqa: E402
    DamagedFileError,
    damaged,
    read_json,
    write_json_atomic,
)
from training.config import (  # noqa: E402
    ALGORITHMS,
    OFF_POLICY,
    TrainConfig,
    algorithm_class,
    latest_checkpoint,
    load_hyperparams,
    replay_buffer_path,
)

FEATURE = "tpacc-gym train"                 # what MissingExtra names without the train extra


def prepare(cfg: TrainConfig) -> dict:
    """Everything checked and resolved before training: hyperparameters, env config, resume
    checkpoint. Raises ValueError / FileNotFoundError naming what is wrong."""
    from tpacc_gym.envs import default_config
    from tpacc_gym.envs.config import merge_config

    hp = load_hyperparams(cfg.hyperparams_path, cfg.algo)
    env_config = {**(hp.pop("env_kwargs").get("config", {}) or {}), **(cfg.env_config or {})}
    if cfg.reward_weights:
        env_config["reward_weights"] = {**env_config.get("reward_weights", {}),
                                        **cfg.reward_weights}
    merge_config(default_config(), env_config)          # bad env config fails here
    n_envs = hp.pop("n_envs", 8)
    total = cfg.total_timesteps or hp.pop("n_timesteps", 100_000)
    hp.pop("n_timesteps", None)
    policy = hp.pop("policy", "MlpPolicy")
    checkpoint = (latest_checkpoint(cfg.out, off_policy=cfg.algo in OFF_POLICY)
                  if cfg.resume else None)
    if not cfg.resume and (cfg.out / "config.json").exists():
        raise FileExistsError(f"{cfg.out} already holds a run; pass --resume to continue it "
                              f"or choose another --out")
    if cfg.resume:
        from training.callbacks import read_best_score, read_eval_history

        read_best_score(cfg.out)                    # damaged run records fail here, not
        read_eval_history(cfg.out)                  # after the env and model are built
    return {"algo": cfg.algo, "policy": policy, "hyperparams": hp, "env_config": env_config,
            "n_envs": int(n_envs), "total_timesteps": int(total), "seed": cfg.seed,
            "checkpoint": None if checkpoint is None else str(checkpoint)}


def _model(cfg: TrainConfig, plan: dict, env):
    cls = algorithm_class(cfg.algo)
    tb = str(cfg.out / "tb")
    if plan["checkpoint"] is None:
        return cls(plan["policy"], env, seed=cfg.seed, device="cpu", tensorboard_log=tb,
                   verbose=0, **plan["hyperparams"])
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
    from stable_baselines3.common.vec_env import VecMonitor

    from tpacc_gym.envs.sb3 import TPACCOnRampSB3VecEnv
    from tpacc_gym.progress import wanted
    from tpacc_gym.provenance import git_commit, machine_info
    from training.callbacks import (
        BEST_FILE,
        BEST_MODEL_FILE,
        AtomicCheckpoint,
        EnvTimer,
        QuickEval,
        TrafficLogger,
        save_checkpoint,
        save_model_atomic,
    )

    plan = prepare(cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)                       # the env and the nets share one core
    record = {**plan, "commit": git_commit(), "machine": machine_info(),
              "out": str(cfg.out), "checkpoint_every": cfg.checkpoint_every,
              "eval_every": cfg.eval_every, "eval_seeds": cfg.eval_seeds}
    name = "config.json" if plan["checkpoint"] is None else "config_resume.json"
    write_json_atomic(cfg.out / name, record, indent=1, default=str)
    timer = EnvTimer(TPACCOnRampSB3VecEnv(num_envs=plan["n_envs"], config=plan["env_config"],
                                          seed=cfg.seed))
    env = VecMonitor(timer)
    model = _model(cfg, plan, env)
    off_policy = cfg.algo in OFF_POLICY
    checkpoints = AtomicCheckpoint(max(1, cfg.checkpoint_every // plan["n_envs"]),
                                   str(cfg.out / "checkpoints"), name_prefix="model",
                                   save_replay_buffer=off_policy)
    quick = QuickEval(cfg.out, cfg.eval_every, cfg.eval_seeds, plan["env_config"])
    callbacks = CallbackList([checkpoints, TrafficLogger(), quick])
    remaining = max(0, plan["total_timesteps"] - model.num_timesteps)
    t0, start_steps = time.perf_counter(), model.num_timesteps
    interrupted = False
    try:
        model.learn(remaining, callback=callbacks, progress_bar=wanted(progress),
                    reset_num_timesteps=plan["checkpoint"] is None, tb_log_name=cfg.algo)
    except KeyboardInterrupt:
        interrupted = True
        save_model_atomic(model, cfg.out / "interrupted_model.zip")
        save_checkpoint(model, cfg.out / "checkpoints", replay_buffer=off_policy)
        print(f"train: interrupted at {model.num_timesteps} steps; saved "
              f"{cfg.out / 'interrupted_model.zip'} (resume with --resume)", file=sys.stderr)
    wall = time.perf_counter() - t0
    if not interrupted:
        save_model_atomic(model, cfg.out / "final_model.zip")
        if not (cfg.out / BEST_MODEL_FILE).exists():
            quick.evaluate()
    result = {"algo": cfg.algo, "timesteps": int(model.num_timesteps), "interrupted": interrupted,
              "wall_s": round(wall, 1),
              "steps_per_s": round((model.num_timesteps - start_steps) / max(wall, 1e-9), 1),
              "env_s": round(timer.seconds, 1),
              "env_share": round(timer.seconds / max(wall, 1e-9), 3),
              "quick_eval_s": round(quick.seconds, 1),
              "best": read_json(cfg.out / BEST_FILE, "record of the best model")
              if (cfg.out / BEST_FILE).exists() else None}
    write_json_atomic(cfg.out / "train.json", result, indent=1)
    env.close()
    return result


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algo", required=True, help=f"one of {sorted(ALGORITHMS)}")
    p.add_argument("--out", type=Path, required=True, help="run folder")
    p.add_argument("--steps", type=int, default=None, help="total env steps (default: file)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hyperparams", type=Path, default=None,
                   help="rl-zoo3 YAML (default training/hyperparams/<algo>.yml)")
    p.add_argument("--reward-weights", default=None,
                   help='JSON overrides of the env reward weights, e.g. \'{"disturbance": 2}\'')
    p.add_argument("--env-config", default=None,
                   help='JSON overrides of the env config, e.g. \'{"headway_band": [1.0, 2.0]}\'')
    p.add_argument("--checkpoint-every", type=int, default=50_000)
    p.add_argument("--eval-every", type=int, default=50_000)
    p.add_argument("--eval-seeds", type=int, default=8)
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint")


def config_from(args) -> TrainConfig:
    from tpacc_gym.files import json_object

    weights = json_object("--reward-weights", args.reward_weights)
    return TrainConfig(algo=args.algo, out=args.out, seed=args.seed,
                       total_timesteps=args.steps, hyperparams_file=args.hyperparams,
                       checkpoint_every=args.checkpoint_every, eval_every=args.eval_every,
                       eval_seeds=args.eval_seeds, reward_weights=weights,
                       env_config=json_object("--env-config", args.env_config),
                       resume=args.resume)


def run(args) -> int:
    """The command; MissingExtra (an ImportError) if the train extra is not installed."""
    require_extra("train", FEATURE)                 # before any check: one line, no traceback
    try:
        cfg = config_from(args)
        prepare(cfg)                                # every check before any training starts
    except (ValueError, TypeError, FileNotFoundError, FileExistsError) as exc:
        print(f"train: {exc}", file=sys.stderr)
        return 2
    try:
        result = train(cfg)
    except DamagedFileError as exc:                 # a damaged checkpoint found while loading
        print(f"train: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except MissingExtra as exc:
        print(f"train: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
