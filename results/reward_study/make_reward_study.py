"""Which reward terms and weights lead to string-stable agents with low P(B) and full
throughput (issue "Training"): train each variant, evaluate its best model with the harness,
tabulate beside TPACC and human-only with the leaderboard's verdicts (training.leaderboard).

    python results/reward_study/make_reward_study.py --runs-dir runs/   # trains what is missing
    python results/reward_study/make_reward_study.py --plot-only        # table from the data

A variant is (algorithm, env-config overrides, reward-weight overrides) on top of the
hyperparameter files (training/hyperparams); every run uses seed 0 and the file's steps.
Trained runs in --runs-dir are reused (train.json present). Writes table.md, study.json and
meta.json into --out; the evaluations live in --out/eval (resumable).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tpacc_gym.experiments.artefacts import result_parser, run_script  # noqa: E402
from tpacc_gym.files import write_json_atomic  # noqa: E402
from training.config import TrainConfig  # noqa: E402
from training.eval_runs import Settings  # noqa: E402
from training.evaluate import evaluate  # noqa: E402
from training.leaderboard import _f, _share, _v, cap_share_traffic, verdicts  # noqa: E402
from training.train import train  # noqa: E402

HERE = Path(__file__).resolve().parent
# name: (algorithm, env config overrides, reward weight overrides, why)
VARIANTS = {
    "ppo-default": ("ppo", {}, {}, "the env's defaults (headway_max 2.5 s)"),
    "ppo-h15": ("ppo", {"headway_max": 1.5}, {"headway": 2.0},
                "hanging back costs from 1.5 s on, 4x the weight"),
    "ppo-h15-smooth": ("ppo", {"headway_max": 1.5},
                       {"headway": 2.0, "comfort": 1.0, "disturbance": 2.0},
                       "as ppo-h15, and smooth: comfort 10x, disturbance 4x"),
    "ppo-h15-w05": ("ppo", {"headway_max": 1.5}, {},
                    "hanging back costs from 1.5 s on, default weight 0.5"),
    "ppo-h15-safe": ("ppo", {"headway_max": 1.5}, {"safety": 5.0},
                     "as ppo-h15-w05, and a safety intervention costs 5x"),
    "ppo-h15-w2-safe5": ("ppo", {"headway_max": 1.5}, {"headway": 2.0, "safety": 5.0},
                         "hanging back from 1.5 s on at 4x, interventions at 5x"),
    "ppo-h15-w2-safe5-smooth": ("ppo", {"headway_max": 1.5},
                                {"headway": 2.0, "safety": 5.0, "comfort": 1.0,
                                 "disturbance": 2.0},
                                "as ppo-h15-w2-safe5, and smooth: comfort 10x, disturbance 4x"),
    "ppo-h15-w1-safe5": ("ppo", {"headway_max": 1.5}, {"headway": 1.0, "safety": 5.0},
                         "hanging back from 1.5 s on at 2x, interventions at 5x"),
    "ppo-dense-h15-w2-safe5": ("ppo", {"q_in": 2400.0, "q_on": 300.0, "headway_max": 1.5},
                               {"headway": 2.0, "safety": 5.0},
                               "as ppo-h15-w2-safe5 in denser traffic (q_in 2400)"),
    "ppo-dense-h15-w2-safe5-smooth": ("ppo", {"q_in": 2400.0, "q_on": 300.0,
                                              "headway_max": 1.5},
                                      {"headway": 2.0, "safety": 5.0, "comfort": 1.0,
                                       "disturbance": 2.0},
                                      "as ppo-dense-h15-w2-safe5, and smooth"),
    "sac-default": ("sac", {}, {}, "the env's defaults, SAC"),
    "sac-h15-w1-safe5": ("sac", {"headway_max": 1.5}, {"headway": 1.0, "safety": 5.0},
                         "as ppo-h15-w1-safe5, SAC"),
}
BASELINES = ("human", "tpacc-kdv-0.6")


def train_missing(runs_dir: Path) -> dict:
    """Train every variant without a finished run in runs_dir; returns their train.json."""
    out = {}
    for name, (algo, env_config, weights, _) in VARIANTS.items():
        run = runs_dir / name
        if not (run / "train.json").exists():
            train(TrainConfig(algo=algo, out=run, seed=0, env_config=env_config or None,
                              reward_weights=weights or None))
        out[name] = json.loads((run / "train.json").read_text())
    return out


def make(args) -> dict:
    trained = train_missing(args.runs_dir)
    agents = list(BASELINES) + [str(args.runs_dir / n / "best_model.zip") for n in VARIANTS]
    results = evaluate(agents, Settings(workers=args.workers), args.out / "eval")
    study = {"variants": {n: {"algo": a, "env_config": e, "reward_weights": w, "why": why,
                              "train": trained[n]} for n, (a, e, w, why) in VARIANTS.items()},
             "results": results}
    write_json_atomic(args.out / "study.json", study, indent=1, default=str)
    return {"train_wall_s": {n: t["wall_s"] for n, t in trained.items()}}


def _row(res: dict, label: str, v: dict) -> str:
    """One table row: the verdicts, what the headline point served, string stability."""
    ss, bn, env = res.get("string_stability"), res["bottleneck"], res.get("env")
    pb = {(r["share"], r["q_sum"]): r for r in res["breakdown"]}
    head = pb[(0.2, 2320.0)]
    cell = lambda r: (f"{r['p']:.2f} [{r['low']:.2f}, {r['high']:.2f}]"        # noqa: E731
                      + (" T" if r["throttled"] else ""))
    gain = "—" if ss is None else (f"{ss['gain']:.3f} [{ss['gain_low']:.3f}, "
                                   f"{ss['gain_high']:.3f}] ({'yes' if ss['stable'] else 'no'})")
    cap = cap_share_traffic(res)
    return "| " + " | ".join([
        label, _v(v["vs_tpacc"]), _v(v["vs_human"]),
        "—" if cap != cap else f"{cap:.1%}", gain,
        f"{_f(bn['throughput_veh_h'], 0)} ({_share(bn['throughput_share'], 0)})",
        cell(pb[(0.02, 2320.0)]), cell(pb[(0.2, 2300.0)]), cell(head),
        _f(head["realised_q_sum"], 0), str(head["queue_max"]),
        "—" if env is None else f"{env['return_mean']:.1f}"]) + " |"


def report(args) -> str:
    study = json.loads((args.out / "study.json").read_text())
    results = study["results"]
    vrows = verdicts(results)
    lines = ["Verdicts by the leaderboard's rule (README \"How agents are ranked\"); T: a "
             "throttled point (a starved bottleneck); realised flow and queue at 20 % share, "
             "q_sum 2320 veh/h.", "",
             "| agent | vs TPACC K_dv=0.6 | vs human only | AV-steps capped (traffic) | "
             "gain [interval] (stable?) | throughput veh/h at 100 % (of demand) | "
             "P(B) 2 % @2320 | P(B) 20 % @2300 | P(B) 20 % @2320 | realised flow veh/h | "
             "largest entrance queue | env return |",
             "|---" * 12 + "|"]
    names = list(BASELINES) + list(study["variants"])
    for name, res, v in zip(names, results, vrows, strict=True):
        why = study["variants"].get(name, {}).get("why", "baseline")
        lines.append(_row(res, f"{name} ({why})", v))
    text = "\n".join(lines) + "\n"
    (args.out / "table.md").write_text(text)
    return text


# The commit of the reward this study was made with (its variants use `headway_max`, which the
# env has no longer: docs/model.md 4.7).
REWARD_COMMIT = "f210a2b"


def main(argv=None) -> int:
    if "--plot-only" not in (sys.argv[1:] if argv is None else argv):
        print(f"make_reward_study.py: this study was made with the first reward; its variants "
              f"name env keys that no longer exist (headway_max). Check out {REWARD_COMMIT} to "
              f"train it again; --plot-only still redraws table.md from study.json.",
              file=sys.stderr)
        return 2
    parser = result_parser(__doc__, HERE, workers=(int, 2, "worker processes of the sweeps"),
                           runs_dir=(Path, ROOT / "runs", "folder of the training runs"))
    return run_script(parser, argv, "results/reward_study/make_reward_study.py", make, report)


if __name__ == "__main__":
    raise SystemExit(main())
