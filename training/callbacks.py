"""stable-baselines3 callbacks of a training run: reward terms, safety and traffic in TensorBoard
(namespaced tags), the harness's quick metrics with best-model keeping, env throughput."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from tpacc_gym.envs import REWARD_TERMS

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
        best = self.out / "best.json"                  # a resumed run keeps its best model
        self.best = json.loads(best.read_text())["score"] if best.exists() else -np.inf
        self._next = every
        history = self.out / "eval_history.json"
        self.history: list[dict] = json.loads(history.read_text()) if history.exists() else []
        self.seconds = 0.0                              # wall time spent evaluating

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
        (self.out / "eval_history.json").write_text(json.dumps(self.history, indent=1))
        if score > self.best:
            self.best = score
            self.model.save(self.out / "best_model.zip")
            (self.out / "best.json").write_text(json.dumps(row, indent=1) + "\n")
        self.seconds += time.perf_counter() - t0
        return row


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
