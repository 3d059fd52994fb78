"""Damaged files give clear errors, never a silent wrong result.

Each file the package reads back (agent and highway caches, the quick evaluation's best.json and
eval_history.json, SB3 model zips, checkpoints, hyperparameter YAML, a sweep's spec.json, JSON
on the command line) is damaged three ways: cut to its first half (a kill mid-write), emptied,
overwritten with garbage bytes. Each must raise the named exception with the file's path in the
message, leave the file as it was and start no work that would replace it. Plus: the atomic
writers leave the old content when the writer fails, and checkpoints are written replay buffer
first, model last.
"""

import json
import random
import zipfile
from pathlib import Path

import pytest

import tpacc_gym as tg
from tpacc_gym.experiments import Curve, SweepSpec, storage
from tpacc_gym.files import atomic_path, read_json, write_atomic, write_json_atomic
from tpacc_gym.training import evaluate as evaluate_module
from tpacc_gym.training.config import TrainConfig, latest_checkpoint, load_hyperparams
from tpacc_gym.training.eval_runs import Settings

ROOT = Path(__file__).parents[2]
TINY = Settings(runs=3, duration=120, q_ons=(300.0,), bottleneck_duration=120, env_seeds=2,
                platoon=2, workers=1)


def truncated(good: bytes) -> bytes:
    return good[: len(good) // 2]


def empty(good: bytes) -> bytes:
    return b""


def garbage(good: bytes) -> bytes:
    return random.Random(0).randbytes(max(64, len(good)))


DAMAGE = [truncated, empty, garbage]


def damage(path: Path, how, good: bytes) -> bytes:
    """Write `good` damaged by `how` to `path`; returns the bytes written."""
    bad = how(good)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(bad)
    return bad


def raises_naming(exc_type, path: Path, call):
    """`call()` raises `exc_type` whose message names `path`; returns the message."""
    with pytest.raises(exc_type) as info:
        call()
    assert str(path) in str(info.value), str(info.value)
    return str(info.value)


def forbid(monkeypatch, module, *names):
    """Make the named functions of `module` fail the test: a damaged cache must not be
    measured again (and silently replaced)."""
    def refuse(*args, **kwargs):
        raise AssertionError("a damaged cache was silently recomputed")
    for name in names:
        monkeypatch.setattr(module, name, refuse)


# --- tpacc_gym.files ------------------------------------------------------------------------

@pytest.mark.parametrize("how", DAMAGE)
def test_read_json_names_the_file_and_what_it_holds(tmp_path, how):
    path = tmp_path / "x.json"
    damage(path, how, json.dumps({"a": [1, 2, 3], "b": "text"}).encode())
    msg = raises_naming(ValueError, path, lambda: read_json(path, "test record", "do this"))
    assert "(test record) is not valid JSON" in msg and msg.endswith("; do this")
    if how is empty:
        assert "the file is empty" in msg


def test_read_json_of_a_missing_file(tmp_path):
    raises_naming(FileNotFoundError, tmp_path / "none.json",
                  lambda: read_json(tmp_path / "none.json", "test record"))


def test_a_failing_writer_leaves_the_old_content_and_no_temporary_file(tmp_path):
    path = tmp_path / "x.json"
    write_json_atomic(path, {"v": 1})
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text('{"v": 2')                    # half written when the writer dies
        raise RuntimeError("killed")
    assert json.loads(path.read_text()) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]
    write_atomic(path, "new\n")
    assert path.read_text() == "new\n" and storage.write_atomic is write_atomic


# --- agent cache: out/agents/<slug>.json ------------------------------------------------------

def agent_record(settings: Settings) -> dict:
    return {"agent": "IDM", "spec": "idm", "settings": evaluate_module._settings_key(settings),
            "runtime_s": {"total": 1.0}, "string_stability": {"gain": 0.9, "stable": True},
            "bottleneck": {"largest_drop_mps": 1.0}, "breakdown": [], "q_p": None,
            "safety": {}, "env": None}


@pytest.mark.parametrize("how", DAMAGE)
def test_damaged_agent_cache_is_an_error_and_is_kept(tmp_path, monkeypatch, how):
    path = tmp_path / "agents" / "idm.json"
    bad = damage(path, how, json.dumps(agent_record(TINY), indent=1).encode())
    forbid(monkeypatch, evaluate_module, "run_string_stability", "run_bottleneck",
           "run_breakdowns", "run_grid", "run_safety", "run_env")
    msg = raises_naming(ValueError, path,
                        lambda: evaluate_module.evaluate(["idm"], TINY, tmp_path, progress=False))
    assert "cached agent results" in msg and "delete it to evaluate idm again" in msg
    assert path.read_bytes() == bad                  # not overwritten behind the user's back
    assert not (tmp_path / "leaderboard.md").exists()


@pytest.mark.parametrize("missing", evaluate_module.PARTS)
def test_cached_agent_results_missing_a_part_are_an_error(tmp_path, monkeypatch, missing):
    record = agent_record(TINY)
    del record[missing]
    path = tmp_path / "agents" / "idm.json"
    path.parent.mkdir()
    path.write_text(json.dumps(record))
    forbid(monkeypatch, evaluate_module, "run_string_stability", "run_bottleneck",
           "run_breakdowns", "run_grid", "run_safety", "run_env")
    msg = raises_naming(ValueError, path,
                        lambda: evaluate_module.evaluate(["idm"], TINY, tmp_path, progress=False))
    assert f"misses {missing!r}" in msg


def test_cached_agent_json_that_is_not_an_agent_record_is_an_error(tmp_path):
    path = tmp_path / "agents" / "idm.json"
    path.parent.mkdir()
    for text, words in (("[1, 2]", "holds a JSON list"), ('{"spec": "idm"}', "misses 'settings'")):
        path.write_text(text)
        msg = raises_naming(ValueError, path,
                            lambda: evaluate_module.evaluate_agent("idm", TINY, tmp_path))
        assert words in msg


def test_evaluate_command_reports_a_damaged_cache_in_one_line(tmp_path, capsys):
    path = tmp_path / "agents" / "idm.json"
    damage(path, truncated, json.dumps(agent_record(Settings(env_seeds=2)), indent=1).encode())
    assert evaluate_module.main(["--agents", "idm", "--out", str(tmp_path),
                                 "--env-seeds", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"evaluate: error: {path} (cached agent results) is not valid JSON"), err
    assert "Traceback" not in err


# --- highway cache: out/highway/<slug>.json ---------------------------------------------------

HIGHWAY_RECORD = {k: 1.0 for k in evaluate_module.HIGHWAY_KEYS} | {"episodes": 2}


@pytest.mark.parametrize("how", DAMAGE)
def test_damaged_highway_cache_is_an_error_and_is_kept(tmp_path, monkeypatch, how):
    path = tmp_path / "highway" / "acc-k2-0.6.json"
    bad = damage(path, how, json.dumps(HIGHWAY_RECORD, indent=1).encode())
    forbid(monkeypatch, evaluate_module, "run_highway")
    msg = raises_naming(ValueError, path,
                        lambda: evaluate_module.evaluate_highway(["acc-k2-0.6"], 2, tmp_path))
    assert "cached highway results" in msg and "delete it" in msg
    assert path.read_bytes() == bad and not (tmp_path / "highway.md").exists()


def test_highway_cache_missing_a_measure_is_an_error(tmp_path, monkeypatch):
    path = tmp_path / "highway" / "acc-k2-0.6.json"
    path.parent.mkdir()
    path.write_text(json.dumps({k: v for k, v in HIGHWAY_RECORD.items()
                                if k != "headway_p90_s"}))
    forbid(monkeypatch, evaluate_module, "run_highway")
    msg = raises_naming(ValueError, path,
                        lambda: evaluate_module.evaluate_highway(["acc-k2-0.6"], 2, tmp_path))
    assert "misses 'headway_p90_s'" in msg


def test_highway_table_refuses_damaged_kk_results_beside_it(tmp_path, monkeypatch):
    (tmp_path / "highway").mkdir()
    (tmp_path / "highway" / "acc-k2-0.6.json").write_text(json.dumps(HIGHWAY_RECORD))
    kk = tmp_path / "agents" / "acc-k2-0.6.json"
    damage(kk, truncated, json.dumps(agent_record(TINY)).encode())
    forbid(monkeypatch, evaluate_module, "run_highway")
    raises_naming(ValueError, kk,
                  lambda: evaluate_module.evaluate_highway(["acc-k2-0.6"], 2, tmp_path))


# --- training run records: best.json, eval_history.json ---------------------------------------

BEST_ROW = {"timesteps": 256, "agent_steps": 240, "gain": 0.98, "key": [8.0, -0.25, -0.98],
            "verdicts": {"human": "ties"}, "pb_0.2": 0.25}


@pytest.mark.parametrize("how", DAMAGE)
@pytest.mark.parametrize(("name", "good"), [("best.json", BEST_ROW),
                                            ("eval_history.json", [BEST_ROW, BEST_ROW])])
def test_damaged_run_record_stops_the_quick_evaluation(tmp_path, name, good, how):
    pytest.importorskip("stable_baselines3")
    from tpacc_gym.training.callbacks import QuickEval

    path = tmp_path / name
    bad = damage(path, how, json.dumps(good, indent=1).encode())
    msg = raises_naming(ValueError, path, lambda: QuickEval(tmp_path, 100))
    assert "restore it, or delete it" in msg
    assert path.read_bytes() == bad


@pytest.mark.parametrize(("name", "content", "words"), [
    ("best.json", {"timesteps": 256}, "no selection 'key'"),
    ("best.json", [BEST_ROW], "no selection 'key'"),
    ("best.json", {**BEST_ROW, "key": [8.0, float("nan")]}, "no selection 'key'"),
    ("best.json", {**BEST_ROW, "key": []}, "no selection 'key'"),
    ("eval_history.json", BEST_ROW, "not a list of rows"),
])
def test_run_record_of_the_wrong_shape_is_an_error(tmp_path, name, content, words):
    pytest.importorskip("stable_baselines3")
    from tpacc_gym.training.callbacks import QuickEval

    (tmp_path / name).write_text(json.dumps(content))
    msg = raises_naming(ValueError, tmp_path / name, lambda: QuickEval(tmp_path, 100))
    assert words in msg


def test_intact_run_records_are_read_back(tmp_path):
    pytest.importorskip("stable_baselines3")
    from tpacc_gym.training.callbacks import QuickEval

    write_json_atomic(tmp_path / "best.json", BEST_ROW)
    write_json_atomic(tmp_path / "eval_history.json", [BEST_ROW])
    quick = QuickEval(tmp_path, 100)
    assert quick.best == [8.0, -0.25, -0.98] and quick.history == [BEST_ROW]


def test_a_resumed_run_drops_the_history_of_the_training_it_lost(tmp_path):
    pytest.importorskip("stable_baselines3")
    from tpacc_gym.training.callbacks import QuickEval

    rows = [{**BEST_ROW, "timesteps": n} for n in (128, 256, 384)]
    write_json_atomic(tmp_path / "eval_history.json", rows)
    quick = QuickEval(tmp_path, 128)
    quick.num_timesteps = 256                        # resumed from the 256-step checkpoint
    quick._on_training_start()
    assert [r["timesteps"] for r in quick.history] == [128, 256] and quick._next == 384


# --- SB3 model zips and checkpoints -----------------------------------------------------------

@pytest.fixture(scope="module")
def model_zip(tmp_path_factory) -> bytes:
    """The bytes of a real (tiny) PPO model file."""
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import PPO

    env = gym.make("TPACC-OnRamp-v0", config={"max_steps": 20})
    path = tmp_path_factory.mktemp("model") / "tiny_ppo.zip"
    PPO("MlpPolicy", env, n_steps=16, batch_size=16, n_epochs=1, device="cpu",
        policy_kwargs={"net_arch": [8]}).save(path)
    return path.read_bytes()


def with_entry_replaced(good: bytes, entry: str, content: bytes) -> bytes:
    """A copy of a zip archive whose `entry` holds `content` (a well-formed zip)."""
    import io

    src, buf = zipfile.ZipFile(io.BytesIO(good)), io.BytesIO()
    with zipfile.ZipFile(buf, "w") as dst:
        for info in src.infolist():
            dst.writestr(info, content if info.filename == entry else src.read(info))
    return buf.getvalue()


def flipped_inside(good: bytes, entry: str) -> bytes:
    """The archive with bytes in the middle of `entry`'s stored data inverted (a disk error:
    the archive's directory is intact, the entry fails its CRC check)."""
    import io

    info = zipfile.ZipFile(io.BytesIO(good)).getinfo(entry)
    header = info.header_offset                   # local header: 30 bytes, name, extra
    name_len, extra_len = (int.from_bytes(good[header + k: header + k + 2], "little")
                           for k in (26, 28))
    mid = header + 30 + name_len + extra_len + info.compress_size // 2
    return good[:mid] + bytes(b ^ 0xFF for b in good[mid: mid + 16]) + good[mid + 16:]


MODEL_DAMAGE = [truncated, empty, garbage,
                lambda good: with_entry_replaced(good, "data", b"\x00garbage{"),
                lambda good: flipped_inside(good, "data"),
                lambda good: flipped_inside(good, "policy.pth")]
MODEL_DAMAGE_IDS = ["truncated", "empty", "garbage", "data-garbage", "data-crc", "policy-crc"]


@pytest.mark.parametrize("how", MODEL_DAMAGE, ids=MODEL_DAMAGE_IDS)
def test_damaged_model_zip_is_an_error_naming_it(tmp_path, model_zip, how):
    from tpacc_gym.agents import load_policy
    from tpacc_gym.training.eval_runs import make_agent

    path = tmp_path / "model.zip"
    damage(path, how, model_zip)
    msg = raises_naming(ValueError, path, lambda: load_policy(path))
    assert msg.startswith("load_policy: ")
    raises_naming(ValueError, path, lambda: make_agent(str(path)))


def test_the_intact_model_zip_loads(tmp_path, model_zip):
    from tpacc_gym.agents import load_policy

    (tmp_path / "model.zip").write_bytes(model_zip)
    assert load_policy(tmp_path / "model.zip").model.n_steps == 16


def checkpoints(out: Path, good: bytes, *steps: int) -> Path:
    folder = out / "checkpoints"
    folder.mkdir(parents=True, exist_ok=True)
    for n in steps:
        (folder / f"model_{n}_steps.zip").write_bytes(good)
    return folder


@pytest.mark.parametrize("how", MODEL_DAMAGE, ids=MODEL_DAMAGE_IDS)
def test_damaged_newest_checkpoint_is_an_error_naming_the_previous_one(tmp_path, model_zip,
                                                                      how):
    folder = checkpoints(tmp_path, model_zip, 128, 256)
    newest = folder / "model_384_steps.zip"
    bad = damage(newest, how, model_zip)
    msg = raises_naming(ValueError, newest, lambda: latest_checkpoint(tmp_path))
    assert "is damaged" in msg and "delete it to resume from the previous checkpoint, " \
        "model_256_steps.zip" in msg
    assert newest.read_bytes() == bad
    newest.unlink()                                  # what the message says to do
    assert latest_checkpoint(tmp_path) == folder / "model_256_steps.zip"


@pytest.mark.parametrize("how", DAMAGE)
def test_damaged_only_checkpoint_says_there_is_no_earlier_one(tmp_path, model_zip, how):
    newest = checkpoints(tmp_path, model_zip) / "model_128_steps.zip"
    damage(newest, how, model_zip)
    msg = raises_naming(ValueError, newest, lambda: latest_checkpoint(tmp_path))
    assert "no earlier one" in msg and "another --out" in msg


def test_resume_from_a_damaged_checkpoint_fails_before_training(tmp_path, model_zip, capsys):
    pytest.importorskip("stable_baselines3")
    from tpacc_gym.training.train import main

    newest = checkpoints(tmp_path / "run", model_zip, 128) / "model_256_steps.zip"
    damage(newest, truncated, model_zip)
    assert main(["--algo", "ppo", "--out", str(tmp_path / "run"), "--resume"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"train: error: resume: checkpoint {newest} is damaged"), err
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["checkpoints"]


def test_off_policy_checkpoint_needs_its_replay_buffer(tmp_path, model_zip):
    folder = checkpoints(tmp_path, model_zip, 128, 256)
    (folder / "model_replay_buffer_128_steps.pkl").write_bytes(b"buffer")
    msg = raises_naming(ValueError, folder / "model_256_steps.zip",
                        lambda: latest_checkpoint(tmp_path, off_policy=True))
    assert "model_replay_buffer_256_steps.pkl is missing" in msg
    assert latest_checkpoint(tmp_path) == folder / "model_256_steps.zip"     # PPO: no buffer


def test_leftover_temporary_files_of_a_killed_save_are_ignored(tmp_path, model_zip):
    folder = checkpoints(tmp_path, model_zip, 128)
    (folder / "model_256_steps.zip.tmp").write_bytes(truncated(model_zip))
    (folder / "model_replay_buffer_256_steps.pkl.tmp").write_bytes(b"half")
    (folder / "model_x_steps.zip").write_bytes(b"not ours")
    assert latest_checkpoint(tmp_path) == folder / "model_128_steps.zip"


def test_resumed_damaged_run_records_fail_before_training(tmp_path, model_zip):
    pytest.importorskip("stable_baselines3")
    from tpacc_gym.training.train import prepare

    checkpoints(tmp_path, model_zip, 128)
    damage(tmp_path / "best.json", truncated, json.dumps(BEST_ROW).encode())
    raises_naming(ValueError, tmp_path / "best.json",
                  lambda: prepare(TrainConfig(algo="ppo", out=tmp_path, resume=True)))


class RecordingModel:
    """Stands in for an SB3 model: records the order of the saves and what was on disk."""

    num_timesteps = 256
    replay_buffer = object()

    def __init__(self, fail_in_save: bool = False):
        self.calls, self.fail_in_save = [], fail_in_save

    def save_replay_buffer(self, path):
        self.calls.append(("buffer", Path(path).name))
        Path(path).write_bytes(b"buffer")

    def save(self, path):
        folder = Path(path).parent
        self.calls.append(("model", Path(path).name,
                           (folder / "model_replay_buffer_256_steps.pkl").exists()))
        Path(path).write_bytes(b"half a zip")
        if self.fail_in_save:
            raise KeyboardInterrupt                  # killed in the middle of the model save


def test_checkpoint_writes_the_replay_buffer_then_the_model_each_atomically(tmp_path):
    pytest.importorskip("stable_baselines3")
    from tpacc_gym.training.callbacks import save_checkpoint

    model = RecordingModel()
    path = save_checkpoint(model, tmp_path, replay_buffer=True)
    assert path == tmp_path / "model_256_steps.zip"
    (buffer, buffer_tmp), (what, model_tmp, buffer_there) = model.calls
    assert (buffer, what, buffer_there) == ("buffer", "model", True)
    assert buffer_tmp.startswith("model_replay_buffer_256_steps.pkl.") and buffer_tmp.endswith(
        ".tmp")
    assert model_tmp.startswith("model_256_steps.zip.") and model_tmp.endswith(".tmp")
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "model_256_steps.zip", "model_replay_buffer_256_steps.pkl"]
    dead = tmp_path / "dead"
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(RecordingModel(fail_in_save=True), dead, replay_buffer=True)
    assert sorted(p.name for p in dead.iterdir()) == ["model_replay_buffer_256_steps.pkl"]


# --- hyperparameter YAML ----------------------------------------------------------------------

def cut_inside_a_number(good: bytes) -> bytes:
    return good[: good.index(b"2e6") + 1]             # n_timesteps 2e6 would read as 2


def yaml_list(good: bytes) -> bytes:
    return b"- TPACC-OnRamp-v0\n- n_envs: 4\n"


@pytest.mark.parametrize("how", [*DAMAGE, cut_inside_a_number, yaml_list])
def test_damaged_hyperparameter_file_is_an_error_naming_it(tmp_path, how):
    path = tmp_path / "ppo.yml"
    damage(path, how, (ROOT / "tpacc_gym" / "training" / "hyperparams" / "ppo.yml").read_bytes())
    msg = raises_naming(ValueError, path, lambda: load_hyperparams(path, "ppo"))
    assert msg.startswith(f"hyperparameter file {path} ")
    assert {empty: "is empty", yaml_list: "top level is a list",
            cut_inside_a_number: "cut short"}.get(how, "") in msg


# --- a sweep's spec.json ----------------------------------------------------------------------

SWEEP = SweepSpec(curves=(Curve("human", tg.Scenario(q_in=2000, warmup=100), "q_on",
                                (300.0,)),), runs=2, duration=120)


@pytest.mark.parametrize("how", DAMAGE)
def test_damaged_sweep_spec_is_an_error_and_is_kept(tmp_path, how):
    storage.prepare(tmp_path, SWEEP)
    path = tmp_path / storage.SPEC_FILE
    bad = damage(path, how, path.read_bytes())
    msg = raises_naming(ValueError, path, lambda: storage.prepare(tmp_path, SWEEP))
    assert "not a readable sweep spec" in msg
    assert path.read_bytes() == bad


# --- JSON on the command line -----------------------------------------------------------------

@pytest.mark.parametrize(("text", "words"), [('{"disturbance": 2', "is not valid JSON"),
                                             ("\x00\xff", "is not valid JSON"),
                                             ("[2]", "must be a JSON object")])
def test_command_line_json_errors_name_the_option(text, words):
    from tpacc_gym.files import json_object

    with pytest.raises(ValueError, match="--reward-weights") as info:
        json_object("--reward-weights", text)
    assert words in str(info.value)
