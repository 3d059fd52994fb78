"""Evaluate agents on the seed paper's criteria and write the leaderboard.

    python -m tpacc_gym.training.evaluate --agents human acc-k2-0.3 acc-k2-0.6 tpacc-kdv-0.3 \\
        tpacc-kdv-0.6 idm --out results/leaderboard        # also: tpacc-gym evaluate ...

For each agent ("human", a preset of `tpacc_gym.agents.PRESETS`, or an SB3 model .zip): string
stability
(sine sweep and pulse of a platoon), the Fig. 2 bottleneck test at 100 % share, P(B) at each
share and flow (resumable sweeps under out/sweeps/<agent>, local processes or Ray), throughput
and travel time, and TPACC-OnRamp-v0 episodes. Each agent's results are written to
out/agents/<agent>.json as soon as it is done (reused when the settings match: a rerun only does
what is missing); then leaderboard.md / .csv, pb_curves.png, gain_vs_frequency.png, meta.json.
Files are written atomically; a damaged cache (cut short, not JSON, a part missing) is an error
naming the file, never reused nor silently replaced.

A core install evaluates "human" and the presets; SB3 models need the "train" extra, --world
highway the "highway" extra and --backend ray the "ray" extra (said in one line before it starts).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from tpacc_gym.experiments.spec import model_identity
from tpacc_gym.extras import MissingExtra, require
from tpacc_gym.files import damaged, read_json, write_atomic, write_json_atomic
from tpacc_gym.progress import HelpFormatter, progress_bar
from tpacc_gym.training.eval_runs import (
    Settings,
    make_agent,
    run_bottleneck,
    run_breakdowns,
    run_env,
    run_highway,
    run_safety,
    run_string_stability,
)
from tpacc_gym.training.leaderboard import plot_all, write_tables
from tpacc_gym.training.qp_grid import run_grid

PARTS = ("string_stability", "bottleneck", "breakdown", "q_p", "safety", "env")
AGENT_KEYS = ("agent", "spec", "settings", "runtime_s", *PARTS)   # what the leaderboard reads
HIGHWAY_KEYS = ("episodes", "min_merge_speed_mps", "min_merge_speed_lowest_mps",
                "largest_decel_mps2", "follower_drop_mps", "headway_mean_s", "headway_p10_s",
                "headway_p90_s", "safety_caps_per_episode", "ego_collisions", "other_collisions")


def evaluate_agent(spec: str, settings: Settings, out: Path, progress=None) -> dict:
    """All measurements of one agent; cached in out/agents/<slug>.json with its settings."""
    agent = make_agent(spec)
    path = out / "agents" / f"{agent.slug}.json"
    key = _settings_key(settings)
    if path.exists():
        advice = f"delete it to evaluate {spec} again"
        cached = read_cached(path, "cached agent results", ("settings",), advice)
        if cached["settings"] == key:          # other settings: measured again, replaced
            return require_keys(cached, path, "cached agent results", AGENT_KEYS, advice)
    t0 = time.perf_counter()
    bar = progress_bar(len(PARTS), progress, agent.name, "part")
    res: dict = {"agent": agent.name, "spec": spec, "settings": key, "runtime_s": {}}
    for part, run in (("string_stability", lambda: run_string_stability(agent, settings)),
                      ("bottleneck", lambda: run_bottleneck(agent, settings)),
                      ("breakdown", lambda: run_breakdowns(
                          agent, settings, out / "sweeps" / agent.slug, progress)),
                      ("q_p", lambda: run_grid(agent, settings, out / "sweeps" / agent.slug,
                                               progress) if settings.q_p else None),
                      ("safety", lambda: run_safety(agent, settings)),
                      ("env", lambda: run_env(agent, settings))):
        t = time.perf_counter()
        res[part] = run()
        res["runtime_s"][part] = round(time.perf_counter() - t, 1)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    res["runtime_s"]["total"] = round(time.perf_counter() - t0, 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, res, indent=1, default=_jsonable)   # never a half-written result
    return read_json(path, "agent results")


def read_cached(path: Path, what: str, keys, advice: str) -> dict:
    """A cached JSON object that must hold `keys`; ValueError naming the file, what it is and
    what is wrong otherwise (a damaged cache is never reused nor silently replaced)."""
    cached = read_json(path, what, advice)
    if not isinstance(cached, dict):
        raise ValueError(damaged(path, what, f"holds a JSON {type(cached).__name__}, not an "
                                 f"object", advice))
    return require_keys(cached, path, what, keys, advice)


def require_keys(cached: dict, path: Path, what: str, keys, advice: str) -> dict:
    """`cached` if it holds all `keys`; ValueError naming the file and the missing ones."""
    missing = [k for k in keys if k not in cached]
    if missing:
        raise ValueError(damaged(path, what, f"misses {', '.join(map(repr, missing))}", advice))
    return cached


def _jsonable(x):
    if hasattr(x, "item"):
        return x.item()
    raise TypeError(f"not JSON: {x!r}")


# What an agent's cached results hold; results of another version are measured again (2: the
# served traffic, verdict inputs, gain intervals and caps of every automated vehicle; 3: q_P
# on a bracketing grid, safety and comfort; 4: platoon safety over each probe's own steps;
# 5: gaps on the 0.01 m grid, so float dust is no collision).
RESULTS_VERSION = 5


def _settings_key(s: Settings) -> dict:
    d = {**dataclasses.asdict(s), "results_version": RESULTS_VERSION,
         "model": model_identity()}                     # the physics they were measured in
    for k in ("workers", "backend"):                    # how, not what
        d.pop(k)
    return json.loads(json.dumps(d))


def check_agents(specs: list[str]) -> None:
    """ValueError (FileNotFoundError for a missing model) unless every spec makes an agent
    and their file names differ."""
    agents = [make_agent(s) for s in specs]
    if len({a.slug for a in agents}) != len(agents):
        raise ValueError(f"agents {specs} are not distinct (file names "
                         f"{[a.slug for a in agents]})")


def evaluate(specs: list[str], settings: Settings, out, progress=None) -> list[dict]:
    """Evaluate every agent (in order), then write the leaderboard files into `out`."""
    out = Path(out)
    check_agents(specs)                  # bad specs fail before any work and any folder
    out.mkdir(parents=True, exist_ok=True)
    results = [evaluate_agent(s, settings, out, progress) for s in specs]
    q_sums = [settings.q_in + q for q in settings.q_ons]
    header = (f"## Leaderboard\n\nP(B): {settings.runs} realisations per point, T_ob = "
              f"{settings.duration} s, q_in = {settings.q_in:g} veh/h, 95 % Wilson intervals "
              f"in brackets. Bottleneck test: Fig. 2's flows "
              f"({settings.bottleneck_q[0]:g} + {settings.bottleneck_q[1]:g} veh/h) at 100 % "
              f"share (human only: 0 %), {settings.bottleneck_duration} s, seed "
              f"{settings.seed}; merge drop = entry speed − lowest speed in the merging "
              f"region ± 500 m; moving jams = dips below 5 m/s at x_on − 1 km; throughput at "
              f"x_on + L_m + 500 m (share of the demand); travel time of main-road vehicles "
              f"through that stretch plus the mean entrance delay of every vehicle due; "
              f"waiting at end = vehicles due but not yet on the road. T after a P(B) value: "
              f"the point is throttled (a starved bottleneck: in some run an entrance queue "
              f"above 1 % of the vehicles due that formed before any breakdown, or the mean "
              f"downstream flow below 97 % of the demand that breakdowns do not explain). "
              f"q_P: each agent's P(B) curve per share on a q_on grid of "
              f"{settings.grid_step:g} veh/h that brackets P(B) <= 0.1 to >= 0.9 "
              f"(tpacc_gym.training.qp_grid), logistic fit with 95 % parametric-bootstrap "
              f"intervals, "
              f"under both breakdown conventions. Safety: {settings.safety_runs} realisations "
              f"with trajectories at each share's middle point (metrics.safety). "
              f"Verdicts (tpacc_gym.metrics.verdict, docs/ranking.md#how-agents-are-ranked): "
              f"throttles (a throttled point, fixed or on the q_P grid) > unsafe (a collision, "
              f"or outside the safety envelope more often than 1.5 x the reference + 0.01) > "
              f"loses (P(B) worse at a point by Fisher's exact test at 0.05, q_P lower at a "
              f"share (95 % interval of the difference below 0), bottleneck throughput below "
              f"99 % of the reference's, gain interval above the reference's, or, against "
              f"human only, not string-stable) > leans on safety (cap share in traffic, the "
              f"mean over the points, above 1.5 x the reference's + 0.01, or above 0.10) > "
              f"beats (q_P higher at one share at least: the interval of the difference above "
              f"0) > ties. "
              f"Env: {settings.env_seeds} episodes of TPACC-OnRamp-v0 (seeds 0 .. "
              f"{settings.env_seeds - 1}), returns and reward terms summed per episode.")
    write_tables(results, out, settings.shares, q_sums, header)
    plot_all(results, out, settings.shares, q_sums)
    return results


def evaluate_highway(specs: list[str], seeds: int, out, progress=None) -> str:
    """The agents as the ego of TPACC-HighwayMerge-v0 (highway-env's world), `seeds` episodes
    each, cached in out/highway/<agent>.json; writes out/highway.md beside the KK results of
    out/agents/ when they exist; returns the markdown."""
    out = Path(out)
    agents = [make_agent(s) for s in specs]
    rows = []
    for agent in agents:
        if agent.policy is None:
            continue
        path = out / "highway" / f"{agent.slug}.json"
        advice = f"delete it to run {agent.name} in the highway world again"
        res = (read_cached(path, "cached highway results", ("episodes",), advice)
               if path.exists() else None)
        if res is not None and res["episodes"] == seeds:
            require_keys(res, path, "cached highway results", HIGHWAY_KEYS, advice)
        else:                                    # none yet, or another number of episodes
            res = run_highway(agent, seeds)
            path.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(path, res, indent=1)
        kk_path = out / "agents" / f"{agent.slug}.json"
        kk = (read_cached(kk_path, "agent results", AGENT_KEYS,
                          "delete it, or run evaluate --world kk again, for the KK columns")
              if kk_path.exists() else None)
        rows.append((agent, res, kk))
    lines = ["## The same agents in highway-env's merge world (TPACC-HighwayMerge-v0)", "",
             f"{seeds} episodes per agent (seeds 0 .. {seeds - 1}); highway-env IDM/MOBIL "
             "traffic, q_in / q_on inflows; KK columns from this folder's KK evaluation.", "",
             "| agent | min speed at merge m/s (lowest) | largest decel m/s² | follower drop m/s "
             "| headway s mean (p10-p90) | safe-speed caps / episode | ego collisions | other "
             "collisions | KK: gain | KK: env min merge speed | KK: P(B) 20 % @2320 |",
             "|---" * 11 + "|"]
    for agent, r, kk in rows:
        kk_gain = kk_min = kk_pb = "—"
        if kk is not None:
            if kk.get("string_stability"):
                kk_gain = f"{kk['string_stability']['gain']:.3f}"
            if kk.get("env"):
                kk_min = f"{kk['env']['min_merge_speed_mps']:.2f}"
            pb = [b for b in kk["breakdown"] if b["share"] == 0.2 and b["q_sum"] == 2320.0]
            kk_pb = f"{pb[0]['p']:.2f}" if pb else "—"
        lines.append("| " + " | ".join([
            agent.name, f"{r['min_merge_speed_mps']:.2f} ({r['min_merge_speed_lowest_mps']:.2f})",
            f"{r['largest_decel_mps2']:.2f}", f"{r['follower_drop_mps']:.2f}",
            f"{r['headway_mean_s']:.2f} ({r['headway_p10_s']:.2f}-{r['headway_p90_s']:.2f})",
            f"{r['safety_caps_per_episode']:.1f}", str(r["ego_collisions"]),
            str(r["other_collisions"]), kk_gain, kk_min, kk_pb]) + " |")
    text = "\n".join(lines) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "highway.md", text)
    return text


def build_parser(prog: str = "evaluate") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=HelpFormatter)
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = Settings()
    p.set_defaults(prog=p.prog)               # the prefix of error lines, as argparse's own
    p.add_argument("--agents", nargs="+", required=True,
                   help="'human', presets (tpacc_gym.agents.PRESETS) or SB3 model .zip files")
    p.add_argument("--out", type=Path, required=True, help="output folder (resumed)")
    p.add_argument("--runs", type=int, default=d.runs, help="realisations per P(B) point")
    p.add_argument("--duration", type=int, default=d.duration, help="T_ob of P(B), s")
    p.add_argument("--q-ons", type=float, nargs="+", default=list(d.q_ons),
                   help="on-ramp flows of the P(B) points, veh/h")
    p.add_argument("--bottleneck-duration", type=int, default=d.bottleneck_duration,
                   help="length of the Fig. 2 bottleneck test, s")
    p.add_argument("--env-seeds", type=int, default=d.env_seeds,
                   help="TPACC-OnRamp-v0 episodes per agent (with --world highway: "
                        "TPACC-HighwayMerge-v0 episodes)")
    p.add_argument("--platoon", type=int, default=d.platoon,
                   help="followers in the string-stability probes")
    p.add_argument("--seed", type=int, default=d.seed,
                   help="seed of the realisations (P(B), bottleneck test, safety); the board's "
                        "is 0, the quick board's 1: another seed scores on untouched "
                        "realisations")
    p.add_argument("--workers", type=int, default=None,
                   help="processes or Ray CPUs of the P(B) sweeps (default: all cores)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="the P(B) sweeps' backend: local processes, or Ray (a local instance "
                        "or --address)")
    p.add_argument("--address", default=None,
                   help="an existing Ray cluster, host:port (--backend ray; default: start Ray "
                        "locally)")
    p.add_argument("--grid-step", type=float, default=d.grid_step,
                   help="q_on step of the q_P grid, veh/h (at most 25)")
    p.add_argument("--grid-q-on", type=float, nargs=2, default=list(d.grid_q_on),
                   metavar=("LOW", "HIGH"),
                   help="the on-ramp flows the q_P grid may use, veh/h")
    p.add_argument("--no-q-p", action="store_true",
                   help="skip each agent's q_P grid (smoke runs too short to break down)")
    p.add_argument("--grid-rounds", type=int, default=d.grid_rounds,
                   help="rounds the q_P grid may grow in before it is an error")
    p.add_argument("--safety-runs", type=int, default=d.safety_runs,
                   help="realisations with trajectories per share for the safety figures")
    p.add_argument("--envelope", nargs="+", default=[], metavar="FIELD=VALUE",
                   help="the safety envelope's fields (min_time_gap_s=0.8 max_decel_mps2=3.5 "
                        "max_jerk_mps3=2.5)")
    p.add_argument("--world", choices=["kk", "highway"], default="kk",
                   help="kk: the full evaluation; highway: the agents as the ego of "
                        "TPACC-HighwayMerge-v0 (highway.md)")


def settings_from(args) -> Settings:
    """The Settings of the command line (ValueError naming a field out of its range)."""
    return Settings(runs=args.runs, duration=args.duration, q_ons=tuple(args.q_ons),
                    bottleneck_duration=args.bottleneck_duration, env_seeds=args.env_seeds,
                    platoon=args.platoon, seed=args.seed, workers=args.workers,
                    backend=args.backend,
                    grid_step=args.grid_step, grid_q_on=tuple(args.grid_q_on),
                    grid_rounds=args.grid_rounds, q_p=not args.no_q_p,
                    safety_runs=args.safety_runs, envelope=envelope_arguments(args.envelope))


def envelope_arguments(items: list[str]) -> dict:
    """{field: value} of --envelope FIELD=VALUE ... (ValueError naming a malformed item)."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out[name] = float(value) if sep else None
        except ValueError:
            out[name] = None
        if out[name] is None:
            raise ValueError(f"--envelope {item!r}: expected FIELD=NUMBER, e.g. "
                             f"min_time_gap_s=0.8")
    return out


def require_extras(args) -> None:
    """MissingExtra before anything runs if the options need an extra that is not installed."""
    if args.world == "highway":
        require("highway_env", "highway", "tpacc-gym evaluate --world highway")
    if args.backend == "ray" and args.world != "highway":
        require("ray", "ray", "tpacc-gym evaluate --backend ray")
    if any(str(spec).endswith(".zip") for spec in args.agents):
        require("stable_baselines3", "train", "tpacc-gym evaluate of an SB3 model (.zip)")


def backend_session(args):
    """The Ray session of --backend ray, up (an unreachable --address refused in one line)
    before the output folder is created and shared by every agent's sweeps; else nothing."""
    import contextlib

    address = getattr(args, "address", None)
    if address and args.backend != "ray":
        raise ValueError("--address is for --backend ray")
    if args.backend != "ray" or args.world == "highway":
        return contextlib.nullcontext()
    from tpacc_gym.experiments.sweep import ray_session

    return ray_session(args.workers, address)


def run(args) -> int:
    """The command: evaluate, write meta.json (command, runtime, commit), print the table.
    MissingExtra (an ImportError) if an option needs an extra that is not installed. Errors
    are one line "<prog>: error: ..." on stderr (prog: "tpacc-gym evaluate", argparse's prefix
    of the command's own errors)."""
    from tpacc_gym.provenance import git_commit, machine_info

    require_extras(args)
    prog = getattr(args, "prog", "tpacc-gym evaluate")
    t0 = time.perf_counter()
    if args.world == "highway":
        try:
            print(evaluate_highway(args.agents, args.env_seeds, args.out))
        except (ValueError, FileNotFoundError) as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2
        return 0
    try:
        settings = settings_from(args)   # bad settings and agents fail before any work
        check_agents(args.agents)        # before Ray starts for a command that cannot run
        with backend_session(args):
            results = evaluate(args.agents, settings, args.out)
    except (ValueError, FileNotFoundError, ConnectionError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    argv = sys.argv[1:]
    command = ("tpacc-gym " if Path(sys.argv[0]).name == "tpacc-gym" else
               "python -m tpacc_gym.training.evaluate ") + " ".join(argv)
    meta = {"command": command,
            "runtime_s": round(time.perf_counter() - t0, 1),
            "runtime_per_agent_s": {r["spec"]: r["runtime_s"] for r in results},
            "commit": git_commit(), "machine": machine_info()}
    write_json_atomic(Path(args.out) / "meta.json", meta, indent=2)
    print((Path(args.out) / "leaderboard.md").read_text())
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except MissingExtra as exc:
        print(f"evaluate: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
