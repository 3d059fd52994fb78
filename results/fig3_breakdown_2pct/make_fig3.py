"""Seed paper Fig. 3: breakdown probability with 2 % automated vehicles, and what one automated
vehicle does at the merge.

(a) P(B)(q_sum) at q_in = 2000 veh/h, q_on varied: human only, 2 % TPACC, 2 % ACC with
    τ_d = 1.3 s and 1.6 s (K1 = 0.3, K2 = K_Δv = 0.6, as in Fig. 2), 100 runs of 30 min per flow.
(b-g) one ACC or one TPACC vehicle (a human driver turned automated 2 km upstream of the merge
    when the observation starts) in human traffic at q_in = 2000, q_on = 280 veh/h: how often its
    passage is followed by a breakdown that the same seed without it does not have; speed maps,
    trajectory fragments and microscopic speeds of one such seed.

    python results/fig3_breakdown_2pct/make_fig3.py            # full (resumes the sweep)
    python results/fig3_breakdown_2pct/make_fig3.py --plot-only
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

import tpacc_gym as tg
from tpacc_gym.core.state import MAIN
from tpacc_gym.experiments import Curve, SweepSpec, run_sweep, scenario_seed
from tpacc_gym.experiments.artefacts import result_parser, run_script
from tpacc_gym.experiments.report import q_p_table, read_table
from tpacc_gym.experiments.single_vehicle import single_vehicle_run, single_vehicle_runs
from tpacc_gym.files import save_npz_atomic, write_json_atomic
from tpacc_gym.metrics.detectors import speed_map
from tpacc_gym.plots import (
    plot_breakdown_curves,
    plot_fragments,
    plot_speed_map,
    save_figure,
    speed_range,
)

HERE = Path(__file__).resolve().parent
Q_IN, SHARE = 2000.0, 0.02
Q_ON = tuple(float(q) for q in range(200, 381, 20))
Q_ON_SINGLE = 280.0
ACC = tg.ACCParams(k2=0.6, tau_d=1.3)
CURVES = {
    "human": ("human only", tg.Scenario(q_in=Q_IN)),
    "tpacc": ("2 % TPACC", tg.Scenario(q_in=Q_IN, av_share=SHARE, av_model="tpacc")),
    "acc_1.3": ("2 % ACC, τ_d = 1.3 s", tg.Scenario(q_in=Q_IN, av_share=SHARE,
                                                    av_model="acc", acc=ACC)),
    "acc_1.6": ("2 % ACC, τ_d = 1.6 s", tg.Scenario(
        q_in=Q_IN, av_share=SHARE, av_model="acc", acc=dataclasses.replace(ACC, tau_d=1.6))),
}


def spec(runs: int, duration: int) -> SweepSpec:
    return SweepSpec(curves=tuple(Curve(k, sc, "q_on", Q_ON) for k, (_, sc) in CURVES.items()),
                     runs=runs, duration=duration)


def single(seeds: int, out: Path) -> None:
    """Fig. 3 (b-g): fractions over seeds and one triggered seed's maps and trajectories."""
    sc = tg.Scenario(q_in=Q_IN, q_on=Q_ON_SINGLE)
    key = scenario_seed(0, sc)
    stats, triggered = {}, None
    for model in ("acc", "tpacc"):
        runs = single_vehicle_runs(sc, model, range(seeds), seed_key=key)
        stats[model] = runs.summary()
        if model == "acc" and runs.triggered.any():
            triggered = int(runs.seeds[np.argmax(runs.triggered)])
    stats["shown_seed"] = triggered if triggered is not None else 0
    write_json_atomic(out / "single_vehicle.json", stats, indent=2)
    arrays = {}
    for model in ("acc", "tpacc", None):
        sim, vid = single_vehicle_run(sc, model, stats["shown_seed"], seed_key=key)
        name = model or "control"
        rec = sim.recorders
        arrays[f"{name}_speed_map"] = speed_map(rec.map_vsum[0], rec.map_count[0])
        tr = sim.trajectories()
        near = np.abs(tr[:, 3] / 100.0 - sc.road.x_on) < 3000.0
        arrays[f"{name}_traj"] = tr[near & (tr[:, 0] <= 420)]
        arrays["vid"] = vid
    arrays["map_dt"], arrays["map_dx"] = 10.0, 50.0
    save_npz_atomic(out / "single_vehicle.npz", **arrays)


def _traj(rows: np.ndarray) -> dict:
    return {"t": rows[:, 0].astype(float), "vid": rows[:, 1], "lane": rows[:, 2],
            "x": rows[:, 3] / 100.0, "v": rows[:, 4] / 100.0, "vtype": rows[:, 5]}


def _neighbours(tr: dict, vid: int, x_on: float) -> tuple[list[int], float]:
    """[2 ahead, the automated vehicle, 2 behind] on the main road when it passes x_on."""
    mine = (tr["vid"] == vid) & (tr["lane"] == MAIN)
    t_pass = float(tr["t"][mine & (tr["x"] >= x_on)].min())
    now = (tr["t"] == t_pass) & (tr["lane"] == MAIN)
    ids = tr["vid"][now][np.argsort(-tr["x"][now])].tolist()
    k = ids.index(vid)
    return [int(i) for i in ids[max(0, k - 2): k + 3]], t_pass


def plot_single(out: Path) -> None:
    from matplotlib import patheffects
    from matplotlib.figure import Figure

    d = np.load(out / "single_vehicle.npz")
    road = tg.RoadParams()
    stats = json.loads((out / "single_vehicle.json").read_text())
    fig = Figure(figsize=(16, 4.5), layout="constrained")
    names = ("control", "acc", "tpacc")
    vrange = speed_range(*(d[f"{n}_speed_map"] for n in names))     # one scale: comparable
    for ax, name in zip(fig.subplots(1, 3), names, strict=True):
        m = d[f"{name}_speed_map"]
        plot_speed_map(m, d["map_dt"] * np.arange(m.shape[0]), d["map_dx"] *
                       np.arange(m.shape[1]), ax=ax, x_on_m=road.x_on,
                       merge_end_m=road.x_on + road.merge_length, vmin=vrange[0],
                       vmax=vrange[1],
                       title={"control": "human only (control)", "acc": "one ACC vehicle",
                              "tpacc": "one TPACC vehicle"}[name]
                       + f", seed {stats['shown_seed']}")
        if name != "control":
            tr = _traj(d[f"{name}_traj"])
            mine = tr["vid"] == int(d["vid"])
            ax.plot(tr["t"][mine] / 60.0, tr["x"][mine] / 1000.0, "c-", lw=1.5,
                    path_effects=[patheffects.Stroke(linewidth=3.0, foreground="k"),
                                  patheffects.Normal()])
        ax.set_ylim(6, 12)
    save_figure(fig, out / "fig3_single_vehicle_maps.png")
    fig = Figure(figsize=(12, 7), layout="constrained")
    grid = fig.subplots(2, 2, sharex="col")
    for col, name in enumerate(("acc", "tpacc")):
        tr = _traj(d[f"{name}_traj"])
        vids, t_pass = _neighbours(tr, int(d["vid"]), road.x_on)
        labels = [f"{i + 1}" + (f" ({name.upper()})" if v == int(d["vid"]) else "")
                  for i, v in enumerate(vids)]
        plot_fragments(tr, vids, t_pass - 40, t_pass + 50, ax_x=grid[0, col],
                       ax_v=grid[1, col], labels=labels, x_on_m=road.x_on,
                       merge_end_m=road.x_on + road.merge_length)
        grid[0, col].set_title(f"one {name.upper()} vehicle passing the merge")
    save_figure(fig, out / "fig3_single_vehicle_fragments.png")


def make(args) -> dict:
    t0 = time.perf_counter()
    run_sweep(spec(args.runs, args.duration), args.out / "sweep", workers=args.workers)
    t_sweep = time.perf_counter() - t0
    single(args.seeds, args.out)
    return {"sweep_runtime_s": round(t_sweep, 1)}


def report(args) -> str:
    sweep_dir = args.out / "sweep"
    labels = {k: v[0] for k, v in CURVES.items()}
    table = q_p_table(sweep_dir, labels)
    stats = json.loads((args.out / "single_vehicle.json").read_text())
    table += "\nOne automated vehicle at q_on = 280 veh/h (breakdown within 15 min):\n\n"
    table += "| vehicle | seeds | breakdown with it | same seeds without it | only with it |\n"
    table += "|---|---|---|---|---|\n"
    for m in ("acc", "tpacc"):
        s = stats[m]
        table += (f"| one {m.upper()} | {s['seeds']} | {s['breakdown_with_vehicle']} | "
                  f"{s['breakdown_without_vehicle']} | {s['triggered_by_vehicle']} "
                  f"({s['fraction_triggered']:.1%}) |\n")
    (args.out / "table.md").write_text(table)
    ax = plot_breakdown_curves(read_table(sweep_dir / "summary.csv"), labels=labels,
                               title="2 % automated, q_in = 2000 veh/h, T_ob = 30 min")
    save_figure(ax.figure, args.out / "fig3_pb_curves.png")
    plot_single(args.out)
    return table


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, runs=(int, 100, "realisations per flow"),
                           duration=(int, 1800, "T_ob, s"),
                           seeds=(int, 1000, "seeds of the single-vehicle part"),
                           workers=(int, None, "worker processes (None: all cores)"))
    return run_script(parser, argv, "results/fig3_breakdown_2pct/make_fig3.py", make, report)


if __name__ == "__main__":
    raise SystemExit(main())
