"""What long commands show on the console: progress of long work, and defaults in --help.

Progress (`progress_bar`): a tqdm bar on a terminal; when stderr is not a terminal (a pipe, a
log file, a notebook's captured output) plain lines instead, one every 10 % of the work, e.g.

    sweep: 40 % (400/1,000 runs), 33 s elapsed, ETA 50 s

Work that ends within QUIET_S seconds prints no line (a short simulation stays quiet in a
script's output); progress=False is always silent, progress=True always shows a tqdm bar.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

# Seconds of work before the first progress line of a piped run is printed.
QUIET_S = 2.0
# A piped run's progress line every this many percent.
EVERY_PERCENT = 10


def wanted(progress: bool | None) -> bool:
    """Whether a terminal progress bar is wanted: progress=None means only when stderr is a
    terminal."""
    return sys.stderr.isatty() if progress is None else bool(progress)


def progress_bar(total: int, progress: bool | None, desc: str, unit: str, **kwargs):
    """Progress of `total` units of work, with tqdm's update(n) and close(): a tqdm bar when
    `wanted` (kwargs go to tqdm), `ProgressLines` on stderr when progress is None and stderr is
    no terminal, None when progress is False or there is nothing to do."""
    if progress is False or total == 0:
        return None
    if wanted(progress):
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, unit=unit, **kwargs)
    return ProgressLines(total, desc, unit)


def duration_text(seconds: float) -> str:
    """A duration as people read it: "33 s", "4.5 min", "2.3 h"."""
    if seconds < 100:
        return f"{seconds:.0f} s"
    if seconds < 6000:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def _plural(unit: str) -> str:
    return unit if unit in ("s", "") or unit.endswith("s") else unit + "s"


class ProgressLines:
    """tqdm's update(n) / close() as plain lines on `stream` (default stderr): one line each time
    the work crosses a multiple of `every` percent, with the elapsed time and the ETA
    (elapsed · left / done), once at least `quiet_s` seconds (default QUIET_S) have passed.
    update() is cheap (a sum and a comparison), so it may be called for every step."""

    def __init__(self, total: int, desc: str, unit: str, *, every: int = EVERY_PERCENT,
                 quiet_s: float | None = None, stream=None, clock=time.monotonic):
        if total <= 0:
            raise ValueError(f"ProgressLines: total = {total!r} must be > 0")
        self.total, self.desc, self.unit = total, desc, _plural(unit)
        self.every = every
        self.quiet_s = QUIET_S if quiet_s is None else quiet_s
        self.stream, self.clock = stream, clock
        self.n = 0
        self.lines = 0                              # lines printed
        self._t0 = clock()
        self._percent = 0                           # the last multiple of `every` crossed
        self._next = self._threshold(every)
        self.closed = False

    def _threshold(self, percent: int) -> float:
        return math.ceil(self.total * percent / 100)

    def update(self, n: float = 1) -> None:
        self.n += n
        if self.n >= self._next and not self.closed:
            self._crossed()

    def _crossed(self) -> None:
        percent = min(100, int(100 * self.n / self.total) // self.every * self.every)
        self._percent = percent
        self._next = self._threshold(percent + self.every) if percent < 100 else math.inf
        elapsed = self.clock() - self._t0
        if elapsed < self.quiet_s:
            return
        done = min(self.n, self.total)
        eta = elapsed * (self.total - done) / done if done else math.inf
        share = int(100 * done / self.total)       # what is done (the line's trigger: `percent`)
        print(f"{self.desc}: {share} % ({_count(done)}/{_count(self.total)} {self.unit}), "
              f"{duration_text(elapsed)} elapsed"
              + (f", ETA {duration_text(eta)}" if percent < 100 else ""),
              file=self.stream if self.stream is not None else sys.stderr, flush=True)
        self.lines += 1

    def close(self) -> None:
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _count(x: float) -> str:
    return f"{x:,.0f}" if float(x).is_integer() else f"{x:,.1f}"


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """argparse's help with every option's default, "(default: X)", unless the option's help
    already shows it (holds "%(default)"), its default is None (the help says what then) or it
    is a flag (store_true and the like: off unless given); an option without help shows
    nothing, so every option has one. Descriptions keep their line breaks
    (RawDescriptionHelpFormatter). Every `tpacc-gym` command and training script uses it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("%(default)" in text or action.default is None
                or action.default is argparse.SUPPRESS or action.nargs == 0
                or not (action.option_strings or action.nargs in (argparse.OPTIONAL,
                                                                  argparse.ZERO_OR_MORE))):
            return text
        return f"{text} (default: %(default)s)"
