"""stable-baselines3 callbacks of a training run: reward terms, safety and traffic in TensorBoard
(namespaced tags), the harness's quick metrics with best-model keeping, env throughput, and
checkpoints that a kill cannot leave half-written."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from tpacc_gym.envs import REWARD_TERMS
from tpacc_gym.files import atomic_path, damaged, read_json, write_json_atomic
from training.config import checkpoint_path, replay_buffer_path

BEST_FILE = "best.json"
BEST_MODEL_FILE = "best_model.zip"
HISTORY_FILE = "eval_history.json"

# Quick string-stability probe of the evaluation callback: few frequencies, short platoon.
QUICK_OMEGAS = (0.1, 0.2, 0.4)
GAIN_TOLERANCE = 0.02
# Best-model score: mean eval return minus this per unit of sine-sweep gain above 1 + tolerance.
GAIN_PENALTY = 200.0


class TrafficLogger(BaseCallback):
    """Per-step means over all sub-envs of each reward term ("reward_terms/<term>"), safety
    interventions ("safety/interventions_per_step"), the share of sub-envs whose traffic has
    broken down ("traffic/breakdown_share") and env steps per second ("time/env_steps_per_s"),
    recorded at each rollout end (PPO) or every `every` calls (off-policy)."""

    def __init__(self, every: int = 1000):
        super().__init__()
        self.every = every
        self._reset()

    def _reset(self):
        self.sums = {t: 0.0 for t in REWARD_TERMS}
        self.interventions = 0.0
        self.breakdowns = 0.0
        self.n = 0
        self.t0 = time.perf_counter()
        self.steps0 = self.num_timesteps

    def _on_training_start(self) -> None:
        self._reset()                    # a resumed run's throughput counts from its start

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            rewards = info.get("rewards")
            if rewards is None:
                continue
            for t in REWARD_TERMS:
                self.sums[t] += rewards[t]
            self.interventions += info["safety_interventions"]
            self.breakdowns += bool(info["breakdown"])
            self.n += 1
        if self.n_calls % self.every == 0:
            self._record()
        return True

    def _on_rollout_end(self) -> None:
        self._record()

    def _record(self) -> None:
        if self.n == 0:
            return
        for t in REWARD_TERMS:
            self.logger.record(f"reward_terms/{t}", self.sums[t] / self.n)
        self.logger.record("safety/interventions_per_step", self.interventions / self.n)
        self.logger.record("traffic/breakdown_share", self.breakdowns / self.n)
        dt = time.perf_counter() - self.t0
        if dt > 0:
            self.logger.record("time/env_steps_per_s", (self.num_timesteps - self.steps0) / dt)
        self._reset()


class QuickEval(BaseCallback):
    """Every `every` env steps: the harness's quick metrics of the current policy (sine-sweep
    gain of a 4-vehicle platoon at QUICK_OMEGAS; `eval_seeds` env episodes: return, ego min
    merge speed, interventions) as "eval/..." tags; keeps the best model (score = return −
    GAIN_PENALTY · max(0, gain − 1 − tolerance)) in out/best_model.zip with out/best.json."""

    def __init__(self, out: Path, every: int, seeds: int, env_config: dict):
        super().__init__()
        self.out, self.every, self.seeds, self.env_config = Path(out), every, seeds, env_config
        self.best = read_best_score(self.out)          # a resumed run keeps its best model
        self._next = every
        self.history: list[dict] = read_eval_history(self.out)
        self.seconds = 0.0                              # wall time spent evaluating

    def _on_training_start(self) -> None:
        # a resumed run starts at the checkpoint's step count: the next evaluation is the next
        # multiple of `every`, not one per step until a counter from 0 catches up
        self._next = (self.num_timesteps // self.every + 1) * self.every
        # rows after the checkpoint belong to training that was lost with the kill; the
        # resumed run evaluates those step counts again
        self.history = [r for r in self.history if r.get("timesteps", 0) <= self.num_timesteps]

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next += self.every
            self.evaluate()
        return True

    def evaluate(self) -> dict:
        from tpacc_gym.metrics.string_stability import string_stability
        from training.eval_runs import env_episodes

        t0 = time.perf_counter()
        gain = string_stability(self.model, n_vehicles=4, omegas=QUICK_OMEGAS).gain
        env = env_episodes(self.model, self.seeds, self.env_config)
        score = env["return_mean"] - GAIN_PENALTY * max(0.0, gain - 1.0 - GAIN_TOLERANCE)
        row = {"timesteps": int(self.num_timesteps), "gain": gain, "score": score,
               "return": env["return_mean"], "min_merge_speed": env["min_merge_speed_mps"],
               "interventions": env["interventions_mean"]}
        for k in ("gain", "return", "min_merge_speed", "interventions", "score"):
            self.logger.record(f"eval/{k}", row[k])
        self.history.append(row)
        write_json_atomic(self.out / HISTORY_FILE, self.history, indent=1)
        if score > self.best:
            self.best = score
            save_model_atomic(self.model, self.out / BEST_MODEL_FILE)   # model first: best.json
            write_json_atomic(self.out / BEST_FILE, row, indent=1)      # never names a missing one
        self.seconds += time.perf_counter() - t0
        return row


def read_best_score(out: Path) -> float:
    """The score in out/best.json (-inf if there is none yet); ValueError naming the file if it
    is damaged: a resumed run would otherwise forget or misjudge its best model."""
    path = Path(out) / BEST_FILE
    if not path.exists():
        return -np.inf
    advice = (f"restore it, or delete it and {BEST_MODEL_FILE} to let the resumed run pick a "
              f"new best model")
    best = read_json(path, "record of the best model", advice)
    if not isinstance(best, dict) or not isinstance(best.get("score"), int | float) or (
            not math.isfinite(best["score"])):
        raise ValueError(damaged(path, "record of the best model", "holds no finite 'score'",
                                 advice))
    return float(best["score"])


def read_eval_history(out: Path) -> list[dict]:
    """The rows of out/eval_history.json ([] if there is none yet); ValueError naming the file
    if it is damaged (a resumed run appends to it)."""
    path = Path(out) / HISTORY_FILE
    if not path.exists():
        return []
    advice = "restore it, or delete it to start a new history"
    history = read_json(path, "quick-evaluation history", advice)
    if not isinstance(history, list) or not all(isinstance(r, dict) for r in history):
        raise ValueError(damaged(path, "quick-evaluation history", "is not a list of rows",
                                 advice))
    return history


def save_model_atomic(model, path: Path) -> None:
    """model.save to a temporary name beside `path`, then moved onto it: a kill mid-save
    leaves the previous file (or none), never a truncated zip under the final name."""
    with atomic_path(path) as tmp:
        model.save(tmp)


def save_checkpoint(model, folder: Path, replay_buffer: bool) -> Path:
    """The checkpoint of `model` at its step count in `folder`: model_replay_buffer_<N>_steps.pkl
    (if `replay_buffer` and the model has one) first, then model_<N>_steps.zip, each written
    atomically. So a model zip present means a complete checkpoint (what latest_checkpoint
    relies on). Returns the model zip's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = checkpoint_path(folder, model.num_timesteps)
    if replay_buffer and getattr(model, "replay_buffer", None) is not None:
        with atomic_path(replay_buffer_path(path)) as tmp:
            model.save_replay_buffer(tmp)
    save_model_atomic(model, path)
    return path


class AtomicCheckpoint(CheckpointCallback):
    """SB3's CheckpointCallback (same file names, same frequency: every `save_freq` calls),
    written by save_checkpoint: replay buffer, then model, each atomically. SB3's own writes
    the model first and in place, so a kill during a save leaves a truncated zip under the
    final name, or a model whose replay buffer is missing. (VecNormalize statistics are not
    saved: the runs here do not normalize.)"""

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            save_checkpoint(self.model, Path(self.save_path), self.save_replay_buffer)
        return True


class EnvTimer(VecEnvWrapper):
    """Times the env's step and reset calls (s, wall clock) for the share of training time
    spent in the env."""

    def __init__(self, venv):
        super().__init__(venv)
        self.seconds = 0.0

    def reset(self):
        t = time.perf_counter()
        obs = self.venv.reset()
        self.seconds += time.perf_counter() - t
        return obs

    def step_async(self, actions) -> None:
        self._t = time.perf_counter()
        self.venv.step_async(actions)

    def step_wait(self):
        out = self.venv.step_wait()
        self.seconds += time.perf_counter() - self._t
        return out
