"""Files that survive a kill: atomic writes, and reads that name the damaged file.

A writer killed mid-write (SIGKILL, out of memory, power loss) must leave the old content or
the new one, never a part: every result, cache, config and model file is written to a
temporary name beside its final one, synced, then moved over it (`os.replace` is atomic on
POSIX and Windows). A reader of a file that is nevertheless damaged (cut short, empty, garbage)
gets a ValueError naming the file and what it holds, not a bare JSONDecodeError.

Only the standard library (the package's own __init__ still loads numpy and numba).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np

TMP_SUFFIX = ".tmp"


class DamagedFileError(ValueError):
    """A file that exists but cannot be used as what it should hold (cut short, garbage)."""


def tmp_name(path: Path) -> Path:
    """A temporary name beside `path` to write it under before it is moved into place:
    "<name>.<pid>-<random>.tmp", unique per writer, so two processes writing the same file
    never write into each other's temporary file."""
    path = Path(path)
    return path.with_name(f"{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}{TMP_SUFFIX}")


@contextlib.contextmanager
def atomic_path(path) -> Iterator[Path]:
    """A temporary path beside `path` to write to; moved onto `path` when the block ends
    normally, removed when it raises. For writers that take a file name (SB3's model.save):

        with atomic_path(out / "best_model.zip") as tmp:
            model.save(tmp)

    The temporary name ends in ".tmp", so SB3 does not append ".zip" to it."""
    path = Path(path)
    tmp = tmp_name(path)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"atomic_path: the writer did not create {tmp}")
        _fsync(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _fsync(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def write_atomic(path, text: str) -> None:
    """Write a text file (UTF-8, line ends as given) so that readers see the old or the new
    content, never a part."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(text)


def write_json_atomic(path, obj, **dumps_kwargs) -> None:
    """`obj` as strict JSON (json.dumps with `dumps_kwargs`, then a newline), atomically; NaN
    and ±inf floats are written as null (JSON has no NaN: other tools could not read it)."""
    write_atomic(path, json.dumps(without_nan(obj), allow_nan=False, **dumps_kwargs) + "\n")


def without_nan(obj):
    """`obj` with every non-finite float (also numpy scalars, and in nested dicts, lists and
    tuples) as None; numpy scalars become Python numbers."""
    if isinstance(obj, (np.generic, np.ndarray)):
        obj = obj.tolist()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: without_nan(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [without_nan(v) for v in obj]
    return obj


def read_json(path, what: str, advice: str = ""):
    """The JSON content of `path`, which holds `what` (e.g. "cached agent results").

    FileNotFoundError naming the path if it is missing; ValueError naming the path and `what`
    if it is not valid JSON (cut short, empty, garbage bytes), followed by `advice` (e.g.
    "delete it to evaluate idm again") when given."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} ({what}) does not exist") from None
    try:
        return json.loads(raw)
    except ValueError as exc:                  # JSONDecodeError and UnicodeDecodeError
        reason = "the file is empty" if not raw.strip() else str(exc)
        raise DamagedFileError(damaged(path, what, f"is not valid JSON ({reason})", advice)
                               ) from exc


def damaged(path, what: str, problem: str, advice: str = "") -> str:
    """The message for a damaged file: "<path> (<what>) <problem>[; <advice>]"."""
    return f"{path} ({what}) {problem}" + (f"; {advice}" if advice else "")


def save_npz_atomic(path, **arrays) -> None:
    """numpy.savez_compressed of `arrays` to `path`, atomically (through a file object, so
    numpy does not append ".npz" to the temporary name)."""
    import numpy as np

    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)


def json_object(option: str, text: str | None) -> dict | None:
    """A JSON object given on the command line (None if text is empty); ValueError naming the
    option otherwise."""
    if not text:
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{option} is not valid JSON ({exc}): {text!r}") from exc
    if not isinstance(value, dict):
        raise ValueError(f"{option} must be a JSON object, got {text!r}")
    return value
