"""Training throughput on the fleet env (`tpacc-gym bench train`): PPO with the hyperparameters
of tpacc_gym/training/hyperparams/ppo_fleet*.yml learning for a fixed number of env steps, without
checkpoints or quick evaluations. Reports the real AV-steps learned per second of wall time and
the env's share of that wall time (the rest is SB3: policy forward passes in the rollouts and
the gradient updates). Needs the "train" extra.
"""

from __future__ import annotations

import statistics
import time

from tpacc_gym.training.config import HYPERPARAMS, TrainConfig


def bench_training(steps: int = 262_144, preset: str = "20pct", repeats: int = 3,
                   seed: int = 0) -> dict:
    """Median of `repeats` runs of `steps` env steps (slot-steps): agent-steps/s, env share."""
    import torch

    from tpacc_gym.provenance import git_commit, machine_info
    from tpacc_gym.training.train import _model as build_model
    from tpacc_gym.training.train import make_env, prepare, scored_policy

    hp = None if preset == "20pct" else HYPERPARAMS / f"ppo_fleet_{preset}.yml"
    torch.set_num_threads(1)
    rates, shares = [], []
    for k in range(repeats):
        cfg = TrainConfig(algo="ppo", out=f"/nonexistent-bench-{k}", env="fleet",
                          hyperparams_file=hp, seed=seed + k)
        plan = prepare(cfg)
        env, timer, base = make_env(plan, cfg.seed)
        model = build_model(cfg, plan, env)
        model.tensorboard_log = None
        base.driver = scored_policy(plan, model)
        t0 = time.perf_counter()
        model.learn(steps)
        wall = time.perf_counter() - t0
        rates.append((base.slot_steps - base.vacant_steps) / wall)
        shares.append(timer.seconds / wall)
        env.close()
    return {"preset": preset, "steps": steps, "repeats": repeats,
            "agent_steps_per_s": round(statistics.median(rates), 1),
            "env_share": round(statistics.median(shares), 3),
            "agent_steps_per_s_all": [round(r, 1) for r in rates],
            "env_share_all": [round(s, 3) for s in shares],
            "commit": git_commit(), "machine": machine_info()}
