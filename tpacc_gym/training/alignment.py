"""Does the reward rank the board's way? The fleet env's default return of fixed controllers
against their q_P on the board (issue "Learning that reaches the bar", item 1).

For each controller of `CONTROLLERS`:
- the mean fleet return per road (the default reward, `acceptance.fleet_returns`: one road per
  seed, the controller driving every AV, `steps` s) at 20 % and at 2 % share;
- its q_P per share from the board: `results/leaderboard/leaderboard.csv` where the board has
  it, else measured here exactly as the board does (its P(B) points and q_P grid,
  `eval_runs.run_breakdowns` and `qp_grid.run_grid`, seed 0, in `<out>/sweeps/`);
- whether the board flags it against human only: `throttles`, `leans_on_safety` or `unsafe`
  (for the rows measured here, from their grid: a throttled point, or a mean cap share above
  the 0.10 ceiling).

It reports Spearman's ρ per share between the return and the board's order (`board_order`:
the rows the board flags below every unflagged row, each group by q_P; a row without a q_P
lowest), and whether the controller with the best return is unflagged. Required: ρ ≥ 0.8 at
each share and an unflagged best return (`holds`). ρ against q_P alone is reported beside it:
floor-it has the highest q_P and leans on the safety layer, so a reward that ranked it by
its q_P would be one that pays for leaning.
The noisy TPACC rows (`tpacc-noise-0.1`, `-0.4`: TPACC plus the action noise of an exploring
policy) test whether exploration noise alone breaks the road down: their P(B) at the board's
points beside TPACC's.

`python -m tpacc_gym.training.alignment --out results/reward_alignment` writes table.md,
alignment.json and alignment.png.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np

from tpacc_gym.agents import make_policy
from tpacc_gym.files import write_atomic, write_json_atomic
from tpacc_gym.progress import HelpFormatter
from tpacc_gym.training.acceptance import fleet_returns
from tpacc_gym.training.eval_runs import Settings, make_agent, run_breakdowns
from tpacc_gym.training.qp_grid import run_grid

CONTROLLERS = ("safe-speed", "safe-speed-m1", "safe-speed-tuned", "tpacc-tuned", "tpacc-kdv-0.3",
               "tpacc-kdv-0.6", "acc-k2-0.3", "acc-k2-0.6", "idm", "floor-it", "hang-back",
               "floor-it-below-cap", "tpacc-noise-0.1", "tpacc-noise-0.4")
SHARES = {"20pct": 0.2, "2pct": 0.02}
BOARD = Path(__file__).resolve().parents[2] / "results" / "leaderboard" / "leaderboard.csv"
FLAGS = ("throttles", "unsafe", "leans_on_safety")
CAP_CEILING = 0.10            # the verdict's absolute cap-share ceiling (metrics.verdict)
RHO_MIN = 0.8


def ranks(values: list[float]) -> np.ndarray:
    """Average ranks (1 = smallest) of `values`; -inf ranks lowest, ties share their mean."""
    x = np.asarray(values, float)
    order = np.argsort(x, kind="stable")
    r = np.empty(len(x))
    r[order] = np.arange(1, len(x) + 1)
    for v in np.unique(x):
        same = x == v
        r[same] = r[same].mean()
    return r


def spearman(a: list[float], b: list[float]) -> float:
    """Spearman's rank correlation of two equally long lists (ties: average ranks)."""
    ra, rb = ranks(a), ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    return float((ra @ rb) / math.sqrt((ra @ ra) * (rb @ rb)))


def board_rows(path: Path = BOARD) -> dict[str, dict]:
    """The board's rows by spec: q_P per share (None without a fit) and the flag against
    human only (None: not flagged)."""
    if not path.is_file():
        return {}
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = {}
    for r in rows:
        q = {key: (float(r[f"q_p_{key}"]) if r[f"q_p_{key}"] else None) for key in SHARES}
        points = []
        for col in r:                                # pb_<share>_<q_sum>: the fixed points
            parts = col.split("_")
            if len(parts) == 3 and parts[0] == "pb" and r[col]:
                points.append({"share": float(parts[1]), "q_sum": float(parts[2]),
                               "p": float(r[col]), "low": float(r[f"{col}_low"]),
                               "high": float(r[f"{col}_high"]),
                               "cap_share": float(r[f"{col}_cap_share"] or 0.0)})
        out[r["spec"]] = {"q_p": q, "flag": r["vs_human"] if r["vs_human"] in FLAGS else None,
                          "source": "board", "points": points}
    return out


def measured_row(spec: str, s: Settings, out: Path, progress=None) -> dict:
    """q_P per share and the flag of an agent the board does not hold, measured as the board
    does (its points and grid, seed 0) in out/sweeps/<slug>; P(B) of the board's points."""
    agent = make_agent(spec)
    sweeps = out / "sweeps" / agent.slug
    points = run_breakdowns(agent, s, sweeps, progress)
    grid = run_grid(agent, s, sweeps, progress)
    q, throttled, caps = {}, False, []
    for key, share in SHARES.items():
        g = grid[f"{share:g}"]
        fit = (g["fits"] or {}).get("count")
        q[key] = None if fit is None else float(fit["q_p"])
        throttled |= g["status"] == "throttled"
        caps += [p["cap_share"] for p in points if p["share"] == share]
    cap = float(np.mean(caps)) if caps else 0.0
    flag = "throttles" if throttled else ("leans_on_safety" if cap > CAP_CEILING else None)
    return {"q_p": q, "flag": flag, "source": "measured here", "cap_share": cap,
            "points": [{k: p[k] for k in ("share", "q_sum", "p", "low", "high", "cap_share")}
                       for p in points]}


def returns_of(spec: str, seeds: list[int], steps: int) -> dict[str, float]:
    """Mean fleet return per road at each share (the default reward)."""
    policy = make_policy(spec)
    return {key: float(np.mean(fleet_returns(policy, key, seeds, steps)["total"]))
            for key in SHARES}


def board_order(rows: list[dict], key: str) -> list[float]:
    """The board's rank of each row at a share (higher is better): the rows it flags
    (throttles, unsafe, leans on safety) below every unflagged one, each group by q_P (a row
    without a q_P lowest of its group)."""
    def sort_key(r):
        q = r["q_p"][key]
        return (r["flag"] is None, -math.inf if q is None else q)

    order = sorted(range(len(rows)), key=lambda i: sort_key(rows[i]))
    rank = np.empty(len(rows))
    rank[order] = np.arange(1, len(rows) + 1)
    return rank.tolist()


def alignment(rows: list[dict]) -> dict:
    """Per share: ρ of return against the board's order (`board_order`, the requirement) and
    against q_P alone (reported: a reward that ranks floor-it by its q_P would reward leaning on
    the safety layer, which the board disqualifies); the best-return controller and whether
    it is flagged; and `holds`."""
    out = {"rho": {}, "rho_q_p_only": {}, "best": {}, "holds": True}
    for key in SHARES:
        ret = [r["return"][key] for r in rows]
        qp = [r["q_p"][key] if r["q_p"][key] is not None else -math.inf for r in rows]
        rho = spearman(ret, board_order(rows, key))
        best = rows[int(np.argmax(ret))]
        out["rho"][key] = rho
        out["rho_q_p_only"][key] = spearman(ret, qp)
        out["best"][key] = {"spec": best["spec"], "flag": best["flag"]}
        out["holds"] &= rho >= RHO_MIN and best["flag"] is None
    return out


def noise_table(rows: list[dict], board_points: dict[str, list[dict]]) -> list[dict]:
    """P(B) at the board's 20 % points of TPACC and its noisy versions."""
    out = []
    for spec in ("tpacc-kdv-0.6", "tpacc-noise-0.1", "tpacc-noise-0.4"):
        for p in board_points.get(spec, []):
            if p["share"] == 0.2:
                out.append({"spec": spec, **p})
    return out


def markdown(rows: list[dict], result: dict, noise: list[dict]) -> str:
    def q(v):
        return "—" if v is None else f"{v:.1f}"

    lines = ["| controller | return 20 % | q_P 20 % | return 2 % | q_P 2 % | flag | q_P from |",
             "|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: -r["return"]["20pct"]):
        lines.append(f"| {r['spec']} | {r['return']['20pct']:.1f} | {q(r['q_p']['20pct'])} | "
                     f"{r['return']['2pct']:.1f} | {q(r['q_p']['2pct'])} | "
                     f"{r['flag'] or '—'} | {r['source']} |")
    lines += ["", "| share | Spearman ρ (return, the board's order) | ρ (return, q_P alone) | "
                  "best return | its flag |", "|---|---|---|---|---|"]
    for key in SHARES:
        b = result["best"][key]
        lines.append(f"| {key} | {result['rho'][key]:.3f} | {result['rho_q_p_only'][key]:.3f} "
                     f"| {b['spec']} | {b['flag'] or '—'} |")
    lines += ["", f"Required: ρ ≥ {RHO_MIN} at each share and an unflagged best return: "
                  f"**{'holds' if result['holds'] else 'fails'}**."]
    if noise:
        lines += ["", "Exploration noise alone (P(B) at the board's 20 % points, 100 runs):", "",
                  "| controller | q_sum | P(B) [95 %] | cap share |", "|---|---|---|---|"]
        lines += [f"| {n['spec']} | {n['q_sum']:.0f} | {n['p']:.2f} [{n['low']:.2f}, "
                  f"{n['high']:.2f}] | {n['cap_share']:.3f} |" for n in noise]
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    """Return against q_P, one panel per share."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.4), layout="constrained")
    for ax, key in zip(fig.subplots(1, 2), SHARES, strict=True):
        for r in rows:
            if r["q_p"][key] is None:
                continue
            color = "tab:red" if r["flag"] else "tab:blue"
            ax.scatter(r["q_p"][key], r["return"][key], color=color)
            ax.annotate(r["spec"], (r["q_p"][key], r["return"][key]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel(f"q_P at {SHARES[key]:.0%} share (veh/h)")
        ax.set_ylabel("mean fleet return per road")
        ax.set_title(f"{SHARES[key]:.0%} share (red: flagged by the board)")
    fig.savefig(path, dpi=120)


def run(out: Path, controllers=CONTROLLERS, seeds: int = 12, steps: int = 1800,
        board: Path = BOARD, s: Settings | None = None, log=print) -> dict:
    """Everything above, written to `out`; returns alignment.json's content."""
    s = Settings() if s is None else s
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    known = board_rows(board)
    rows, board_points = [], {}
    for spec in controllers:
        t1 = time.perf_counter()
        row = dict(known[spec]) if spec in known else measured_row(spec, s, out)
        board_points[spec] = row.pop("points", [])
        row.update(spec=spec, **{"return": returns_of(spec, list(range(seeds)), steps)})
        rows.append(row)
        log(f"{spec:20s} return 20 % {row['return']['20pct']:9.1f}, 2 % "
            f"{row['return']['2pct']:8.1f}; q_P {row['q_p']} ({row['source']}, "
            f"{time.perf_counter() - t1:.0f} s)")
    result = alignment(rows)
    noise = noise_table(rows, board_points)
    write_atomic(out / "table.md", markdown(rows, result, noise))
    plot(rows, out / "alignment.png")
    doc = {"rows": rows, **result, "noise": noise, "seeds": seeds, "steps": steps,
           "seconds": round(time.perf_counter() - t0, 1)}
    write_json_atomic(out / "alignment.json", doc, indent=1)
    return doc


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tpacc_gym.training.alignment",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--out", type=Path, default=Path("results/reward_alignment"),
                   help="folder for table.md, alignment.json, alignment.png and the sweeps")
    p.add_argument("--seeds", type=int, default=12, help="fleet roads per share (seeds 0..n-1)")
    p.add_argument("--steps", type=int, default=1800, help="seconds of each fleet road")
    p.add_argument("--controllers", nargs="+", default=list(CONTROLLERS),
                   help="presets to score")
    p.add_argument("--board", type=Path, default=BOARD,
                   help="leaderboard.csv whose q_P is used where it has the controller")
    args = p.parse_args(argv)
    if not 2 <= args.seeds <= 1000:
        p.error(f"--seeds = {args.seeds} must be in [2, 1000]")
    if not 60 <= args.steps <= 7200:
        p.error(f"--steps = {args.steps} must be in [60, 7200]")
    for spec in args.controllers:
        make_policy(spec)                            # a bad name fails before any work
    doc = run(args.out, tuple(args.controllers), args.seeds, args.steps, args.board)
    print((args.out / "table.md").read_text())
    print(f"({doc['seconds']:.0f} s)")
    return 0 if doc["holds"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
