"""Seed paper Fig. 2: speed disturbances at the on-ramp in stable free flow of 100 % automated
vehicles, classical ACC vs TPACC, K2 = K_Δv = 0.6 s⁻¹ (other parameters as in Fig. 1),
q_in = 2002.6, q_on = 320 veh/h.

    python results/fig2_bottleneck_disturbances/make_fig2.py              # data, figures, table
    python results/fig2_bottleneck_disturbances/make_fig2.py --plot-only  # figures from data

Writes into --out (default: this folder): runs.npz (speed maps; trajectories near the merge
from 9 to 15 min), drops.json,
table.md, fig2_speed_maps.png, fig2_fragments.png, meta.json.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import tpacc_gym as tg
from tpacc_gym.experiments.artefacts import result_parser, run_script, table_and_plot
from tpacc_gym.files import save_npz_atomic, write_json_atomic
from tpacc_gym.metrics.disturbances import merge_neighbourhood, merge_speed_drops, minimum_speed
from tpacc_gym.plots import (
    plot_fragments,
    plot_speed_map,
    save_figure,
    speed_limits,
    speed_range,
)

HERE = Path(__file__).resolve().parent
Q_IN, Q_ON, GAIN = 2002.6, 320.0, 0.6
ROAD = tg.RoadParams()
# The stretch whose passage is scored: 500 m upstream of the merging region to 500 m beyond it.
WINDOW = (ROAD.x_on - 500.0, ROAD.x_on + ROAD.merge_length + 500.0)
FRAGMENT_AFTER_S = 600.0              # first merge after this observation time is shown
FRAGMENT_S = 90.0                     # length of the trajectory fragments
MODELS = {
    "acc": ("ACC, K2 = 0.6", tg.ACCParams(k2=GAIN)),
    "tpacc": ("TPACC, K_dv = K2 = 0.6", tg.TPACCParams(k_dv=GAIN, k2=GAIN)),
}


def scenario(model: str) -> tg.Scenario:
    params = MODELS[model][1]
    kw = {"acc": params} if model == "acc" else {"tpacc": params}
    return tg.Scenario(q_in=Q_IN, q_on=Q_ON, av_share=1.0, av_model=model, **kw)


def simulate(duration: int, out: Path) -> None:
    """Both runs with trajectories; writes runs.npz and drops.json."""
    arrays, drops = {}, {}
    for model in MODELS:
        r = tg.simulate(scenario(model), duration=duration, seed=0, trajectories=True,
                        progress=False)
        arrays[f"{model}_speed_map"] = r.speed_map
        arrays["map_times"], arrays["map_positions"] = r.map_times, r.map_positions
        tr = r.trajectories
        keep = ((tr["t"] >= FRAGMENT_AFTER_S - 60) & (tr["t"] <= FRAGMENT_AFTER_S + 300)
                & (np.abs(tr["x"] - ROAD.x_on) < 2000.0))       # what the fragments need
        for key, col in tr.items():
            arrays[f"{model}_traj_{key}"] = col[keep]
        md = merge_speed_drops(r.trajectories, *WINDOW)
        drops[model] = {
            "vehicles": int(md.vid.size), "merged": int(md.merged.sum()),
            "largest_drop_mps": round(md.largest_drop, 3),
            "largest_drop_merged_mps": round(float(md.drop[md.merged].max()), 3),
            "largest_drop_main_mps": round(float(md.drop[~md.merged].max()), 3),
            "mean_drop_main_mps": round(float(md.drop[~md.merged].mean()), 4),
            "min_speed_main_mps": round(float(md.v_min.min()), 3),   # either lane
            "min_map_speed_upstream_mps": round(minimum_speed(
                r.speed_map, r.map_positions, ROAD.x_on - 5000.0, ROAD.x_on), 3),
        }
    save_npz_atomic(out / "runs.npz", **arrays)
    write_json_atomic(out / "drops.json", drops, indent=2)


def table(out: Path) -> str:
    drops = json.loads((out / "drops.json").read_text())
    a, t = drops["acc"], drops["tpacc"]
    rows = [
        ("main-road vehicles scored in the stretch (of them merged)",
         f"{a['vehicles']} ({a['merged']})", f"{t['vehicles']} ({t['merged']})"),
        ("largest speed drop while passing the merge (m/s)",
         f"{a['largest_drop_mps']:.2f}", f"{t['largest_drop_mps']:.2f}"),
        ("  of vehicles that came from the on-ramp (their on-ramp part included)",
         f"{a['largest_drop_merged_mps']:.2f}",
         f"{t['largest_drop_merged_mps']:.2f}"),
        ("  of vehicles that were on the main road", f"{a['largest_drop_main_mps']:.2f}",
         f"{t['largest_drop_main_mps']:.2f}"),
        ("mean drop of main-road vehicles (m/s)", f"{a['mean_drop_main_mps']:.3f}",
         f"{t['mean_drop_main_mps']:.3f}"),
        ("lowest speed in the stretch, either lane (m/s)",
         f"{a['min_speed_main_mps']:.2f}", f"{t['min_speed_main_mps']:.2f}"),
        ("lowest map speed upstream, x_on − 5 km .. x_on (m/s)",
         f"{a['min_map_speed_upstream_mps']:.2f}", f"{t['min_map_speed_upstream_mps']:.2f}"),
    ]
    ratio = a["largest_drop_mps"] / max(t["largest_drop_mps"], 1e-9)
    lines = [f"| | {MODELS['acc'][0]} | {MODELS['tpacc'][0]} |", "|---|---|---|"]
    lines += [f"| {n} | {x} | {y} |" for n, x, y in rows]
    main_ratio = a["largest_drop_main_mps"] / max(t["largest_drop_main_mps"], 1e-9)
    lines.append(f"\nLargest drop ACC / TPACC = {ratio:.1f} (all vehicles), {main_ratio:.1f} "
                 f"(vehicles that were on the main road). The stretch scored is "
                 f"{WINDOW[0] / 1000:g}–{WINDOW[1] / 1000:g} km (the merging region ± 500 m); a "
                 "drop is a vehicle's speed on entering the stretch minus its lowest speed in "
                 "it, on the main road and, for a merging vehicle, on the on-ramp before.")
    return "\n".join(lines) + "\n"


def _traj(d, model: str) -> dict:
    return {k: d[f"{model}_traj_{k}"] for k in ("t", "vid", "lane", "x", "v", "vtype")}


def plot(out: Path) -> None:
    """Figures from the data files only."""
    from matplotlib.figure import Figure

    d = np.load(out / "runs.npz")
    fig = Figure(figsize=(16, 4.5), layout="constrained")
    axes = fig.subplots(1, 3)
    shared = speed_range(*(d[f"{m}_speed_map"] for m in ("acc", "tpacc")))  # comparable
    for ax, model in zip(axes, ("acc", "tpacc"), strict=False):
        plot_speed_map(d[f"{model}_speed_map"], d["map_times"], d["map_positions"], ax=ax,
                       title=MODELS[model][0], x_on_m=ROAD.x_on,
                       merge_end_m=ROAD.x_on + ROAD.merge_length, vmin=shared[0],
                       vmax=shared[1])
        ax.set_ylim(8, 12)
    plot_speed_map(d["tpacc_speed_map"], d["map_times"], d["map_positions"], ax=axes[2],
                   title="TPACC, finer speed scale", x_on_m=ROAD.x_on,
                   merge_end_m=ROAD.x_on + ROAD.merge_length)     # its own range
    axes[2].set_ylim(8, 12)
    save_figure(fig, out / "fig2_speed_maps.png")

    fig = Figure(figsize=(15, 7), layout="constrained")
    grid = fig.subplots(2, 3, sharex="col")
    for col, model in enumerate(("acc", "tpacc", "tpacc")):
        traj = _traj(d, model)
        vids = merge_neighbourhood(traj, FRAGMENT_AFTER_S, n_followers=3)
        t_m = traj["t"][(traj["vid"] == vids[1]) & (traj["lane"] == 0)].min()
        sel = np.isin(traj["vid"], vids) & (np.abs(traj["t"] - t_m) < FRAGMENT_S / 2)
        v_range = None if col < 2 else speed_limits(traj["v"][sel & (traj["lane"] == 0)])
        plot_fragments(traj, vids, t_m - FRAGMENT_S / 3, t_m + 2 * FRAGMENT_S / 3,
                       ax_x=grid[0, col], ax_v=grid[1, col],
                       labels=["1 (leader)", "2 (merging)", "3", "4", "5"],
                       x_on_m=ROAD.x_on, merge_end_m=ROAD.x_on + ROAD.merge_length,
                       v_range=(15.0, 30.5) if col < 2 else v_range)
        grid[0, col].set_title(MODELS[model][0] + (" (finer scale)" if col == 2 else ""))
    save_figure(fig, out / "fig2_fragments.png")


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, duration=(int, 1800, "T_ob, s"))
    return run_script(parser, argv, "results/fig2_bottleneck_disturbances/make_fig2.py",
                      lambda a: simulate(a.duration, a.out), table_and_plot(table, plot))


if __name__ == "__main__":
    raise SystemExit(main())
