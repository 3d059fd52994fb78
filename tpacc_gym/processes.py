"""Processes that do not outlive their parent, and output folders one process at a time.

`die_with_parent()` (an initializer of worker processes): a daemon thread checks every
POLL_S s whether the process that started the worker is still its parent, and ends the worker
(os._exit) when it is not, so the workers of a sweep killed with SIGKILL end within a second
instead of running on orphaned.

`kill_when_gone(pids)`: the same for processes that are not our children's children in the
usual sense, such as the local Ray cluster `ray.init()` starts: a watcher SIGKILLs them when this
process is gone (Ray's dashboard and runtime-env agents otherwise outlive a killed driver).

`folder_lock(folder, what)`: an exclusive lock (fcntl.flock on `<folder>/.lock`) held for the
life of a sweep; a second process on the same folder fails at once with `FolderInUse`, naming
the holder's pid. The kernel drops the lock when the holder dies, however it dies, so a killed
sweep never leaves a stale lock. (Without fcntl, on Windows, the folder is not locked.)

Only the standard library, so every layer may use it.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

# Seconds between two checks of a worker's parent.
POLL_S = 0.25
LOCK_FILE = ".lock"


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(POLL_S)
    os._exit(1)                      # the parent is gone: nothing would collect our results


def die_with_parent() -> None:
    """End this process soon after its parent ends (see the module docstring)."""
    parent = os.getppid()
    threading.Thread(target=_watch_parent, args=(parent,), name="die-with-parent",
                     daemon=True).start()


def _start_time(pid: int) -> int | None:
    """The start time of process `pid` (clock ticks since boot, Linux), or None if it is gone."""
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def descendants(pid: int) -> list[int]:
    """The processes below `pid` (children, their children, ...), from /proc (Linux; [] where
    there is no /proc)."""
    parent = {}
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            parent[int(entry.name)] = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
    below, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parent.items() if p in frontier} - below
        below |= frontier
    return sorted(below)


# The watcher of `kill_when_gone`: once its parent has gone, SIGKILL every listed process that
# is still the one listed (the same start time), then exit.
_WATCHER = """
import json, os, signal, sys, time
parent, procs, poll = int(sys.argv[1]), json.loads(sys.argv[2]), float(sys.argv[3])
def start(pid):
    try:
        return int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None
while os.getppid() == parent:
    time.sleep(poll)
for pid, t0 in procs:
    if start(pid) == t0:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
"""


def kill_when_gone(pids) -> None:
    """Make sure the processes `pids` (e.g. the local Ray cluster this process started) end
    when this process does, however it ends: a small watcher process SIGKILLs those still alive
    (checked by start time, never a reused pid) once this process is gone. Linux only; a no-op
    without /proc."""
    import json
    import subprocess
    import sys

    procs = [(pid, t) for pid in pids if (t := _start_time(pid)) is not None]
    if not procs:
        return
    subprocess.Popen([sys.executable, "-c", _WATCHER, str(os.getpid()), json.dumps(procs),
                      str(POLL_S)],
                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL, close_fds=True)


def started_processes_end_with_us(start):
    """Call start() (e.g. `ray.init` of a local cluster) and `kill_when_gone` the processes it
    started below this one (those that were not there before the call); returns its result."""
    before = set(descendants(os.getpid()))
    result = start()
    kill_when_gone(sorted(set(descendants(os.getpid())) - before))
    return result


class FolderInUse(OSError):
    """Another live process holds the output folder's lock."""


@contextlib.contextmanager
def folder_lock(folder: Path, what: str) -> Iterator[None]:
    """Hold `<folder>/.lock` exclusively while the block runs (the folder must exist); raise
    FolderInUse naming the holder (pid, host, start time, `what` it runs) if another has it."""
    try:
        import fcntl
    except ImportError:                                   # Windows: no lock
        yield
        return
    path = Path(folder) / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 400, 0).decode(errors="replace").strip() or "unknown"
            raise FolderInUse(f"{folder} is in use by another process ({holder}); wait for it "
                              f"to finish or stop it, or use another output folder") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}, {what}, since "
                      f"{time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode(), 0)
        yield
    finally:
        os.close(fd)                                       # releases the lock
