"""Sweeps: exact tables whatever the backend and workers, resumable after a kill, clear errors."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import tpacc_gym as tg
from tpacc_gym.experiments import (
    Curve,
    SweepSpec,
    run_sweep,
    scenario_seed,
    spec_from_json,
    storage,
)

ROAD = tg.RoadParams(length=4000.0, x_on=3000.0)
BASE = tg.Scenario(q_in=2000, road=ROAD, warmup=100)
SPEC = SweepSpec(curves=(Curve("human", BASE, "q_on", (300.0, 600.0, 900.0)),
                         Curve("acc", tg.Scenario(q_in=2000, road=ROAD, warmup=100,
                                                  av_share=0.2, av_model="acc"),
                               "q_on", (300.0, 900.0))),
                 runs=6, duration=600, chunk=4)
TABLES = ("runs.csv", "summary.csv", "fits.csv")


def tables(out: Path) -> dict:
    return {name: (out / name).read_text() for name in TABLES}


@pytest.fixture(scope="module")
def reference_tables(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    result = run_sweep(SPEC, out, workers=1, progress=False)
    assert result.ran == 6 * 5 and len(result.runs) == 30
    return tables(out)


def test_tables_are_the_same_with_two_workers(tmp_path, reference_tables):
    run_sweep(SPEC, tmp_path, workers=2, progress=False)
    assert tables(tmp_path) == reference_tables


def test_ray_backend_gives_the_same_tables(tmp_path, reference_tables):
    pytest.importorskip("ray")
    run_sweep(SPEC, tmp_path, backend="ray", workers=2, progress=False)
    assert tables(tmp_path) == reference_tables


def test_tables_have_rows_summaries_and_fits(reference_tables):
    runs = reference_tables["runs.csv"].splitlines()
    assert runs[0].startswith("curve,flow_index,run,q_in,q_on,q_sum")
    assert len(runs) == 31
    summary = reference_tables["summary.csv"].splitlines()
    assert len(summary) == 6                      # header + 5 flows
    assert "p,low,high" in summary[0]
    assert len(reference_tables["fits.csv"].splitlines()) == 3


def test_seeds_come_from_scenario_and_index_not_order():
    a = scenario_seed(0, BASE)
    assert a == scenario_seed(0, tg.Scenario(q_in=2000, road=ROAD, warmup=100))
    assert a != scenario_seed(1, BASE)
    assert a != scenario_seed(0, tg.Scenario(q_in=2001, road=ROAD, warmup=100))


def test_a_finished_sweep_is_not_run_again(tmp_path, reference_tables):
    run_sweep(SPEC, tmp_path, workers=1, progress=False)
    again = run_sweep(SPEC, tmp_path, workers=1, progress=False)
    assert again.ran == 0 and tables(tmp_path) == reference_tables


def test_resume_after_kill_gives_the_uninterrupted_tables(tmp_path, reference_tables):
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(SPEC.to_json())
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "tpacc_gym.cli.main", "sweep", "--spec", str(spec_file),
           "--out", str(out), "--workers", "1", "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    journal = out / storage.JOURNAL_FILE
    deadline = time.time() + 300
    while time.time() < deadline:               # kill once some, not all, rows are in
        if journal.exists() and len(journal.read_text().splitlines()) > 5:
            break
        if proc.poll() is not None:
            pytest.fail(f"sweep ended before it could be killed: {proc.stderr.read()}")
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = len(journal.read_text().splitlines()) - 1
    assert 0 < done_before < 30
    with open(journal, "a") as f:                # a row cut short by the kill
        f.write("human,0,99,2000.0")
    resumed = run_sweep(SPEC, out, workers=1, progress=False)
    assert resumed.ran == 30 - done_before
    assert tables(out) == reference_tables


def test_resuming_with_another_spec_is_refused(tmp_path):
    run_sweep(SweepSpec(curves=SPEC.curves[:1], runs=2, duration=120), tmp_path, workers=1,
              progress=False)
    with pytest.raises(ValueError, match="different sweep"):
        run_sweep(SweepSpec(curves=SPEC.curves[:1], runs=3, duration=120), tmp_path, workers=1,
                  progress=False)


def test_corrupt_journal_line_is_a_clear_error(tmp_path):
    run_sweep(SweepSpec(curves=SPEC.curves[:1], runs=2, duration=120), tmp_path, workers=1,
              progress=False)
    journal = tmp_path / storage.JOURNAL_FILE
    lines = journal.read_text().splitlines()
    lines[2] = lines[2].replace("False", "Maybe").replace("True", "Maybe")
    journal.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="journal.csv:3"):
        run_sweep(SweepSpec(curves=SPEC.curves[:1], runs=2, duration=120), tmp_path, workers=1,
                  progress=False)


def test_spec_round_trips_through_json():
    assert spec_from_json(SPEC.to_json()) == SPEC
    assert json.loads(SPEC.to_json())["runs"] == 6


@pytest.mark.parametrize(("make", "words"), [
    (lambda: Curve("x", BASE, "q_on", ()), ["flows is empty"]),
    (lambda: Curve("x", BASE, "q_off", (1.0,)), ["axis", "'q_off'", "q_on"]),
    (lambda: Curve("x", BASE, "q_on", (-5.0,)), ["flows[0]", "-5.0", "[0, 3600]"]),
    (lambda: SweepSpec(curves=SPEC.curves, runs=-3), ["runs", "-3", "[1, 100000]"]),
    (lambda: SweepSpec(curves=SPEC.curves, duration=30), ["duration", "30", "[60,"]),
    (lambda: SweepSpec(curves=()), ["curves is empty"]),
    (lambda: Curve("x", tg.Scenario(av_share=0.1, av_model="external"), "q_on", (1.0,)),
     ["external", "policy"]),
])
def test_bad_sweep_input(make, words):
    with pytest.raises((ValueError, TypeError)) as info:
        make()
    for w in words:
        assert w in str(info.value)


def test_unreachable_ray_address_is_a_clear_error_and_keeps_nothing_half_done(tmp_path):
    pytest.importorskip("ray")
    with pytest.raises(ConnectionError, match="no Ray cluster reachable at '127.0.0.1:9'"):
        run_sweep(SPEC, tmp_path, backend="ray", address="127.0.0.1:9", progress=False)
    assert storage.read_journal(tmp_path) == []


def test_cli_sweep_prints_the_fit_and_plots_the_curves(tmp_path):
    png = tmp_path / "pb.png"
    out = subprocess.run([sys.executable, "-m", "tpacc_gym.cli.main", "sweep", "--flows",
                          "300", "800", "--runs", "3", "--duration", "120", "--out",
                          str(tmp_path), "--workers", "1", "--plot", str(png)],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "fit: q_P" in out.stdout and (tmp_path / "summary.csv").exists()
    assert f"P(B) curves: {png}" in out.stdout and png.stat().st_size > 10_000
    missing = subprocess.run([sys.executable, "-m", "tpacc_gym.cli.main", "sweep", "--flows",
                              "300", "--runs", "3", "--out", str(tmp_path / "o"), "--plot",
                              str(tmp_path / "no" / "pb.png")], capture_output=True, text=True,
                             timeout=600)
    assert missing.returncode == 2 and "does not exist" in missing.stderr
    assert not (tmp_path / "o").exists()
    bad = subprocess.run([sys.executable, "-m", "tpacc_gym.cli.main", "sweep", "--out",
                          str(tmp_path / "x")], capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "--flows is empty" in bad.stderr


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("finished")
    run_sweep(SPEC, out, workers=1, progress=False)
    return out


def edited_journal(finished: Path, tmp_path: Path, edit) -> Path:
    """A copy of the finished sweep whose journal lines (header first) went through edit."""
    out = tmp_path / "sweep"
    out.mkdir()
    for name in ("spec.json", "journal.csv"):
        (out / name).write_text((finished / name).read_text())
    lines = (out / "journal.csv").read_text().splitlines()
    (out / "journal.csv").write_text("\n".join(edit(lines)) + "\n")
    return out


def replace_field(line: str, field: str, value: str) -> str:
    from tpacc_gym.experiments.tasks import ROW_FIELDS

    cells = line.split(",")
    cells[ROW_FIELDS.index(field)] = value
    return ",".join(cells)


@pytest.mark.parametrize("edit, words", [
    (lambda ls: ls[:2] + [replace_field(ls[2], "curve", "zzz")] + ls[3:],
     ["journal.csv:3:", "curve 'zzz' is not in the sweep's spec"]),
    (lambda ls: ls[:2] + [replace_field(ls[2], "run", "99")] + ls[3:],
     ["journal.csv:3:", "run = 99 is outside [0, 5]"]),
    (lambda ls: ls[:2] + [replace_field(ls[2], "flow_index", "7")] + ls[3:],
     ["journal.csv:3:", "flow_index = 7 is outside [0, 2]"]),
    (lambda ls: ls + [replace_field(ls[1], "breakdown", "False" if "True" in ls[1] else "True")],
     ["lines 2 and 32 give different results for run"]),
])
def test_journal_rows_that_do_not_fit_the_spec_are_errors_naming_the_line(
        finished, tmp_path, edit, words):
    out = edited_journal(finished, tmp_path, edit)
    with pytest.raises(ValueError) as info:
        run_sweep(SPEC, out, workers=1, progress=False)
    for w in words:
        assert w in str(info.value)


def test_a_row_repeated_exactly_counts_once(finished, tmp_path):
    out = edited_journal(finished, tmp_path, lambda ls: ls + ls[1:4])
    result = run_sweep(SPEC, out, workers=1, progress=False)
    assert result.ran == 0 and len(result.runs) == 30
    assert (out / "runs.csv").read_text() == (finished / "runs.csv").read_text()
