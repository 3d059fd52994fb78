"""The numba decorator of every core kernel, with a cache that cannot go stale.

numba's on-disk cache checks only the source file of the cached function itself, so editing a rule
in kk.py would leave a stale compiled `step.advance` in use. Unless NUMBA_CACHE_DIR is set, the
cache therefore lives in a folder named by a digest of the sources of every folder that holds
kernels (tpacc_gym/core and tpacc_gym/control, whose kernels call the core's): any edit starts
afresh.
TPACC_GYM_NUMBA_CACHE=0 switches the cache off. Results are the same with a cold cache, a warm
one, none, and under NUMBA_DISABLE_JIT=1, where the kernels run unchanged as Python
(tests/reliability/test_determinism.py).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from numba import config, njit

# Folders of the package whose modules define kernels (read as files here, not imported).
KERNEL_FOLDERS = ("core", "control")


def core_source_digest() -> str:
    """sha256 (first 16 hex digits) over the contents of the *.py files of KERNEL_FOLDERS."""
    package = Path(__file__).parents[1]
    h = hashlib.sha256()
    for folder in KERNEL_FOLDERS:
        for path in sorted((package / folder).glob("*.py")):
            h.update(f"{folder}/{path.name}".encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "tpacc-gym", "numba-" + core_source_digest())


def cache_enabled() -> bool:
    """False when TPACC_GYM_NUMBA_CACHE is "0" (or "false", "no", "off"): then every process
    compiles the kernels afresh and writes nothing (read-only homes, untrusted caches)."""
    return os.environ.get("TPACC_GYM_NUMBA_CACHE", "1").strip().lower() not in (
        "0", "false", "no", "off")


if not os.environ.get("NUMBA_CACHE_DIR"):
    config.CACHE_DIR = _cache_dir()

kernel = njit(cache=cache_enabled())


def compiled_entry(dispatcher, args: tuple):
    """The compiled overload of a kernel for the numba types of `args`, callable directly.

    Calling it skips numba's per-call type resolution (about 9 µs per call for the NamedTuple
    arguments of the env kernels, a fifth of an env step). Only valid for later calls whose
    arguments have exactly these numba types (same dtypes, ndim and layout): callers pass their
    own preallocated buffers. Under NUMBA_DISABLE_JIT the plain function is returned.
    """
    if config.DISABLE_JIT or not hasattr(dispatcher, "compile"):
        return dispatcher
    return dispatcher.compile(tuple(dispatcher.typeof_pyval(a) for a in args))
