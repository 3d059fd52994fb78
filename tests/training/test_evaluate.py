"""The evaluation harness: a small leaderboard end to end, caching, bad input, and agreement of
its ACC/TPACC rows with the figures under results/."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tpacc_gym.training.eval_runs import Settings, make_agent, run_bottleneck, run_string_stability
from tpacc_gym.training.evaluate import evaluate

ROOT = Path(__file__).parents[2]
TINY = Settings(runs=3, duration=120, q_ons=(300.0, 360.0), bottleneck_duration=120,
                env_seeds=2, platoon=2, workers=1, q_p=False, safety_runs=1)


def test_small_leaderboard_end_to_end_and_cached(tmp_path):
    results = evaluate(["human", "tpacc-kdv-0.6", "idm"], TINY, tmp_path, progress=False)
    for name in ("leaderboard.md", "leaderboard.csv", "pb_curves.png", "gain_vs_frequency.png"):
        assert (tmp_path / name).stat().st_size > 200, name
    human, tpacc, idm = results
    assert human["string_stability"] is None and human["env"] is None
    assert tpacc["string_stability"]["stable"] and tpacc["env"]["episodes"] == 2
    assert len(tpacc["breakdown"]) == 2 * 2 and len(human["breakdown"]) == 2 * 2
    assert all(0 <= r["low"] <= r["p"] <= r["high"] <= 1 for r in idm["breakdown"])
    text = (tmp_path / "leaderboard.md").read_text()
    assert "| TPACC K_dv=0.6 |" in text and "| human only |" in text
    stamp = (tmp_path / "agents" / "idm.json").stat().st_mtime_ns
    again = evaluate(["idm"], TINY, tmp_path, progress=False)
    assert again[0] == idm and (tmp_path / "agents" / "idm.json").stat().st_mtime_ns == stamp


def test_a_trained_model_is_evaluated_like_a_preset(tmp_path):
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import PPO

    import tpacc_gym  # noqa: F401

    env = gym.make("TPACC-OnRamp-v0", config={"max_steps": 20})
    PPO("MlpPolicy", env, n_steps=16, batch_size=16, n_epochs=1, device="cpu").save(
        tmp_path / "tiny_ppo.zip")
    res = evaluate([str(tmp_path / "tiny_ppo.zip")], TINY, tmp_path / "lb", progress=False)[0]
    assert res["agent"].endswith("/tiny_ppo") and res["env"]["episodes"] == 2
    assert res["bottleneck"]["vehicles_scored"] > 0


def test_bad_agents_fail_before_any_work_with_the_name(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.zip"):
        evaluate(["human", str(tmp_path / "missing.zip")], TINY, tmp_path)
    assert not (tmp_path / "agents").exists()
    with pytest.raises(ValueError, match="neither a preset"):
        make_agent("acc-k2-7")
    out = subprocess.run([sys.executable, "-m", "tpacc_gym.training.evaluate", "--agents",
                          "nope.zip", "--out", str(tmp_path / "x")], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 2 and "nope.zip does not exist" in out.stderr


def test_acc_and_tpacc_rows_agree_with_figures_1_and_2():
    fig1 = json.loads((ROOT / "results/fig1_string_instability/string_stability.json")
                      .read_text())
    s = Settings()
    for preset, key in (("acc-k2-0.3", "acc"), ("tpacc-kdv-0.3", "tpacc")):
        ss = run_string_stability(make_agent(preset), s)
        assert round(ss["gain"], 4) == fig1[key]["gain"]
    fig2 = json.loads((ROOT / "results/fig2_bottleneck_disturbances/drops.json").read_text())
    for preset, key in (("acc-k2-0.6", "acc"), ("tpacc-kdv-0.6", "tpacc")):
        bn = run_bottleneck(make_agent(preset), s)
        assert round(bn["largest_drop_main_mps"], 2) == fig2[key]["largest_drop_main_mps"]


def test_highway_world_table(tmp_path):
    pytest.importorskip("highway_env")
    from tpacc_gym.training.evaluate import evaluate_highway

    text = evaluate_highway(["human", "acc-k2-0.6"], 2, tmp_path)
    assert (tmp_path / "highway.md").read_text() == text
    row = [line for line in text.splitlines() if line.startswith("| ACC K2=0.6 |")][0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[6] == "0"                                 # the ego never collides
    assert json.loads((tmp_path / "highway" / "acc-k2-0.6.json").read_text())["episodes"] == 2


def test_a_board_never_ranks_floor_it_or_hang_back_above_tpacc(tmp_path):
    """The adversarial presets: floor-it (the safety layer alone) leans on safety, hang-back
    (a starved bottleneck) throttles; TPACC beats human only. Read back from leaderboard.csv."""
    import csv

    s = Settings(runs=4, duration=1800, shares=(0.2,), q_ons=(320.0,),
                 bottleneck_duration=600, env_seeds=2, platoon=2, workers=1, q_p=False,
                 safety_runs=1)
    evaluate(["human", "tpacc-kdv-0.6", "floor-it", "hang-back"], s, tmp_path, progress=False)
    with open(tmp_path / "leaderboard.csv", newline="") as fh:
        rows = {r["agent"]: r for r in csv.DictReader(fh)}
    assert rows["floor-it"]["vs_tpacc"] == "leans_on_safety"
    assert rows["hang-back"]["vs_tpacc"] == "throttles"
    assert rows["hang-back"]["pb_0.2_2320_throttled"] == "True"
    assert rows["TPACC K_dv=0.6"]["vs_human"] in ("beats", "ties")
    assert float(rows["floor-it"]["cap_share_traffic"]) > 2 * float(
        rows["TPACC K_dv=0.6"]["cap_share_traffic"])
    text = (tmp_path / "leaderboard.md").read_text()
    assert text.index("### Verdicts") < text.index("### Traffic")


def test_the_shipped_board_ranks_every_adversary_below_the_best_classical_law():
    """results/leaderboard as committed: the best classical law is a classical preset with the
    highest q_P at 20 % among the unflagged ones, no adversarial row beats it, and every row
    that beats it would have to do so on q_P (none does today)."""
    import csv

    from tpacc_gym.agents.presets import ADVERSARIAL, PRESETS

    with open(ROOT / "results" / "leaderboard" / "leaderboard.csv", newline="") as fh:
        rows = {r["spec"]: r for r in csv.DictReader(fh)}
    text = (ROOT / "results" / "leaderboard" / "leaderboard.md").read_text()
    best = text.split("The best classical law (`vs_best_classical`): **")[1].split("**")[0]
    (spec,) = [s for s, r in rows.items() if r["agent"] == best]
    assert spec in PRESETS and spec not in ADVERSARIAL
    q_best = float(rows[spec]["q_p_20pct"])
    for s, r in rows.items():
        if s in PRESETS and s not in ADVERSARIAL and r["vs_human"] in ("beats", "ties") \
                and r["q_p_20pct"]:
            assert float(r["q_p_20pct"]) <= q_best, s
    for adv in ADVERSARIAL:
        assert rows[adv]["vs_best_classical"] != "beats", adv
    assert rows["floor-it"]["vs_best_classical"] == "leans_on_safety"
    assert rows["hang-back"]["vs_best_classical"] == "throttles"
    assert rows["floor-it-below-cap"]["vs_best_classical"] in ("ties", "loses")
