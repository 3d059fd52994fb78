"""The `tpacc-gym` command: simulate the bottleneck, measure P(B), benchmark the core.

Building the parser imports no optional library: a core install runs `--help` of every command;
a command that needs an extra says which in one line (`tpacc_gym.extras.MissingExtra`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tpacc_gym import __version__
from tpacc_gym.core.params import KKParams, RoadParams
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.extras import MissingExtra, require, require_extra
from tpacc_gym.files import json_object
from tpacc_gym.progress import HelpFormatter


def _scenario(args) -> Scenario:
    return Scenario(q_in=args.q_in, q_on=args.q_on, kk=KKParams(), road=RoadParams())


def _add_flows(p: argparse.ArgumentParser) -> None:
    p.add_argument("--q-in", type=float, default=2000.0, help="main-road inflow, veh/h [0, 3600]")
    p.add_argument("--q-on", type=float, default=320.0, help="on-ramp inflow, veh/h [0, 3600]")
    p.add_argument("--duration", type=int, default=1800,
                   help="observation time after the warm-up, s")
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument("--json", action="store_true", help="print a JSON summary")


def check_folder_of(option: str, path) -> None:
    """Refuse, before any work, an output file (--plot, --out) whose folder does not exist:
    ValueError "--plot: folder 'x/y' does not exist" (no folder is created)."""
    if path is None:
        return
    folder = Path(path).parent
    if not folder.is_dir():
        raise ValueError(f"{option}: folder '{folder}' "
                         + ("is not a folder" if folder.exists() else "does not exist"))


def cmd_simulate(args) -> int:
    from tpacc_gym.simulation import MAP_DT_S, simulate

    check_folder_of("--plot", args.plot)
    if args.plot and args.duration < 2 * MAP_DT_S:
        raise ValueError(f"--plot needs --duration >= {2 * MAP_DT_S} s (two speed-map bins of "
                         f"{MAP_DT_S} s); got {args.duration}")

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
    pt = est.point
    out = {"q_in": args.q_in, "q_on": args.q_on, "q_sum": args.q_in + args.q_on,
           "runs": est.runs, "breakdowns": est.breakdowns, "p": est.p, "low": est.low,
           "high": est.high, **{k: (None if isinstance(v, float) and v != v else v)
                                for k, v in pt.items()}}
    print(json.dumps(out) if args.json else
          f"P(B) = {est.p:.3f} [{est.low:.3f}, {est.high:.3f}] ({est.breakdowns}/{est.runs}); "
          f"realised {pt['realised_q_sum']:.0f} veh/h downstream (demand net of breakdowns "
          f"{pt['demand_net']:.0f}), "
          f"largest entrance queue {pt['queue_max']}"
          + (", THROTTLED (a starved bottleneck)" if pt["throttled"] else ""))
    return 0


def _say(name: str):
    """A benchmark's progress callback: each text as a line "<name>: <text>" on stderr (stdout
    keeps the figures, or the one JSON object of --json)."""
    return lambda text: print(f"{name}: {text}", file=sys.stderr, flush=True)


def cmd_bench(args) -> int:
    from tpacc_gym.bench import bench_core

    result = bench_core(batches=tuple(args.batch), steps=args.steps, repeats=args.repeats,
                        av_share=args.av_share, av_model=args.av_model,
                        progress=_say("bench core"))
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
              f"{args.steps} steps); peak RSS {result['peak_rss_mib'][b]:.0f} MiB")
    return 0


def _sweep_spec(args):
    from tpacc_gym.core.params import ACCParams, TPACCParams
    from tpacc_gym.experiments import Curve, SweepSpec, spec_from_json

    if args.spec:
        path = Path(args.spec)
        if not path.is_file():
            raise ValueError(f"--spec {path}: no such file")
        try:
            return spec_from_json(path.read_text())
        except (ValueError, TypeError, KeyError) as exc:
            raise ValueError(f"--spec {path}: {exc}") from None
    if not args.flows:
        raise ValueError("--flows is empty; give the flows (veh/h) of the varied axis, "
                         "or --spec FILE")
    acc = ACCParams(k2=args.k2, tau_d=args.tau_d)
    tpacc = TPACCParams(k2=args.k2, k_dv=args.k_dv)
    base = Scenario(q_in=args.q_in, q_on=args.q_on, av_share=args.av_share,
                    av_model=args.av_model, acc=acc, tpacc=tpacc)
    curve = Curve(label=args.label, base=base, axis=args.axis, flows=tuple(args.flows))
    return SweepSpec(curves=(curve,), runs=args.runs, duration=args.duration, seed=args.seed,
                     chunk=args.chunk)


def cmd_sweep(args) -> int:
    from tpacc_gym.experiments import run_sweep

    if args.backend == "ray":
        require("ray", "ray", "tpacc-gym sweep --backend ray")
    spec = _sweep_spec(args)
    check_folder_of("--plot", args.plot)
    result = run_sweep(spec, args.out, backend=args.backend, workers=args.workers,
                       address=args.address, progress=None if not args.json else False,
                       trusted_code=args.trust_code or ())
    plot = None if args.plot is None else plot_sweep(result.summary, args.plot)
    if args.json:
        print(json.dumps({"out": str(result.out), "ran": result.ran, "fits": result.fits,
                          "summary": result.summary, "plot": plot}, default=str))
        return 0
    print(f"sweep in {result.out}: {result.ran} realisations run now, "
          f"{len(result.runs)} in all")
    for s in result.summary:
        print(f"  {s['curve']:>12} q_sum={s['q_sum']:7.1f}  P(B) = {s['p']:.2f} "
              f"[{s['low']:.2f}, {s['high']:.2f}]  ({s['breakdowns']}/{s['runs']})")
    for f in result.fits:
        print(f"  {f['curve']:>12} fit: q_P = {f['q_p']:.1f} veh/h, beta = {f['beta']:.4f} h/veh"
              f"{'' if f['converged'] else ' (not converged)'}")
    print(f"tables: {result.out}/runs.csv, summary.csv, fits.csv")
    if plot is not None:
        print(f"P(B) curves: {plot}")
    return 0


def plot_sweep(summary: list[dict], path) -> Path:
    """P(B) against q_sum of every curve of a sweep's summary rows, with Wilson intervals and
    each curve's logistic fit (labelled by the curve), saved to `path` (PNG)."""
    from tpacc_gym.plots import plot_breakdown_curves, save_figure

    return save_figure(plot_breakdown_curves(summary).figure, path)


def cmd_bench_sweep(args) -> int:
    from tpacc_gym.bench import bench_sweep

    result = bench_sweep(flows=args.flows, runs=args.runs, duration=args.duration,
                         workers=args.workers, progress=_say("bench sweep"))
    if args.json:
        print(json.dumps(result))
    else:
        print(f"sweep benchmark: one curve of {result['flows']} flows x {result['runs']} runs x "
              f"{result['duration_s']} s, {result['workers']} workers: {result['curve_wall_s']:.1f}"
              f" s wall; commit {result['commit']}; {result['machine']}")
    return 0


def _checked_json(option: str, text: str) -> dict:
    """The JSON object of an option; ValueError naming the option otherwise."""
    return json_object(option, text) or {}


def cmd_bench_env(args) -> int:
    from tpacc_gym.bench import bench_env

    result = bench_env(steps=args.steps, vector_envs=args.vector_envs,
                       vector_steps=args.vector_steps, repeats=args.repeats,
                       config=_checked_json("--config", args.config),
                       fleet_steps=args.fleet_steps, progress=_say("bench env"))
    if args.json:
        print(json.dumps(result))
    else:
        print(f"env benchmark, resets included (config {result['config']}; mean vehicles on "
              f"the road {result['vehicles_on_road']} single, {result['vector_vehicles_on_road']}"
              f" per sub-env); commit {result['commit']}; {result['machine']}")
        print(f"  TPACC-OnRamp-v0 (gym.make): {result['env_steps_per_s']:10.1f} steps/s")
        print(f"  native vector env ({result['vector_num_envs']} envs): "
              f"{result['vector_env_steps_per_s']:10.1f} env-steps/s")
        if result["fleet_agent_steps_per_s"] is not None:
            print(f"  fleet env (FleetVecEnv, {result['fleet_roads']} roads, "
                  f"{result['fleet_avs_per_road']} AVs per road): "
                  f"{result['fleet_agent_steps_per_s']:10.1f} agent-steps/s "
                  f"({result['fleet_to_single_env']} x the single env)")
        if result["highway_merge_steps_per_s"] is not None:
            print(f"  highway-env merge-v0:        {result['highway_merge_steps_per_s']:10.1f} "
                  f"steps/s (ratios {result['ratio_to_highway_merge']})")
    return 0


def cmd_bench_anchors(args) -> int:
    require_extra("bench", "tpacc-gym bench anchors")
    from tpacc_gym.bench import bench_anchors

    result = bench_anchors(repeats=args.repeats, sumo_duration=args.sumo_duration,
                           rss=not args.no_rss,
                           progress=_say("bench anchors"))
    if args.json:
        print(json.dumps(result))
        return 0
    m, r = result["median"], result["ratios_median"]
    print(f"anchors, medians of {result['repeats']} alternating pairs; commit "
          f"{result['commit']}; {result['machine']}")
    print(f"  core, batch {result['batch']}:       {m['core'] / 1e6:10.2f} M vehicle-updates/s")
    for model in result["sumo_models"]:
        print(f"  SUMO {model:8s}:          {m['sumo_' + model] / 1e6:10.2f} M vehicle-updates/s")
    print(f"  core / fastest SUMO:     {r['core_to_sumo']:10.1f} x")
    print(f"  TPACC-OnRamp-v0:         {m['env']:10.0f} steps/s")
    print(f"  vector env ({result['vector_envs']}):      {m['vector_env']:10.0f} env-steps/s")
    if "merge_v0" in m:
        print(f"  highway-env merge-v0:    {m['merge_v0']:10.1f} steps/s (env "
              f"{r['env_to_merge_v0']} x, vector env {r['vector_env_to_merge_v0']} x)")
    for name, mib in result["peak_rss_mib"].items():
        print(f"  peak RSS, {name}: {mib:.0f} MiB")
    return 0


def cmd_bench_train(args) -> int:

    require_extra("train", "tpacc-gym bench train")
    for name in ("steps", "repeats"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} = {getattr(args, name)} must be >= 1")
    from tpacc_gym.training.throughput import bench_training

    result = bench_training(steps=args.steps, preset=args.preset, repeats=args.repeats)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"training benchmark: PPO on the fleet env ({result['preset']}, "
              f"tpacc_gym/training/hyperparams/ppo_fleet*.yml), {result['steps']:,} env steps x "
              f"{result['repeats']}; commit {result['commit']}; {result['machine']}")
        print(f"  {result['agent_steps_per_s']:10.1f} AV-steps learned per s (median of "
              f"{result['agent_steps_per_s_all']})")
        print(f"  env share of the wall time {result['env_share']:.1%} (median of "
              f"{result['env_share_all']})")
    return 0


def cmd_soak(args) -> int:
    from tpacc_gym.provenance import git_commit, machine_info
    from tpacc_gym.soak import plot_soak, soak

    config = _checked_json("--config", args.config)
    check_folder_of("--out", args.out)
    check_folder_of("--plot", args.plot)
    commit = git_commit()                       # of the code that runs, not of a later edit
    results = []
    for n in args.vector_envs:
        res = soak(steps=args.steps, window=args.window, vector_envs=n, config=config,
                   seed=args.seed, reseed_every=args.reseed_every)
        results.append(res)
        s = res["summary"]
        print(f"soak {res['env']}: {res['steps']:,} env steps, {s['episodes']:,} episodes; RSS "
              f"{s['rss_start_mib']} -> {s['rss_end_mib']} MiB (max {s['rss_max_mib']}); "
              f"live objects {s['objects_start']:,} -> {s['objects_end']:,}, allocated "
              f"blocks {s['blocks_start']:,} -> {s['blocks_end']:,}; median rate "
              f"{s['rate_first_quarter']:,} -> {s['rate_last_quarter']:,} env steps/s "
              f"(x{s['rate_ratio_last_to_first']}) with {s['vehicles_first_quarter']} -> "
              f"{s['vehicles_last_quarter']} vehicles per road: vehicle-updates/s "
              f"x{s['updates_ratio_last_to_first']}", file=sys.stderr)
    record = {"runs": results, "commit": commit, "machine": machine_info()}
    if args.out is not None:
        from tpacc_gym.files import write_json_atomic

        write_json_atomic(args.out, record, indent=1)
    if args.plot is not None:
        plot_soak(results, args.plot)
    if args.json:
        print(json.dumps(record))
    return 0


def cmd_train(args) -> int:
    from tpacc_gym.training.train import run

    return run(args)


def cmd_evaluate(args) -> int:
    # the application layer: tpacc_gym/training/ sits above tpacc_gym, so it is imported only here
    from tpacc_gym.training.evaluate import run

    return run(args)


def cmd_study(args) -> int:
    from tpacc_gym.training.study import run

    return run(args)


def _command(sub, name: str, func, help: str) -> argparse.ArgumentParser:
    """A subcommand's parser: defaults in its --help (`HelpFormatter`), and its prog
    ("tpacc-gym sweep") in args.prog, the prefix of its error lines as of argparse's own."""
    p = sub.add_parser(name, help=help, formatter_class=HelpFormatter)
    p.set_defaults(func=func, prog=p.prog)
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tpacc-gym", description=__doc__,
                                     formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = _command(sub, "simulate", cmd_simulate, "simulate the on-ramp bottleneck once")
    _add_flows(p)
    p.add_argument("--plot", metavar="PNG",
                   help="write a speed time-space diagram here (its folder must exist)")

    p = _command(sub, "probability", cmd_probability,
                 "breakdown probability P(B) over many runs")
    _add_flows(p)
    p.add_argument("--runs", type=int, default=100, help="realisations")

    p = _command(sub, "sweep", cmd_sweep, "P(B) against q_sum: resumable, local processes or Ray")
    p.add_argument("--label", default="curve", help="name of the curve")
    p.add_argument("--axis", choices=["q_on", "q_in"], default="q_on",
                   help="the flow that is varied")
    p.add_argument("--flows", type=float, nargs="*", default=None,
                   help="values of the varied flow, veh/h (required without --spec)")
    p.add_argument("--q-in", type=float, default=2000.0, help="main inflow when not varied, "
                                                              "veh/h")
    p.add_argument("--q-on", type=float, default=320.0, help="on-ramp inflow when not varied, "
                                                             "veh/h")
    p.add_argument("--av-share", type=float, default=0.0, help="automated share [0, 1]")
    p.add_argument("--av-model", choices=["acc", "tpacc"], default="tpacc",
                   help="the automated vehicles' model")
    p.add_argument("--k2", type=float, default=0.6, help="ACC/TPACC K2, 1/s")
    p.add_argument("--k-dv", type=float, default=0.6, help="TPACC K_dv, 1/s")
    p.add_argument("--tau-d", type=float, default=1.3, help="ACC desired time headway, s")
    p.add_argument("--runs", type=int, default=100, help="realisations per flow")
    p.add_argument("--duration", type=int, default=1800, help="T_ob, s")
    p.add_argument("--seed", type=int, default=0, help="noise seed of the sweep")
    p.add_argument("--chunk", type=int, default=25, help="realisations per task")
    p.add_argument("--spec", help="a sweep spec JSON file (SweepSpec.to_json) instead")
    p.add_argument("--out", required=True, help="output folder (resumed if it exists)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local processes, or Ray (a local instance or --address)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--address", default=None,
                   help="an existing Ray cluster, host:port (backend ray; default: start Ray "
                        "locally)")
    p.add_argument("--plot", type=Path, default=None,
                   help="also draw the P(B) curves with intervals and fits (PNG; its folder "
                        "must exist)")
    p.add_argument("--trust-code", action="append", default=None, metavar="MODULE:FUNCTION",
                   help="let a --spec curve's policy 'MODULE:FUNCTION:ARGUMENT' call this "
                        "factory: it imports and runs that Python code (a spec alone may name "
                        "only agents presets and model files); repeatable")
    p.add_argument("--json", action="store_true", help="print the result as JSON")

    p = _command(sub, "train", cmd_train, "train PPO/SAC/TD3 on TPACC-OnRamp-v0 "
                                          "(tpacc_gym/training/train.py)")
    from tpacc_gym.training.train import add_arguments as add_train_arguments

    add_train_arguments(p)

    p = _command(sub, "study", cmd_study, "a grid or search over training runs on Ray Tune, "
                                          "resumable (tpacc_gym/training/study.py)")
    from tpacc_gym.training.study import add_arguments as add_study_arguments

    add_study_arguments(p)

    p = _command(sub, "evaluate", cmd_evaluate, "evaluate agents on the paper's criteria: the "
                                                "leaderboard (tpacc_gym/training/evaluate.py)")
    from tpacc_gym.training.evaluate import add_arguments

    add_arguments(p)

    p = _command(sub, "soak", cmd_soak, "millions of env steps with resets: resident memory "
                                        "and step rate per window")
    p.add_argument("--steps", type=int, default=1_000_000, help="env steps per run")
    p.add_argument("--window", type=int, default=None,
                   help="env steps per record (default 50000, or --steps if fewer)")
    p.add_argument("--vector-envs", type=int, nargs="+", default=[0],
                   help="0: the single env (gym.make); N: the native vector env with N "
                        "sub-envs; several values run one after the other")
    p.add_argument("--config", default="{}", help="env config as JSON")
    p.add_argument("--seed", type=int, default=0, help="seed of the first reset")
    p.add_argument("--reseed-every", type=int, default=50,
                   help="single env: a reset with a new seed (fresh road) every N episodes")
    p.add_argument("--out", type=Path, default=None,
                   help="write the records as JSON (its folder must exist)")
    p.add_argument("--plot", type=Path, default=None,
                   help="plot memory and rate (PNG; its folder must exist)")
    p.add_argument("--json", action="store_true", help="print the records as JSON")
    p = sub.add_parser("bench", help="benchmarks (print figures; record them in "
                                     "results/benchmarks.md)", formatter_class=HelpFormatter)
    bsub = p.add_subparsers(dest="target", required=True)
    b = _command(bsub, "core", cmd_bench, "vehicle-updates per second of the core, single core")
    b.add_argument("--batch", type=positive_int("--batch", 4096), nargs="+", default=[1, 64],
                   help="batch sizes")
    b.add_argument("--steps", type=positive_int("--steps"), default=600,
                   help="timed steps per repeat")
    b.add_argument("--repeats", type=positive_int("--repeats", 1000), default=5,
                   help="repeats; the median is reported")
    b.add_argument("--av-share", type=float, default=0.2,
                   help="automated share of the second measurement")
    b.add_argument("--av-model", choices=["acc", "tpacc"], default="tpacc",
                   help="the automated vehicles' model of the second measurement")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b = _command(bsub, "env", cmd_bench_env, "env steps per second, single and vector env, "
                                             "beside highway-env merge-v0")
    b.add_argument("--steps", type=positive_int("--steps"), default=20000,
                   help="single-env steps per repeat")
    b.add_argument("--vector-envs", type=positive_int("--vector-envs", 4096), default=32,
                   help="sub-envs of the native vector env")
    b.add_argument("--vector-steps", type=positive_int("--vector-steps"), default=4000,
                   help="vector-env steps per repeat (each steps every sub-env)")
    b.add_argument("--config", default="{}",
                   help='env config as JSON, e.g. \'{"q_in": 2200, "q_on": 0}\' for a free road '
                        'of 300 vehicles ({}: the env\'s defaults)')
    b.add_argument("--repeats", type=positive_int("--repeats", 1000), default=3,
                   help="repeats; medians are reported")
    b.add_argument("--fleet-steps", type=int_in("--fleet-steps", 0, 10**9), default=2000,
                   help="fleet-env steps per repeat (8 roads, 20 %% AVs; 0 skips it; needs the "
                        "train extra)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b = _command(bsub, "train", cmd_bench_train, "PPO on the fleet env: AV-steps learned per "
                                                 "second and the env's share of the wall time "
                                                 "(train extra)")
    b.add_argument("--steps", type=int, default=262_144, help="env steps (slot-steps) per run")
    b.add_argument("--preset", choices=["20pct", "2pct"], default="20pct",
                   help="the fleet env's automated share")
    b.add_argument("--repeats", type=int, default=3, help="runs; medians are reported")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b = _command(bsub, "anchors", cmd_bench_anchors, "core, env and vector env beside SUMO on "
                                                     "the same road and highway-env merge-v0, "
                                                     "in alternating pairs (bench extra)")
    b.add_argument("--repeats", type=positive_int("--repeats"), default=3,
                   help="alternating pairs; medians are reported")
    b.add_argument("--sumo-duration", type=positive_int("--sumo-duration"), default=1800,
                   help="s of SUMO traffic after its 800-s warm-up")
    b.add_argument("--no-rss", action="store_true",
                   help="skip the peak-RSS probes (a 128-sub-env vector env, a batch-64 run)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b = _command(bsub, "sweep", cmd_bench_sweep, "wall time of one full P(B) curve, local "
                                                 "backend")
    b.add_argument("--flows", type=positive_int("--flows", 1000), default=10,
                   help="flows of the curve (q_on from 250 to 400 veh/h)")
    b.add_argument("--runs", type=positive_int("--runs", 100_000), default=100,
                   help="realisations per flow")
    b.add_argument("--duration", type=int_in("--duration", 60, 7 * 24 * 3600), default=1800,
                   help="T_ob, s")
    b.add_argument("--workers", type=positive_int("--workers", 1024), default=None,
                   help="processes (default: all cores)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def int_in(option: str, low: int, high: int):
    """An argparse type: an integer in [low, high], else the option's error naming the range."""
    def parse(text: str) -> int:
        try:
            value = int(text) if len(text) <= 30 else None
        except ValueError:
            value = None
        if value is None or not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"{text[:40]!r}{'...' if len(text) > 40 else ''} is not an integer in "
                f"[{low}, {high}]")
        return value

    parse.__name__ = option              # argparse names the option in its message
    return parse


def positive_int(option: str, high: int = 10**9):
    """An argparse type: an integer in [1, high]."""
    return int_in(option, 1, high)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except MissingExtra as exc:                 # an optional library is not installed
        print(f"tpacc-gym: {exc}", file=sys.stderr)
        return 2
    except (ValueError, TypeError, ConnectionError, OSError) as exc:
        # argparse's own format of the subcommand's errors: "tpacc-gym sweep: error: ..."
        print(f"{args.prog}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
