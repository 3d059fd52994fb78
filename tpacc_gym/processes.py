"""Processes that do not outlive their parent, and output folders one process at a time.

`die_with_parent()` (an initializer of worker processes): a daemon thread checks every
POLL_S s whether the process that started the worker is still its parent, and ends the worker
(os._exit) when it is not, so the workers of a sweep killed with SIGKILL end within a second
instead of running on orphaned.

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
