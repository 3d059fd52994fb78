"""Progress of long work (tpacc_gym.progress): a tqdm bar on a terminal, plain lines with the
elapsed time and ETA every 10 % when stderr is piped, nothing with progress=False."""

import io
import sys

import pytest

import tpacc_gym.progress as progress_module
from tpacc_gym.progress import ProgressLines, duration_text, progress_bar


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def lines_of(total, steps, seconds_per_step, unit="run", **kw):
    stream, clock = io.StringIO(), Clock()
    bar = ProgressLines(total, "sweep", unit, stream=stream, clock=clock, **kw)
    for n in steps:
        clock.t += seconds_per_step
        bar.update(n)
    bar.close()
    return stream.getvalue().splitlines()


def test_a_line_every_10_percent_with_elapsed_time_and_eta():
    lines = lines_of(1000, [100] * 10, 8.25, quiet_s=0)
    assert len(lines) == 10
    assert lines[3] == "sweep: 40 % (400/1,000 runs), 33 s elapsed, ETA 50 s"
    assert lines[-1] == "sweep: 100 % (1,000/1,000 runs), 82 s elapsed"       # no ETA at the end


def test_small_updates_print_once_per_step_of_10_percent_and_big_ones_once():
    assert len(lines_of(2400, [1] * 2400, 0.01, unit="s", quiet_s=0)) == 10
    lines = lines_of(100, [25, 25, 50], 1.0, quiet_s=0)
    assert [ln.split(" (")[0] for ln in lines] == ["sweep: 25 %", "sweep: 50 %", "sweep: 100 %"]
    assert "(25/100 runs)" in lines[0]                     # the share done, not the 20 % mark


def test_short_work_stays_quiet():
    assert lines_of(100, [10] * 10, 0.1) == []             # 1 s in all, under QUIET_S
    lines = lines_of(100, [10] * 10, 0.5)                   # quiet for the first 2 s only
    assert lines[0].startswith("sweep: 40 % (40/100 runs), 2 s elapsed")


def test_units_counts_and_durations():
    lines = lines_of(1_000_000, [100_000] * 10, 30.0, unit="step", quiet_s=0)
    assert lines[0] == "sweep: 10 % (100,000/1,000,000 steps), 30 s elapsed, ETA 4.5 min"
    assert duration_text(5400) == "90.0 min" and duration_text(7200) == "2.0 h"
    with pytest.raises(ValueError, match="total"):
        ProgressLines(0, "x", "run")


def test_progress_bar_chooses_by_the_terminal(monkeypatch):
    assert progress_bar(10, False, "x", "run") is None
    assert progress_bar(0, None, "x", "run") is None
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    bar = progress_bar(10, None, "x", "run", unit_scale=True, leave=False)   # tqdm's kwargs
    assert isinstance(bar, ProgressLines)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    bar = progress_bar(10, None, "x", "run")
    assert not isinstance(bar, ProgressLines) and hasattr(bar, "update")
    bar.close()


def test_a_piped_sweep_reports_its_progress_on_stderr(tmp_path, monkeypatch, capsys):
    from tpacc_gym import Scenario
    from tpacc_gym.experiments import Curve, SweepSpec, run_sweep

    monkeypatch.setattr(progress_module, "QUIET_S", 0.0)
    spec = SweepSpec(curves=(Curve("c", Scenario(), "q_on", (300.0,)),), runs=4, duration=60,
                     chunk=1)
    run_sweep(spec, tmp_path / "out", workers=1)            # progress=None; stderr is no tty
    err = capsys.readouterr().err.splitlines()
    assert [ln.split(" (")[0] for ln in err] == ["sweep: 25 %", "sweep: 50 %", "sweep: 75 %",
                                                 "sweep: 100 %"]
    assert err[1].startswith("sweep: 50 % (2/4 runs), ") and "ETA" in err[1]
    run_sweep(spec, tmp_path / "again", workers=1, progress=False)
    assert capsys.readouterr().err == ""
