"""RLlib on the fleet env (tpacc_gym/training/rllib_fleet.py): the MultiAgentEnv adapter ends
episodes
when the road's does, a few PPO iterations with one shared module run, and the exported actor
is the module's deterministic action, loadable by tpacc_gym.agents.load_policy."""

import json

import numpy as np
import pytest

pytest.importorskip("ray.rllib")
torch = pytest.importorskip("torch")

from tpacc_gym.agents import load_policy  # noqa: E402
from tpacc_gym.training.rllib_fleet import SHARED, multi_agent_env_class, ppo_config, run_iterations  # noqa: E402


def test_the_adapter_ends_the_episode_with_the_road():
    env = multi_agent_env_class()({"preset": "20pct", "max_steps": 40})
    obs, _ = env.reset(seed=3)
    steps, seen = 0, set(obs)
    while True:
        obs, rewards, terms, truncs, _ = env.step({a: np.zeros(1, np.float32)
                                                   for a in env.agents})
        steps += 1
        seen |= set(obs)
        assert set(rewards) == set(obs) and "__all__" in terms and "__all__" in truncs
        assert seen <= set(env.observation_spaces)           # every agent has its space
        if truncs["__all__"] or terms["__all__"]:
            break
        assert env.agents and steps < 40
    assert steps == 40 and not env.agents and truncs["__all__"] and not terms["__all__"]


def test_a_few_iterations_train_one_shared_module_and_export_its_actor(tmp_path):
    import ray

    out = tmp_path / "run"
    out.mkdir()
    ray.init(include_dashboard=False, log_to_driver=False, num_cpus=1)
    try:
        algo = ppo_config(max_steps=30, batch=60, seed=0).build_algo()
        rows = run_iterations(algo, out, 2)
        module = algo.get_module(SHARED)
        obs = np.random.default_rng(0).normal(size=(64, 17)).astype(np.float32)
        with torch.no_grad():
            mean = module.forward_inference({"obs": torch.from_numpy(obs)})[
                "action_dist_inputs"][:, :1].numpy()
        algo.stop()
    finally:
        ray.shutdown()
    assert [r["iteration"] for r in rows] == [1, 2]
    assert rows[1]["agent_steps"] > rows[0]["agent_steps"] > rows[0]["env_steps"] > 0
    assert json.loads((out / "progress.json").read_text()) == rows
    assert (out / "checkpoint").is_dir()
    # the exported actor is the module's deterministic action (the Gaussian's mean, clipped)
    policy = load_policy(out / "policy.npz")
    np.testing.assert_allclose(policy.predict(obs)[0], np.clip(mean, -1, 1), atol=1e-5)


def test_bad_input_is_refused_before_ray_starts(tmp_path, capsys):
    from tpacc_gym.training.rllib_fleet import main

    assert main(["--out", str(tmp_path / "x"), "--iterations", "0"]) == 2
    assert "iterations = 0 is outside the allowed range" in capsys.readouterr().err
    (tmp_path / "y").mkdir()
    (tmp_path / "y" / "progress.json").write_text("[]")
    assert main(["--out", str(tmp_path / "y"), "--iterations", "1"]) == 2
    assert "already holds an RLlib run" in capsys.readouterr().err
