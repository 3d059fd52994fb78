"""Soak runs: millions of env steps with resets, watching resident memory and the step rate.

`tpacc-gym soak --steps 1000000 [--vector-envs 32]` steps TPACC-OnRamp-v0 (through `gym.make`,
with its wrappers) or the native vector env with seeded random actions, resetting at every
episode end and, every `reseed_every` episodes, with a new seed (a fresh road); it records per
window of steps the resident set size, the live Python objects and the step rate. Memory is
flat when the last windows hold what the first (after compilation and the first warm-ups) held.
"""

from __future__ import annotations

import dataclasses
import gc
import os
import statistics
import sys
import time

import numpy as np

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_mib() -> float:
    """Resident set size of this process now, MiB (from /proc/self/statm; peak RSS where
    /proc does not exist)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * _PAGE / 2**20
    except OSError:
        import resource

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss     # KiB; bytes on macOS
        return peak / (2**20 if sys.platform == "darwin" else 1024)


@dataclasses.dataclass(frozen=True)
class Window:
    """One window of a soak run: env steps done at its end; its rate (env steps/s), the mean
    vehicles on the road (per sub-env) and the vehicle-updates per second (M/s) they imply; at
    its end the RSS (MiB), the live objects the garbage collector tracks and the interpreter's
    allocated memory blocks (these count numpy array objects too, which gc does not track);
    the episodes ended in it."""

    steps: int
    steps_per_s: float
    vehicles: float
    vehicle_updates_m_per_s: float
    rss_mib: float
    objects: int
    blocks: int
    episodes: int


# Calls between two samples of the vehicles on the road.
SAMPLE_EVERY = 10


def _single(config: dict, seed: int, reseed_every: int):
    """A step function for the single env: (n) -> (episodes ended in n steps, mean vehicles on
    the road)."""
    import gymnasium as gym

    env = gym.make("TPACC-OnRamp-v0", config=config)
    env.reset(seed=seed)
    count = env.unwrapped.sim.state.count         # preallocated: the same array all along
    rng = np.random.default_rng(seed)
    episodes = [0]

    def run(n: int) -> tuple[int, float]:
        ended, vehicles = 0, []
        actions = rng.uniform(-1.0, 1.0, (n, 1)).astype(np.float32)
        for k, a in enumerate(actions):
            _, _, term, trunc, _ = env.step(a)
            if k % SAMPLE_EVERY == 0:
                vehicles.append(int(count.sum()))
            if term or trunc:
                ended += 1
                episodes[0] += 1
                fresh = reseed_every and episodes[0] % reseed_every == 0
                env.reset(seed=seed + episodes[0] if fresh else None)
        return ended, float(np.mean(vehicles))

    return run, 1, env


def _vector(config: dict, seed: int, num_envs: int):
    """A step function for the native vector env (sub-envs reset themselves): (n) -> (episodes
    ended, mean vehicles on the road per sub-env)."""
    from tpacc_gym.envs.vector_env import TPACCOnRampVectorEnv

    env = TPACCOnRampVectorEnv(num_envs, config=config)
    env.reset(seed=seed)
    count = env.sim.state.count
    rng = np.random.default_rng(seed)

    def run(n: int) -> tuple[int, float]:
        ended, vehicles = 0, []
        for k in range(n // num_envs):
            a = rng.uniform(-1.0, 1.0, (num_envs, 1)).astype(np.float32)
            _, _, term, trunc, _ = env.step(a)
            ended += int(np.count_nonzero(term | trunc))
            if k % SAMPLE_EVERY == 0:
                vehicles.append(int(count.sum()) / num_envs)
        return ended, float(np.mean(vehicles))

    return run, num_envs, env


# Env steps per record when `soak` is not given a window (at most `steps`).
DEFAULT_WINDOW = 50_000


def soak(steps: int = 1_000_000, window: int | None = None, vector_envs: int = 0,
         config: dict | None = None, seed: int = 0, reseed_every: int = 50,
         progress: bool | None = None) -> dict:
    """Run `steps` env steps in windows of `window` (default DEFAULT_WINDOW, or all of a
    shorter run); returns the windows and a summary.

    vector_envs: 0 for the single env (gym.make), else that many sub-envs of the native vector
    env (steps count env steps: num_envs per call; steps and window are rounded down to whole
    calls). reseed_every: single env only, every that
    many episodes reset with a new seed (0: never).
    """
    from tpacc_gym.core.params import check_number
    from tpacc_gym.progress import progress_bar

    check_number("soak", "vector_envs", vector_envs, 0, 4096, integer=True)
    check_number("soak", "steps", steps, max(1, vector_envs), 10**10, integer=True)
    if window is None:
        window = min(DEFAULT_WINDOW, steps)
    check_number("soak", "window", window, max(1, vector_envs), steps, integer=True)
    check_number("soak", "reseed_every", reseed_every, 0, 10**9, integer=True)
    config = dict(config or {})
    if vector_envs:
        run, per_call, env = _vector(config, seed, vector_envs)
    else:
        run, per_call, env = _single(config, seed, reseed_every)
    window = max(per_call, window - window % per_call)      # whole vector steps
    steps -= steps % per_call
    bar = progress_bar(steps, progress, "soak", "step", unit_scale=True)
    windows, done = [], 0
    try:
        while done < steps:
            n = min(window, steps - done)
            t0 = time.perf_counter()
            ended, vehicles = run(n)
            dt = time.perf_counter() - t0
            done += n
            gc.collect()
            windows.append(Window(done, round(n / dt, 1), round(vehicles, 1),
                                  round(n * vehicles / dt / 1e6, 3), round(rss_mib(), 1),
                                  len(gc.get_objects()), sys.getallocatedblocks(), ended))
            if bar is not None:
                bar.update(n)
    finally:
        env.close()
        if bar is not None:
            bar.close()
    return {"benchmark": "soak", "env": f"vector({vector_envs})" if vector_envs else "single",
            "config": config, "steps": done, "window": window, "seed": seed,
            "summary": summarise(windows),
            "windows": [dataclasses.asdict(w) for w in windows]}


def summarise(windows: list[Window]) -> dict:
    """RSS and live objects at the end of the first and last windows, and the median rate of
    the first and last quarter of the windows, in env steps and in vehicle-updates (a road with
    more vehicles steps more slowly) (the first window, with compilation and the
    first warm-up, and a last window shorter than the others are left out of the rates when
    there are more than two)."""
    sizes = np.diff([0] + [w.steps for w in windows])
    full = [w for w, n in zip(windows, sizes, strict=True)
            if len(windows) <= 2 or n >= windows[0].steps]
    timed = full[1:] if len(full) > 2 else full
    rates = [w.steps_per_s for w in timed]
    updates = [w.vehicle_updates_m_per_s for w in timed]
    q = max(1, len(rates) // 4)
    first, last = windows[0], windows[-1]
    return {
        "rss_start_mib": first.rss_mib, "rss_end_mib": last.rss_mib,
        "rss_max_mib": max(w.rss_mib for w in windows),
        "rss_growth_mib": round(last.rss_mib - first.rss_mib, 1),
        "objects_start": first.objects, "objects_end": last.objects,
        "blocks_start": first.blocks, "blocks_end": last.blocks,
        "rate_first_quarter": round(statistics.median(rates[:q]), 1),
        "rate_last_quarter": round(statistics.median(rates[-q:]), 1),
        "rate_ratio_last_to_first": round(statistics.median(rates[-q:]) /
                                          statistics.median(rates[:q]), 3),
        "vehicles_first_quarter": round(statistics.median([w.vehicles for w in timed[:q]]), 1),
        "vehicles_last_quarter": round(statistics.median([w.vehicles for w in timed[-q:]]), 1),
        "updates_ratio_last_to_first": round(statistics.median(updates[-q:]) /
                                             statistics.median(updates[:q]), 3),
        "episodes": sum(w.episodes for w in windows),
    }


def plot_soak(results: list[dict], path) -> None:
    """Against env steps, one line per soak result: RSS (MiB), env steps/s, vehicles on the
    road per (sub-)env and vehicle-updates per second (M/s)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("rss_mib", "resident memory, MiB"), ("steps_per_s", "env steps/s"),
              ("vehicles", "vehicles on the road\n(per env)"),
              ("vehicle_updates_m_per_s", "vehicle-updates/s, M"))
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 8), sharex=True)
    for res in results:
        ws = [w for w, prev in zip(res["windows"], [{"steps": 0}, *res["windows"]], strict=False)
              if w["steps"] - prev["steps"] >= res["window"]]      # not a short last window
        steps = [w["steps"] for w in ws]
        for ax, (key, _) in zip(axes, panels, strict=True):
            ax.plot(steps, [w[key] for w in ws], marker=".", label=res["env"])
    for ax, (_, label) in zip(axes, panels, strict=True):
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0)
    axes[-1].set_xlabel("env steps")
    axes[0].legend()
    axes[0].set_title("Soak: TPACC-OnRamp-v0 with resets, random actions (per window)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
