"""Training smoke runs (a few hundred steps per algorithm: save, load, evaluate), resume, and
the errors raised before any training starts."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from tpacc_gym.agents import load_policy  # noqa: E402
from tpacc_gym.training.config import TrainConfig, load_hyperparams  # noqa: E402
from tpacc_gym.training.eval_runs import Settings, make_agent, run_env, run_string_stability  # noqa: E402
from tpacc_gym.training.train import prepare, train  # noqa: E402

ROOT = Path(__file__).parents[2]
SMALL = {"n_envs": 2, "policy_kwargs": "dict(net_arch=[16])"}
# The quick board of runs that evaluate only at their end: one short realisation per point.
QUICK = {"eval_every": 10**8, "eval_runs": 1, "eval_duration": 120}


def small_file(tmp_path, algo, **extra):
    import yaml

    hp = load_hyperparams(ROOT / "tpacc_gym" / "training" / "hyperparams" / f"{algo}.yml", algo)
    hp.pop("policy_kwargs")
    hp = {**hp, **SMALL, **extra}
    if algo == "ppo":
        hp.update(n_steps=64, batch_size=64, n_epochs=1)
    else:
        hp.update(learning_starts=50, buffer_size=2000, batch_size=32)
    path = tmp_path / f"{algo}.yml"
    path.write_text(yaml.safe_dump({"TPACC-OnRamp-v0": hp}))
    return path


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_each_algorithm_trains_saves_loads_and_evaluates(tmp_path, algo):
    cfg = TrainConfig(algo=algo, out=tmp_path / "run", total_timesteps=256,
                      hyperparams_file=small_file(tmp_path, algo), checkpoint_every=128,
                      eval_every=128, eval_runs=1, eval_duration=120)
    result = train(cfg, progress=False)
    assert result["timesteps"] >= 256 and result["steps_per_s"] > 0
    for name in ("config.json", "final_model.zip", "best_model.zip", "train.json"):
        assert (tmp_path / "run" / name).exists(), name
    assert list((tmp_path / "run" / "tb").rglob("events.out.tfevents*"))
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["commit"] and config["seed"] == 0 and config["env_config"]["q_on"] == 600.0
    policy = load_policy(tmp_path / "run" / "final_model.zip")
    agent = make_agent(str(tmp_path / "run" / "final_model.zip"))
    quick = Settings(env_seeds=2, platoon=2)
    assert run_env(agent, quick)["episodes"] == 2
    assert run_string_stability(agent, quick)["gain"] >= 0
    assert policy.predict(policy.observation_space.sample()[None])[0].shape == (1, 1)


def fleet_file(tmp_path, **extra):
    import yaml

    hp = {"policy": "MlpPolicy", "n_steps": 16, "batch_size": 32, "n_epochs": 1,
          "policy_kwargs": "dict(net_arch=[16], log_std_init=-2.0)",
          "env_kwargs": {"n_roads": 1, "slots_per_road": 4,
                         "config": {"preset": "2pct", "max_steps": 100}}, **extra}
    path = tmp_path / "ppo_fleet.yml"
    path.write_text(yaml.safe_dump({"TPACC-Fleet-v0": hp}))
    return path


@pytest.mark.parametrize("variant", ["plain", "residual", "clone"])
def test_fleet_runs_record_real_steps_and_pick_the_best_by_the_verdict(tmp_path, variant,
                                                                         monkeypatch):
    """The fleet env trains (as itself, as a residual correction, from a clone of TPACC); the
    quick board judges the final model against the four references; train.json counts the
    real AV-steps beside the slot-steps; a residual run's models load as residual policies."""
    import tpacc_gym.training.train as train_module

    monkeypatch.setattr(train_module, "CLONE_WARMUP", 64)
    out = tmp_path / "run"
    cfg = TrainConfig(algo="ppo", out=out, total_timesteps=128, env="fleet",
                      hyperparams_file=fleet_file(tmp_path), checkpoint_every=64,
                      eval_every=10**6, eval_runs=1, eval_duration=120,
                      residual=0.25 if variant == "residual" else 0.0,
                      clone="tpacc-kdv-0.6" if variant == "clone" else None,
                      clone_samples=1000)
    result = train(cfg, progress=False)
    assert result["timesteps"] >= 128 and result["env"] == "fleet"
    assert 0 < result["agent_steps"] <= result["timesteps"] and 0 <= result["env_share"] < 1
    best = json.loads((out / "best.json").read_text())
    assert set(best["verdicts"]) == {"human", "acc-k2-0.3", "acc-k2-0.6", "tpacc-kdv-0.6"}
    history = json.loads((out / "eval_history.json").read_text())
    # the policy before training (step 0), then the final model: the best is one of them
    assert [r["timesteps"] for r in history] == [0, result["timesteps"]]
    assert history[0]["agent_steps"] == 0 and history[-1]["agent_steps"] == result[
        "agent_steps"]
    assert best in history and len(best["key"]) == 3
    refs = json.loads((out / "quick_references.json").read_text())
    assert refs["board"]["runs"] == 1 and set(refs["references"]) == set(best["verdicts"])
    policy = load_policy(out / "best_model.zip")
    config = json.loads((out / "config.json").read_text())
    if variant == "residual":
        assert type(policy).__name__ == "ResidualPolicy" and policy.scale == 0.25
        assert (out / "residual.json").exists()
    else:
        assert type(policy).__name__ == "SB3Policy" and not (out / "residual.json").exists()
    if variant == "clone":
        assert config["clone"]["teacher"] == "tpacc-kdv-0.6" and config["clone"]["mse"] >= 0
    else:
        assert config["clone"] is None


def test_resume_continues_the_step_counter(tmp_path):
    hp = small_file(tmp_path, "sac")
    out = tmp_path / "run"
    train(TrainConfig(algo="sac", out=out, total_timesteps=200, hyperparams_file=hp,
                      checkpoint_every=100, **QUICK), progress=False)
    ckpts = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert "model_200_steps.zip" in ckpts and "model_replay_buffer_200_steps.pkl" in ckpts
    result = train(TrainConfig(algo="sac", out=out, total_timesteps=400, hyperparams_file=hp,
                               checkpoint_every=100, resume=True, **QUICK),
                   progress=False)
    assert result["timesteps"] == 400
    with pytest.raises(FileExistsError, match="--resume"):
        prepare(TrainConfig(algo="sac", out=out, hyperparams_file=hp))
    buffer = out / "checkpoints" / "model_replay_buffer_400_steps.pkl"
    buffer.write_bytes(buffer.read_bytes()[:1000])          # cut short: the model zip is whole
    from tpacc_gym.files import DamagedFileError

    with pytest.raises(DamagedFileError, match=f"{buffer} .*could not be loaded.*previous one"):
        train(TrainConfig(algo="sac", out=out, total_timesteps=600, hyperparams_file=hp,
                          checkpoint_every=100, resume=True, **QUICK), progress=False)


def test_bad_input_fails_before_training(tmp_path):
    with pytest.raises(ValueError, match="algo = 'dqn'"):
        TrainConfig(algo="dqn", out=tmp_path)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        prepare(TrainConfig(algo="ppo", out=tmp_path / "empty", resume=True))
    bad = tmp_path / "bad.yml"
    bad.write_text("TPACC-OnRamp-v0:\n  n_envs: [4\n")
    with pytest.raises(ValueError, match="bad.yml is not valid YAML"):
        prepare(TrainConfig(algo="ppo", out=tmp_path / "a", hyperparams_file=bad))
    bad.write_text("TPACC-OnRamp-v0:\n  n_env: 4\n")
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['n_env'\]"):
        prepare(TrainConfig(algo="ppo", out=tmp_path / "a", hyperparams_file=bad))
    bad.write_text("CartPole-v1:\n  n_envs: 4\n")
    with pytest.raises(ValueError, match="must map 'TPACC-OnRamp-v0'"):
        prepare(TrainConfig(algo="ppo", out=tmp_path / "a", hyperparams_file=bad))
    with pytest.raises(ValueError, match="reward_weights.*'speedy'"):
        prepare(TrainConfig(algo="ppo", out=tmp_path / "a", reward_weights={"speedy": 1}))
    out = subprocess.run([sys.executable, "-m", "tpacc_gym.training.train", "--algo",
                          "a2c", "--out", str(tmp_path / "b")], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 2 and "'a2c' is not one of" in out.stderr
    assert not (tmp_path / "b").exists()


def test_ctrl_c_saves_the_model_and_a_checkpoint_to_resume_from(tmp_path):
    import signal
    import time

    hp = small_file(tmp_path, "ppo")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "tpacc_gym.training.train", "--algo", "ppo", "--out",
           str(out), "--steps", "10000000", "--hyperparams", str(hp), "--eval-every",
           "100000000", "--checkpoint-every", "128", "--eval-runs", "1", "--eval-duration", "120"]
    # a shell without job control starts background jobs with SIGINT ignored, and the child
    # would inherit that: give it the default disposition so Python installs its handler
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 300
    # interrupt once steps are being taken (a first checkpoint exists), not during numba's
    # first compilation, which can take longer than any fixed wait on a busy machine
    while not list(out.glob("checkpoints/model_*_steps.zip")) and time.time() < deadline:
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert "interrupted at" in err, err
    assert (out / "interrupted_model.zip").exists()
    result = json.loads((out / "train.json").read_text())
    assert result["interrupted"] and result["timesteps"] > 0
    done = result["timesteps"]
    resumed = subprocess.run([*cmd[:8], str(done + 128), *cmd[9:], "--resume"],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads((out / "train.json").read_text())["timesteps"] >= done + 128


def adam_steps(model) -> int:
    """Gradient steps the policy's Adam optimizer has taken (its per-parameter step count)."""
    return int(model.policy.optimizer.state_dict()["state"][0]["step"])


def test_a_killed_run_resumes_its_step_counter_and_optimizer_state(tmp_path):
    """SIGKILL (no chance to save anything) after a checkpoint, then --resume to the same total.
    PPO here: rollouts of n_steps · n_envs = 128 env steps, each trained with 128 / batch 64 ·
    1 epoch = 2 Adam steps. SB3 writes a checkpoint during the rollout's last env step, before
    that rollout is trained on, so the checkpoint after N steps holds 2 (N/128 − 1) Adam steps,
    and the resumed run adds 2 per rollout from N to the total."""
    import signal
    import time

    from stable_baselines3 import PPO

    from tpacc_gym.training.config import latest_checkpoint

    hp = small_file(tmp_path, "ppo")
    out, total, rollout = tmp_path / "run", 1536, 128
    cmd = [sys.executable, "-m", "tpacc_gym.training.train", "--algo", "ppo", "--out",
           str(out), "--steps", str(total), "--hyperparams", str(hp), "--checkpoint-every",
           str(rollout), "--eval-every", "100000000", "--eval-runs", "1", "--eval-duration", "120"]
    log = tmp_path / "stderr.txt"
    with open(log, "w") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
    deadline = time.time() + 300                      # a cold numba cache and torch import
    try:
        while not (out / "checkpoints" / "model_256_steps.zip").exists():
            assert proc.poll() is None, log.read_text()
            assert time.time() < deadline, "no checkpoint within 300 s"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=60) == -signal.SIGKILL
    finally:
        proc.kill()
    assert not (out / "train.json").exists() and not (out / "final_model.zip").exists()
    checkpoint = latest_checkpoint(out)                 # a save cut by the kill is a *.tmp
    done = int(checkpoint.name.split("_")[1])
    assert 256 <= done < total
    saved = adam_steps(PPO.load(checkpoint, device="cpu"))
    assert saved == 2 * (done // rollout - 1) > 0

    result = train(TrainConfig(algo="ppo", out=out, total_timesteps=total,
                               hyperparams_file=hp, checkpoint_every=rollout,
                               resume=True, **QUICK), progress=False)
    resumed = json.loads((out / "config_resume.json").read_text())
    assert resumed["checkpoint"] == str(checkpoint)
    assert result["timesteps"] == total == json.loads((out / "train.json").read_text())[
        "timesteps"]                                    # not total + done: the counter went on
    final = PPO.load(out / "final_model.zip", device="cpu")
    assert final.num_timesteps == total
    # the optimizer went on from the checkpoint's state; a fresh one would hold only the
    # resumed rollouts' steps, 2 (total − done) / 128
    assert adam_steps(final) == saved + 2 * (total - done) // rollout
    # = an uninterrupted run's 2 · total / 128, less the one rollout collected but not yet
    # trained on when the checkpoint was written
    assert adam_steps(final) == 2 * total // rollout - 2
    assert not list(out.rglob("*.tmp"))


def test_quick_eval_of_a_resumed_run_waits_for_the_next_multiple_of_every(tmp_path):
    """Resumed at 1000 steps with every = 100: evaluations at 1100 and 1200, not one per step
    until a counter that started at 0 catches up."""
    from types import SimpleNamespace

    from tpacc_gym.training.callbacks import QuickEval

    quick = QuickEval(tmp_path, every=100)
    at = []
    quick.evaluate = lambda: at.append(quick.num_timesteps)
    model = SimpleNamespace(num_timesteps=1000, get_env=lambda: None, logger=None)
    quick.init_callback(model)
    quick.on_training_start({}, {})
    for _ in range(100):
        model.num_timesteps += 2
        quick.on_step()
    assert at == [1100, 1200]


def test_a_piped_run_reports_progress_and_ends_with_a_summary(tmp_path, monkeypatch, capsys):
    """stderr (no terminal here): a line every 10 % of the env steps with the ETA, then where
    the best model is, what the quick board said of it and the TensorBoard command; stdout:
    train.json's content as the one last line."""
    import tpacc_gym.progress as progress_module
    from tpacc_gym.cli.main import build_parser

    monkeypatch.setattr(progress_module, "QUIET_S", 0.0)
    out = tmp_path / "run"
    args = build_parser().parse_args([
        "train", "--algo", "ppo", "--out", str(out), "--steps", "256", "--hyperparams",
        str(small_file(tmp_path, "ppo")), "--eval-every", "256", "--eval-runs", "1",
        "--eval-duration", "120"])
    assert args.func(args) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out.splitlines()[-1]) == json.loads(
        (out / "train.json").read_text())
    err = captured.err.splitlines()
    progress = [ln for ln in err if ln.startswith("train: ") and " % (" in ln]
    assert len(progress) == 10                              # 2 env steps per call
    assert progress[0].startswith("train: 10 % (26/256 env steps), ") and "ETA" in progress[0]
    assert progress[-1].startswith("train: 100 % (256/256 env steps), ")
    summary = err[err.index(next(ln for ln in err if ln.startswith("tpacc-gym train: "))):]
    assert summary[0].startswith("tpacc-gym train: trained PPO on the onramp env: 256 env steps")
    assert summary[1].startswith(f"  best model:  {out / 'best_model.zip'} (after ")
    assert "quick board: " in summary[1] and " human" in summary[1]
    assert summary[2] == f"  final model: {out / 'final_model.zip'}"
    assert summary[3] == f"  TensorBoard: tensorboard --logdir {out / 'tb'}"


def test_unknown_hyperparameters_list_only_public_keys(tmp_path):
    bad = tmp_path / "bad.yml"
    for algo in ("ppo", "sac", "td3"):
        bad.write_text("TPACC-OnRamp-v0:\n  n_env: 4\n")
        with pytest.raises(ValueError, match=r"unknown key\(s\) \['n_env'\]") as info:
            load_hyperparams(bad, algo)
        allowed = str(info.value).split("allowed ")[1]
        assert "learning_rate" in allowed and "_init_setup_model" not in allowed
        assert "'_" not in allowed, allowed
        with pytest.raises(ValueError, match="_init_setup_model") as info:   # nor as a key
            load_hyperparams(bad, algo, overrides={"_init_setup_model": False})
        assert "override(s) ['_init_setup_model']" in str(info.value)


def test_every_config_field_is_one_flag_and_one_study_setting():
    """TrainConfig is the only source: each field has a flag of `tpacc-gym train` that sets it,
    and a study setting unless it is the study's own (out, resume, torch_threads)."""
    import argparse
    import dataclasses

    from tpacc_gym.training.config import TrainConfig, cli_fields, study_settings
    from tpacc_gym.training.train import add_arguments, config_from

    p = argparse.ArgumentParser()
    add_arguments(p)
    flags = [flag for _, flag in cli_fields()]
    assert len(flags) == len(dataclasses.fields(TrainConfig)) == len(set(flags))
    cfg = config_from(p.parse_args([
        "--algo", "sac", "--out", "r", "--steps", "500", "--seed", "3", "--env", "fleet",
        "--hyperparam-overrides", '{"learning_rate": 0.0001}', "--torch-threads", "2",
        "--reward-weights", '{"safety": 1}', "--eval-duration", "600"]))
    assert (cfg.algo, cfg.total_timesteps, cfg.seed, cfg.env) == ("sac", 500, 3, "fleet")
    assert cfg.hyperparams == {"learning_rate": 0.0001} and cfg.torch_threads == 2
    assert cfg.reward_weights == {"safety": 1} and cfg.eval_duration == 600
    settings = study_settings()
    assert settings["steps"] == "total_timesteps" and settings["hyperparams"] == "hyperparams"
    own = {f.name for f in dataclasses.fields(TrainConfig)} - set(settings.values())
    assert own == {"out", "resume", "torch_threads"}
    with pytest.raises(ValueError, match="--hyperparam-overrides"):
        config_from(p.parse_args(["--algo", "ppo", "--out", "r", "--hyperparam-overrides",
                                  "{bad"]))


@pytest.mark.parametrize("env", ["onramp", "fleet"])
def test_one_env_spec_builds_each_env_as_sb3_sees_it(tmp_path, env):
    """`TRAIN_ENVS` is the one place an env differs: the default file, the env_kwargs a file
    may hold, the VecEnv, its monitor and its driver, and the config check."""
    from stable_baselines3.common.vec_env import VecMonitor

    from tpacc_gym.envs.fleet import FleetVecEnv
    from tpacc_gym.envs.sb3 import TPACCOnRampSB3VecEnv
    from tpacc_gym.training.envs import TRAIN_ENVS
    from tpacc_gym.training.train import make_env

    spec = TRAIN_ENVS[env]
    cfg = TrainConfig(algo="ppo", out=tmp_path / "run", env=env)
    assert cfg.hyperparams_path.name == ("ppo.yml" if env == "onramp" else "ppo_fleet.yml")
    plan = prepare(cfg)
    assert set(plan["env_kwargs"]) <= spec.env_kwargs
    if env == "fleet":
        plan["env_kwargs"] = {**plan["env_kwargs"], "n_roads": 1, "slots_per_road": 8}
    venv, timer, base = make_env({**plan, "n_envs": 3}, seed=0)
    assert isinstance(base, TPACCOnRampSB3VecEnv if env == "onramp" else FleetVecEnv)
    assert isinstance(venv, VecMonitor) == spec.monitored == (env == "onramp")
    assert venv.num_envs == (3 if env == "onramp" else 8)
    assert hasattr(base, "driver") == spec.has_driver
    assert venv.reset().shape == (venv.num_envs, 17)
    venv.close()
    with pytest.raises(ValueError, match="no_such_key"):
        spec.check_config({"no_such_key": 1})
