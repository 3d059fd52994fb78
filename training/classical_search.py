"""The strongest classical bar: a small grid over TPACC's (K_Δv, τ_G, τ_p) and ACC's (K2, τ_d),
scored like the leaderboard on realisations it does not score, under the verdict's constraints.

    python -m training.classical_search --out results/classical_tuning [--runs 50]

Every candidate runs as the core's simulated vehicles through `training.quick_board.measure`:
P(B) at 2 % and 20 % share at q_sum 2300, 2320 and 2340 veh/h (`--runs` realisations each, seed
1; the board uses seed 0, so the choice is not made on the realisations that then score it), the
Fig. 2 bottleneck test's throughput at 100 % share, and the board's full string-stability probe
(8 followers, ten frequencies). A candidate is admissible when it is string-stable by its gain
interval, no point is throttled, its throughput is at least 99 % of its family's paper
parameters' (the verdict's tolerance) and its cap share within the verdict's limit against them
(1.5 × theirs + 0.01, at most 0.10: it would lean on the safe speed otherwise). The chosen one
is the admissible candidate with the lowest mean P(B) over the six points; it becomes the
preset `tpacc-tuned` / `acc-tuned` (`agents.presets`, which a test keeps equal to
choice.json). Writes search.json (every candidate), table.md, choice.json and
pb_by_candidate.png into --out; a candidate's row is written as soon as it is measured, and a
rerun measures only what is missing.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from pathlib import Path

if __package__ in (None, ""):                     # run as a script: make `training` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.baselines import ACCPolicy, TPACCPolicy  # noqa: E402
from tpacc_gym.core.params import ACCParams, TPACCParams  # noqa: E402
from tpacc_gym.files import read_json, write_atomic, write_json_atomic  # noqa: E402
from tpacc_gym.progress import progress_bar  # noqa: E402
from training.eval_runs import Agent  # noqa: E402
from training.quick_board import QuickBoard, measure  # noqa: E402

# family -> (parameter class, policy class, the paper's parameters, the grid)
FAMILIES = {
    "tpacc": (TPACCParams, TPACCPolicy, {"k_dv": 0.6, "tau_g": 1.4, "tau_p": 1.3},
              {"k_dv": (0.6, 0.9, 1.2), "tau_g": (1.4, 1.8), "tau_p": (1.0, 1.3)}),
    "acc": (ACCParams, ACCPolicy, {"k2": 0.6, "tau_d": 1.3},
            {"k2": (0.6, 0.9), "tau_d": (1.0, 1.3)}),
}
THROUGHPUT_TOLERANCE = 0.01               # the verdict rule's default


def board(runs: int, duration: int = 1800) -> QuickBoard:
    """The search's board: the leaderboard's points and string-stability probe, seed 1."""
    return QuickBoard(runs=runs, duration=duration, q_ons=(300.0, 320.0, 340.0), platoon=8,
                      omegas=None)


def candidates(family: str) -> list[dict]:
    """Every parameter set of a family's grid (the paper's first)."""
    _, _, paper, grid = FAMILIES[family]
    names = list(grid)
    sets = [dict(zip(names, values, strict=True)) for values in itertools.product(*grid.values())]
    sets.sort(key=lambda c: c != paper)
    return sets


def label(family: str, params: dict) -> str:
    return f"{family} " + " ".join(f"{k}={v:g}" for k, v in params.items())


def agent_of(family: str, params: dict) -> Agent:
    """The candidate as a simulated vehicle type of the core."""
    param_cls, policy_cls, _, _ = FAMILIES[family]
    p = param_cls(**params)
    return Agent(spec=label(family, params), name=label(family, params),
                 policy=policy_cls(p, name=label(family, params)), native=(family, p))


def mean_pb(m: dict) -> float:
    return sum(p["p"] for p in m["points"]) / len(m["points"])


def cap_share(m: dict) -> float:
    """Mean share of AV-steps capped by the safe speed over the candidate's points."""
    caps = [p["cap_share"] for p in m["points"] if p["cap_share"] is not None]
    return sum(caps) / len(caps) if caps else float("nan")


def admissible(m: dict, paper: dict) -> tuple[bool, str]:
    """(admissible, why not) of a candidate against its family's paper parameters."""
    from tpacc_gym.metrics.verdict import DEFAULT_RULE

    if not m["stable"]:
        return False, f"not string-stable (gain {m['gain']:.4f} [{m['gain_low']:.4f}, ...])"
    throttled = [f"{p['share']:.0%} @{p['q_sum']:g}" for p in m["points"] if p["throttled"]]
    if throttled:
        return False, "throttled at " + ", ".join(throttled)
    floor = (1 - THROUGHPUT_TOLERANCE) * paper["throughput_veh_h"]
    if m["throughput_veh_h"] < floor:
        return False, f"throughput {m['throughput_veh_h']:.0f} < {floor:.0f} veh/h"
    limit = DEFAULT_RULE.cap_limit(cap_share(paper))
    if cap_share(m) > limit:
        return False, (f"leans on the safe speed (cap share {cap_share(m):.3f} > {limit:.3f}, "
                       f"the verdict's limit against the paper's parameters)")
    return True, ""


def search(out: Path, runs: int, progress=None, duration: int = 1800) -> dict:
    """Measure every candidate (reusing search.json's rows of the same board) and choose."""
    qb = board(runs, duration)
    path = out / "search.json"
    done = read_json(path, "classical search") if path.exists() else {}
    if done.get("board") != qb.key():
        done = {"board": qb.key(), "rows": {}}
    todo = [(f, c) for f in FAMILIES for c in candidates(f)
            if label(f, c) not in done["rows"]]
    bar = progress_bar(len(todo), progress, "candidates", "candidate")
    for family, params in todo:
        m = measure(agent_of(family, params), qb)
        done["rows"][label(family, params)] = {"family": family, "params": params, **m}
        write_json_atomic(path, done, indent=1)             # nothing lost to a kill
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return choose(done)


# How far a candidate's mean P(B) must lie below another's to count as better: this many
# standard errors of the difference (binomial, the points' own runs). Closer is a tie.
TIE_SIGMAS = 2.0


def mean_pb_se(a: dict, b: dict) -> float:
    """Standard error of mean_pb(a) − mean_pb(b): the points are independent binomial
    estimates, a's and b's on their own realisations (p(1 − p)/runs each, over n points)."""
    var = sum(p["p"] * (1 - p["p"]) / p["runs"] for m in (a, b) for p in m["points"])
    return math.sqrt(var) / len(a["points"])


def changed(row: dict, paper: dict) -> int:
    """How many of the paper's parameters a candidate changes."""
    return sum(row["params"][k] != v for k, v in paper.items())


def choose(done: dict) -> dict:
    """{family: chosen row} and each row's admissibility, from search.json's content.

    The choice is the admissible candidate with the lowest mean P(B), except that candidates
    within TIE_SIGMAS standard errors of it (`mean_pb_se`) are ties, and of tied candidates the
    one closest to the paper's parameters is taken (fewest changed, then the lower mean P(B),
    then the grid's order). So the paper's parameters stay unless a change is a measured
    improvement, and a choice never rests on a single realisation's noise."""
    rows = done["rows"]
    choice = {}
    for family, (_, _, paper, _) in FAMILIES.items():
        ref = rows[label(family, paper)]
        fit = []
        for row in rows.values():
            if row["family"] != family:
                continue
            row["admissible"], row["why_not"] = admissible(row, ref)
            row["mean_pb"] = mean_pb(row)
            if row["admissible"]:
                fit.append(row)
        best = min(fit, key=lambda r: r["mean_pb"], default=None)
        tied = [r for r in fit if r["mean_pb"] - best["mean_pb"]
                <= TIE_SIGMAS * mean_pb_se(r, best)] if best else []
        choice[family] = min(tied, key=lambda r: (changed(r, paper), r["mean_pb"]),
                             default=None)
    return choice


def table(done: dict, choice: dict) -> str:
    """table.md: every candidate with its P(B) points, gain, throughput and admissibility."""
    rows = list(done["rows"].values())
    pts = [(p["share"], p["q_sum"]) for p in rows[0]["points"]]
    head = ("| candidate | " + " | ".join(f"P(B) {s:.0%} @{q:g}" for s, q in pts)
            + " | mean P(B) | gain [interval] | throughput veh/h | cap share | admissible |")
    lines = [head, "|---" * (len(pts) + 6) + "|"]
    for r in rows:
        chosen = any(c is r for c in choice.values())
        name = f"**{r['agent']}** (chosen)" if chosen else r["agent"]
        lines.append("| " + " | ".join([
            name, *(f"{p['p']:.2f}" for p in r["points"]), f"{r['mean_pb']:.3f}",
            f"{r['gain']:.4f} [{r['gain_low']:.4f}, {r['gain_high']:.4f}]",
            f"{r['throughput_veh_h']:.0f}", f"{cap_share(r):.3f}",
            "yes" if r["admissible"] else f"no: {r['why_not']}"]) + " |")
    return "\n".join(lines) + "\n"


def plot(done: dict, choice: dict, path: Path) -> None:
    """pb_by_candidate.png: mean P(B) of every candidate, admissible ones filled."""
    from matplotlib.figure import Figure

    from tpacc_gym.plots import save_figure

    rows = list(done["rows"].values())
    fig = Figure(figsize=(9, 4.2), layout="constrained")
    ax = fig.subplots()
    for k, r in enumerate(rows):
        chosen = any(c is r for c in choice.values())
        ax.bar(k, r["mean_pb"], color=("C0" if r["family"] == "tpacc" else "C1"),
               alpha=1.0 if r["admissible"] else 0.3, edgecolor="k" if chosen else "none",
               linewidth=2)
    ax.set_xticks(range(len(rows)), [r["agent"] for r in rows], rotation=70, fontsize=7)
    ax.set_ylabel("mean P(B) over the 6 points (seed 1)")
    ax.set_title("classical search: blue TPACC, orange ACC; faded: not admissible; "
                 "outlined: chosen", fontsize=9)
    save_figure(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="classical_search", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("results/classical_tuning"))
    p.add_argument("--runs", type=int, default=50, help="realisations per P(B) point")
    args = p.parse_args(argv)
    try:
        board(args.runs)
    except ValueError as exc:
        print(f"classical_search: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    search(args.out, args.runs)
    done = read_json(args.out / "search.json", "classical search")
    choice = choose(done)
    write_atomic(args.out / "table.md", table(done, choice))
    write_json_atomic(args.out / "choice.json", {
        f"{family}-tuned": None if row is None else {
            "params": row["params"], "mean_pb": row["mean_pb"]}
        for family, row in choice.items()} | {
            "runtime_s": round(time.perf_counter() - t0, 1),
            "measured_s": round(sum(r["seconds"] for r in done["rows"].values()), 1),
            "runs": args.runs}, indent=1)
    plot(done, choice, args.out / "pb_by_candidate.png")
    print(table(done, choice))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
