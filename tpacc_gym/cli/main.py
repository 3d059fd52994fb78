"""The `tpacc-gym` command: simulate the bottleneck, measure P(B), benchmark the core."""

from __future__ import annotations

import argparse
import json
import sys

from tpacc_gym.core.params import KKParams, RoadParams
from tpacc_gym.core.scenario import Scenario


def _scenario(args) -> Scenario:
    return Scenario(q_in=args.q_in, q_on=args.q_on, kk=KKParams(), road=RoadParams())


def _add_flows(p: argparse.ArgumentParser) -> None:
    p.add_argument("--q-in", type=float, default=2000.0, help="main-road inflow, veh/h [0, 3600]")
    p.add_argument("--q-on", type=float, default=320.0, help="on-ramp inflow, veh/h [0, 3600]")
    p.add_argument("--duration", type=int, default=1800,
                   help="observation time after the warm-up, s (default 1800)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")


def cmd_simulate(args) -> int:
    from tpacc_gym.simulation import simulate

    result = simulate(_scenario(args), duration=args.duration, seed=args.seed,
                      progress=None if not args.json else False)
    if args.plot:
        from tpacc_gym.plots import plot_speed_map, save_figure

        road = result.scenario.road
        title = (f"q_in = {args.q_in:g}, q_on = {args.q_on:g} veh/h, seed {args.seed}"
                 + (f": breakdown at {result.breakdown_time / 60:.0f} min"
                    if result.breakdown else ": free flow"))
        ax = plot_speed_map(result.speed_map, result.map_times, result.map_positions,
                            title=title, x_on_m=road.x_on,
                            merge_end_m=road.x_on + road.merge_length)
        save_figure(ax.figure, args.plot)
    summary = result.summary()
    if args.plot:
        summary["plot"] = args.plot
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        state = (f"breakdown at T_B = {result.breakdown_time:.0f} s" if result.breakdown
                 else "no breakdown")
        c = result.counts
        print(f"q_in={args.q_in:g} q_on={args.q_on:g} veh/h, {args.duration} s, seed "
              f"{args.seed}: {state}; entered {c.entered}, exited {c.exited}, on road "
              f"{c.on_road}, queued {c.queued}, merges {c.merges}")
        if args.plot:
            print(f"speed map written to {args.plot}")
    return 0


def cmd_probability(args) -> int:
    from tpacc_gym.simulation import breakdown_probability

    est = breakdown_probability(_scenario(args), runs=args.runs, duration=args.duration,
                                seed=args.seed, progress=None if not args.json else False)
    out = {"q_in": args.q_in, "q_on": args.q_on, "q_sum": args.q_in + args.q_on,
           "runs": est.runs, "breakdowns": est.breakdowns, "p": est.p, "low": est.low,
           "high": est.high}
    print(json.dumps(out) if args.json else
          f"P(B) = {est.p:.3f} [{est.low:.3f}, {est.high:.3f}] ({est.breakdowns}/{est.runs})")
    return 0


def cmd_bench(args) -> int:
    from tpacc_gym.bench import bench_core

    result = bench_core(batches=tuple(args.batch), steps=args.steps, repeats=args.repeats,
                        av_share=args.av_share, av_model=args.av_model)
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"core benchmark, q_in=2000 q_on=320 veh/h, single core; commit "
          f"{result['commit']}; {result['machine']}")
    av = result["automated"]
    for b, rate in result["veh_updates_per_s"].items():
        print(f"  batch {b:>4}: human only {rate / 1e6:7.2f} M vehicle-updates/s, "
              f"{av['av_share']:.0%} {av['av_model']} {av['veh_updates_per_s'][b] / 1e6:7.2f} M/s "
              f"(ratio {av['ratio_to_human_only'][b]:.2f}; medians of {args.repeats} x "
              f"{args.steps} steps)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tpacc-gym", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="simulate the on-ramp bottleneck once")
    _add_flows(p)
    p.add_argument("--plot", metavar="PNG", help="write a speed time-space diagram here")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("probability", help="breakdown probability P(B) over many runs")
    _add_flows(p)
    p.add_argument("--runs", type=int, default=100, help="realisations (default 100)")
    p.set_defaults(func=cmd_probability)

    p = sub.add_parser("bench", help="benchmarks (print figures; record them in "
                                     "results/benchmarks.md)")
    bsub = p.add_subparsers(dest="target", required=True)
    b = bsub.add_parser("core", help="vehicle-updates per second of the core, single core")
    b.add_argument("--batch", type=int, nargs="+", default=[1, 64], help="batch sizes")
    b.add_argument("--steps", type=int, default=600, help="timed steps per repeat")
    b.add_argument("--repeats", type=int, default=5, help="repeats; the median is reported")
    b.add_argument("--av-share", type=float, default=0.2,
                   help="automated share of the second measurement (default 0.2)")
    b.add_argument("--av-model", choices=["acc", "tpacc"], default="tpacc")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError) as exc:
        print(f"tpacc-gym: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
