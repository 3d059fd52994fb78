"""Digests (sha256) of seeded results, for determinism checks across processes and builds.

    python tests/reliability/digests.py      # prints {"name": "hexdigest", ..., "_numba": ...}

Each digest covers the integer state or the exact floats of one kind of result: a simulation
(final state, speed map, detector series), P(B) runs, a sweep task's rows, an env episode
(observations, rewards, infos) and a vector env run. `_numba` tells how the kernels were built
(cache hits and misses of the step kernel), so a caller can check that a run really used a cold
cache, a warm one or none.
"""

from __future__ import annotations

import hashlib
import json
import sys

import numpy as np


def _sha(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(str(p.dtype).encode() + str(p.shape).encode())
            h.update(np.ascontiguousarray(p).tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:20]


ROAD = {"length": 4000.0, "x_on": 3000.0}
# The envs' road: the short one with a short warm-up, as the other results (the default 15 km
# road and its 800 s warm-up per fresh road made the env digests 40 s of the run without numba).
# Its egos start 200-1000 m before the merge and leave the road within an episode, so the
# episodes below end by termination as well as truncation and are reset with and without seeds.
ENV_ROAD = {"road": ROAD, "warmup": 100}


def simulation() -> str:
    import tpacc_gym as tg

    sc = tg.Scenario(q_in=2000, q_on=800, av_share=0.3, av_model="tpacc",
                     road=tg.RoadParams(**ROAD), warmup=100)
    r = tg.simulate(sc, duration=300, seed=3, progress=False)
    fs = r.final_state
    return _sha(fs["main"], fs["ramp"], fs["entered"], fs["queued"], r.speed_map,
                r.detector_flow, r.detector_speed, r.breakdown)


def probability() -> str:
    import tpacc_gym as tg

    sc = tg.Scenario(q_in=2000, q_on=900, road=tg.RoadParams(**ROAD), warmup=100)
    est = tg.breakdown_probability(sc, runs=4, duration=300, seed=1, progress=False)
    return _sha(est.breakdowns, est.breakdown_times)


def sweep_task() -> str:
    import tpacc_gym as tg
    from tpacc_gym.experiments.tasks import Task, run_task
    from tpacc_gym.metrics.breakdown import DEFAULT_CRITERION

    sc = tg.Scenario(q_in=2000, q_on=900, av_share=0.2, av_model="acc",
                     road=tg.RoadParams(**ROAD), warmup=100)
    rows = run_task(Task(curve="c", flow_index=0, scenario=sc, seed_key=12345, runs=(0, 3, 5),
                         duration=300, criterion=DEFAULT_CRITERION))
    return _sha(rows)


def env_episode() -> str:
    import gymnasium as gym

    import tpacc_gym  # noqa: F401

    env = gym.make("TPACC-OnRamp-v0", config={"q_on": 600.0, "max_steps": 70,
                                              "follower": True, "frames": 2, **ENV_ROAD})
    rng = np.random.default_rng(7)
    obs, info = env.reset(seed=5)
    parts = [obs, info["traffic_t"]]
    for k in range(250):
        obs, reward, term, trunc, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        parts += [obs, reward, sorted(info["rewards"].items()), info["safety_interventions"],
                  info["t"]]
        if term or trunc:
            obs, info = env.reset(seed=5 + k if k % 2 else None)
            parts.append(obs)
    return _sha(*parts)


def vector_env() -> str:
    from tpacc_gym.envs.vector_env import TPACCOnRampVectorEnv

    env = TPACCOnRampVectorEnv(3, config={"q_on": 600.0, "max_steps": 100, **ENV_ROAD})
    rng = np.random.default_rng(8)
    obs, _ = env.reset(seed=11)
    parts = [obs]
    for _ in range(150):
        obs, rewards, terms, truncs, _ = env.step(rng.uniform(-1, 1, (3, 1)).astype(np.float32))
        parts += [obs, rewards, terms, truncs]
    return _sha(*parts)


DIGESTS = {"simulation": simulation, "probability": probability, "sweep_task": sweep_task,
           "env_episode": env_episode, "vector_env": vector_env}


def numba_build() -> dict:
    """How the step kernel was built in this process: jit on or off, cache hits and misses."""
    from numba import config

    from tpacc_gym.core.step import advance

    if config.DISABLE_JIT or not hasattr(advance, "stats"):
        return {"jit": False, "cache_hits": 0, "cache_misses": 0}
    stats = advance.stats
    return {"jit": True, "cache_hits": sum(stats.cache_hits.values()),
            "cache_misses": sum(stats.cache_misses.values())}


def all_digests() -> dict:
    out = {name: f() for name, f in DIGESTS.items()}
    out["_numba"] = numba_build()
    return out


if __name__ == "__main__":
    json.dump(all_digests(), sys.stdout)
    print()
