"""Determinism: the same seed gives the same results in a spawned subprocess, with a cold, warm
or no numba cache, with numba off, and at any batch size (realisations, sub-envs, sweep chunks)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import tpacc_gym as tg
from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.runner import snapshot
from tpacc_gym.envs.vector_env import TPACCOnRampVectorEnv
from tpacc_gym.experiments import Curve, SweepSpec, run_sweep

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import digests  # noqa: E402

ROAD = tg.RoadParams(length=4000.0, x_on=3000.0)


def digests_in_subprocess(**env) -> dict:
    """The digests computed by a fresh interpreter with `env` added to the environment."""
    proc = subprocess.run([sys.executable, str(HERE / "digests.py")], capture_output=True,
                          text=True, env={**os.environ, **env}, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def without_build(d: dict) -> dict:
    return {k: v for k, v in d.items() if k != "_numba"}


CACHES_OF_KERNELS = """
import importlib, json, pkgutil
import numba
import tpacc_gym.control, tpacc_gym.core
kinds = set()
for package in (tpacc_gym.core, tpacc_gym.control):
    for info in pkgutil.iter_modules(package.__path__, package.__name__ + "."):
        module = importlib.import_module(info.name)
        for obj in vars(module).values():
            if isinstance(obj, numba.core.registry.CPUDispatcher):
                kinds.add(type(obj._cache).__name__)
print(json.dumps(sorted(kinds)))
"""


def kernel_caches(**env) -> list[str]:
    """The kinds of cache (numba's class names) of every kernel in core/ and control/, in a
    fresh interpreter with `env` added to the environment (nothing is compiled)."""
    proc = subprocess.run([sys.executable, "-c", CACHES_OF_KERNELS], capture_output=True,
                          text=True, env={**os.environ, **env}, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def test_same_results_in_subprocesses_with_cold_warm_or_no_numba_cache_and_without_numba(
        tmp_path):
    """A cold cache (compiling and writing it), the warm cache and numba off give this
    process's digests. With the cache off (TPACC_GYM_NUMBA_CACHE=0) every kernel has numba's
    NullCache: it compiles as the cold run does and writes nothing (checked without paying for
    a second compilation of every kernel)."""
    here = without_build(digests.all_digests())
    cache = tmp_path / "cache"
    with ThreadPoolExecutor(2) as pool:                 # the compiling run beside numba off
        cold = pool.submit(digests_in_subprocess, NUMBA_CACHE_DIR=str(cache))
        no_jit = pool.submit(digests_in_subprocess, NUMBA_DISABLE_JIT="1")
        cold, no_jit = cold.result(), no_jit.result()
    warm = digests_in_subprocess(NUMBA_CACHE_DIR=str(cache))
    assert cold["_numba"]["cache_misses"] > 0 and cold["_numba"]["cache_hits"] == 0
    assert list(cache.rglob("*.nbi")), "the cold run wrote no cache"
    assert warm["_numba"]["cache_hits"] > 0 and warm["_numba"]["cache_misses"] == 0
    assert no_jit["_numba"]["jit"] is False
    for name, other in (("cold cache", cold), ("warm cache", warm), ("numba off", no_jit)):
        assert without_build(other) == here, f"{name} differs from this process"
    assert kernel_caches(TPACC_GYM_NUMBA_CACHE="0") == ["NullCache"]
    assert kernel_caches() == ["FunctionCache"]


def test_a_realisation_is_the_same_alone_or_in_a_batch_of_five():
    sc = tg.Scenario(q_in=2000, q_on=900, av_share=0.3, av_model="tpacc", road=ROAD,
                     warmup=100)
    batch = ControlledSimulator(sc, [realisation_rng(4, i) for i in range(5)], duration=600)
    alone = ControlledSimulator(sc, [realisation_rng(4, 3)], duration=600)
    for _ in range(14):
        batch.advance(50)
        alone.advance(50)
        a, b = snapshot(batch, 3), snapshot(alone, 0)
        for key in a:
            assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key


def test_externally_driven_realisations_do_not_depend_on_their_batch():
    sc = tg.Scenario(q_in=2000, q_on=900, av_share=0.3, av_model="external", road=ROAD,
                     warmup=100)

    def controller(rows):                              # a batched law, row by row
        return np.clip(0.5 * rows[:, 3] - 0.1 * (rows[:, 0] - 20.0), -3.0, 3.0)

    batch = ControlledSimulator(sc, [realisation_rng(2, i) for i in range(4)], duration=400)
    alone = ControlledSimulator(sc, [realisation_rng(2, 1)], duration=400)
    batch.run(controller=controller)
    alone.run(controller=controller)
    a, b = snapshot(batch, 1), snapshot(alone, 0)
    for key in a:
        assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key


def test_breakdown_probability_runs_do_not_depend_on_how_many_are_run():
    sc = tg.Scenario(q_in=2000, q_on=900, road=ROAD, warmup=100)
    many = tg.breakdown_probability(sc, runs=8, duration=900, seed=6, progress=False)
    few = tg.breakdown_probability(sc, runs=3, duration=900, seed=6, progress=False)
    np.testing.assert_array_equal(many.breakdown_times[:3], few.breakdown_times)


def test_a_sub_env_is_the_same_in_a_vector_env_of_one_or_of_three():
    cfg = {"q_on": 600.0, "max_steps": 80}
    three, one = TPACCOnRampVectorEnv(3, config=cfg), TPACCOnRampVectorEnv(1, config=cfg)
    obs3, _ = three.reset(seed=[20, 21, 22])
    obs1, _ = one.reset(seed=21)
    rng = np.random.default_rng(0)
    for _ in range(300):                               # several autoresets
        np.testing.assert_array_equal(obs3[1], obs1[0])
        a = rng.uniform(-1, 1, (3, 1)).astype(np.float32)
        obs3, r3, *_ = three.step(a)
        obs1, r1, *_ = one.step(a[1:2])
        assert r3[1] == r1[0]


@pytest.mark.parametrize("chunk", [1, 7])
def test_sweep_tables_do_not_depend_on_the_task_size(tmp_path, chunk):
    curves = (Curve("h", tg.Scenario(q_in=2000, road=ROAD, warmup=100), "q_on", (500.0, 900.0)),)
    base = run_sweep(SweepSpec(curves=curves, runs=7, duration=600, chunk=3), tmp_path / "a",
                     workers=1, progress=False)
    other = run_sweep(SweepSpec(curves=curves, runs=7, duration=600, chunk=chunk),
                      tmp_path / "b", workers=1, progress=False)
    assert other.runs == base.runs and other.summary == base.summary
