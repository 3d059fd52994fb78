"""Benchmarks (commands, not timed tests): vehicle-updates per second of the core.

`tpacc-gym bench core` warms up the paper's road (q_in = 2000, q_on = 320 veh/h), then times
observation steps for each batch size; the figure is the median of `repeats` timings. numba runs
the batch on one thread, so this is a single-core figure. The timed path is the sweep's: kernel
calls of CHUNK_STEPS steps with the noise buffers topped up between them (`BatchSimulator.
advance`), and the peak resident memory of the process after each batch size is reported.

Every benchmark takes progress(text), called before each measured item (the commands print
it to stderr, "bench core: batch 64: repeat 2/5"); None: silent.
"""

from __future__ import annotations

import dataclasses
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from tpacc_gym.anchors import SUMO_MODELS, highway_merge_stepper, sumo_updates_per_s
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.runner import CHUNK_STEPS, BatchSimulator
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.metrics.detectors import default_detectors
from tpacc_gym.provenance import git_commit, machine_info


def _timed_updates(sim: BatchSimulator, n_steps: int) -> tuple[float, float]:
    """Run n_steps; return (vehicle-updates, seconds). Updates counted per chunk as the mean of
    the vehicles at its start and end times its steps."""
    updates = 0.0
    elapsed = 0.0
    left = n_steps
    while left > 0:
        n = min(CHUNK_STEPS, left)
        before = int(sim.vehicles().sum())
        t0 = time.perf_counter()
        sim.advance(n)
        elapsed += time.perf_counter() - t0
        updates += n * (before + int(sim.vehicles().sum())) / 2.0
        left -= n
    return updates, elapsed


def peak_rss_mib() -> float:
    """The peak resident set size of this process so far, MiB: Linux's VmHWM of this process's
    own memory (getrusage's ru_maxrss would also count the parent's memory that a fork copied
    before exec), else ru_maxrss."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return round(int(line.split()[1]) / 1024, 1)               # kB
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss      # KiB; bytes on macOS
    return round(peak / (2**20 if sys.platform == "darwin" else 1024), 1)


def _silent(text: str) -> None:
    """The progress callback of a benchmark run without one."""


def _interleaved_rates(scenarios, batches, steps: int, repeats: int, seed: int,
                       say=_silent):
    """Median vehicle-updates per second per scenario and batch size, and all samples. The
    scenarios' timings alternate within each repeat, so they see the same machine noise."""
    rates = [{} for _ in scenarios]
    samples = [{} for _ in scenarios]
    peaks = {}
    for batch in batches:
        say(f"batch {batch}: warm-up of {len(scenarios)} x {batch} road(s), not timed")
        sims = []
        for sc in scenarios:
            sim = BatchSimulator(sc, [realisation_rng(seed, i) for i in range(batch)],
                                 duration=steps * repeats,          # with the detector records
                                 detectors_m=default_detectors(sc))
            sim.advance(sc.warmup_steps)            # compiles, fills the road; not timed
            sims.append(sim)
        runs = [[] for _ in scenarios]
        for r in range(repeats):
            say(f"batch {batch}: repeat {r + 1}/{repeats}, {steps} steps of each of "
                f"{len(scenarios)} scenarios")
            for k, sim in enumerate(sims):
                updates, seconds = _timed_updates(sim, steps)
                runs[k].append(updates / seconds)
        for k in range(len(scenarios)):
            rates[k][str(batch)] = round(statistics.median(runs[k]))
            samples[k][str(batch)] = [round(r) for r in runs[k]]
        peaks[str(batch)] = peak_rss_mib()
        del sims
    return rates, samples, peaks


def bench_core(batches=(1, 64), steps: int = 600, repeats: int = 3, seed: int = 0,
               av_share: float = 0.2, av_model: str = "tpacc", progress=None) -> dict:
    """Vehicle-updates per second per batch size (median of `repeats`), human-only and with
    `av_share` automated vehicles of `av_model` (timed alternately in one run), with the ratio.
    progress(text) is called before each warm-up and repeat."""
    human = Scenario(q_in=2000.0, q_on=320.0)
    mixed = dataclasses.replace(human, av_share=av_share, av_model=av_model)
    (rates, rates_av), (samples, samples_av), peaks = _interleaved_rates(
        (human, mixed), batches, steps, repeats, seed, progress or _silent)
    return {
        "benchmark": "core",
        "scenario": {"q_in": human.q_in, "q_on": human.q_on},
        "steps_per_timing": steps, "repeats": repeats,
        "veh_updates_per_s": rates, "samples": samples,
        # the process's peak after each batch size (both scenarios' batches were alive)
        "peak_rss_mib": peaks,
        "automated": {"av_share": av_share, "av_model": av_model,
                      "veh_updates_per_s": rates_av, "samples": samples_av,
                      # median of the ratios of timings taken back to back (paired noise)
                      "ratio_to_human_only": {b: round(statistics.median(
                          a / h for a, h in zip(samples_av[b], samples[b], strict=True)), 3)
                          for b in rates}},
        "machine": machine_info(), "commit": git_commit(),
    }


def bench_sweep(flows: int = 10, runs: int = 100, duration: int = 1800,
                workers: int | None = None, progress=None) -> dict:
    """Wall time (s) of one full P(B) curve on the local backend, into a fresh folder. With
    progress(text), the sweep reports its progress too (`tpacc_gym.progress`)."""
    import tempfile

    from tpacc_gym.experiments import Curve, SweepSpec, run_sweep

    q_on = tuple(float(q) for q in np.linspace(250.0, 400.0, flows))
    spec = SweepSpec(curves=(Curve("bench", Scenario(q_in=2000.0), "q_on", q_on),), runs=runs,
                     duration=duration)
    workers = workers or os.cpu_count() or 1
    if progress is not None:
        progress(f"one curve of {flows} flows x {runs} runs x {duration} s on {workers} "
                 f"worker(s)")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_sweep(spec, tmp, workers=workers, progress=None if progress is not None else False)
        wall = time.perf_counter() - t0
    return {"benchmark": "sweep", "flows": flows, "runs": runs, "duration_s": duration,
            "workers": workers, "curve_wall_s": round(wall, 2), "machine": machine_info(),
            "commit": git_commit()}


def _single_env_stepper(config: dict):
    """(step function, vehicle counts) of gym.make("TPACC-OnRamp-v0") with its wrappers: each
    call steps with action 0, resets what has ended and returns the vehicles on the road."""
    import gymnasium as gym

    env = gym.make("TPACC-OnRamp-v0", config=config)
    env.reset(seed=0)
    action = np.zeros(1, np.float32)
    count = env.unwrapped.sim.state.count

    def single_step() -> int:
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset()
        return int(count.sum())

    return single_step, count


def _vector_env_stepper(n: int, config: dict):
    """A step function of the native vector env of n sub-envs (action 0; sub-envs reset
    themselves, SAME_STEP); each call returns the mean vehicles on a sub-env's road."""
    from tpacc_gym.envs import TPACCOnRampVectorEnv

    venv = TPACCOnRampVectorEnv(num_envs=n, config=config)
    venv.reset(seed=0)
    actions = np.zeros((n, 1), np.float32)
    count = venv.sim.state.count

    def vector_step() -> int:
        venv.step(actions)
        return int(count.sum()) // n

    return vector_step


def _env_rate(step, n_steps: int, repeats: int, per_step: int = 1,
              say=None) -> tuple[float, float]:
    """(median env-steps per second, mean vehicles on the road) of `repeats` runs of `n_steps`
    calls of step(); step() resets what has ended and returns the vehicles on the road.
    say(text) is called before each run."""
    rates, vehicles = [], []
    for r in range(repeats):
        if say is not None:
            say(f"repeat {r + 1}/{repeats}, {n_steps} steps")
        t0 = time.perf_counter()
        for _ in range(n_steps):
            vehicles.append(step())
        rates.append(n_steps * per_step / (time.perf_counter() - t0))
    return statistics.median(rates), float(np.mean(vehicles))


# A free-flow road with 300 vehicles or more (the condition): `--config` of the second row
# recorded in results/benchmarks.md; the default row is the env's default config (on-ramp on,
# breakdowns happen, about 400 vehicles on average).
FREE_FLOW_300 = {"q_in": 2200.0, "q_on": 0.0}


class _ZeroDriver:
    """The fleet bench's driver of AVs without a slot: action 0 for every row."""

    observation_space = None

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation), 1), np.float32), None


def bench_fleet(steps: int = 2000, n_roads: int = 8, slots_per_road: int = 48,
                repeats: int = 3, preset: str = "20pct", progress=None) -> dict | None:
    """Agent-steps per second of `FleetVecEnv` (every AV of every road stepped: the slots' and
    the driver's), road episodes of the default 1800 s including their warm-ups; None without
    stable-baselines3 (the "train" extra)."""
    from tpacc_gym.extras import available

    if not available("stable_baselines3"):
        return None
    from tpacc_gym.envs.fleet import FleetVecEnv

    env = FleetVecEnv(n_roads=n_roads, slots_per_road=slots_per_road,
                      config={"preset": preset}, seed=0, driver=_ZeroDriver())
    env.reset()
    actions = np.zeros((env.num_envs, 1), np.float32)
    roads = env.roads

    def fleet_step() -> int:
        n = roads.n_rows                        # AVs driven in this step
        env.step(actions)
        return n

    say = progress or _silent
    rates, avs = [], []
    for r in range(repeats):
        say(f"fleet env ({n_roads} roads, {preset}): repeat {r + 1}/{repeats}, {steps} steps")
        t0 = time.perf_counter()
        n_agent_steps = 0
        for _ in range(steps):
            n = fleet_step()
            n_agent_steps += n
            avs.append(n / n_roads)
        rates.append(n_agent_steps / (time.perf_counter() - t0))
    return {"fleet_agent_steps_per_s": round(statistics.median(rates), 1),
            "fleet_avs_per_road": round(float(np.mean(avs)), 1), "fleet_roads": n_roads,
            "fleet_slots_per_road": slots_per_road, "fleet_preset": preset,
            "fleet_vacant_share": round(env.vacant_steps / max(1, env.slot_steps), 3)}


def bench_env(steps: int = 20000, vector_envs: int = 32, vector_steps: int = 4000,
              repeats: int = 3, highway_steps: int = 200, config: dict | None = None,
              fleet_steps: int = 2000, progress=None) -> dict:
    """Env steps per second, everything an agent's loop costs included (episode resets, fresh
    warm-ups after the traffic horizon): gym.make("TPACC-OnRamp-v0") with its wrappers for
    `steps` steps, the native vector env for `vector_steps` steps of `vector_envs` sub-envs,
    the fleet env (`bench_fleet`, 20 % AVs, `fleet_steps` steps of 8 roads; 0: skipped) and
    highway-env's merge-v0, in one run; medians of `repeats`. `config`: the env config
    (default: the env's defaults). progress(text) is called before each timed run."""
    say = progress or _silent
    config = dict(config or {})
    say("single env: make and reset")
    single_step, _ = _single_env_stepper(config)
    single, single_veh = _env_rate(single_step, steps, repeats,
                                   say=lambda text: say(f"single env: {text}"))
    say(f"vector env ({vector_envs} sub-envs): make and reset")
    vector_step = _vector_env_stepper(vector_envs, config)
    vector, vector_veh = _env_rate(vector_step, vector_steps, repeats, per_step=vector_envs,
                                   say=lambda text: say(f"vector env: {text}"))
    fleet = (bench_fleet(steps=fleet_steps, repeats=repeats, progress=say)
             if fleet_steps > 0 else None)
    highway_step = highway_merge_stepper()
    highway = None if highway_step is None else _env_rate(
        highway_step, highway_steps, repeats, say=lambda text: say(f"highway-env merge-v0: "
                                                                   f"{text}"))[0]
    return {
        "benchmark": "env", "config": config,
        "env_steps_per_s": round(single, 1), "vector_env_steps_per_s": round(vector, 1),
        "vector_num_envs": vector_envs, "vehicles_on_road": round(single_veh, 1),
        "vector_vehicles_on_road": round(vector_veh, 1),
        **(fleet or {"fleet_agent_steps_per_s": None}),
        "fleet_to_single_env": None if fleet is None else round(
            fleet["fleet_agent_steps_per_s"] / single, 1),
        "highway_merge_steps_per_s": None if highway is None else round(highway, 1),
        "ratio_to_highway_merge": None if highway is None else {
            "env": round(single / highway, 1), "vector_env": round(vector / highway, 1)},
        "machine": machine_info(), "commit": git_commit(),
    }


# Child processes whose own peak RSS is the memory figure (MiB): a 128-sub-env vector env for
# 300 steps, and one batch-64 run of the paper's road (warm-up + 1800 s, detectors on).
RSS_PROBES = {
    "vector_env_128": (
        "import numpy as np, tpacc_gym\n"
        "from tpacc_gym.envs import TPACCOnRampVectorEnv\n"
        "v = TPACCOnRampVectorEnv(num_envs=128); v.reset(seed=0)\n"
        "a = np.zeros((128, 1), np.float32)\n"
        "for _ in range(300): v.step(a)\n"),
    "batch_64_run": (
        "from tpacc_gym.core.noise import realisation_rng\n"
        "from tpacc_gym.core.runner import BatchSimulator\n"
        "from tpacc_gym.core.scenario import Scenario\n"
        "from tpacc_gym.metrics.detectors import default_detectors\n"
        "sc = Scenario(q_in=2000.0, q_on=320.0)\n"
        "BatchSimulator(sc, [realisation_rng(0, i) for i in range(64)], duration=1800,\n"
        "               detectors_m=default_detectors(sc)).run()\n"),
}


def peak_rss_of_probe(name: str) -> float:
    """Peak RSS (MiB) of a fresh Python process running RSS_PROBES[name]: the second of two
    runs, since the first may compile kernels into numba's cache (compiling takes ~150 MiB)."""
    import subprocess

    code = RSS_PROBES[name] + "from tpacc_gym.bench import peak_rss_mib; print(peak_rss_mib())\n"
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                             text=True)
    return float(out.stdout.strip().splitlines()[-1])


def bench_anchors(repeats: int = 3, batch: int = 64, core_steps: int = 600,
                  sumo_duration: int = 1800, models=SUMO_MODELS, env_steps: int = 5000,
                  vector_envs: int = 32, vector_steps: int = 500, highway_steps: int = 100,
                  rss: bool = True, progress=None) -> dict:
    """Our figures beside their anchors, in alternating pairs within each repeat: the core (batch
    `batch`, the sweep's chunked path) beside SUMO on the same road (each of `models` for
    warm-up + `sumo_duration` s; the fastest is the anchor), the single and the vector env
    beside highway-env's merge-v0. Medians of the repeats and of the per-repeat ratios; with
    rss, the peak RSS of the RSS_PROBES. progress(text) is called before each timing."""
    say = progress or (lambda text: None)
    sc = Scenario(q_in=2000.0, q_on=320.0)
    sim = BatchSimulator(sc, [realisation_rng(0, i) for i in range(batch)],
                         duration=core_steps * repeats, detectors_m=default_detectors(sc))
    say(f"warm-up of the core's batch of {batch}")
    sim.advance(sc.warmup_steps)
    single_step, _ = _single_env_stepper({})
    vector_step = _vector_env_stepper(vector_envs, {})
    highway_step = highway_merge_stepper()
    rows = []
    for r in range(repeats):
        row = {}
        say(f"repeat {r + 1}/{repeats}: core")
        updates, seconds = _timed_updates(sim, core_steps)
        row["core"] = updates / seconds
        for model in models:
            say(f"repeat {r + 1}/{repeats}: SUMO {model}")
            row[f"sumo_{model}"] = sumo_updates_per_s(sc, sumo_duration, model)
        say(f"repeat {r + 1}/{repeats}: envs")
        row["env"] = _env_rate(single_step, env_steps, 1)[0]
        row["vector_env"] = _env_rate(vector_step, vector_steps, 1, per_step=vector_envs)[0]
        if highway_step is not None:
            say(f"repeat {r + 1}/{repeats}: highway-env merge-v0")
            row["merge_v0"] = _env_rate(highway_step, highway_steps, 1)[0]
        rows.append(row)
    sumo_best = [max(row[f"sumo_{m}"] for m in models) for row in rows]
    ratios = {"core_to_sumo": [row["core"] / b for row, b in zip(rows, sumo_best, strict=True)]}
    if highway_step is not None:
        ratios["env_to_merge_v0"] = [row["env"] / row["merge_v0"] for row in rows]
        ratios["vector_env_to_merge_v0"] = [row["vector_env"] / row["merge_v0"] for row in rows]
    median = {key: round(statistics.median(row[key] for row in rows), 1) for key in rows[0]}
    memory = {}
    if rss:
        for name in RSS_PROBES:
            say(f"peak RSS: {name}")
            memory[name] = peak_rss_of_probe(name)
    return {
        "benchmark": "anchors", "repeats": repeats, "batch": batch, "vector_envs": vector_envs,
        "sumo_models": list(models), "sumo_duration_s": sumo_duration,
        "median": median, "samples": [{k: round(v, 1) for k, v in row.items()} for row in rows],
        "ratios_median": {k: round(statistics.median(v), 2) for k, v in ratios.items()},
        "ratios": {k: [round(x, 2) for x in v] for k, v in ratios.items()},
        "peak_rss_mib": memory, "machine": machine_info(), "commit": git_commit(),
    }
