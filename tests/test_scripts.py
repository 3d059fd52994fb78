"""Smoke runs of every script under results/ with tiny budgets."""

import json
import subprocess
import sys
from pathlib import Path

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
