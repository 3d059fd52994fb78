"""Smoke runs of every script under results/ with tiny budgets."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_kk_human_script_writes_data_and_figures(tmp_path):
    script = ROOT / "results" / "kk_human" / "make_kk_human.py"
    out = subprocess.run([sys.executable, str(script), "--runs", "2", "--duration", "120",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    for name in ("pb_curve.csv", "fit.json", "map_free.npz", "map_breakdown.npz",
                 "pb_curve.png", "map_free.png", "map_breakdown.png", "meta.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["runtime_s"] > 0 and "--runs 2" in meta["command"]
    lines = (tmp_path / "pb_curve.csv").read_text().splitlines()
    assert len(lines) == 12                                 # header + 11 flows
    replot = subprocess.run([sys.executable, str(script), "--plot-only", "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=600)
    assert replot.returncode == 0, replot.stderr


def test_fig1_and_fig2_scripts(tmp_path):
    for name, script, files in (
        ("fig1", "fig1_string_instability/make_fig1.py",
         ("maps.npz", "string_stability.json", "table.md", "fig1_speed_maps.png",
          "fig1_gain.png", "meta.json")),
        ("fig2", "fig2_bottleneck_disturbances/make_fig2.py",
         ("runs.npz", "drops.json", "table.md", "fig2_speed_maps.png", "fig2_fragments.png",
          "meta.json")),
    ):
        out = tmp_path / name
        run = subprocess.run([sys.executable, str(ROOT / "results" / script), "--duration",
                              "900", "--out", str(out)], capture_output=True, text=True,
                             timeout=600)
        assert run.returncode == 0, run.stderr
        for f in files:
            assert (out / f).stat().st_size > 0, (name, f)
        assert "|---|" in (out / "table.md").read_text()


def test_fig3_and_fig4_scripts(tmp_path):
    for name, script, args, files in (
        ("fig3", "fig3_breakdown_2pct/make_fig3.py", ["--seeds", "3"],
         ("table.md", "fig3_pb_curves.png", "fig3_single_vehicle_maps.png",
          "fig3_single_vehicle_fragments.png", "single_vehicle.json", "meta.json",
          "sweep/summary.csv")),
        ("fig4", "fig4_breakdown_20pct/make_fig4.py", [],
         ("table.md", "fig4_pb_curves.png", "meta.json", "sweep/fits.csv",
          "sweep_beyond/fits.csv")),
    ):
        out = tmp_path / name
        run = subprocess.run([sys.executable, str(ROOT / "results" / script), "--runs", "2",
                              "--duration", "300", "--workers", "1", "--out", str(out), *args],
                             capture_output=True, text=True, timeout=900)
        assert run.returncode == 0, run.stderr
        for f in files:
            assert (out / f).stat().st_size > 0, (name, f)
        assert "| curve | q_P" in (out / "table.md").read_text()
    fig4 = (tmp_path / "fig4" / "table.md").read_text()
    assert "| 20 % safe-speed law (beyond the paper) |" in fig4


def test_ablations_script(tmp_path):
    """Every variant of the two switches, 1 run per flow, 5 min: the tables name all six
    variants and every mix, and the q_P cells give both breakdown conventions."""
    run = subprocess.run([sys.executable, str(ROOT / "results" / "ablations" /
                                              "make_ablations.py"),
                          "--runs", "1", "--duration", "300", "--workers", "1",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr
    for f in ("table.md", "ablations.csv", "ablations.png", "meta.json",
              "sweep_tpacc20/summary.csv", "sweep_tpacc20_floor/summary.csv",
              "sweep_human/summary.csv"):
        assert (tmp_path / f).stat().st_size > 0, f
    table = (tmp_path / "table.md").read_text()
    for variant in ("S1 a_floor, S2 b1", "S1 a_floor, S2 lane", "S1 b_max, S2 b1",
                    "S1 a, S2 b1", "S1 b_max, S2 lane", "S1 a, S2 lane"):
        assert variant in table
    for mix in ("20 % TPACC", "20 % ACC", "2 % TPACC", "2 % ACC", "human only"):
        assert f"| {mix}" in table
    rows = (tmp_path / "ablations.csv").read_text().splitlines()
    assert len(rows) == 1 + (4 + 10) + 6 * (2 * 4 + 2 * 10)   # header, human once, 6 variants
    assert "require_full" in table and "| tpacc20 a_floor/b1 |" in table    # the q_in 2050 point


@pytest.mark.parametrize("script, table", [
    ("measure_anticipation.py", "anticipation.md"), ("check_collisions.py", "collisions.md")])
def test_s1_mechanism_scripts(tmp_path, script, table):
    """The two scripts behind docs/model.md#model-switches, one realisation, 1 min of observation: a
    row per S1 choice, their data, the command in their meta file."""
    run = subprocess.run([sys.executable, str(ROOT / "results" / "ablations" / script),
                          "--runs", "1", "--duration", "60", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    text = (tmp_path / table).read_text()
    for choice in ("a_floor", "b_max", "a"):
        assert choice in text
    meta = json.loads(next(tmp_path.glob("meta_*.json")).read_text())
    assert meta["command"].endswith("--runs 1 --duration 60")
    assert (tmp_path / table.replace(".md", ".json")).stat().st_size > 0


def test_safe_speed_script(tmp_path):
    """The margin study of the safe-speed law, 1 run per flow, 2 min: a row per margin and
    share, the figure, the command in meta.json."""
    run = subprocess.run([sys.executable, str(ROOT / "results" / "safe_speed" /
                                              "make_safe_speed.py"),
                          "--runs", "1", "--duration", "120", "--workers", "1",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr
    table = (tmp_path / "table.md").read_text()
    for share in ("20%", "2%"):
        for margin in ("0.05", "0.5", "1", "2"):
            assert f"| {share} safe speed, margin {margin} m/s |" in table
    assert (tmp_path / "safe_speed_pb.png").stat().st_size > 0
    assert json.loads((tmp_path / "meta.json").read_text())["command"].endswith(
        "--runs 1 --duration 120 --workers 1")


def test_safe_speed_time_space_script(tmp_path):
    """The time-space comparison of TPACC and the safe-speed law, 1 seed of 5 min and one
    higher on-ramp flow: the data, the table, the figure and meta_time_space.json (the folder's
    meta.json belongs to make_safe_speed.py); --plot-only redraws from the data."""
    script = ROOT / "results" / "safe_speed" / "make_time_space.py"
    args = ["--seeds", "1", "--max-seed", "1", "--duration", "300", "--extra-q-on", "400",
            "--extra-seeds", "1"]
    run = subprocess.run([sys.executable, str(script), *args, "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    for name in ("time_space.npz", "time_space.json", "time_space.md", "time_space.png",
                 "meta_time_space.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert not (tmp_path / "meta.json").exists()
    assert "| mean speed in the merging region (m/s) |" in (tmp_path / "time_space.md").read_text()
    assert json.loads((tmp_path / "meta_time_space.json").read_text())["command"].endswith(
        " ".join(args))
    replot = subprocess.run([sys.executable, str(script), "--plot-only", "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=600)
    assert replot.returncode == 0, replot.stderr


def test_bench_sweep_json():
    out = subprocess.run([sys.executable, "-m", "tpacc_gym.cli.main", "bench", "sweep",
                          "--flows", "2", "--runs", "2", "--duration", "120", "--workers", "1",
                          "--json"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["curve_wall_s"] > 0 and result["flows"] == 2


def test_leaderboard_script(tmp_path):
    script = ROOT / "results" / "leaderboard" / "make_leaderboard.py"
    run = subprocess.run([sys.executable, str(script), "--runs", "2", "--duration", "120",
                          "--env-seeds", "2", "--bottleneck-duration", "300",
                          "--workers", "1", "--models", "ppo-residual-20pct-s0", "--q-p", "0",
                          "--safety-runs", "1", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr
    for f in ("leaderboard.md", "leaderboard.csv", "pb_curves.png", "gain_vs_frequency.png",
              "consistency.md", "meta.json", "agents/idm.json"):
        assert (tmp_path / f).stat().st_size > 0, f
    text = (tmp_path / "consistency.md").read_text()
    assert "| 1 | sine-sweep gain, acc-k2-0.3 | 1.0345 | 1.0345 | yes |" in text
    assert "--runs 2" in json.loads((tmp_path / "meta.json").read_text())["command"]
    assert "(residual)" in (tmp_path / "leaderboard.md").read_text()     # sidecar read


def test_highway_frames_and_video_script(tmp_path):
    pytest.importorskip("moviepy")
    script = ROOT / "results" / "highway" / "make_highway.py"
    run = subprocess.run([sys.executable, str(script), "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr
    for f in ("acc-k2-0.6_frames.png", "tpacc-kdv-0.6_frames.png", "acc-k2-0.6.mp4",
              "tpacc-kdv-0.6.mp4", "meta.json"):
        assert (tmp_path / f).stat().st_size > 1000 or f == "meta.json", f


def test_fleet_training_and_analysis_scripts(tmp_path):
    """One fleet run trained for a few steps, scored on a tiny board beside the references,
    its tables and curves; then the analysis of its model."""
    script = ROOT / "results" / "fleet_training" / "make_fleet_training.py"
    out, runs = tmp_path / "out", tmp_path / "runs"
    cmd = [sys.executable, str(script), "--runs-dir", str(runs), "--only", "ppo-clone-20pct-s0",
           "--steps", "256", "--eval-runs", "1", "--eval-duration", "120", "--board-runs", "2",
           "--board-duration", "120", "--references", "human,tpacc-kdv-0.6", "--models-dir",
           str(tmp_path / "models"), "--board-dir", str(tmp_path / "board"), "--out", str(out)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    assert run.returncode == 0, run.stderr[-3000:]
    for f in ("runs.md", "groups.md", "eval_curves.png", "runs.json", "meta.json"):
        assert (out / f).stat().st_size > 0, f
    data = json.loads((out / "runs.json").read_text())
    rec = data["runs"][0]
    assert rec["name"] == "ppo-clone-20pct-s0" and rec["clone"]["teacher"] == "tpacc-kdv-0.6"
    assert rec["board"]["vs_tpacc"] in ("beats", "ties", "loses", "throttles",
                                        "leans_on_safety")
    assert set(data["references"]) == {"human", "tpacc-kdv-0.6"}
    assert (tmp_path / "models" / "ppo-clone-20pct-s0" / "model.zip").exists()
    assert "ppo-clone-20pct-s0" in (out / "runs.md").read_text()
    bad = subprocess.run([*cmd[:4], "--only", "nope", "--out", str(out)], capture_output=True,
                         text=True, timeout=600)
    assert bad.returncode != 0 and "unknown run(s) ['nope']" in bad.stderr
    analysis = ROOT / "results" / "fleet_training" / "make_analysis.py"
    run = subprocess.run([sys.executable, str(analysis), "--model",
                          str(tmp_path / "models" / "ppo-clone-20pct-s0" / "model.zip"),
                          "--duration", "120",
                          "--out", str(tmp_path / "analysis")],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    for f in ("time_space.png", "accel_maps.png", "merge.png", "analysis.json"):
        assert (tmp_path / "analysis" / f).stat().st_size > 0, f
    summary = json.loads((tmp_path / "analysis" / "analysis.json").read_text())
    assert summary["observations"] > 0 and summary["rms_difference_mps2"] >= 0


def test_policy_search_script(tmp_path):
    """Both searches for one generation of two tiny candidates, shipped to a models folder of
    their own; then the tables and figures again from the data."""
    script = ROOT / "results" / "policy_search" / "make_policy_search.py"
    args = [sys.executable, str(script), "--out", str(tmp_path / "out"), "--models-dir",
            str(tmp_path / "models"), "--generations", "1", "--runs", "2", "--duration", "60",
            "--population", "2", "--workers", "1"]
    run = subprocess.run(args, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    for name in ("search-mlp-cmaes-s0", "search-law-cmaes-s0"):
        assert (tmp_path / "models" / name / "model.npz").stat().st_size > 0
        assert (tmp_path / "out" / name / "search" / "gen0.jsonl").read_text().count("\n") == 3
    for name in ("searches.md", "curves.png", "acceleration.png", "meta.json"):
        assert (tmp_path / "out" / name).stat().st_size > 0, name
    again = subprocess.run([*args[:4], "--plot-only"], capture_output=True, text=True,
                           timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]


def test_crn_measurement_script(tmp_path):
    script = ROOT / "results" / "policy_search" / "measure_crn.py"
    run = subprocess.run([sys.executable, str(script), "--runs", "2", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    doc = json.loads((tmp_path / "crn.json").read_text())
    assert len(doc["j_margin_0.01"]) == len(doc["j_margin_0.05"]) == 6 and doc["runs"] == 2
    assert -1.0 <= doc["correlation"] <= 1.0
