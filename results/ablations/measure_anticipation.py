"""How switch S1 acts (docs/model.md#model-switches): where and how often the anticipation term of
(A7), g + v_ℓ^(a), binds below v^(safe) for human drivers, behind automated leaders and behind human
ones, and how often the follower floor of "a_floor" lifts an automated vehicle's speed.

At the point the two implementations disputed (20 % TPACC, K2 = K_Δv = 0.6 s⁻¹, q_in = 2050,
q_on = 320 veh/h, T_ob = 30 min after the 800-s warm-up), the same realisations under each S1
choice. Counted on the main road during observation, per human vehicle-step:
- "binds": g + v_ℓ^(a) < v^(safe) (the anticipation, not the braking distance, sets v_s);
- its cut v^(safe) − v_s (m/s), and where it happens (x − x_on, 200-m bins).

    python results/ablations/measure_anticipation.py              # about 4 min on 2 cores
    python results/ablations/measure_anticipation.py --plot-only  # table and figure from data

Writes anticipation.json (counts per choice, leader kind and bin), anticipation.md (the table),
anticipation.png (binding events per km and hour along the road) and meta.json
(meta_anticipation.json: the ablation sweeps keep meta.json).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import tpacc_gym as tg
from tpacc_gym.core._jit import kernel
from tpacc_gym.core.kk import anticipated_leader_speed
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.runner import BatchSimulator
from tpacc_gym.core.state import MAIN, VTYPE_HUMAN
from tpacc_gym.core.step import (
    T_AV_FLOOR_LIFT,
    T_AV_FLOORED,
    T_AV_STEPS,
    gap_and_safe_speed,
    leader_speed_drop,
)
from tpacc_gym.experiments.artefacts import result_parser, run_script
from tpacc_gym.files import write_json_atomic
from tpacc_gym.progress import progress_bar

HERE = Path(__file__).resolve().parent
CHOICES = ("a_floor", "b_max", "a")
BIN_M, X_FROM_M, X_TO_M = 200.0, -3000.0, 3000.0       # bins of x − x_on
N_BINS = int((X_TO_M - X_FROM_M) / BIN_M)
LEADERS = ("automated", "human")                        # the leader kind of the human follower


def scenario(choice: str) -> tg.Scenario:
    return tg.Scenario(q_in=2050, q_on=320, av_share=0.2, av_model="tpacc",
                       tpacc=tg.TPACCParams(k_dv=0.6, k2=0.6),
                       kk=tg.KKParams(av_leader_drop=choice))


@kernel
def tally_step(st, kp, binds, cut, seen):
    """Add one step's binding events of humans on the main road: binds/seen[kind, bin] counts,
    cut[kind, bin] the summed v^(safe) − v_s (cm/s); kind 0 behind an automated leader, 1 behind
    a human."""
    for b in range(st.x.shape[0]):
        h = st.head[b, MAIN]
        g_l, safe_l = gap_and_safe_speed(st, b, MAIN, 0, kp)
        for i in range(1, st.count[b, MAIN]):
            j = h + i
            g, v_safe = gap_and_safe_speed(st, b, MAIN, i, kp)
            vtype_l = st.vtype[b, MAIN, j - 1]
            if st.vtype[b, MAIN, j] == VTYPE_HUMAN:
                drop = leader_speed_drop(vtype_l, kp)
                term = g + anticipated_leader_speed(safe_l, st.v[b, MAIN, j - 1], g_l, drop)
                kind = 1 if vtype_l == VTYPE_HUMAN else 0
                k = int((st.x[b, MAIN, j] - kp.x_on) / 100.0 // BIN_M) + N_BINS // 2
                if 0 <= k < N_BINS:
                    seen[kind, k] += 1
                    if term < v_safe:
                        binds[kind, k] += 1
                        cut[kind, k] += v_safe - term
            g_l, safe_l = g, v_safe


def measure(choice: str, runs: int, seed: int, bar, duration: int = 1800) -> dict:
    """Counts of one S1 choice over `runs` realisations of T_ob = duration s (common random
    numbers across choices)."""
    sc = scenario(choice)
    sim = BatchSimulator(sc, [realisation_rng(seed, i) for i in range(runs)], duration=duration)
    binds = np.zeros((2, N_BINS), np.int64)
    cut = np.zeros((2, N_BINS), np.int64)
    seen = np.zeros((2, N_BINS), np.int64)
    warm = sim.kp.n_warm
    sim.advance(warm)
    bar.update(warm)
    for _ in range(sim.total_steps - warm):
        tally_step(sim.state, sim.kp, binds, cut, seen)
        sim.advance(1)
        bar.update(1)
    traffic = sim.recorders.traffic
    return {"binds": binds.tolist(), "cut_cms": cut.tolist(), "seen": seen.tolist(),
            "av_steps": int(traffic[:, T_AV_STEPS].sum()),
            "av_floored": int(traffic[:, T_AV_FLOORED].sum()),
            "av_floor_lift_cms": int(traffic[:, T_AV_FLOOR_LIFT].sum())}


def table(data: dict) -> str:
    """Markdown: per choice, binding events behind automated / human leaders (per 1000 human
    vehicle-steps in x_on − 3 km .. x_on + 3 km), their mean cut, the share inside x_on − 1 km ..
    x_on + 0.8 km, and the floor's share of AV-steps."""
    lines = [f"20 % TPACC, q_in 2050, q_on 320 veh/h, {data['runs']} realisations × "
             f"{data.get('duration', 1800) / 60:g} min, "
             f"seed {data['seed']} (the same noise under each choice):", "",
             "| S1 | leader | binds per 1000 human veh-steps | mean cut (m/s) | share in "
             "[x_on − 1 km, x_on + 0.8 km] | AV-steps floored |", "|---|---|---|---|---|---|"]
    centres = X_FROM_M + BIN_M * (np.arange(N_BINS) + 0.5)
    near = (centres > -1000.0) & (centres < 800.0)
    for choice in CHOICES:
        d = data["choices"][choice]
        binds, cut, seen = (np.array(d[k], float) for k in ("binds", "cut_cms", "seen"))
        for kind, leader in enumerate(LEADERS):
            n = binds[kind].sum()
            rate = 1000.0 * n / seen[kind].sum()
            mean_cut = cut[kind].sum() / n / 100.0 if n else float("nan")
            share = binds[kind][near].sum() / n if n else float("nan")
            fl = f"{d['av_floored']:,} of {d['av_steps']:,}" if kind == 0 else ""
            lines.append(f"| {choice} | {leader} | {rate:.2f} | {mean_cut:.2f} | {share:.2f} | "
                         f"{fl} |")
    return "\n".join(lines) + "\n"


def plot(data: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    from tpacc_gym.plots import save_figure
    from tpacc_gym.plots.breakdown_curve import legend_outside

    fig = Figure(figsize=(10, 4.2), layout="constrained")
    ax = fig.subplots()
    centres = (X_FROM_M + BIN_M * (np.arange(N_BINS) + 0.5)) / 1000.0
    hours = data["runs"] * 0.5
    for choice, style in zip(CHOICES, ("-", "--", ":"), strict=True):
        binds = np.array(data["choices"][choice]["binds"], float)
        for kind, leader in enumerate(LEADERS):
            ax.plot(centres, binds[kind] / (BIN_M / 1000.0) / hours, style,
                    color="C0" if kind == 0 else "C1", label=f"{choice}, behind {leader}")
    ax.axvspan(0.0, 0.3, color="0.9", zorder=0, label="merging region")
    ax.set_xlabel("x − x_on (km)")
    ax.set_ylabel("anticipation binds (per km and hour)")
    ax.set_title("Where (A11)'s anticipation sets the safe speed of human drivers")
    legend_outside(ax)
    save_figure(fig, path)


def make(args) -> None:
    """anticipation.json: every choice on the same realisations."""
    bar = progress_bar(len(CHOICES) * (800 + args.duration), None, "anticipation", "step")
    data = {"runs": args.runs, "seed": args.seed, "duration": args.duration, "bin_m": BIN_M,
            "x_from_m": X_FROM_M,
            "choices": {c: measure(c, args.runs, args.seed, bar, args.duration)
                        for c in CHOICES}}
    if bar is not None:
        bar.close()
    write_json_atomic(args.out / "anticipation.json", data, indent=1)


def report(args) -> str:
    data = json.loads((args.out / "anticipation.json").read_text())
    text = table(data)
    (args.out / "anticipation.md").write_text(text)
    plot(data, args.out / "anticipation.png")
    return text


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, runs=(int, 100, "realisations per choice"),
                           seed=(int, 2050, "base seed"),
                           duration=(int, 1800, "T_ob, s (after the 800-s warm-up)"))
    return run_script(parser, argv, "results/ablations/measure_anticipation.py", make, report,
                      meta_file="meta_anticipation.json")


if __name__ == "__main__":
    raise SystemExit(main())
