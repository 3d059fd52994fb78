"""Options of the test run: the long fuzzing mode (tests/reliability/test_fuzz.py).

    python -m pytest tests/reliability/test_fuzz.py --fuzz-examples 400 \
        --fuzz-report results/reliability/fuzz.json

The default run tries a few examples per fuzz target; `--fuzz-examples` sets hypothesis's
max_examples of every target and `--fuzz-report` writes the tally (cases, vehicle-steps,
violations, expected and unexpected exceptions) as JSON. The tally is printed in either case.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict
from pathlib import Path

import pytest

DEFAULT_FUZZ_EXAMPLES = 12


def pytest_addoption(parser):
    group = parser.getgroup("fuzz", "fuzzing (tests/reliability/test_fuzz.py)")
    group.addoption("--fuzz-examples", type=int, default=DEFAULT_FUZZ_EXAMPLES,
                    help=f"hypothesis examples per fuzz target (default "
                         f"{DEFAULT_FUZZ_EXAMPLES}; the long mode uses hundreds)")
    group.addoption("--fuzz-report", type=Path, default=None,
                    help="write the fuzzing tally to this JSON file")


class FuzzTally:
    """Counts per fuzz target: cases (hypothesis examples), steps, vehicle-steps, documented
    ValueErrors raised as expected, and wall time."""

    def __init__(self):
        self.targets: dict[str, dict] = defaultdict(lambda: defaultdict(int))
        self.t0 = time.perf_counter()

    def add(self, target: str, **counts: int) -> None:
        for k, n in counts.items():
            self.targets[target][k] += int(n)

    def as_dict(self) -> dict:
        total = defaultdict(int)
        for counts in self.targets.values():
            for k, n in counts.items():
                total[k] += n
        return {"targets": {t: dict(c) for t, c in sorted(self.targets.items())},
                "total": dict(total), "wall_s": round(time.perf_counter() - self.t0, 1)}


_TALLY = FuzzTally()


@pytest.fixture(scope="session")
def fuzz_tally() -> FuzzTally:
    return _TALLY


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not _TALLY.targets:
        return
    report = _TALLY.as_dict()
    t = report["total"]
    terminalreporter.write_line(
        f"fuzzing: {t.get('cases', 0)} cases, {t.get('vehicle_steps', 0):,} vehicle-steps, "
        f"{t.get('expected_errors', 0)} documented ValueErrors, {report['wall_s']} s")
    path = config.getoption("--fuzz-report")
    if path is not None:
        from tpacc_gym.bench import git_commit, machine_info

        report["exit_status"] = int(exitstatus)
        report["commit"], report["machine"] = git_commit(), machine_info()
        report["examples_per_target"] = config.getoption("--fuzz-examples")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=1) + "\n")
