"""The leaderboard of the baselines (issue "agents/ and the evaluation harness"), and how its
ACC/TPACC rows compare with the figures under results/.

    python results/leaderboard/make_leaderboard.py              # evaluate (resumable), report
    python results/leaderboard/make_leaderboard.py --plot-only  # report from the data

Agents: human only, ACC K2 = 0.3 and 0.6, TPACC K_dv = 0.3 and 0.6, the tuned ACC and TPACC
(results/classical_tuning), IDM, the safe-speed law and its tuned form (beyond the paper),
the adversarial floor-it, hang-back and floor-it-below-cap, and the trained
models in results/models/*/model.zip (SB3) or model.npz (an exported MLP actor), with the
harness's default settings (`tpacc_gym.training.eval_runs.Settings`). Writes leaderboard.md / .csv,
pb_curves.png, gain_vs_frequency.png, agents/*.json, sweeps/, consistency.md and
meta.json into
--out; --plot-only redraws the two figures from agents/*.json and leaderboard.csv.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

from tpacc_gym.experiments.artefacts import result_parser, run_script  # noqa: E402
from tpacc_gym.training.eval_runs import Settings  # noqa: E402
from tpacc_gym.training.evaluate import evaluate  # noqa: E402
from tpacc_gym.training.leaderboard import plot_all  # noqa: E402

HERE = Path(__file__).resolve().parent
AGENTS = ("human", "acc-k2-0.3", "acc-k2-0.6", "acc-tuned", "tpacc-kdv-0.3", "tpacc-kdv-0.6",
          "tpacc-tuned", "idm",
          "safe-speed", "safe-speed-tuned",       # beyond the paper (docs/model.md#safe-speed-law)
          "floor-it", "hang-back", "floor-it-below-cap")   # adversarial (agents README)
RESULTS = ROOT / "results"
# The trained agents committed under results/models (issue "Training"), evaluated the same way:
# an SB3 model.zip, or model.npz, an MLP actor exported from another library
# (tpacc_gym/agents/mlp.py).
MODEL_FILES = ("model.zip", "model.npz")
MODELS = tuple(sorted(str(p) for name in MODEL_FILES
                      for p in (RESULTS / "models").glob(f"*/{name}")))


def model_file(name: str) -> Path | None:
    """results/models/<name>/model.zip or model.npz (None if neither is there)."""
    return next((p for f in MODEL_FILES if (p := RESULTS / "models" / name / f).is_file()),
                None)


def models(choice: str) -> list[str]:
    """The trained models of --models: "all" (every results/models/*/model.zip or .npz),
    "none", or comma-separated folder names under results/models (ValueError naming unknown
    ones)."""
    if choice == "all":
        return list(MODELS)
    if choice == "none":
        return []
    names = [n.strip() for n in choice.split(",") if n.strip()]
    paths = {n: model_file(n) for n in names}
    missing = [n for n, p in paths.items() if p is None]
    if missing:
        raise ValueError(f"--models: no results/models/<name>/model.zip or model.npz for "
                         f"{missing}")
    return [str(p) for p in paths.values()]


def make(args) -> dict:
    settings = Settings(runs=args.runs, duration=args.duration, workers=args.workers,
                        env_seeds=args.env_seeds, bottleneck_duration=args.bottleneck_duration,
                        q_p=bool(args.q_p), safety_runs=args.safety_runs)
    results = evaluate(list(AGENTS) + models(args.models), settings, args.out)
    return {"runtime_per_agent_s": {r["spec"]: r["runtime_s"]["total"] for r in results}}


def _agent(out: Path, slug: str) -> dict:
    return json.loads((out / "agents" / f"{slug}.json").read_text())


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _logistic(q: float, fit: dict) -> float:
    return 1.0 / (1.0 + math.exp(-float(fit["beta"]) * (q - float(fit["q_p"]))))


def consistency(out: Path) -> str:
    """consistency.md: the leaderboard's ACC/TPACC figures beside Figs. 1-4."""
    lines = ["## The leaderboard beside Figs. 1-4", "",
             "| figure | quantity | leaderboard | figure | agrees |", "|---|---|---|---|---|"]
    fig1 = json.loads((RESULTS / "fig1_string_instability/string_stability.json").read_text())
    for slug, key in (("acc-k2-0.3", "acc"), ("tpacc-kdv-0.3", "tpacc")):
        g = _agent(out, slug)["string_stability"]["gain"]
        lines.append(f"| 1 | sine-sweep gain, {slug} | {g:.4f} | {fig1[key]['gain']:.4f} | "
                     f"{'yes' if round(g, 4) == fig1[key]['gain'] else 'NO'} |")
    fig2 = json.loads((RESULTS / "fig2_bottleneck_disturbances/drops.json").read_text())
    for slug, key in (("acc-k2-0.6", "acc"), ("tpacc-kdv-0.6", "tpacc")):
        d = _agent(out, slug)["bottleneck"]["largest_drop_main_mps"]
        f = fig2[key]["largest_drop_main_mps"]
        lines.append(f"| 2 | largest merge drop, main road, {slug} (m/s) | {d:.2f} | {f:.2f} | "
                     f"{'yes' if round(d, 2) == f else 'NO'} |")
    fig3 = {(r["curve"], float(r["q_sum"])): r for r in
            _rows(RESULTS / "fig3_breakdown_2pct/sweep/summary.csv")}
    for slug, curve in (("human", "human"), ("tpacc-kdv-0.6", "tpacc"),
                        ("acc-k2-0.6", "acc_1.3")):
        for r in _agent(out, slug)["breakdown"]:
            ref = fig3.get((curve, r["q_sum"]))
            if abs(r["share"] - 0.02) > 1e-9 or ref is None:
                continue
            same = int(ref["breakdowns"]) == r["breakdowns"]
            lines.append(f"| 3 | breakdowns / 100 at 2 %, q_sum {r['q_sum']:g}, {slug} | "
                         f"{r['breakdowns']} | {ref['breakdowns']} (same realisations) | "
                         f"{'yes' if same else 'NO'} |")
    fits3 = {r["curve"]: r for r in _rows(RESULTS / "fig3_breakdown_2pct/sweep/fits.csv")}
    for slug, curve in (("human", "human"), ("tpacc-kdv-0.6", "tpacc"),
                        ("acc-k2-0.6", "acc_1.3")):
        grid = (_agent(out, slug).get("q_p") or {})
        c = grid.get("0" if slug == "human" else "0.02")
        if not c or c["fits"]["count"] is None:
            continue
        f, ref = c["fits"]["count"], float(fits3[curve]["q_p"])
        inside = f["q_p_low"] <= ref <= f["q_p_high"]
        lines.append(f"| 3 | q_P at 2 %, {slug} (veh/h) | {f['q_p']:.1f} [{f['q_p_low']:.1f}, "
                     f"{f['q_p_high']:.1f}] (its own grid, {len(c['points'])} flows) | "
                     f"{ref:.1f} (Fig. 3's grid, the same realisations where they overlap) | "
                     f"{'yes' if inside else 'NO'} |")
    fits4 = {r["curve"]: r for r in _rows(RESULTS / "fig4_breakdown_20pct/sweep/fits.csv")}
    for slug, curve in (("tpacc-kdv-0.6", "tpacc"), ("acc-k2-0.6", "acc")):
        for r in _agent(out, slug)["breakdown"]:
            if abs(r["share"] - 0.2) > 1e-9:
                continue
            p = _logistic(r["q_sum"], fits4[curve])
            inside = r["low"] <= p <= r["high"]
            lines.append(f"| 4 | P(B) at 20 %, q_sum {r['q_sum']:g}, {slug} | {r['p']:.2f} "
                         f"[{r['low']:.2f}, {r['high']:.2f}] | {p:.2f} (Fig. 4's fit, q_in "
                         f"varied) | {'yes' if inside else 'NO'} |")
    lines += ["", "Fig. 3's points at these flows are the very same realisations (same "
              "scenario, same seed derivation), so the counts must be equal. Fig. 4 varies "
              "q_in at fixed q_on = 320 veh/h, other scenarios with the same q_sum, so its "
              "logistic fit is compared with the interval. The human-only row is compared with "
              "Fig. 3 only: its Fig. 4 curve (q_in varied) is another split of the same q_sum "
              f"and has another q_P ({float(fits4['human']['q_p']):.1f} vs "
              f"{float(fits3['human']['q_p']):.1f} veh/h)."]
    text = "\n".join(lines) + "\n"
    (out / "consistency.md").write_text(text)
    return text


def cached_results(out: Path) -> list[dict]:
    """Every agent's results (out/agents/*.json) in the board's order (out/leaderboard.csv)."""
    by_name = {}
    for path in sorted((out / "agents").glob("*.json")):
        res = json.loads(path.read_text())
        by_name[res["agent"]] = res
    order = [r["agent"] for r in _rows(out / "leaderboard.csv")]
    missing = [a for a in order if a not in by_name]
    if missing:
        raise ValueError(f"{out}/agents: no results for {missing} of leaderboard.csv")
    return [by_name[a] for a in order]


def replot(out: Path) -> None:
    """pb_curves.png and gain_vs_frequency.png from the cached results, with their settings."""
    results = cached_results(out)
    s = results[0]["settings"]
    plot_all(results, out, s["shares"], [s["q_in"] + q for q in s["q_ons"]])


def report(args) -> str:
    if args.plot_only:                 # a full run has just drawn them (training.evaluate)
        replot(args.out)
    return (args.out / "leaderboard.md").read_text() + "\n" + consistency(args.out)


def main(argv=None) -> int:
    d = Settings()
    parser = result_parser(__doc__, HERE, runs=(int, d.runs, "realisations per P(B) point"),
                           duration=(int, d.duration, "T_ob of the P(B) runs, s"),
                           workers=(int, 2, "worker processes of the sweeps"),
                           env_seeds=(int, d.env_seeds, "TPACC-OnRamp-v0 episodes per agent"),
                           bottleneck_duration=(int, d.bottleneck_duration,
                                                "T of the Fig. 2 bottleneck test, s"),
                           q_p=(int, 1, "1: every agent's q_P on its bracketing grid; 0: "
                                        "none (smoke runs too short to break down)"),
                           safety_runs=(int, d.safety_runs,
                                        "realisations with trajectories per share (safety)"),
                           models=(str, "all", 'trained models: "all", "none" or folder names '
                                               'under results/models, comma-separated'))
    try:
        models(parser.parse_known_args(argv)[0].models)
    except ValueError as exc:
        parser.error(str(exc))
    return run_script(parser, argv, "results/leaderboard/make_leaderboard.py", make, report)


if __name__ == "__main__":
    raise SystemExit(main())
