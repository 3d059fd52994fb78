"""Progress bars of long work (tqdm): shown when asked, or by default only on a terminal."""

from __future__ import annotations

import sys


def wanted(progress: bool | None) -> bool:
    """progress=None means: only when stderr is a terminal."""
    return sys.stderr.isatty() if progress is None else bool(progress)


def progress_bar(total: int, progress: bool | None, desc: str, unit: str, **kwargs):
    """A tqdm bar of `total` units, or None when not `wanted` or there is nothing to do."""
    if not wanted(progress) or total == 0:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, **kwargs)
