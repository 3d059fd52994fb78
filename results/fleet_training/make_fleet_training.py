"""Learned policies trained where they are scored: PPO (and SAC) on the fleet env, every automated
vehicle driven by one shared policy, each run's best model chosen by the verdict rule
(`tpacc_gym.training.quick_board`), then scored on the full board beside the classical rows.

    python results/fleet_training/make_fleet_training.py --runs-dir runs/fleet   # trains what
    python results/fleet_training/make_fleet_training.py --plot-only             # is missing

Runs (`RUNS`): PPO started as a clone of TPACC at 20 % (2 seeds, 5.3 M slot-steps) and 2 % share
(1 seed, 6.3 M; the AV-steps each run learned from are in runs.md), the
same with a shaped reward (seed 0, 2 M), PPO from scratch at 20 % (seed 0, 1 M), a residual PPO
(TPACC plus a correction of reach ±0.25 action units, seed 0, 5.3 M) and SAC from scratch at
20 % (seed 0, 0.5 M).
Each is a `tpacc_gym.training.train` run folder under --runs-dir, trained with --parallel processes
at a
time (one torch thread each); a run whose train.json exists is not trained again. Every run's
best model is then shipped to --models-dir/<run>/ (`results/models/collect_models.py`: model,
configs, records, TensorBoard logs) and evaluated there by the leaderboard's harness with the
references, cached in --board-dir (default results/leaderboard: the leaderboard script then
finds them measured). Writes runs.md (one row per run), groups.md (mean ± sd over
seeds of every criterion), eval_curves.png (the quick board during training), runs.json and
meta.json into --out; `make_analysis.py` draws why it works or not.
"""

from __future__ import annotations

import math
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

from tpacc_gym.experiments.artefacts import result_parser, run_script  # noqa: E402
from tpacc_gym.files import read_json, write_atomic, write_json_atomic  # noqa: E402

HERE = Path(__file__).resolve().parent
HP = "tpacc_gym/training/hyperparams"
CLONE = ["--algo", "ppo", "--env", "fleet", "--clone", "tpacc-kdv-0.6"]
P2 = ["--hyperparams", f"{HP}/ppo_fleet_2pct.yml"]
EVERY_500K = ["--eval-every", "500000", "--checkpoint-every", "500000"]
# The shaped reward of ppo-clone-shaped: a narrower headway band, caps cheaper, the road's
# system terms five times heavier (docs/training.md#fleet-runs).
SHAPED = ["--env-config", '{"headway_band": [1.0, 1.6]}', "--reward-weights",
          '{"safety": 2, "headway": 2, "throughput": 5, "queue": 5, "bottleneck": 5, '
          '"breakdown": 5}']
# run name -> the arguments of `python -m tpacc_gym.training.train` (besides --out; the cadence is
# CADENCE unless given)
RUNS = {
    **{f"ppo-clone-20pct-s{s}": [*CLONE, "--seed", str(s), "--steps", "5300000",
                                 *(EVERY_500K if s == 0 else [])] for s in range(2)},
    # 2 %: a third of the slot-steps are vacant, so 6.3 M slot-steps gave 4.4 M AV-steps.
    # (Seeds 1-2 at 2 % and 2 at 20 % were started and stopped: they did not fit the session.)
    "ppo-clone-2pct-s0": [*CLONE, *P2, "--seed", "0", "--steps", "6300000", *EVERY_500K],
    "ppo-clone-shaped-20pct-s0": [*CLONE, "--seed", "0", "--steps", "2000000", *SHAPED,
                                  *EVERY_500K],
    "ppo-residual-20pct-s0": ["--algo", "ppo", "--env", "fleet", "--residual", "0.25",
                              "--seed", "0", "--steps", "5300000"],
    "ppo-scratch-20pct-s0": ["--algo", "ppo", "--env", "fleet", "--seed", "0", "--steps",
                             "1000000"],
    "sac-20pct-s0": ["--algo", "sac", "--env", "fleet", "--hyperparams",
                     f"{HP}/sac_fleet.yml", "--seed", "0", "--steps", "500000"],
}
CADENCE = ["--eval-every", "1000000", "--checkpoint-every", "1000000"]
GROUPS = {"ppo-clone-20pct": "PPO from a TPACC clone, trained at 20 %",
          "ppo-clone-shaped-20pct": "PPO from a TPACC clone, shaped reward, at 20 %",
          "ppo-clone-2pct": "PPO from a TPACC clone, trained at 2 %",
          "ppo-residual-20pct": "PPO residual (TPACC ± 0.75 m/s²), trained at 20 %",
          "ppo-scratch-20pct": "PPO from scratch, trained at 20 %",
          "sac-20pct": "SAC from scratch, trained at 20 %"}
REFERENCES = ("human", "acc-k2-0.3", "acc-k2-0.6", "tpacc-kdv-0.6", "tpacc-tuned", "acc-tuned")
VERDICT_COLUMNS = ("vs_human", "vs_acc_k2_03", "vs_acc", "vs_tpacc", "vs_tpacc_tuned")


def group_of(name: str) -> str:
    return name.rsplit("-s", 1)[0]


def _names(text: str | None, known, option: str, what: str) -> list[str]:
    """The comma-separated names of an option (None or empty: all of `known`); ValueError
    naming the unknown ones."""
    if not text:
        return list(known)
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"{option}: unknown {what}(s) {unknown}; known: {list(known)}")
    return names


def references(text: str | None) -> list[str]:
    """The references of --references (comma-separated presets; None: `REFERENCES`)."""
    return _names(text, REFERENCES, "--references", "reference")


def selected(only: str | None) -> list[str]:
    """The runs of --only (comma-separated names; None: all); ValueError naming unknown ones."""
    return _names(only, RUNS, "--only", "run")


def train_args(name: str, args) -> list[str]:
    """The training command's arguments of one run (--steps > 0 replaces its steps: smoke)."""
    a = list(RUNS[name])
    cadence = [] if "--eval-every" in a else CADENCE
    if args.steps:
        a[a.index("--steps") + 1] = str(args.steps)
        if "--eval-every" in a:
            a[a.index("--eval-every") + 1] = str(10**8)
            a[a.index("--checkpoint-every") + 1] = str(args.steps)
        cadence = [] if "--eval-every" in a else ["--eval-every", str(10**8),
                                                  "--checkpoint-every", str(args.steps)]
    smoke = ["--clone-samples", "2000"] if args.steps and "--clone" in a else []
    return [*a, *cadence, "--eval-runs", str(args.eval_runs), "--eval-duration",
            str(args.eval_duration), *smoke]


def train_missing(names: list[str], runs_dir: Path, parallel: int, args) -> list[str]:
    """Train every run without a train.json, `parallel` at a time; returns the names trained.
    A failed run is an error naming its log."""
    todo = [n for n in names if not (runs_dir / n / "train.json").exists()]
    runs_dir.mkdir(parents=True, exist_ok=True)

    def one(name: str) -> None:
        resume = ["--resume"] if (runs_dir / name / "checkpoints").is_dir() and any(
            (runs_dir / name / "checkpoints").glob("model_*_steps.zip")) else []
        log = runs_dir / f"{name}.log"
        with open(log, "a") as fh:
            rc = subprocess.run([sys.executable, "-m", "tpacc_gym.training.train",
                                 *train_args(name, args), "--out", str(runs_dir / name),
                                 *resume], cwd=ROOT,
                                stdout=fh, stderr=subprocess.STDOUT).returncode
        if rc != 0:
            raise RuntimeError(f"training {name} failed (exit {rc}); see {log}")

    with ThreadPoolExecutor(max_workers=parallel) as pool:
        list(pool.map(one, todo))
    return todo


def run_record(runs_dir: Path, name: str) -> dict:
    """What a run folder says of itself: config, train.json, best.json, eval history."""
    run = runs_dir / name
    cfg = read_json(run / "config.json", "run config")
    return {"name": name, "group": group_of(name), "seed": cfg["seed"], "commit": cfg["commit"],
            "clone": cfg.get("clone"), "residual": cfg.get("residual", 0.0),
            "train": read_json(run / "train.json", "run record"),
            "best": read_json(run / "best.json", "record of the best model"),
            "history": read_json(run / "eval_history.json", "quick-evaluation history"),
            "model": str(run / "best_model.zip")}


def collect_models_module():
    """results/models/collect_models.py, loaded from its file (results/ is scripts, not an
    installed package, and no script edits sys.path)."""
    import importlib.util

    path = ROOT / "results" / "models" / "collect_models.py"
    spec = importlib.util.spec_from_file_location("collect_models", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make(args) -> dict:
    from tpacc_gym.training.eval_runs import Settings
    from tpacc_gym.training.evaluate import evaluate_agent

    names = selected(args.only)
    trained = train_missing(names, args.runs_dir, args.parallel, args)
    records = [run_record(args.runs_dir, n) for n in names]
    shipped = collect_models_module().collect(args.runs_dir, names, args.models_dir)
    for rec, model in zip(records, shipped, strict=True):   # evaluated as the leaderboard
        rec["model"] = str(model.resolve())                 # names them: absolute paths
    full = args.board_runs >= 100                  # else a smoke board: short probes too
    settings = Settings(runs=args.board_runs, duration=args.board_duration,
                        bottleneck_duration=args.board_duration, env_seeds=20 if full else 2,
                        platoon=8 if full else 2)
    refs = references(args.references)
    results = [evaluate_agent(spec, settings, args.board_dir)
               for spec in [*refs, *(r["model"] for r in records)]]
    from tpacc_gym.training.leaderboard import verdicts

    specs = [*refs, *(r["model"] for r in records)]
    by_spec = dict(zip(specs, results, strict=True))
    vrows = dict(zip(specs, verdicts(results), strict=True))
    for rec in records:
        rec["board"] = board_row(by_spec[rec["model"]], vrows[rec["model"]])
        rec["model"] = str(Path(rec["model"]).relative_to(ROOT)) if Path(
            rec["model"]).is_relative_to(ROOT) else rec["model"]
    write_json_atomic(args.out / "runs.json", {
        "runs": records,
        "references": {spec: board_row(by_spec[spec], vrows[spec]) for spec in refs}}, indent=1)
    return {"trained": trained,
            "train_wall_s": {r["name"]: r["train"]["wall_s"] for r in records}}


def board_row(res: dict, v: dict) -> dict:
    """The board's criteria of one agent, flat."""
    from tpacc_gym.training.leaderboard import cap_share_traffic

    ss, bn = res.get("string_stability"), res["bottleneck"]
    row = {k: v.get(k) for k in VERDICT_COLUMNS}
    row.update({"why": v.get("why", ""), "cap_share": cap_share_traffic(res),
                "throughput": bn["throughput_veh_h"], "merge_drop": bn["largest_drop_main_mps"],
                "gain": ss["gain"] if ss else None, "gain_low": ss["gain_low"] if ss else None,
                "gain_high": ss["gain_high"] if ss else None,
                "stable": ss["stable"] if ss else None})
    for b in res["breakdown"]:
        row[f"pb_{b['share']:g}_{b['q_sum']:g}"] = b["p"]
        row[f"throttled_{b['share']:g}_{b['q_sum']:g}"] = b["throttled"]
    return row


PB_KEYS = [f"pb_{s:g}_{q:g}" for s in (0.02, 0.2) for q in (2300, 2320, 2340)]


def _f(x, d=3) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{d}f}"


def runs_table(data: dict) -> str:
    """runs.md: one row per run and per reference."""
    head = ("| run | best at env steps (AV-steps) | " + " | ".join(
        c.replace("vs_", "vs ") for c in VERDICT_COLUMNS) + " | cap share | throughput veh/h "
        "| gain [interval] | " + " | ".join(k.replace("pb_", "P(B) ") for k in PB_KEYS)
        + " | train wall s | AV-steps/s | env share |")
    lines = [head, "|---" * (len(VERDICT_COLUMNS) + len(PB_KEYS) + 8) + "|"]
    rows = [(n, None, b) for n, b in data["references"].items()]
    rows += [(r["name"], r, r["board"]) for r in data["runs"]]
    for name, rec, b in rows:
        best = "—" if rec is None else (f"{rec['best']['timesteps']:,} "
                                        f"({rec['best'].get('agent_steps') or 0:,})")
        train = rec["train"] if rec else {}
        lines.append("| " + " | ".join([
            name, best, *((b.get(c) or "—").replace("_", " ") for c in VERDICT_COLUMNS),
            _f(b["cap_share"]), _f(b["throughput"], 0),
            "—" if b["gain"] is None else
            f"{b['gain']:.3f} [{b['gain_low']:.3f}, {b['gain_high']:.3f}]",
            *(_f(b.get(k), 2) + (" T" if b.get(k.replace("pb_", "throttled_")) else "")
              for k in PB_KEYS),
            _f(train.get("wall_s"), 0), _f(train.get("agent_steps_per_s"), 0),
            _f(train.get("env_share"), 3)]) + " |")
    return "\n".join(lines) + "\n"


def groups_table(data: dict) -> str:
    """groups.md: mean ± sd over each group's seeds of every criterion, and its verdicts."""
    keys = ["cap_share", "throughput", "gain", *PB_KEYS]
    lines = ["| group | seeds | verdicts vs human / ACC 0.3 / ACC 0.6 / TPACC / TPACC tuned | "
             + " | ".join(k.replace("pb_", "P(B) ") for k in keys) + " |",
             "|---" * (3 + len(keys)) + "|"]
    for group, label in GROUPS.items():
        recs = [r for r in data["runs"] if r["group"] == group]
        if not recs:
            continue
        cells = []
        for k in keys:
            xs = [r["board"][k] for r in recs if r["board"].get(k) is not None]
            if not xs:
                cells.append("—")
            elif len(xs) == 1:
                cells.append(_f(xs[0], 3))
            else:
                cells.append(f"{statistics.mean(xs):.3f} ± {statistics.stdev(xs):.3f}")
        verdict = "; ".join("/".join((r["board"].get(c) or "—").replace("_", " ")
                                     for c in VERDICT_COLUMNS) for r in recs)
        lines.append(f"| {label} | {len(recs)} | {verdict} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_curves(data: dict, path: Path) -> None:
    """eval_curves.png: the quick board's P(B) at 20 % and 2 % and its verdict points over the
    real AV-steps of each run."""
    from matplotlib.figure import Figure

    from tpacc_gym.plots import save_figure

    fig = Figure(figsize=(13, 4), layout="constrained")
    axes = fig.subplots(1, 3)
    for k, rec in enumerate(data["runs"]):
        h = rec["history"]
        x = [(r.get("agent_steps") or r["timesteps"]) / 1e6 for r in h]
        style = dict(color=f"C{k % 10}", marker="o", ms=3, label=rec["name"])
        axes[0].plot(x, [r.get("pb_0.2") for r in h], **style)
        axes[1].plot(x, [r.get("pb_0.02") for r in h], **style)
        axes[2].plot(x, [r["key"][0] for r in h], **style)
    for ax, title in zip(axes, ("quick-board P(B), 20 % share", "quick-board P(B), 2 % share",
                                "verdict points (Σ over 4 references, max 12)"), strict=True):
        ax.set_xlabel("AV-steps trained on (millions)")
        ax.set_title(title, fontsize=9)
    axes[0].set_ylabel("P(B) (24 runs, seed 1)")
    axes[2].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    save_figure(fig, path)


def report(args) -> str:
    data = read_json(args.out / "runs.json", "fleet training results")
    runs, groups = runs_table(data), groups_table(data)
    write_atomic(args.out / "runs.md", runs)
    write_atomic(args.out / "groups.md", groups)
    plot_curves(data, args.out / "eval_curves.png")
    return groups + "\n" + runs


def main(argv=None) -> int:
    parser = result_parser(
        __doc__, HERE, runs_dir=(Path, Path("runs/fleet"), "run folders"),
        parallel=(int, 2, "training processes at a time"),
        only=(str, None, "comma-separated run names (default: all of RUNS)"),
        references=(str, None, "comma-separated reference presets (default: all)"),
        steps=(int, 0, "env steps of every run (0: each run's own; smoke tests)"),
        eval_runs=(int, 24, "quick-board realisations per point during training"),
        eval_duration=(int, 1800, "quick-board T_ob, s"),
        board_runs=(int, 100, "board realisations per P(B) point"),
        board_duration=(int, 1800, "board T_ob and bottleneck-test duration, s"),
        models_dir=(Path, ROOT / "results" / "models", "where the best models are shipped"),
        board_dir=(Path, ROOT / "results" / "leaderboard", "the evaluation cache"))
    try:
        known = parser.parse_known_args(argv)[0]
        selected(known.only)
        references(known.references)
    except ValueError as exc:
        parser.error(str(exc))
    return run_script(parser, argv, "results/fleet_training/make_fleet_training.py", make,
                      report)


if __name__ == "__main__":
    raise SystemExit(main())
