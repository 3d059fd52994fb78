"""Options of the test run: the long fuzzing mode (tests/reliability/test_fuzz.py).

    python -m pytest tests/reliability/test_fuzz.py --fuzz-examples 1000 \
        --fuzz-report results/reliability/fuzz.json

The default run tries a few examples per fuzz target, with hypothesis derandomized so that
every run of the same test selection tries the same ones (hypothesis also draws constants from
the project's imported modules, so another selection may try others). `--fuzz-examples` sets
max_examples of every target (random draws) and `--fuzz-report` writes the tally (per
target: outcome, cases, steps, vehicle-steps, documented ValueErrors raised and refused as
expected) as JSON, rewritten after each target so that a run stopped early keeps what it
did. The tally is printed in either case.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from pathlib import Path

import pytest

DEFAULT_FUZZ_EXAMPLES = 12

# One math-library thread per test process, and per subprocess a test starts (they inherit the
# environment), set before any test module imports torch or numpy. CI runs pytest-xdist with a
# worker per core: a policy's many small torch forwards with 2 intra-op threads per worker on a
# shared core ran 10 times slower (the sweep's worker initializer does the same, see
# `tpacc_gym.experiments.sweep.one_thread_per_worker`). Results do not depend on it; an
# explicit setting in the environment is kept.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


# The longest tests (25-260 s each, `--durations` of a full run on 2 cores), run first: with a
# worker per core, one of them started last would leave the other core idle for minutes at the
# end of the run. pytest-xdist hands out tests in collection order, by default in chunks of a
# quarter of each worker's share (so every long test went to the first worker); `pytest_configure`
# makes the chunks 2 tests, so each long test goes to the next free worker. The order and the
# chunks change no result.
RUN_FIRST = (
    "reliability/test_determinism.py::test_same_results_in_subprocesses_with_cold_warm_or_no_",
    "training/test_study.py::test_a_study_killed_with_its_process_group_resumes_without_",
    "test_scripts.py::test_leaderboard_script",
    "test_scripts.py::test_fleet_training_and_analysis_scripts",
    "experiments/test_sweep.py::test_ray_backend_gives_the_same_tables",
    "physics/test_kk_human_physics.py::test_breakdown_probability_rises_from_zero_to_one",
    "test_cli.py::test_bench_env_json",
    "training/test_train.py::test_ctrl_c_saves_the_model_and_a_checkpoint_to_resume_from",
    "training/test_train.py::test_resume_continues_the_step_counter",
    "training/test_train.py::test_each_algorithm_trains_saves_loads_and_evaluates",
    "test_cli.py::test_bench_train_json_and_bad_counts",
    "core/test_reference.py::test_mixed_traffic_run_invariants",
    "training/test_train.py::test_a_killed_run_resumes_its_step_counter_and_optimizer_state",
    "test_anchors.py::test_sumo_runs_the_road_and_bench_anchors_pairs_the_figures",
    "test_scripts.py::test_fig3_and_fig4_scripts",
    "reliability/test_sweep_faults.py::test_workers_end_within_seconds_when_the_sweep_process_",
    "training/test_rllib.py::test_a_few_iterations_train_one_shared_module_and_export_its_actor",
    "reliability/test_sweep_faults.py::test_a_killed_ray_worker_task_is_retried_and_the_tables",
    "test_scripts.py::test_fig1_and_fig2_scripts",
    "test_docs.py::test_python_block_runs_alone_and_prints_what_the_page_shows",
)


def _first_rank(item) -> int:
    """Index of the item's entry in RUN_FIRST (len(RUN_FIRST) if none)."""
    nodeid = item.nodeid.split("tests/", 1)[-1]
    for rank, prefix in enumerate(RUN_FIRST):
        if nodeid.startswith(prefix):
            return rank
    return len(RUN_FIRST)


def pytest_collection_modifyitems(session, config, items):
    """RUN_FIRST's tests first, in its order; the rest keep theirs (a stable sort)."""
    items.sort(key=_first_rank)


def pytest_addoption(parser):
    group = parser.getgroup("fuzz", "fuzzing (tests/reliability/test_fuzz.py)")
    group.addoption("--fuzz-examples", type=int, default=DEFAULT_FUZZ_EXAMPLES,
                    help=f"hypothesis examples per fuzz target (default "
                         f"{DEFAULT_FUZZ_EXAMPLES}, derandomized; the long mode uses hundreds)")
    group.addoption("--fuzz-report", type=Path, default=None,
                    help="write the fuzzing tally to this JSON file")


class FuzzTally:
    """Counts per fuzz target: cases (hypothesis examples), steps, vehicle-steps, documented
    ValueErrors raised as expected; the outcome of each target's test; wall time."""

    def __init__(self):
        self.targets: dict[str, dict] = defaultdict(lambda: defaultdict(int))
        self.outcomes: dict[str, str] = {}
        self.t0 = time.perf_counter()
        self.commit = self.machine = None

    def add(self, target: str, **counts: int) -> None:
        for k, n in counts.items():
            self.targets[target][k] += int(n)

    def as_dict(self) -> dict:
        total = defaultdict(int)
        for counts in self.targets.values():
            for k, n in counts.items():
                total[k] += n
        return {"targets": {t: dict(c) for t, c in sorted(self.targets.items())},
                "outcomes": dict(self.outcomes), "total": dict(total),
                "wall_s": round(time.perf_counter() - self.t0, 1),
                "commit": self.commit, "machine": self.machine}


_TALLY = FuzzTally()


@pytest.fixture(scope="session")
def fuzz_tally() -> FuzzTally:
    return _TALLY


@pytest.fixture(scope="session")
def fuzz_settings(request):
    """hypothesis settings of the fuzz targets: the default run tries the same few cases every
    time (derandomized), the long mode (--fuzz-examples N) draws at random."""
    from hypothesis import HealthCheck, settings

    examples = request.config.getoption("--fuzz-examples")
    return settings(max_examples=examples, deadline=None, database=None,
                    derandomize=examples == DEFAULT_FUZZ_EXAMPLES,
                    suppress_health_check=list(HealthCheck))


def pytest_configure(config):
    """pytest-xdist's --maxschedchunk 2 unless given (see RUN_FIRST); the fuzz report's
    provenance."""
    if getattr(config.option, "maxschedchunk", "absent") is None:
        config.option.maxschedchunk = 2
    if config.getoption("--fuzz-report") is not None:
        from tpacc_gym.provenance import git_commit, machine_info

        _TALLY.commit, _TALLY.machine = git_commit(), machine_info()   # the code that runs


def _write_report(config) -> None:
    path = config.getoption("--fuzz-report")
    if path is None or not _TALLY.targets:
        return
    from tpacc_gym.files import write_json_atomic

    report = _TALLY.as_dict()
    report["examples_per_target"] = config.getoption("--fuzz-examples")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, report, indent=1)


def pytest_runtest_logreport(report):
    if report.when == "call" and "test_fuzz" in report.nodeid:
        _TALLY.outcomes[report.nodeid.rsplit("::", 1)[-1]] = report.outcome
        _write_report(_CONFIG[0])


_CONFIG: list = []


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session):
    _CONFIG[:] = [session.config]


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not _TALLY.targets:
        return
    t = _TALLY.as_dict()["total"]
    terminalreporter.write_line(
        f"fuzzing: {t.get('cases', 0)} cases, {t.get('vehicle_steps', 0):,} vehicle-steps, "
        f"{t.get('expected_errors', 0)} documented ValueErrors, outcomes {_TALLY.outcomes}")
    _write_report(config)
