"""stable-baselines3 callbacks of a training run: reward terms, safety and traffic in TensorBoard
(namespaced tags), the quick board (`tpacc_gym.training.quick_board`) with best-model keeping by the
verdict rule, env throughput, and checkpoints that a kill cannot leave half-written."""

from __future__ import annotations

import math
import time
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from tpacc_gym.envs import REWARD_TERMS
from tpacc_gym.files import atomic_path, damaged, read_json, write_json_atomic
from tpacc_gym.training.config import checkpoint_path, replay_buffer_path

BEST_FILE = "best.json"
BEST_MODEL_FILE = "best_model.zip"
HISTORY_FILE = "eval_history.json"

REFERENCES_FILE = "quick_references.json"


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


class FleetLogger(BaseCallback):
    """The fleet env's own statistics (`FleetVecEnv.stats`: every AV of every road, slotted
    or driven by the model outside the slots) at each rollout end: "reward_terms/<term>" per
    AV-step, "safety/cap_share", "traffic/breakdown_share", and the env's slot use
    ("fleet/vacant_share", "fleet/driven_share": slot-steps vacant; AV-steps driven outside
    the slots, of all AV-steps)."""

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        env = self.training_env.unwrapped
        st = env.stats()
        if not st["av_steps"]:
            return
        for t, v in st["terms"].items():
            self.logger.record(f"reward_terms/{t}", v)
        self.logger.record("safety/cap_share", st["cap_share"])
        self.logger.record("traffic/breakdown_share", st["breakdown_share"])
        self.logger.record("fleet/vacant_share", env.vacant_steps / max(env.slot_steps, 1))
        slotted = env.slot_steps - env.vacant_steps
        self.logger.record("fleet/driven_share",
                           env.driven_steps / max(slotted + env.driven_steps, 1))


def agent_steps(env) -> dict:
    """The real step counts of a training env: "slotted" (AV-steps that entered the buffers;
    the fleet env's slot-steps less the vacant ones, else every env step) and "driven" (AV-steps
    the model drove outside the slots: not trained on; 0 outside the fleet env), counted in
    this process."""
    base = env.unwrapped
    if hasattr(base, "slot_steps"):
        return {"slotted": int(base.slot_steps - base.vacant_steps),
                "driven": int(base.driven_steps)}
    return {"slotted": None, "driven": 0}


class QuickEval(BaseCallback):
    """Every `every` env steps: the quick board (`tpacc_gym.training.quick_board`: P(B) at 2 % and
    20 %
    share with the traffic each point served, throughput at 100 % share, the quick gain) of
    the policy that the model is (`wrap(model)`: the residual policy of a correction), judged
    by the leaderboard's verdict rule against the references (`quick_board.REFERENCE_SPECS`,
    measured once per run folder and kept in out/quick_references.json). Keeps the best model
    under `quick_board.selection_key` in out/best_model.zip with out/best.json, and every row
    in out/eval_history.json with its env steps ("timesteps") and real AV-steps
    ("agent_steps": slotted, "driven_steps": driven outside the slots; `agent_steps`); a fresh
    run's first row is the policy before training (step 0: a clone, or the random start). Tags:
    eval/rank (Σ verdict points), eval/pb_<share>, eval/cap_share, eval/throughput, eval/gain."""

    def __init__(self, out: Path, every: int, board=None, wrap=None):
        super().__init__()
        from tpacc_gym.training.quick_board import QuickBoard

        self.out, self.every = Path(out), every
        self.board = QuickBoard() if board is None else board
        self.wrap = wrap if wrap is not None else (lambda model: model)
        self.best = read_best_key(self.out)            # a resumed run keeps its best model
        self._next = every
        self.history: list[dict] = read_eval_history(self.out)
        self.references: dict | None = None
        self.seconds = 0.0                              # wall time spent evaluating
        self._steps_before = {"slotted": 0, "driven": 0}

    def _on_training_start(self) -> None:
        # a resumed run starts at the checkpoint's step count: the next evaluation is the next
        # multiple of `every`, not one per step until a counter from 0 catches up
        self._next = (self.num_timesteps // self.every + 1) * self.every
        # rows after the checkpoint belong to training that was lost with the kill; the
        # resumed run evaluates those step counts again
        self.history = [r for r in self.history if r.get("timesteps", 0) <= self.num_timesteps]
        if self.num_timesteps == 0 and not self.history:
            self.evaluate()                             # the policy before training: a cloned
            return                                      # one, or the random start
        if self.history:                                # the real steps before the resume
            last = self.history[-1]
            self._steps_before = {"slotted": last.get("agent_steps") or 0,
                                  "driven": last.get("driven_steps") or 0}

    def steps_before(self) -> dict:
        """{"slotted", "driven"}: the real AV-steps of a resumed run before this session (0
        for a fresh run)."""
        return dict(self._steps_before)

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next += self.every
            self.evaluate()
        return True

    def reference_measures(self) -> dict:
        """The references' quick measurements, from out/quick_references.json when it holds
        this board's settings, else measured (and written)."""
        from tpacc_gym.training.quick_board import measure_references

        if self.references is None:
            path = self.out / REFERENCES_FILE
            cached = read_json(path, "quick-board references",
                               "delete it to measure them again") if path.exists() else None
            if isinstance(cached, dict) and cached.get("board") == self.board.key():
                self.references = cached["references"]
            else:
                self.references = measure_references(self.board)
                write_json_atomic(path, {"board": self.board.key(),
                                         "references": self.references}, indent=1)
        return self.references

    def evaluate(self) -> dict:
        from tpacc_gym.training.quick_board import judge, measure, policy_agent

        t0 = time.perf_counter()
        refs = self.reference_measures()
        m = measure(policy_agent(self.wrap(self.model)), self.board)
        j = judge(m, refs)
        steps = {"slotted": None, "driven": 0}
        if self.training_env is not None:
            steps = agent_steps(self.training_env)
        row = {"timesteps": int(self.num_timesteps),
               "agent_steps": None if steps["slotted"] is None
               else steps["slotted"] + self._steps_before["slotted"],
               "driven_steps": steps["driven"] + self._steps_before["driven"],
               "key": j["key"], "verdicts": j["verdicts"],
               **{f"pb_{p['share']:g}": p["p"] for p in m["points"]},
               "throttled": [p["share"] for p in m["points"] if p["throttled"]],
               "realised_q_sum": {f"{p['share']:g}": p["realised_q_sum"] for p in m["points"]},
               "cap_share": scores_cap_share(m), "throughput": m["throughput_veh_h"],
               "gain": m["gain"], "gain_low": m["gain_low"], "gain_high": m["gain_high"],
               "stable": m["stable"]}
        self.logger.record("eval/rank", j["key"][0])
        for p in m["points"]:
            self.logger.record(f"eval/pb_{p['share']:g}", p["p"])
        for k in ("cap_share", "throughput", "gain"):
            if row[k] is not None:
                self.logger.record(f"eval/{k}", row[k])
        self.history.append(row)
        write_json_atomic(self.out / HISTORY_FILE, self.history, indent=1)
        if j["key"] > self.best:
            self.best = j["key"]
            save_model_atomic(self.model, self.out / BEST_MODEL_FILE)   # model first: best.json
            write_json_atomic(self.out / BEST_FILE, row, indent=1)      # never names a missing one
        self.seconds += time.perf_counter() - t0
        return row


def scores_cap_share(m: dict) -> float | None:
    """The mean cap share over a quick measurement's points (None without AVs)."""
    from tpacc_gym.training.quick_board import scores

    c = scores(m).cap_share
    return None if math.isnan(c) else c


def read_best_key(out: Path) -> list[float]:
    """The selection key in out/best.json ([-inf] if there is none yet); ValueError naming the
    file if it is damaged: a resumed run would otherwise forget or misjudge its best model."""
    path = Path(out) / BEST_FILE
    if not path.exists():
        return [-math.inf]
    advice = (f"restore it, or delete it and {BEST_MODEL_FILE} to let the resumed run pick a "
              f"new best model")
    best = read_json(path, "record of the best model", advice)
    key = best.get("key") if isinstance(best, dict) else None
    if not isinstance(key, list) or not key or not all(
            isinstance(k, int | float) and math.isfinite(k) for k in key):
        raise ValueError(damaged(path, "record of the best model",
                                 "holds no selection 'key' (a list of finite numbers)", advice))
    return [float(k) for k in key]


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
