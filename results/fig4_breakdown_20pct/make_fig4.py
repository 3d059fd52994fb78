"""Seed paper Fig. 4: breakdown probability with 20 % automated vehicles at q_on = 320 veh/h,
q_in varied: human only, 20 % TPACC, 20 % ACC (K1 = 0.3, K2 = K_Δv = 0.6, τ_d = τ_p = 1.3 s,
τ_G = 1.4 s, as in Fig. 2), 100 runs of 30 min per flow. Beyond the paper, in a sweep of its
own (sweep_beyond/): 20 % automated vehicles driven by the safe-speed law (`agents` preset
`safe-speed`, docs/model.md#safe-speed-law) on the same flows.

    python results/fig4_breakdown_20pct/make_fig4.py            # full (resumes the sweeps)
    python results/fig4_breakdown_20pct/make_fig4.py --plot-only
"""

from __future__ import annotations

from pathlib import Path

import tpacc_gym as tg
from tpacc_gym.experiments import Curve, SweepSpec, run_sweep
from tpacc_gym.experiments.artefacts import result_parser, run_script
from tpacc_gym.experiments.report import q_p_table, read_table
from tpacc_gym.plots import plot_breakdown_curves, save_figure

HERE = Path(__file__).resolve().parent
Q_ON, SHARE = 320.0, 0.2
Q_IN = tuple(float(q) for q in range(1850, 2211, 40))
# 20 % ACC breaks down at 94 % already at q_in = 1850 veh/h: its curve needs lower flows
Q_IN_ACC = tuple(float(q) for q in range(1450, 1811, 40))
CURVES = {
    "human": ("human only", tg.Scenario(q_on=Q_ON), Q_IN),
    "tpacc": ("20 % TPACC", tg.Scenario(q_on=Q_ON, av_share=SHARE, av_model="tpacc"), Q_IN),
    "acc": ("20 % ACC", tg.Scenario(q_on=Q_ON, av_share=SHARE, av_model="acc"), Q_IN_ACC),
}


# Beyond the paper: the safe-speed law on the same flows (a sweep of its own, so the paper's
# curves keep their sweep and seeds)
BEYOND = {"safe-speed": ("20 % safe-speed law (beyond the paper)",
                         tg.Scenario(q_on=Q_ON, av_share=SHARE, av_model="external"), Q_IN)}


def spec(runs: int, duration: int) -> SweepSpec:
    return SweepSpec(curves=tuple(Curve(k, sc, "q_in", flows)
                                  for k, (_, sc, flows) in CURVES.items()),
                     runs=runs, duration=duration)


def beyond_spec(runs: int, duration: int) -> SweepSpec:
    return SweepSpec(curves=tuple(Curve(k, sc, "q_in", flows, policy=k)
                                  for k, (_, sc, flows) in BEYOND.items()),
                     runs=runs, duration=duration)


def make(args) -> None:
    run_sweep(spec(args.runs, args.duration), args.out / "sweep", workers=args.workers)
    run_sweep(beyond_spec(args.runs, args.duration), args.out / "sweep_beyond",
              workers=args.workers)


def report(args) -> str:
    labels = {k: v[0] for k, v in CURVES.items()}
    beyond = {k: v[0] for k, v in BEYOND.items()}
    table = q_p_table(args.out / "sweep", labels)
    rows = read_table(args.out / "sweep" / "summary.csv")
    if (args.out / "sweep_beyond" / "summary.csv").exists():
        table += "\nBeyond the paper:\n\n" + q_p_table(args.out / "sweep_beyond", beyond)
        rows = rows + read_table(args.out / "sweep_beyond" / "summary.csv")
    (args.out / "table.md").write_text(table)
    ax = plot_breakdown_curves(rows, labels={**labels, **beyond},
                               title="20 % automated, q_on = 320 veh/h, T_ob = 30 min")
    save_figure(ax.figure, args.out / "fig4_pb_curves.png")
    return table


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, runs=(int, 100, "realisations per flow"),
                           duration=(int, 1800, "T_ob, s"),
                           workers=(int, None, "worker processes (None: all cores)"))
    return run_script(parser, argv, "results/fig4_breakdown_20pct/make_fig4.py", make, report)


if __name__ == "__main__":
    raise SystemExit(main())
