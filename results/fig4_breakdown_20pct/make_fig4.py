"""Seed paper Fig. 4: breakdown probability with 20 % automated vehicles at q_on = 320 veh/h,
q_in varied: human only, 20 % TPACC, 20 % ACC (K1 = 0.3, K2 = K_Δv = 0.6, τ_d = τ_p = 1.3 s,
τ_G = 1.4 s, as in Fig. 2), 100 runs of 30 min per flow.

    python results/fig4_breakdown_20pct/make_fig4.py            # full (resumes the sweep)
    python results/fig4_breakdown_20pct/make_fig4.py --plot-only
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import tpacc_gym as tg
from tpacc_gym.bench import git_commit, machine_info
from tpacc_gym.experiments import Curve, SweepSpec, run_sweep
from tpacc_gym.experiments.report import plot_curves, q_p_table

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


def spec(runs: int, duration: int) -> SweepSpec:
    return SweepSpec(curves=tuple(Curve(k, sc, "q_in", flows)
                                  for k, (_, sc, flows) in CURVES.items()),
                     runs=runs, duration=duration)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--duration", type=int, default=1800)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--out", type=Path, default=HERE)
    parser.add_argument("--plot-only", action="store_true")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    sweep_dir = args.out / "sweep"
    t0 = time.perf_counter()
    if not args.plot_only:
        run_sweep(spec(args.runs, args.duration), sweep_dir, workers=args.workers)
        extra = "".join(f" --{k} {v}" for k, v, d in (("runs", args.runs, 100),
                        ("duration", args.duration, 1800)) if v != d)
        meta = {"command": "python results/fig4_breakdown_20pct/make_fig4.py" + extra,
                "runtime_s": round(time.perf_counter() - t0, 1), "commit": git_commit(),
                "machine": machine_info()}
        (args.out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    labels = {k: v[0] for k, v in CURVES.items()}
    table = q_p_table(sweep_dir, labels)
    (args.out / "table.md").write_text(table)
    plot_curves(sweep_dir, labels, "20 % automated, q_on = 320 veh/h, T_ob = 30 min",
                args.out / "fig4_pb_curves.png")
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
