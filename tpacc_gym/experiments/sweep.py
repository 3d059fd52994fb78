"""Run a P(B) sweep: plan the missing realisations, execute them on a backend, keep every finished
task in the journal, and write the sorted tables (see storage.py).

Backends: "local" (processes on this machine, all cores by default) and "ray" (a local Ray
instance, or an existing cluster with `address`). Both run the same `run_task` on the same
tasks, so they give the same tables.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import socket
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from tpacc_gym.agents.specs import check_policy_spec, policy_problem
from tpacc_gym.experiments import storage
from tpacc_gym.experiments.spec import SweepSpec, scenario_seed
from tpacc_gym.experiments.tasks import ROW_FIELDS, Task, run_task
from tpacc_gym.extras import require
from tpacc_gym.files import without_nan
from tpacc_gym.metrics.probability import fit_logistic, wilson_interval
from tpacc_gym.metrics.served import POINT_FIELDS, SERVED_FIELDS, summarise_point
from tpacc_gym.processes import die_with_parent, folder_lock, started_processes_end_with_us
from tpacc_gym.progress import progress_bar

BACKENDS = ("local", "ray")
SUMMARY_FIELDS = ("curve", "flow_index", "q_in", "q_on", "q_sum", "av_share_in", "av_share_on",
                  "av_model", "runs", "breakdowns", "p", "low", "high",
                  "mean_breakdown_time_s", *POINT_FIELDS)
FIT_FIELDS = ("curve", "axis", "q_p", "beta", "converged", "n_points")


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """The sorted tables of a finished sweep (lists of dicts) and where they were written."""

    runs: list[dict]
    summary: list[dict]
    fits: list[dict]
    out: Path
    ran: int            # realisations run by this call (0 if everything was already done)


def check_policies(spec: SweepSpec, trusted: tuple[str, ...] = ()) -> None:
    """Refuse, before any work, a curve whose policy names code not in `trusted` or names a
    preset or model file that does not exist (`tpacc_gym.agents.specs.check_policy_spec`)."""
    for curve in spec.curves:
        if curve.policy is None:
            continue
        where = f"curve {curve.label!r}: policy"
        check_policy_spec(curve.policy, trusted, where)
        problem = policy_problem(curve.policy)
        if problem is not None:
            raise ValueError(f"{where} = {curve.policy!r}: {problem}")


def plan(spec: SweepSpec, done: set[tuple[str, int, int]],
         trusted: tuple[str, ...] = ()) -> list[Task]:
    """Tasks for every realisation not in `done` ((curve, flow_index, run) keys), in chunks;
    `trusted`: the code a policy may name (`check_policies`)."""
    tasks = []
    for curve in spec.curves:
        for k, sc in enumerate(curve.scenarios()):
            missing = [r for r in range(spec.runs) if (curve.label, k, r) not in done]
            key = scenario_seed(spec.seed, sc)
            for lo in range(0, len(missing), spec.chunk):
                tasks.append(Task(curve=curve.label, flow_index=k, scenario=sc, seed_key=key,
                                  runs=tuple(missing[lo: lo + spec.chunk]),
                                  duration=spec.duration, criterion=spec.criterion,
                                  policy=curve.policy, trusted=trusted))
    return tasks


def one_thread_per_worker() -> None:
    """Initializer of worker processes: each runs one task on one core, so the math libraries
    a policy uses (torch, OpenMP, BLAS) get one thread; several threads per worker on a shared
    core made a learned policy's sweep 20 times slower. A worker ends soon after the sweep's
    process does, however that ends (`processes.die_with_parent`)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    die_with_parent()


# Process pools in a row that may break (a worker killed, out of memory) without finishing a
# task before the sweep gives up. (The Ray backend retries each task up to 3 times instead.)
MAX_RETRIES = 3


def _local(tasks: list[Task], workers: int) -> Iterator[list[dict]]:
    """Run tasks in `workers` spawned processes, yielding each task's rows as it finishes.

    A worker that dies breaks the whole process pool: the tasks not finished are run again in a
    fresh pool, so a killed worker costs only the time of the tasks in flight. After MAX_RETRIES
    broken pools in a row with no task finished, the sweep stops with an error (finished tasks
    are in the journal).
    """
    if workers == 1:
        for task in tasks:
            yield run_task(task)
        return
    todo, failures = list(range(len(tasks))), 0
    while todo:
        left = yield from _local_pool(tasks, todo, workers)
        failures = 0 if len(left) < len(todo) else failures + 1
        if left and failures >= MAX_RETRIES:
            raise RuntimeError(
                f"sweep worker processes died {failures} times in a row before finishing any "
                f"of the {len(left)} remaining tasks (finished tasks are kept: run the sweep "
                f"again to resume). If run_sweep is called from a script, guard the call with "
                f"`if __name__ == '__main__':` (workers are spawned and import the script)")
        todo = left


def _local_pool(tasks: list[Task], todo: list[int], workers: int) -> Iterator[list[dict]]:
    """One process pool over tasks[todo], yielding rows; returns the indices of the tasks left
    unfinished when the pool broke ([] if it did not)."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=one_thread_per_worker)
    try:
        pending, left = {}, []
        for k, i in enumerate(todo):
            try:
                pending[pool.submit(run_task, tasks[i])] = i
            except BrokenProcessPool:               # a worker died while tasks were queued
                left = todo[k:]
                break
        while pending and not left:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                try:
                    rows = fut.result()
                except BrokenProcessPool:
                    left.append(i)
                    continue
                yield rows
        for fut in [f for f in pending if left and f.done() and f.exception() is None]:
            pending.pop(fut)                  # finished just before the pool broke
            yield fut.result()
        return sorted(left + list(pending.values())) if left else []
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


# The client preface of HTTP/2 with an empty SETTINGS frame: Ray's GCS and Ray Client servers
# speak gRPC, so they answer with a SETTINGS frame (type 4) of their own.
_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def parse_address(address: str) -> tuple[str, int]:
    """(host, port) of a Ray address "host:port" or "ray://host:port"; ValueError otherwise."""
    rest = address[len("ray://"):] if address.startswith("ray://") else address
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"Ray address {address!r} must be host:port (or ray://host:port)")
    return host.strip("[]"), int(port)


def check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast, in one line, unless a Ray cluster answers at `address` (host:port): a TCP
    connection within timeout_s, and an answer to HTTP/2's preface (Ray's servers speak gRPC;
    with RAY_USE_TLS set, the TCP connection only). Without this check ray.init retries an
    unreachable or wrong address for minutes, printing its warnings."""
    host, port = parse_address(address)
    advice = "start one with `ray start --head` or drop --address to run locally"
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except OSError as exc:
        raise ConnectionError(f"no Ray cluster reachable at {address!r} ({exc}); {advice}"
                              ) from exc
    if os.environ.get("RAY_USE_TLS", "0").lower() in ("1", "true"):
        sock.close()                          # a TLS server does not answer a plain preface
        return
    answer = b""
    with sock:
        try:
            sock.settimeout(timeout_s)
            sock.sendall(_HTTP2_PREFACE)
            while len(answer) < 9:
                chunk = sock.recv(9 - len(answer))
                if not chunk:
                    break
                answer += chunk
        except OSError:
            pass
    if len(answer) < 9 or answer[3] != 0x04:
        raise ConnectionError(f"no Ray cluster at {address!r}: something listens there but "
                              f"does not answer as Ray's gRPC server within {timeout_s:g} s; "
                              f"give the head node's address (`ray start --head` prints it, "
                              f"port 6379 by default)")


@contextlib.contextmanager
def ray_session(workers: int, address: str | None = None):
    """Ray, up for the block: the cluster at `address` (checked first, `check_reachable`), or a
    local instance of `workers` CPUs that ends with this process; shut down after the block if
    this call started it. An initialised Ray (a caller's session) is used as it is."""
    ray = require("ray", "ray", "the ray backend of sweeps")
    if ray.is_initialized():
        yield ray
        return
    if address:
        check_reachable(address)
    kwargs = {"address": address} if address else {"num_cpus": workers}
    start = lambda: ray.init(include_dashboard=False, log_to_driver=False,  # noqa: E731
                             **kwargs)
    if address:
        try:
            start()
        except (ConnectionError, RuntimeError, TimeoutError) as exc:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise ConnectionError(f"could not join the Ray cluster at {address!r}: {first}"
                                  ) from exc
    else:                                     # our own local cluster: it ends with us
        started_processes_end_with_us(start)
    try:
        yield ray
    finally:
        ray.shutdown()


def _ray(tasks: list[Task], workers: int, address: str | None) -> Iterator[list[dict]]:
    with ray_session(workers, address) as ray:
        remote = ray.remote(max_retries=3, runtime_env={"env_vars": {
            "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}})(run_task)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])


def run_sweep(spec: SweepSpec, out, *, backend: str = "local", workers: int | None = None,
              address: str | None = None, progress: bool | None = None,
              trusted_code=()) -> SweepResult:
    """Run (or resume) `spec` into folder `out`; returns the sorted tables.

    trusted_code: "module:function" factories a curve's policy may name as Python code (the
    command line's --trust-code); a spec alone names only presets and model files.

    Finished realisations in out/journal.csv are not run again; the tables equal those of an
    uninterrupted run on any backend with any number of workers. workers: processes or Ray CPUs
    (default: all cores). address: an existing Ray cluster (backend "ray"). The Ray backend is
    up (an unreachable address refused in one line) before `out` is created.
    """
    if not isinstance(spec, SweepSpec):
        raise TypeError(f"run_sweep: spec = {spec!r} must be a SweepSpec")
    if backend not in BACKENDS:
        raise ValueError(f"run_sweep: backend = {backend!r} is not one of {list(BACKENDS)}")
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"run_sweep: workers = {workers!r} must be an integer >= 1")
    if address is not None and backend != "ray":
        raise ValueError("run_sweep: address is only used with backend = 'ray'")
    trusted = tuple(trusted_code)
    check_policies(spec, trusted)
    out = Path(out)
    if backend == "ray" and address:
        require("ray", "ray", "the ray backend of sweeps")
        check_reachable(address)              # before anything is written
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        with folder_lock(out, f"tpacc-gym sweep of {len(spec.curves)} curve(s)"):
            return _run(spec, out, backend, workers, address, progress, trusted)
    except BaseException:
        if created and not storage.read_journal(out):      # nothing done: leave no folder
            shutil.rmtree(out, ignore_errors=True)
        raise


def _run(spec: SweepSpec, out: Path, backend: str, workers: int, address: str | None,
         progress: bool | None, trusted: tuple[str, ...]) -> SweepResult:
    """`run_sweep`'s work, in a folder it holds the lock of: the folder's checks first, then
    the backend (Ray starts only for a sweep that can run)."""
    storage.prepare(out, spec)
    done_rows = storage.read_journal(out, spec)
    done = {(r["curve"], r["flow_index"], r["run"]) for r in done_rows}
    tasks = plan(spec, done, trusted)
    todo = sum(len(t.runs) for t in tasks)
    with contextlib.ExitStack() as backend_up:
        if backend == "ray" and tasks:
            backend_up.enter_context(ray_session(workers, address))
        _run_tasks(tasks, todo, out, backend, workers, address, progress)
    return finish(spec, out, ran=todo)


def _run_tasks(tasks: list[Task], todo: int, out: Path, backend: str, workers: int,
               address: str | None, progress: bool | None) -> None:
    """Run `tasks` (`todo` realisations) on the backend, appending their rows to the journal."""
    bar = progress_bar(todo, progress, "sweep", "run", smoothing=0.1)
    journal = storage.Journal(out)
    try:
        results = _local(tasks, workers) if backend == "local" else _ray(tasks, workers,
                                                                           address)
        for rows in results:
            journal.append(rows)
            if bar is not None:
                bar.update(len(rows))
    finally:
        journal.close()
        if bar is not None:
            bar.close()


def finish(spec: SweepSpec, out: Path, ran: int = 0) -> SweepResult:
    """Sorted runs, summary and fits from the journal, written as runs/summary/fits.csv."""
    rows = [{k: v for k, v in r.items() if k != "_line"}
            for r in storage.read_journal(out, spec)]
    order = {c.label: i for i, c in enumerate(spec.curves)}
    rows = sorted(rows, key=lambda r: (order[r["curve"]], r["flow_index"], r["run"]))
    expected = spec.runs * sum(len(c.flows) for c in spec.curves)
    if len(rows) != expected:
        raise RuntimeError(f"sweep in {out} has {len(rows)} of {expected} realisations; run "
                           f"it again to finish")
    summary = summarise(rows)
    fits = fit_curves(spec, summary)
    storage.write_table(out / "runs.csv", rows, ROW_FIELDS)
    storage.write_table(out / "summary.csv", summary, SUMMARY_FIELDS)
    storage.write_table(out / "fits.csv", fits, FIT_FIELDS)
    return SweepResult(runs=rows, summary=summary, fits=fits, out=out, ran=ran)


def summarise(rows: list[dict]) -> list[dict]:
    """P(B) with its 95 % Wilson interval per (curve, flow), in the order of the rows, with
    what traffic the point saw and served (`metrics.served.summarise_point`)."""
    groups: dict[tuple[str, int], list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["curve"], r["flow_index"])].append(r)
    out = []
    for (curve, k), rs in groups.items():
        n_b = sum(r["breakdown"] for r in rs)
        low, high = wilson_interval(n_b, len(rs))
        times = [r["breakdown_time_s"] for r in rs if r["breakdown"]]
        first = rs[0]
        out.append({
            "curve": curve, "flow_index": k,
            **{f: first[f] for f in ("q_in", "q_on", "q_sum", "av_share_in", "av_share_on",
                                     "av_model")},
            "runs": len(rs), "breakdowns": n_b, "p": n_b / len(rs), "low": low, "high": high,
            "mean_breakdown_time_s": float(np.mean(times)) if times else None,
            **without_nan(summarise_point(
                {f: [r[f] for r in rs] for f in SERVED_FIELDS}, [r["breakdown"] for r in rs],
                first["q_sum"], breakdown_time=[r["breakdown_time_s"] for r in rs])),
        })
    return out


def fit_curves(spec: SweepSpec, summary: list[dict]) -> list[dict]:
    """Logistic fit P(B)(q_sum) per curve (q_P in veh/h, β in h/veh); NaN with < 2 flows."""
    fits = []
    for curve in spec.curves:
        pts = [s for s in summary if s["curve"] == curve.label]
        if len({s["q_sum"] for s in pts}) < 2:
            fits.append({"curve": curve.label, "axis": curve.axis, "q_p": math.nan,
                         "beta": math.nan, "converged": False, "n_points": len(pts)})
            continue
        fit = fit_logistic([s["q_sum"] for s in pts], [s["breakdowns"] for s in pts],
                           [s["runs"] for s in pts])
        fits.append({"curve": curve.label, "axis": curve.axis, "q_p": fit.q_p,
                     "beta": fit.beta, "converged": fit.converged, "n_points": fit.n_points})
    return fits
