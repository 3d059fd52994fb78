"""Smoke runs of the `tpacc-gym` command (tiny budgets)."""

import json
import subprocess
import sys

import pytest

from tpacc_gym.cli.main import main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tpacc_gym.cli.main", *args],
                          capture_output=True, text=True, timeout=600)


def test_simulate_json_and_plot(tmp_path):
    png = tmp_path / "map.png"
    out = run_cli("simulate", "--q-in", "2000", "--q-on", "400", "--duration", "120",
                  "--seed", "1", "--plot", str(png), "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["q_on"] == 400 and summary["duration_s"] == 120
    assert summary["counts"]["entered_main"] > 0
    assert png.stat().st_size > 10_000


def test_simulate_text_output(capsys):
    assert main(["simulate", "--duration", "60", "--q-on", "0"]) == 0
    assert "no breakdown" in capsys.readouterr().out


def test_probability_json():
    out = run_cli("probability", "--q-on", "0", "--duration", "60", "--runs", "3", "--json")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["runs"] == 3 and result["breakdowns"] == 0 and result["high"] > 0
    # what traffic the point saw: 2000 veh/h on the main road only, no AVs (cap share null)
    assert 1950 <= result["realised_q_sum"] <= 2000 and result["queue_max"] == 0   # 33 in 60 s
    assert result["cap_share"] is None and result["throttled"] is False


def test_probability_text_says_what_was_served(capsys):
    assert main(["probability", "--q-on", "0", "--duration", "60", "--runs", "2"]) == 0
    assert "realised 1980 veh/h downstream (demand net of breakdowns 2000), largest " \
        "entrance queue 0" in \
        capsys.readouterr().out                     # 33 vehicles passed in the one minute


@pytest.mark.parametrize(("args", "words"), [
    (["simulate", "--q-in", "-5"], ["q_in", "-5", "[0, 3600]"]),
    (["simulate", "--q-on", "nan"], ["q_on", "nan"]),
    (["simulate", "--duration", "0"], ["duration", "0"]),
])
def test_bad_input_is_a_clear_error(args, words):
    out = run_cli(*args)
    assert out.returncode == 2
    for w in words:
        assert w in out.stderr
    assert "Traceback" not in out.stderr


def test_bench_core_json():
    out = run_cli("bench", "core", "--batch", "1", "2", "--steps", "30", "--repeats", "1",
                  "--json")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert set(result["veh_updates_per_s"]) == {"1", "2"}
    assert all(v > 0 for v in result["veh_updates_per_s"].values())
    assert result["machine"] and result["commit"]


def test_bench_env_json():
    out = run_cli("bench", "env", "--steps", "40", "--vector-envs", "4", "--repeats", "1",
                  "--fleet-steps", "20", "--json")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["env_steps_per_s"] > 0 and result["vector_env_steps_per_s"] > 0
    # the fleet env at 20 %: about 55 AVs on the 15 km road right after its warm-up
    assert result["fleet_agent_steps_per_s"] > 0 and 30 < result["fleet_avs_per_road"] < 90
    assert result["fleet_to_single_env"] > 0
    assert result["vehicles_on_road"] > 250
    assert result["highway_merge_steps_per_s"] is None or result["highway_merge_steps_per_s"] > 0


def test_bench_train_json_and_bad_counts():
    pytest.importorskip("stable_baselines3")
    out = run_cli("bench", "train", "--steps", "4096", "--repeats", "1", "--json")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["agent_steps_per_s"] > 0 and 0 < result["env_share"] < 1
    assert result["steps"] == 4096 and len(result["agent_steps_per_s_all"]) == 1
    bad = run_cli("bench", "train", "--steps", "0")
    assert bad.returncode != 0 and "--steps = 0 must be >= 1" in bad.stderr
