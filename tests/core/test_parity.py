"""Fast path (numba) and plain-Python reference: identical integer states on the same noise."""

import os
import subprocess
import sys

import numpy as np
import pytest

from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.reference import ReferenceSimulation
from tpacc_gym.core.runner import snapshot
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.step import TRAFFIC_FIELDS


def assert_same_state(fast: dict, ref: dict, where: str) -> None:
    assert fast.keys() == ref.keys()
    for key in fast:
        assert np.array_equal(np.asarray(fast[key]), np.asarray(ref[key])), (
            f"{where}: '{key}' differs\nfast={fast[key]}\nref={ref[key]}")


def assert_same_traffic(fast: ControlledSimulator, ref: ReferenceSimulation, where: str) -> None:
    """The observation-period counts (safe-speed caps of every automated vehicle, overrides,
    entrance queues) of the fast path's recorders equal the reference's."""
    assert fast.recorders.traffic[0].tolist() == ref.traffic, (
        f"{where}: traffic counts {TRAFFIC_FIELDS} differ\nfast={fast.recorders.traffic[0]}"
        f"\nref={ref.traffic}")


def run_parity(scenario: Scenario, seed: int, steps: int, every: int) -> dict:
    """Advance both for `steps` steps, comparing every `every` steps; returns the last state."""
    fast = ControlledSimulator(scenario, [realisation_rng(seed, 0)], duration=steps)
    ref = ReferenceSimulation(scenario, realisation_rng(seed, 0))
    done = 0
    while done < steps:
        n = min(every, steps - done)
        fast.advance(n)
        ref.run(n)
        done += n
        assert_same_state(snapshot(fast, 0), ref.snapshot(), f"step {done}")
        assert_same_traffic(fast, ref, f"step {done}")
    return ref.snapshot()


def test_parity_on_ramp_with_merges_and_queues():
    """>= 1,000 steps of the paper's road at a strong on-ramp inflow: merges,
    a congested merge and an on-ramp queue all happen, and the states stay identical."""
    scenario = Scenario(q_in=2000, q_on=900, warmup=200)
    last = run_parity(scenario, seed=7, steps=1500, every=25)
    assert last["merges"] > 150
    assert last["queued"][1] > 0, "the on-ramp queue never formed"
    assert (last["main"][:, 1] < 1000).any(), "no congestion formed"


def test_parity_with_blocked_main_entrance():
    """A jam reaching the entrance of a short road: the main-road queue fills and drains."""
    from tpacc_gym.core.params import RoadParams

    road = RoadParams(length=2000.0, x_on=1000.0, merge_length=200.0, ramp_length=300.0)
    scenario = Scenario(q_in=2400, q_on=1500, road=road, warmup=0)
    fast = ControlledSimulator(scenario, [realisation_rng(11, 0)], duration=1200)
    ref = ReferenceSimulation(scenario, realisation_rng(11, 0))
    queued_main = 0
    for _ in range(60):
        fast.advance(20)
        ref.run(20)
        snap = ref.snapshot()
        assert_same_state(snapshot(fast, 0), snap, f"t={snap['t']}")
        assert_same_traffic(fast, ref, f"t={snap['t']}")
        queued_main = max(queued_main, int(snap["queued"][0]))
    assert queued_main > 0
    assert ref.traffic[TRAFFIC_FIELDS.index("queue_start_main")] >= 0


def test_kernels_run_unchanged_without_jit():
    """NUMBA_DISABLE_JIT=1 runs the same Python source: same states as the compiled kernels."""
    code = (
        "import numpy as np, sys; from tpacc_gym.core.params import RoadParams;"
        "from tpacc_gym.core.scenario import Scenario;"
        "from tpacc_gym.core.runner import BatchSimulator, snapshot;"
        "from tpacc_gym.core.noise import realisation_rng;"
        "road = RoadParams(length=1500.0, x_on=800.0, merge_length=200.0, ramp_length=300.0);"
        "sim = BatchSimulator(Scenario(q_in=2200, q_on=900, road=road, warmup=30),"
        " [realisation_rng(5, 0)], duration=200); sim.advance(200); s = snapshot(sim, 0);"
        "np.save(sys.argv[1], np.concatenate([s['main'].ravel(), s['ramp'].ravel(),"
        " s['entered'], s['queued'], [s['exited'], s['merges']]]))"
    )
    out = {}
    for flag in ("0", "1"):
        path = f"{os.environ.get('TMPDIR', '/tmp')}/tpacc_nojit_{flag}_{os.getpid()}.npy"
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag)
        subprocess.run([sys.executable, "-c", code, path], env=env, check=True, timeout=600)
        out[flag] = np.load(path)
        os.remove(path)
    assert out["0"].size > 20
    assert np.array_equal(out["0"], out["1"])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_parity_at_the_papers_flows(seed):
    """q_in = 2000, q_on = 320 veh/h, through the warm-up and 400 s of observation."""
    scenario = Scenario(q_in=2000, q_on=320)
    last = run_parity(scenario, seed=seed, steps=scenario.warmup_steps + 400, every=100)
    assert last["merges"] > 10


def controllers_with_extremes(seed: int):
    """Random requests including full throttle and full braking (m/s²)."""
    rng = np.random.default_rng(seed)

    def controller(obs):
        a = rng.uniform(-4.0, 4.0, obs.shape[0])
        a[rng.random(obs.shape[0]) < 0.2] = 9.0
        a[rng.random(obs.shape[0]) < 0.2] = -9.0
        return a

    return controller


@pytest.mark.parametrize("model", ["acc", "tpacc", "external"])
def test_parity_with_automated_vehicles(model):
    """Half of both inflows automated: same states, same observations of external vehicles."""
    from tpacc_gym.core.params import ACCParams, TPACCParams

    scenario = Scenario(q_in=2000, q_on=900, av_share=0.5, av_model=model, warmup=200,
                        acc=ACCParams(k2=0.3), tpacc=TPACCParams(k_dv=0.3, k2=0.3))
    fast = ControlledSimulator(scenario, [realisation_rng(7, 0)], duration=1300)
    ref = ReferenceSimulation(scenario, realisation_rng(7, 0))
    requests = controllers_with_extremes(1)
    for step in range(1500):
        if model == "external":
            obs, where = fast.external_observations()
            ref_obs = ref.external_observations()
            assert [int(w) for w in where[:, 3]] == [vid for vid, _, _ in ref_obs]
            assert np.array_equal(obs, np.array([row for _, _, row in ref_obs]).reshape(
                obs.shape)), f"observations differ at step {step}"
            accel = requests(obs)
            fast.set_external_accelerations(accel)
            ref.set_external_accelerations(
                {int(vid): float(a) for vid, a in zip(where[:, 3], accel, strict=True)})
        fast.advance(1)
        ref.step()
        if step % 25 == 24:
            assert_same_state(snapshot(fast, 0), ref.snapshot(), f"step {step + 1}")
            assert_same_traffic(fast, ref, f"step {step + 1}")
    last = ref.snapshot()
    assert (last["main"][:, 3] > 0).sum() > 50
    assert last["merges"] > 100
    steps, capped = ref.traffic[0], ref.traffic[1]
    assert steps > 10_000 and capped > 0           # ACC and TPACC are capped too, and counted
    if model == "external":
        assert last["capped"] > 0
        assert ref.traffic[TRAFFIC_FIELDS.index("av_floored")] > 0   # the S1 floor ran too


def test_a_realisation_reset_mid_batch_runs_like_a_fresh_one():
    """Per-realisation reset (vector envs): realisation 1 restarted with a new generator
    equals realisation 0 of a fresh simulator with that generator; the others go on untouched."""
    sc = Scenario(q_in=2000, q_on=600, av_share=0.3, av_model="acc", warmup=100)
    batch = ControlledSimulator(sc, [realisation_rng(1, i) for i in range(3)], duration=600)
    batch.advance(250)
    other = ControlledSimulator(sc, [realisation_rng(1, i) for i in range(3)], duration=600)
    other.advance(250)
    batch.reset_realisation(1, realisation_rng(42, 0))
    only_1 = np.array([False, True, False])
    batch.advance(120, only_1)
    fresh = ControlledSimulator(sc, [realisation_rng(42, 0)], duration=600)
    fresh.advance(120)
    for key, value in snapshot(fresh, 0).items():
        assert np.array_equal(value, snapshot(batch, 1)[key]), key
    assert np.array_equal(fresh.recorders.traffic[0], batch.recorders.traffic[1])
    for b in (0, 2):                                   # not advanced: unchanged
        for key, value in snapshot(other, b).items():
            assert np.array_equal(value, snapshot(batch, b)[key]), (b, key)


def test_a_saved_realisation_restored_elsewhere_runs_as_the_original():
    """save_realisation/restore_realisation (the env's warm snapshots): a copy put into another
    slot of another simulator runs exactly as the original does with the same new generator."""
    sc = Scenario(q_in=2000, q_on=600, av_share=0.3, av_model="tpacc", warmup=100)
    original = ControlledSimulator(sc, [realisation_rng(3, i) for i in range(2)], duration=600)
    original.advance(250)
    saved = original.save_realisation(0)
    copy = ControlledSimulator(sc, [realisation_rng(4, i) for i in range(3)], duration=600)
    copy.advance(100)
    copy.restore_realisation(2, saved, realisation_rng(7, 0))
    original.noise.replace(0, realisation_rng(7, 0))
    original.advance(120)
    copy.advance(120, np.array([False, False, True]))
    for key, value in snapshot(original, 0).items():
        assert np.array_equal(value, snapshot(copy, 2)[key]), key
    assert np.array_equal(original.recorders.traffic[0], copy.recorders.traffic[2])
    assert snapshot(copy, 2)["t"] == 370 and snapshot(copy, 0)["t"] == 100
