"""Soak runs in small: windows recorded, episodes reset, no Python objects left behind per
episode (the long runs are `tpacc-gym soak`, results/reliability.md)."""

import json

import pytest

from tpacc_gym.cli.main import main
from tpacc_gym.soak import soak

SHORT = {"max_steps": 40, "traffic_horizon": 300.0}


@pytest.mark.parametrize("vector_envs", [0, 4])
def test_a_short_soak_resets_often_and_leaves_no_objects_behind(vector_envs):
    res = soak(steps=8000, window=2000, vector_envs=vector_envs, config=SHORT, reseed_every=20,
               progress=False)
    s = res["summary"]
    assert [w["steps"] for w in res["windows"]] == [2000, 4000, 6000, 8000]
    assert s["episodes"] >= 8000 // 40 - vector_envs
    assert 0 < s["rss_start_mib"] <= s["rss_max_mib"]
    # 150 episodes later the live Python objects are as many as after the first 50
    assert abs(s["objects_end"] - s["objects_start"]) < 100, s
    assert abs(s["blocks_end"] - s["blocks_start"]) < 2000, s
    assert s["rss_growth_mib"] < 20, s
    assert s["rate_first_quarter"] > 0 and s["rate_ratio_last_to_first"] > 0


def test_soak_command_writes_records_and_plot(tmp_path, capsys):
    out, plot = tmp_path / "soak.json", tmp_path / "soak.png"
    assert main(["soak", "--steps", "600", "--window", "200", "--vector-envs", "0", "2",
                 "--config", json.dumps(SHORT), "--out", str(out), "--plot", str(plot)]) == 0
    record = json.loads(out.read_text())
    assert [r["env"] for r in record["runs"]] == ["single", "vector(2)"]
    assert record["commit"] and record["machine"]
    assert plot.stat().st_size > 5000
    assert "soak vector(2): 600 env steps" in capsys.readouterr().err


def test_bad_soak_arguments_name_the_field():
    with pytest.raises(ValueError, match=r"soak.window = 0 is outside the allowed range"):
        soak(steps=100, window=0)
    with pytest.raises(ValueError, match=r"soak.steps = 10 is outside the allowed range \[32,"):
        soak(steps=10, window=10, vector_envs=32)
