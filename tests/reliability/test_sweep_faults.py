"""Faults in sweeps: a killed worker process (local pool and Ray) and a killed sweep process with
its workers; every case ends with the tables of an uninterrupted run."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

import tpacc_gym as tg
from tpacc_gym.experiments import Curve, SweepSpec, run_sweep, storage

ROAD = tg.RoadParams(length=4000.0, x_on=3000.0)
SPEC = SweepSpec(curves=(Curve("human", tg.Scenario(q_in=2000, road=ROAD, warmup=100), "q_on",
                               (300.0, 900.0)),
                         Curve("tpacc", tg.Scenario(q_in=2000, road=ROAD, warmup=100,
                                                    av_share=0.3, av_model="tpacc"),
                               "q_on", (600.0,))),
                 runs=8, duration=1800, chunk=1)
TABLES = ("runs.csv", "summary.csv", "fits.csv")
pytestmark = pytest.mark.timeout(900)              # a hung pool fails instead of stalling CI


def tables(out: Path) -> dict:
    return {name: (out / name).read_text() for name in TABLES}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("uninterrupted")
    run_sweep(SPEC, out, workers=1, progress=False)
    return tables(out)


def journal_rows(out: Path) -> int:
    """Whole rows in the journal (a line cut short by a kill is not one)."""
    path = out / storage.JOURNAL_FILE
    return max(0, path.read_bytes().count(b"\n") - 1) if path.exists() else 0


def cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def pool_workers() -> list[int]:
    """Spawned multiprocessing workers among this process's children (not the resource
    tracker)."""
    pids = []
    for task in Path("/proc/self/task").iterdir():
        pids += [int(p) for p in (task / "children").read_text().split()]
    return [p for p in pids if b"spawn_main" in cmdline(p)]


def descendants(pid: int) -> set[int]:
    """All processes below `pid` (children, their children, ...), from /proc/*/stat."""
    parent = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            parent[int(p.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    below, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, par in parent.items() if par in frontier} - below
        below |= frontier
    return below


def ray_task_workers() -> list[int]:
    """Ray worker processes of this test's own Ray instance busy with a sweep task (their
    title is ray::run_task); other Ray users on the machine are left alone."""
    return [p for p in descendants(os.getpid()) if cmdline(p).startswith(b"ray::run_task")]


class Killer(threading.Thread):
    """SIGKILLs one process found by `find` once `ready()` holds; `killed` holds its pid."""

    def __init__(self, find: Callable[[], list[int]], ready: Callable[[], bool]):
        super().__init__(daemon=True)
        self.find, self.ready, self.killed, self.stop = find, ready, None, threading.Event()

    def run(self):
        while not self.stop.is_set():
            pids = self.find() if self.ready() else []
            if pids:
                os.kill(pids[0], signal.SIGKILL)
                self.killed = pids[0]
                return
            time.sleep(0.02)


def run_with_killer(out: Path, find, **kwargs) -> Killer:
    killer = Killer(find, lambda: journal_rows(out) >= 2)
    killer.start()
    try:
        run_sweep(SPEC, out, progress=False, **kwargs)
    finally:
        killer.stop.set()
        killer.join()
    return killer


def test_a_killed_local_worker_is_replaced_and_the_tables_are_exact(tmp_path, reference):
    killer = run_with_killer(tmp_path, pool_workers, workers=2)
    assert killer.killed is not None, "no worker was killed: the sweep ended too soon"
    assert tables(tmp_path) == reference
    assert journal_rows(tmp_path) == 24                  # no realisation run twice


def test_a_killed_ray_worker_task_is_retried_and_the_tables_are_exact(tmp_path, reference):
    pytest.importorskip("ray")
    killer = run_with_killer(tmp_path, ray_task_workers, backend="ray", workers=2)
    assert killer.killed is not None, "no Ray worker was killed: the sweep ended too soon"
    assert tables(tmp_path) == reference
    assert journal_rows(tmp_path) == 24


def test_a_killed_sweep_with_its_workers_resumes_to_the_same_tables(tmp_path, reference):
    spec_file, out, log = tmp_path / "spec.json", tmp_path / "sweep", tmp_path / "stderr.txt"
    spec_file.write_text(SPEC.to_json())
    proc = subprocess.Popen([sys.executable, "-m", "tpacc_gym.cli.main", "sweep", "--spec",
                             str(spec_file), "--out", str(out), "--workers", "2", "--json"],
                            stdout=subprocess.DEVNULL, stderr=log.open("w"),
                            start_new_session=True)
    deadline = time.time() + 300
    while journal_rows(out) < 4:
        if proc.poll() is not None or time.time() > deadline:
            pytest.fail(f"the sweep ended before it could be killed: {log.read_text()}")
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)                  # the sweep and both workers
    proc.wait()
    before = journal_rows(out)
    assert before < 24
    resumed = run_sweep(SPEC, out, workers=2, progress=False)
    assert resumed.ran == 24 - before
    assert tables(out) == reference


def test_a_task_that_keeps_killing_its_worker_stops_the_sweep_with_a_clear_error(tmp_path):
    spec = SweepSpec(curves=(Curve("x", tg.Scenario(q_in=2000, road=ROAD, warmup=100,
                                                     av_share=0.5, av_model="external"),
                                   "q_on", (300.0,), policy="os:system:kill -9 $PPID"),),
                     runs=2, duration=120, chunk=1)
    with pytest.raises(RuntimeError, match="died 3 times in a row"):
        run_sweep(spec, tmp_path, workers=2, progress=False, trusted_code=["os:system"])
    assert journal_rows(tmp_path) == 0


def start_sweep(spec_file: Path, out: Path, log: Path, *extra: str) -> subprocess.Popen:
    """`tpacc-gym sweep --spec` with 2 workers in a session of its own; returns once it has
    journaled a row (its workers are busy, its folder locked)."""
    proc = subprocess.Popen([sys.executable, "-m", "tpacc_gym.cli.main", "sweep", "--spec",
                             str(spec_file), "--out", str(out), "--workers", "2", "--json",
                             *extra],
                            stdout=subprocess.DEVNULL, stderr=log.open("w"),
                            start_new_session=True)
    deadline = time.time() + 300
    while journal_rows(out) < 1:
        if proc.poll() is not None or time.time() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail(f"the sweep ended before the test could act: {log.read_text()}")
        time.sleep(0.02)
    return proc


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("backend", ["local", "ray"])
def test_workers_end_within_seconds_when_the_sweep_process_is_killed_alone(tmp_path, backend):
    if backend == "ray":
        pytest.importorskip("ray")
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(SPEC.to_json())
    proc = start_sweep(spec_file, tmp_path / "sweep", tmp_path / "stderr.txt", "--backend",
                       backend)
    try:
        children = descendants(proc.pid)
        if backend == "local":
            assert len([p for p in children if b"spawn_main" in cmdline(p)]) == 2
        else:                                          # the raylet, its agents and workers
            assert any(cmdline(p).startswith(b"ray::") for p in children)
        os.kill(proc.pid, signal.SIGKILL)              # the main process only, not the group
        proc.wait()
        deadline = time.time() + (5.0 if backend == "local" else 10.0)
        while any(alive(p) for p in children) and time.time() < deadline:
            time.sleep(0.05)
        assert not [p for p in children if alive(p)], "orphaned workers outlived the sweep"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_a_second_sweep_on_a_folder_in_use_fails_at_once_naming_the_holder(tmp_path):
    """The holder runs 5 times SPEC's work, so it is still running when the second starts (the
    second could only succeed once the lock is free); after the holder is killed the lock is
    free at once."""
    from tpacc_gym.processes import folder_lock

    spec_file, out = tmp_path / "spec.json", tmp_path / "sweep"
    spec_file.write_text(dataclasses.replace(SPEC, runs=40).to_json())
    proc = start_sweep(spec_file, out, tmp_path / "stderr.txt")
    try:
        t0 = time.time()
        second = subprocess.run([sys.executable, "-m", "tpacc_gym.cli.main", "sweep", "--spec",
                                 str(spec_file), "--out", str(out), "--workers", "1"],
                                capture_output=True, text=True, timeout=120)
        assert second.returncode == 2 and "Traceback" not in second.stderr, second.stderr
        assert f"is in use by another process (pid {proc.pid} on " in second.stderr
        assert time.time() - t0 < 30                  # at once: no realisation was run
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    with folder_lock(out, "the test"):                # the lock died with its holder
        assert "the test" in (out / ".lock").read_text()


def test_a_ray_sweep_checks_its_folder_before_ray_starts_and_leaves_no_empty_folder(
        tmp_path, monkeypatch):
    """A folder in use fails before Ray starts; a backend that fails to start leaves no folder
    behind when the sweep made it and ran nothing."""
    from tpacc_gym.experiments import sweep as sweep_module
    from tpacc_gym.processes import FolderInUse, folder_lock

    started = []

    def failing_session(workers, address=None):
        started.append(workers)
        raise ConnectionError("the backend did not start")

    monkeypatch.setattr(sweep_module, "ray_session", failing_session)
    busy = tmp_path / "busy"
    busy.mkdir()
    with folder_lock(busy, "the test"):
        with pytest.raises(FolderInUse):
            run_sweep(SPEC, busy, backend="ray", workers=1, progress=False)
    assert started == []                                  # Ray was never asked to start
    fresh = tmp_path / "fresh" / "sweep"
    with pytest.raises(ConnectionError, match="did not start"):
        run_sweep(SPEC, fresh, backend="ray", workers=1, progress=False)
    assert started == [1] and not fresh.exists()
