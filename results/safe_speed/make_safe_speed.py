"""The safe-speed law (tpacc_gym.agents.baselines.SafeSpeedPolicy: a = v_s − v − margin) driving
every
automated vehicle: P(B) and q_P at 20 % share (Fig. 4's points: q_on = 320 veh/h, q_in varied)
and at 2 % share (Fig. 3's: q_in = 2000 veh/h, q_on varied) for the margins 0.05 (the preset
`safe-speed`), 0.5, 1 and 2 m/s, 100 runs of 30 min per flow, under the default model.

    python results/safe_speed/make_safe_speed.py              # full (resumes the sweep)
    python results/safe_speed/make_safe_speed.py --plot-only  # table and figure from the data

Writes sweep/ (resumable), table.md (q_P with its bootstrap interval under both breakdown
conventions, beside human only and TPACC of results/fig3 and fig4), safe_speed_pb.png and
meta.json.
"""

from __future__ import annotations

from pathlib import Path

import tpacc_gym as tg
from tpacc_gym.experiments import Curve, SweepSpec, run_sweep
from tpacc_gym.experiments.artefacts import result_parser, run_script
from tpacc_gym.experiments.report import q_p_table, read_table
from tpacc_gym.plots import plot_breakdown_curves, save_figure

HERE = Path(__file__).resolve().parent
FACTORY = "tpacc_gym.agents.presets:safe_speed_of"          # trusted: the project's own law
MARGINS = (0.05, 0.5, 1.0, 2.0)                   # m/s
# 20 % (q_on 320, q_in varied), a grid per margin that brackets its transition (a probe of 20
# runs: margin 1 m/s breaks down in none at q_sum 2120 veh/h, margin 2 m/s in 90 % at 1970);
# 2 %: q_sum 2220 .. 2400 veh/h at q_in 2000
Q_IN_20 = {0.05: range(1925, 2151, 25), 0.5: range(1925, 2151, 25),
           1.0: range(1800, 2026, 25), 2.0: range(1500, 1726, 25)}
Q_ON_2 = tuple(float(q) for q in range(220, 401, 20))


def curves() -> tuple[Curve, ...]:
    out = []
    for m in MARGINS:
        policy = f"{FACTORY}:{m:g}"
        out.append(Curve(f"20%|{m:g}", tg.Scenario(q_on=320.0, av_share=0.2,
                                                    av_model="external"), "q_in",
                         tuple(float(q) for q in Q_IN_20[m]), policy=policy))
        out.append(Curve(f"2%|{m:g}", tg.Scenario(q_in=2000.0, av_share=0.02,
                                                   av_model="external"), "q_on", Q_ON_2,
                         policy=policy))
    return tuple(out)


def labels() -> dict[str, str]:
    return {c.label: f"{c.label.split('|')[0]} safe speed, margin {c.label.split('|')[1]} m/s"
            for c in curves()}


def make(args) -> None:
    run_sweep(SweepSpec(curves=curves(), runs=args.runs, duration=args.duration),
              args.out / "sweep", workers=args.workers, trusted_code=(FACTORY,))


def report(args) -> str:
    table = q_p_table(args.out / "sweep", labels())
    (args.out / "table.md").write_text(table)
    rows = read_table(args.out / "sweep" / "summary.csv")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 6.5), layout="constrained")
    for ax, share in zip(fig.subplots(1, 2, sharey=True), ("20%", "2%"), strict=True):
        names = {k: v.split(", ")[1] for k, v in labels().items() if k.startswith(share + "|")}
        plot_breakdown_curves([r for r in rows if r["curve"] in names], labels=names, ax=ax,
                              title=f"safe-speed law at {share} share", legend="below",
                              legend_kw={"ncols": 2, "fontsize": "x-small"})
    save_figure(fig, args.out / "safe_speed_pb.png")
    return table


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, runs=(int, 100, "realisations per flow"),
                           duration=(int, 1800, "T_ob, s"),
                           workers=(int, None, "worker processes (None: all cores)"))
    return run_script(parser, argv, "results/safe_speed/make_safe_speed.py", make, report)


if __name__ == "__main__":
    raise SystemExit(main())
