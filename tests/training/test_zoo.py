"""rl-zoo3 as users type it: `python -m rl_zoo3.train --algo ppo --env TPACC-OnRamp-v0
--gym-packages tpacc_gym` trains with the project's hyperparameters (tpacc_gym/zoo.py)."""

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")
yaml = pytest.importorskip("yaml")

from tpacc_gym.agents import load_policy  # noqa: E402

ROOT = Path(__file__).parents[2]
HOOKED = "tpacc_gym: TPACC-OnRamp-v0: hyperparameters"      # what tpacc_gym/zoo.py prints
# small enough for a test: 2 envs, one rollout of 64 steps each, no evaluation
FAST = ["-n", "128", "--eval-freq", "-1", "--num-threads", "1", "-params", "n_envs:2",
        "n_steps:64", "batch_size:64"]


def zoo_train(tmp_path, *extra):
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "TPACC-OnRamp-v0",
           "--gym-packages", "tpacc_gym", "-f", str(tmp_path / "logs"), *FAST, *extra]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    run = tmp_path / "logs" / "ppo" / "TPACC-OnRamp-v0_1"
    config = dict(yaml.unsafe_load((run / "TPACC-OnRamp-v0" / "config.yml").read_text()))
    return r.stdout, run, config


def test_rl_zoo3_as_typed_reads_the_project_hyperparameters(tmp_path):
    out, run, config = zoo_train(tmp_path)
    ours = yaml.safe_load((ROOT / "tpacc_gym" / "training" / "hyperparams" / "ppo.yml").read_text())
    ours = ours["TPACC-OnRamp-v0"]
    assert f"{HOOKED} from" in out and "tpacc_gym/training/hyperparams/ppo.yml" in out
    for key in ("learning_rate", "clip_range", "n_epochs", "env_kwargs", "policy_kwargs"):
        assert config[key] == ours[key], key
    assert config["n_steps"] == 64                      # -params still overrides
    policy = load_policy(run / "TPACC-OnRamp-v0.zip")   # the zoo's model drives our board
    assert policy.predict([[0.0] * policy.observation_space.shape[0]])[0].shape == (1, 1)


def test_a_conf_file_wins_over_the_project_hyperparameters(tmp_path):
    ours = yaml.safe_load((ROOT / "tpacc_gym" / "training" / "hyperparams" / "ppo.yml").read_text())
    mine = {"TPACC-OnRamp-v0": {**ours["TPACC-OnRamp-v0"], "learning_rate": 1e-5}}
    path = tmp_path / "mine.yml"
    path.write_text(yaml.safe_dump(mine))
    out, _, config = zoo_train(tmp_path, "--conf-file", str(path))
    assert HOOKED not in out and config["learning_rate"] == 1e-5


def test_the_hook_does_nothing_without_rl_zoo3_and_hooks_once():
    code = ("import sys, tpacc_gym, tpacc_gym.zoo as z; assert 'rl_zoo3' not in sys.modules; "
            "print(z.install())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.strip() == "False", r.stderr
    code = ("import rl_zoo3.exp_manager as e, tpacc_gym.zoo as z; "
            "f = e.ExperimentManager.read_hyperparameters; print(z.install(), "
            "e.ExperimentManager.read_hyperparameters is f)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.strip() == "True True", r.stderr   # hooked at `import tpacc_gym`, once
