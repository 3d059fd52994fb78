"""Seed paper Fig. 1 (c, d): string instability of classical ACC and string stability of TPACC
at the on-ramp bottleneck, 100 % automated traffic, q_in = 2002.6, q_on = 320 veh/h,
K2 = K_Δv = 0.3 s⁻¹ (K1 = 0.3 s⁻², τ_d = τ_p = 1.3 s, τ_G = 1.4 s, a_max = b_max = 3 m/s²).

    python results/fig1_string_instability/make_fig1.py              # data, figures, table
    python results/fig1_string_instability/make_fig1.py --plot-only  # figures from the data

Writes into --out (default: this folder): maps.npz, string_stability.json, table.md,
fig1_speed_maps.png, fig1_gain.png, meta.json.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import tpacc_gym as tg
from tpacc_gym.experiments.artefacts import result_parser, run_script, table_and_plot
from tpacc_gym.files import save_npz_atomic, write_json_atomic
from tpacc_gym.metrics import linear_gain, string_stability
from tpacc_gym.metrics.disturbances import minimum_speed, moving_jams
from tpacc_gym.plots import plot_speed_map, save_figure, speed_range

HERE = Path(__file__).resolve().parent
Q_IN, Q_ON, GAIN = 2002.6, 320.0, 0.3
JAM_SPEED = 15.0                      # m/s: a "jam" episode is a passage of speed below this
JAM_AT = (-1000.0, -2000.0)           # m relative to x_on where jams are counted
MODELS = {
    "acc": ("ACC, K2 = 0.3", tg.ACCParams(k2=GAIN)),
    "tpacc": ("TPACC, K_dv = K2 = 0.3", tg.TPACCParams(k_dv=GAIN, k2=GAIN)),
}


def scenario(model: str) -> tg.Scenario:
    params = MODELS[model][1]
    kw = {"acc": params} if model == "acc" else {"tpacc": params}
    return tg.Scenario(q_in=Q_IN, q_on=Q_ON, av_share=1.0, av_model=model, **kw)


def simulate(duration: int, out: Path) -> None:
    """Both runs and both string-stability probes; writes maps.npz, string_stability.json."""
    maps, probes = {}, {}
    for model, (_, params) in MODELS.items():
        r = tg.simulate(scenario(model), duration=duration, seed=0, progress=False)
        maps[f"{model}_speed_map"] = r.speed_map
        maps["map_times"], maps["map_positions"] = r.map_times, r.map_positions
        maps[f"{model}_detector_speed"] = r.detector_speed
        maps["detector_positions"] = r.detector_positions
        rep = string_stability(model, params)
        probes[model] = rep.summary() | {
            "omegas": rep.omegas.tolist(), "gain_curve": rep.gain_per_omega.tolist(),
            "linear_theory": linear_gain(model, params, rep.omegas).tolist()}
    save_npz_atomic(out / "maps.npz", **maps)
    write_json_atomic(out / "string_stability.json", probes, indent=2)


def table(out: Path) -> str:
    """The measured numbers, from the data files."""
    d = np.load(out / "maps.npz")
    probes = json.loads((out / "string_stability.json").read_text())
    x_on = tg.RoadParams().x_on
    lines = ["| | " + " | ".join(MODELS[m][0] for m in MODELS) + " |",
             "|---|" + "---|" * len(MODELS)]

    def row(name, values):
        lines.append(f"| {name} | " + " | ".join(values) + " |")

    row("min speed upstream of the merge, x_on − 5 km .. x_on (m/s)",
        [f"{minimum_speed(d[f'{m}_speed_map'], d['map_positions'], x_on - 5000, x_on):.2f}"
         for m in MODELS])
    for off in JAM_AT:
        row(f"low-speed episodes (< {JAM_SPEED:g} m/s) passing x_on {off / 1000:+g} km",
            [str(moving_jams(d[f"{m}_speed_map"], d["map_positions"], x_on + off, JAM_SPEED))
             for m in MODELS])
    k = int(np.argmin(np.abs(d["detector_positions"] - (x_on - 500.0))))
    row("min 1-min speed at x_on − 500 m (m/s)",
        [f"{np.nanmin(d[f'{m}_detector_speed'][:, k]):.2f}" for m in MODELS])
    row("string stability: sine-sweep gain [low, high] over the probe ensemble (verdict)",
        [f"{probes[m]['gain']:.3f} [{probes[m]['gain_low']:.3f}, {probes[m]['gain_high']:.3f}]"
         f" ({probes[m]['verdict']})" for m in MODELS])
    row("linear discrete-time theory: max gain",
        [f"{max(probes[m]['linear_theory']):.3f}" for m in MODELS])
    return "\n".join(lines) + "\n"


def plot(out: Path) -> None:
    """Figures from the data files only."""
    from matplotlib.figure import Figure

    d = np.load(out / "maps.npz")
    road = tg.RoadParams()
    fig = Figure(figsize=(16, 4.5), layout="constrained")
    axes = fig.subplots(1, 3)
    shared = speed_range(*(d[f"{m}_speed_map"] for m in MODELS))    # one scale: comparable
    for ax, model in zip(axes, MODELS, strict=False):
        plot_speed_map(d[f"{model}_speed_map"], d["map_times"], d["map_positions"], ax=ax,
                       title=f"{MODELS[model][0]}: 100 % automated", x_on_m=road.x_on,
                       merge_end_m=road.x_on + road.merge_length, vmin=shared[0],
                       vmax=shared[1])
    plot_speed_map(d["tpacc_speed_map"], d["map_times"], d["map_positions"], ax=axes[2],
                   title="TPACC, finer speed scale", x_on_m=road.x_on,
                   merge_end_m=road.x_on + road.merge_length)       # its own range
    for ax in axes:
        ax.set_ylim(4, 15)
    save_figure(fig, out / "fig1_speed_maps.png")
    probes = json.loads((out / "string_stability.json").read_text())
    fig = Figure(figsize=(6, 4), layout="constrained")
    ax = fig.subplots()
    for model, p in probes.items():
        line, = ax.plot(p["omegas"], p["gain_curve"], "o-", label=f"{MODELS[model][0]}: "
                        f"measured")
        ax.plot(p["omegas"], p["linear_theory"], ":", color=line.get_color(),
                label="linear discrete-time theory")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("ω (rad/s)")
    ax.set_ylabel("max |V_i| / |V_{i-1}| along the platoon")
    ax.set_title("Sine sweep, 8 followers, v* = 20 m/s, A = 1 m/s")
    ax.legend(fontsize="small")
    save_figure(fig, out / "fig1_gain.png")


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, duration=(int, 1800, "T_ob, s"))
    return run_script(parser, argv, "results/fig1_string_instability/make_fig1.py",
                      lambda a: simulate(a.duration, a.out), table_and_plot(table, plot))


if __name__ == "__main__":
    raise SystemExit(main())
