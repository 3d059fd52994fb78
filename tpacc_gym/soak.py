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
    """One window of a soak run: env steps done at its end, its rate (env steps/s), at its end
    the RSS (MiB), the live objects the garbage collector tracks and the interpreter's allocated
    memory blocks (these count numpy array objects too, which gc does not track), and the
    episodes ended in it."""

    steps: int
    steps_per_s: float
    rss_mib: float
    objects: int
    blocks: int
    episodes: int


def _single(config: dict, seed: int, reseed_every: int):
    """A step function for the single env: (n) -> episodes ended in n steps."""
    import gymnasium as gym

    env = gym.make("TPACC-OnRamp-v0", config=config)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    episodes = [0]

    def run(n: int) -> int:
        ended = 0
        actions = rng.uniform(-1.0, 1.0, (n, 1)).astype(np.float32)
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                ended += 1
                episodes[0] += 1
                fresh = reseed_every and episodes[0] % reseed_every == 0
                env.reset(seed=seed + episodes[0] if fresh else None)
        return ended

    return run, 1, env


def _vector(config: dict, seed: int, num_envs: int):
    """A step function for the native vector env (sub-envs reset themselves)."""
    from tpacc_gym.envs.vector_env import TPACCOnRampVectorEnv

    env = TPACCOnRampVectorEnv(num_envs, config=config)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)

    def run(n: int) -> int:
        ended = 0
        for _ in range(n // num_envs):
            a = rng.uniform(-1.0, 1.0, (num_envs, 1)).astype(np.float32)
            _, _, term, trunc, _ = env.step(a)
            ended += int(np.count_nonzero(term | trunc))
        return ended

    return run, num_envs, env


def soak(steps: int = 1_000_000, window: int = 50_000, vector_envs: int = 0,
         config: dict | None = None, seed: int = 0, reseed_every: int = 50,
         progress: bool | None = None) -> dict:
    """Run `steps` env steps in windows of `window`; returns the windows and a summary.

    vector_envs: 0 for the single env (gym.make), else that many sub-envs of the native vector
    env (steps count env steps: num_envs per call; steps and window are rounded down to whole
    calls). reseed_every: single env only, every that
    many episodes reset with a new seed (0: never).
    """
    from tpacc_gym.core.params import check_number
    from tpacc_gym.progress import progress_bar

    check_number("soak", "vector_envs", vector_envs, 0, 4096, integer=True)
    check_number("soak", "steps", steps, max(1, vector_envs), 10**10, integer=True)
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
            ended = run(n)
            dt = time.perf_counter() - t0
            done += n
            gc.collect()
            windows.append(Window(done, round(n / dt, 1), round(rss_mib(), 1),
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
    the first and last quarter of the windows (the first window, with compilation and the
    first warm-up, and a last window shorter than the others are left out of the rates when
    there are more than two)."""
    sizes = np.diff([0] + [w.steps for w in windows])
    full = [w for w, n in zip(windows, sizes, strict=True)
            if len(windows) <= 2 or n >= windows[0].steps]
    rates = [w.steps_per_s for w in (full[1:] if len(full) > 2 else full)]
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
        "episodes": sum(w.episodes for w in windows),
    }


def plot_soak(results: list[dict], path) -> None:
    """RSS (MiB) and step rate against env steps, one line per soak result."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_m, ax_r) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for res in results:
        steps = [w["steps"] for w in res["windows"]]
        ax_m.plot(steps, [w["rss_mib"] for w in res["windows"]], marker=".", label=res["env"])
        ax_r.plot(steps, [w["steps_per_s"] for w in res["windows"]], marker=".",
                  label=res["env"])
    ax_m.set_ylabel("resident memory, MiB")
    ax_m.set_ylim(bottom=0)
    ax_r.set_ylabel("env steps/s (window)")
    ax_r.set_ylim(bottom=0)
    ax_r.set_xlabel("env steps")
    ax_m.legend()
    ax_m.set_title("Soak: TPACC-OnRamp-v0 with resets, random actions")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
