"""Human-only KK traffic at the on-ramp bottleneck: P(B)(q_sum) at q_in = 2000 veh/h and two
time-space diagrams (free flow; after breakdown).

    python results/kk_human/make_kk_human.py                # full: 11 flows x 100 runs x 30 min
    python results/kk_human/make_kk_human.py --plot-only    # redraw the figures from the data

Writes into --out (default: this folder): pb_curve.csv, fit.json, map_free.npz,
map_breakdown.npz, pb_curve.png, map_free.png, map_breakdown.png, meta.json (runtime, commit).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

import tpacc_gym as tg
from tpacc_gym.experiments.artefacts import result_parser, run_script
from tpacc_gym.files import save_npz_atomic, write_json_atomic
from tpacc_gym.metrics import fit_logistic
from tpacc_gym.metrics.breakdown import full_breakdowns
from tpacc_gym.plots import plot_breakdown_curve, plot_speed_map, save_figure, speed_range

HERE = Path(__file__).resolve().parent
Q_IN = 2000.0
Q_ON = tuple(float(q) for q in range(250, 401, 15))
Q_ON_FREE = 280.0          # metastable free flow: the merge disturbance, no breakdown
Q_ON_BREAKDOWN = 350.0     # breakdown with synchronized flow upstream


def sweep(runs: int, duration: int, seed: int, out: Path) -> None:
    """P(B) at each q_on; writes pb_curve.csv and fit.json."""
    rows = []
    for q_on in tqdm(Q_ON, desc="P(B) sweep", unit="flow"):
        est = tg.breakdown_probability(tg.Scenario(q_in=Q_IN, q_on=q_on), runs=runs,
                                       duration=duration, seed=seed, progress=False)
        times = est.breakdown_times
        full, _ = full_breakdowns(~np.isnan(times), times, duration)
        rows.append({"q_in": Q_IN, "q_on": q_on, "q_sum": Q_IN + q_on, "runs": est.runs,
                     "breakdowns": est.breakdowns, "p": est.p, "low": est.low,
                     "high": est.high, "breakdowns_full": int(full.sum())})
    with open(out / "pb_curve.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    q, runs = [r["q_sum"] for r in rows], [r["runs"] for r in rows]
    fit = fit_logistic(q, [r["breakdowns"] for r in rows], runs)
    full = fit_logistic(q, [r["breakdowns_full"] for r in rows], runs)
    write_json_atomic(out / "fit.json", {"q_p": fit.q_p, "beta": fit.beta,
                                         "converged": fit.converged,
                                         "n_points": fit.n_points,
                                         "at_window_end": "count",
                                         "q_p_require_full": full.q_p,
                                         "beta_require_full": full.beta}, indent=2)


def first_seed(q_on: float, duration: int, want_breakdown: bool, tries: int = 50):
    """The first seed from 0 whose run does (or does not) break down; seed 0's run, with a
    warning, if none of `tries` seeds does (short smoke runs)."""
    for seed in range(tries):
        r = tg.simulate(tg.Scenario(q_in=Q_IN, q_on=q_on), duration=duration, seed=seed,
                        progress=False)
        if r.breakdown == want_breakdown:
            return r
    print(f"warning: no seed in 0..{tries - 1} with breakdown={want_breakdown} at "
          f"q_on={q_on:g}; drawing seed 0")
    return tg.simulate(tg.Scenario(q_in=Q_IN, q_on=q_on), duration=duration, seed=0,
                       progress=False)


def maps(duration: int, out: Path) -> None:
    """Speed maps of a free-flow run and a breakdown run; writes map_*.npz."""
    for name, q_on, broke in (("free", Q_ON_FREE, False), ("breakdown", Q_ON_BREAKDOWN, True)):
        r = first_seed(q_on, duration, broke)
        save_npz_atomic(out / f"map_{name}.npz", speed_map=r.speed_map,
                        map_times=r.map_times, map_positions=r.map_positions,
                        q_in=Q_IN, q_on=q_on, seed=r.seed,
                        breakdown_time=np.nan if r.breakdown_time is None
                        else r.breakdown_time)


def plot(out: Path) -> None:
    """Figures from the data files only."""
    with open(out / "pb_curve.csv") as f:
        rows = list(csv.DictReader(f))
    col = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    fit_data = json.loads((out / "fit.json").read_text())
    fit = fit_logistic(col["q_sum"], col["breakdowns"].astype(int), col["runs"].astype(int))
    assert abs(fit.q_p - fit_data["q_p"]) < 1e-6, "fit.json does not match pb_curve.csv"
    ax = plot_breakdown_curve(col["q_sum"], col["p"], col["low"], col["high"], fit=fit,
                              label=f"human only, q_in = {Q_IN:g} veh/h", legend="below")
    ax.set_title(f"P(B) at the on-ramp, T_ob = 30 min, {int(col['runs'][0])} runs per flow")
    save_figure(ax.figure, out / "pb_curve.png")
    road = tg.RoadParams()
    names = ("free", "breakdown")
    vrange = speed_range(*(np.load(out / f"map_{n}.npz")["speed_map"] for n in names))
    for name in names:                                   # one speed scale: comparable maps
        d = np.load(out / f"map_{name}.npz")
        tb = float(d["breakdown_time"])
        what = "free flow" if np.isnan(tb) else f"breakdown at {tb / 60:.0f} min"
        ax = plot_speed_map(d["speed_map"], d["map_times"], d["map_positions"],
                            title=f"q_in = {Q_IN:g}, q_on = {float(d['q_on']):g} veh/h, seed "
                                  f"{int(d['seed'])}: {what}",
                            x_on_m=road.x_on, merge_end_m=road.x_on + road.merge_length,
                            vmin=vrange[0], vmax=vrange[1])
        save_figure(ax.figure, out / f"map_{name}.png")


def make(args) -> None:
    sweep(args.runs, args.duration, args.seed, args.out)
    maps(args.duration, args.out)


def report(args) -> str:
    plot(args.out)
    return f"wrote {args.out}"


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, runs=(int, 100, "realisations per flow"),
                           duration=(int, 1800, "T_ob, s"), seed=(int, 0, "base seed"))
    return run_script(parser, argv, "results/kk_human/make_kk_human.py", make, report)


if __name__ == "__main__":
    raise SystemExit(main())
