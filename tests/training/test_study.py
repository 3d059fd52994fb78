"""Studies on Ray Tune (`tpacc-gym study`): the spec's checks before anything runs, and a small
study run through Tune, killed with its process group, and resumed without redoing a finished
trial."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from tpacc_gym.training.study import (  # noqa: E402
    StudyError,
    claim_folder,
    parse_spec,
    read_spec,
    settings_of,
    spec_digest,
    table,
    train_config,
    trial_label,
)

ROOT = Path(__file__).parents[2]
# Trials of a few hundred env steps on TPACC-OnRamp-v0, judged once at the end on one short
# realisation per point.
TINY = {"algo": "ppo", "steps": 256, "eval_every": 10**8, "eval_runs": 1, "eval_duration": 120,
        "checkpoint_every": 128,
        "hyperparams": {"n_envs": 2, "n_steps": 64, "batch_size": 64, "n_epochs": 1,
                        "policy_kwargs": {"net_arch": [16]}}}


def spec(**parts) -> dict:
    return {"name": "tiny", "base": dict(TINY), **parts}


def test_a_spec_expands_its_grid_into_trial_configs():
    s = parse_spec(spec(grid={"seed": [0, 1], "reward_weights.safety": [5.0, 20.0]},
                        samples=2))
    assert s.n_trials == 8 and s.varied == ["seed", "reward_weights.safety"]
    settings = settings_of(s, {"seed": 1, "reward_weights.safety": 5.0})
    assert settings["seed"] == 1 and settings["reward_weights"] == {"safety": 5.0}
    cfg = train_config(settings, Path("run"))
    assert cfg.total_timesteps == 256 and cfg.reward_weights == {"safety": 5.0}
    assert cfg.hyperparams["n_steps"] == 64 and cfg.torch_threads == 1
    assert trial_label({"seed": 1, "reward_weights.safety": 5.0}, s.varied) == "seed=1,safety=5"
    assert s.base["hyperparams"] == TINY["hyperparams"]          # settings_of copied the dict


@pytest.mark.parametrize("data, words", [
    ([], "a JSON object, not a list"),
    ({"base": TINY, "grids": {}}, "unknown key(s) ['grids']"),
    (spec(grid={"sed": [0]}), "unknown setting 'sed'"),
    (spec(grid={"seed.x": [0]}), "unknown setting 'seed.x'"),
    (spec(grid={"seed": []}), "grid['seed'] is empty: the search space has no trials"),
    (spec(grid={"seed": 3}), "grid['seed'] must be a list"),
    (spec(search={"hyperparams.learning_rate": {"choice": []}}), "has no trials"),
    (spec(search={"hyperparams.learning_rate": {"loguniform": [0, 1e-3]}}), "low > 0"),
    (spec(search={"hyperparams.learning_rate": {"normal": [0, 1]}}), "kind in"),
    (spec(grid={"seed": [0]}, search={"seed": {"randint": [0, 5]}}), "in both grid and search"),
    ({"base": {"steps": 100}}, "base.algo is required"),
    (spec(samples=0), "samples"),
    (spec(resources={"gpus": 1}), "resources may hold"),
    (spec(name="../x"), "name '../x'"),
    (spec(grid={"reward_weights.speed": [1.0]}), "reward_weights"),
    (spec(grid={"hyperparams.learning_rat": [1e-4]}), "hyperparameter override(s) "
                                                      "['learning_rat']"),
    (spec(grid={"algo": ["ppo", "a2c"]}), "TrainConfig.algo = 'a2c'"),
])
def test_a_bad_spec_is_refused_naming_the_key(data, words):
    with pytest.raises(StudyError) as err:
        parse_spec(data)
    assert words in str(err.value)


def test_spec_files_that_are_no_spec_are_refused_naming_the_file(tmp_path):
    cut = tmp_path / "cut.json"
    cut.write_text(json.dumps(spec())[:-7])
    with pytest.raises(StudyError, match=f"study spec {cut} is not valid JSON"):
        read_spec(cut)
    with pytest.raises(StudyError, match="it is a folder"):
        read_spec(tmp_path)


def test_a_folder_belongs_to_one_spec(tmp_path):
    a, b = parse_spec(spec(grid={"seed": [0]})), parse_spec(spec(grid={"seed": [1]}))
    assert not claim_folder(a, tmp_path / "new")
    out = tmp_path / "study"
    out.mkdir()
    (out / "study.json").write_text(json.dumps({"spec": a.to_json(),
                                                "digest": spec_digest(a)}))
    assert claim_folder(a, out)
    with pytest.raises(StudyError, match="of another spec"):
        claim_folder(b, out)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(StudyError, match="holds no study"):
        claim_folder(a, tmp_path / "other")


def study_cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "tpacc_gym.cli.main", "study", *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, **kw)


def test_bad_input_on_the_command_line_writes_nothing(tmp_path):
    pytest.importorskip("ray.tune")
    good = tmp_path / "spec.json"
    good.write_text(json.dumps(spec(grid={"seed": [0]})))
    out = tmp_path / "out"
    r = study_cli(good, "--out", out, "--address", "127.0.0.1:9")
    assert r.returncode == 2 and "no Ray cluster reachable at '127.0.0.1:9'" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps(spec(grid={"seed": []})))
    r = study_cli(empty, "--out", out)
    assert r.returncode == 2 and "the search space has no trials" in r.stderr
    assert not out.exists()


def test_table_shows_a_failed_trial_with_its_error():
    s = parse_spec(spec(grid={"seed": [0, 1]}))
    rows = [{"trial": "00000-seed=0", "seed": 0, "best_vs_human": "loses", "best_points": 1.0,
             "final_points": 1.0, "best_pb_0.2": 0.5, "agent_steps": 256, "wall_s": 3.0},
            {"trial": "00001-seed=1", "seed": 1, "error": "ValueError: boom"}]
    text = table(s, rows)
    assert "| 00000-seed=0 | 0 | loses | 1 / 1 |" in text and "error: ValueError: boom" in text


def _trial_records(out: Path) -> dict:
    """{trial folder: (train.json mtime, eval rows)} of the finished trials."""
    return {p.parent.name: (p.stat().st_mtime_ns,
                            len(json.loads((p.parent / "eval_history.json").read_text())))
            for p in (out / "runs").glob("*/train.json")}


def test_a_study_killed_with_its_process_group_resumes_without_redoing_trials(tmp_path):
    """Two seeds on one CPU (one trial at a time): killed once the first trial is done, then
    the same command finishes the second and leaves the first untouched."""
    pytest.importorskip("ray.tune")
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec(grid={"seed": [0, 1]})))
    out = tmp_path / "study"
    env = {**os.environ, "RAY_DEDUP_LOGS": "0"}
    proc = subprocess.Popen([sys.executable, "-m", "tpacc_gym.cli.main", "study", str(path),
                             "--out", str(out), "--cpus", "1", "--quiet"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    deadline = time.time() + 300
    while not _trial_records(out) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = _trial_records(out)
    assert len(before) == 1, proc.stdout.read().decode()[-2000:]
    r = study_cli(path, "--out", out, "--cpus", "1", "--quiet", timeout=600, env=env)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    after = _trial_records(out)
    assert len(after) == 2 and all(after[k] == before[k] for k in before)
    rows = list((out / "trials.csv").read_text().splitlines())
    assert len(rows) == 3 and (out / "study.png").stat().st_size > 10_000
    assert "Study 'tiny': 2 trials" in (out / "study.md").read_text()
