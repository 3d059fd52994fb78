"""A sweep on disk: spec.json, an append-only journal of finished realisations, final tables.

journal.csv gets the rows of each finished task at once (flushed and fsynced), so a sweep killed
at any point loses at most the tasks in flight; a line cut short by the kill is dropped on
resume. The final tables are rewritten from the journal, sorted, so they do not depend on the
order in which tasks finished: runs.csv (one row per realisation), summary.csv (P(B) and its
Wilson interval per flow), fits.csv (logistic fit per curve).
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from tpacc_gym.experiments.spec import SweepSpec, spec_from_json
from tpacc_gym.experiments.tasks import ROW_FIELDS
from tpacc_gym.files import write_atomic  # also used as storage.write_atomic
from tpacc_gym.metrics.served import SERVED_FIELDS

SPEC_FILE = "spec.json"
JOURNAL_FILE = "journal.csv"
INT_FIELDS = ("flow_index", "run", "seed_key", "queue_max_main", "queue_max_ramp", "due",
              "av_steps", "av_capped")
FLOAT_FIELDS = ("q_in", "q_on", "q_sum", "av_share_in", "av_share_on")
# Served-traffic figures that may be undefined (nothing to divide by): "" -> None.
OPTIONAL_FLOAT_FIELDS = tuple(f for f in SERVED_FIELDS if f not in INT_FIELDS)


def prepare(out: Path, spec: SweepSpec) -> None:
    """Create `out` for `spec`, or check that it already holds this very sweep."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / SPEC_FILE
    text = spec.to_json()
    if path.exists():
        try:
            old = spec_from_json(path.read_text())
        except (ValueError, TypeError, KeyError) as exc:
            raise ValueError(f"{path} is not a readable sweep spec ({exc}); remove it or use "
                             f"another output folder") from exc
        if old.to_json() != text:
            raise ValueError(f"{out} holds a different sweep (see {path}); resume it with the "
                             f"same arguments or use another output folder")
        return
    write_atomic(path, text + "\n")


def _parse(row: dict) -> dict:
    out = dict(row)
    for k in INT_FIELDS:
        out[k] = int(row[k])
    for k in FLOAT_FIELDS:
        out[k] = float(row[k])
    for k in OPTIONAL_FLOAT_FIELDS:
        out[k] = float(row[k]) if row[k] else None
    if row["breakdown"] not in ("True", "False"):
        raise ValueError(f"breakdown = {row['breakdown']!r}")
    out["breakdown"] = row["breakdown"] == "True"
    out["breakdown_time_s"] = float(row["breakdown_time_s"]) if row["breakdown_time_s"] else None
    return out


def read_journal(out: Path, spec: SweepSpec | None = None) -> list[dict]:
    """Rows of the journal; a trailing line cut short by a kill is dropped (and the file
    truncated to the last whole line). A corrupt line elsewhere is an error; so is, with `spec`,
    a row that does not belong to it (`check_rows`)."""
    rows = _read_rows(out / JOURNAL_FILE)
    if spec is not None:
        rows = check_rows(out / JOURNAL_FILE, rows, spec)
    return rows


def check_rows(path: Path, rows: list[dict], spec: SweepSpec) -> list[dict]:
    """The journal's rows checked against the spec, each with its line number in "_line": a
    known curve, a flow index and a run index in range, the flow the spec gives that point, and
    one result per realisation (a row repeated exactly is kept once; two rows of one
    realisation that differ are an error naming both lines). ValueError naming file and line."""
    curves = {c.label: c for c in spec.curves}
    seen: dict[tuple, dict] = {}
    for row in rows:
        where = f"{path}:{row['_line']}"
        curve = curves.get(row["curve"])
        if curve is None:
            raise ValueError(f"{where}: curve {row['curve']!r} is not in the sweep's spec "
                             f"({sorted(curves)}); the journal belongs to another sweep")
        k, run = row["flow_index"], row["run"]
        if not 0 <= k < len(curve.flows):
            raise ValueError(f"{where}: flow_index = {k} is outside [0, {len(curve.flows) - 1}] "
                             f"of curve {curve.label!r}")
        if not 0 <= run < spec.runs:
            raise ValueError(f"{where}: run = {run} is outside [0, {spec.runs - 1}] (the spec "
                             f"has runs = {spec.runs})")
        if row[curve.axis] != curve.flows[k]:
            raise ValueError(f"{where}: {curve.axis} = {row[curve.axis]:g} but flow {k} of curve "
                             f"{curve.label!r} is {curve.flows[k]:g} veh/h")
        key = (row["curve"], k, run)
        first = seen.get(key)
        if first is None:
            seen[key] = row
        elif {f: v for f, v in first.items() if f != "_line"} != {
                f: v for f, v in row.items() if f != "_line"}:
            raise ValueError(f"{path}: lines {first['_line']} and {row['_line']} give different "
                             f"results for run {run} of flow {k} of curve {row['curve']!r}; "
                             f"delete the wrong one (or the journal, to run the sweep again)")
    return list(seen.values())


def _read_rows(path: Path) -> list[dict]:
    """The parsed rows of a journal file, each with its line number in "_line"."""
    if not path.exists():
        return []
    raw = path.read_bytes()
    if raw and not raw.endswith(b"\n"):
        raw = raw[: raw.rfind(b"\n") + 1]
        with open(path, "r+b") as f:
            f.truncate(len(raw))
    lines = raw.decode().splitlines()
    if not lines:
        return []
    if lines[0].split(",") != list(ROW_FIELDS):
        header = lines[0].split(",")
        older = header[:len(ROW_FIELDS) - len(SERVED_FIELDS)] == list(
            ROW_FIELDS[:len(ROW_FIELDS) - len(SERVED_FIELDS)])
        missing = [f for f in ROW_FIELDS if f not in header]
        raise ValueError(f"{path}: unexpected header {lines[0]!r}; expected "
                         f"{','.join(ROW_FIELDS)}" + (
                             f" (a journal of an older version, without the columns "
                             f"{', '.join(missing) or '(others)'}: run the sweep into a new "
                             f"folder, or delete this one)" if older else ""))
    rows = []
    for n, rec in enumerate(csv.DictReader(io.StringIO("\n".join(lines) + "\n")), start=2):
        if None in rec or any(v is None for v in rec.values()):
            raise ValueError(f"{path}:{n}: wrong number of fields")
        try:
            rows.append({**_parse(rec), "_line": n})
        except ValueError as exc:
            raise ValueError(f"{path}:{n}: corrupt row ({exc})") from exc
    return rows


class Journal:
    """Appends finished rows durably."""

    def __init__(self, out: Path):
        self.path = out / JOURNAL_FILE
        new = not self.path.exists() or self.path.stat().st_size == 0
        self.file = open(self.path, "a", newline="")
        self.writer = csv.DictWriter(self.file, fieldnames=list(ROW_FIELDS))
        if new:
            self.writer.writeheader()
            self._sync()

    def append(self, rows: list[dict]) -> None:
        self.writer.writerows(rows)
        self._sync()

    def _sync(self) -> None:
        self.file.flush()
        os.fsync(self.file.fileno())

    def close(self) -> None:
        self.file.close()


def write_table(path: Path, rows: list[dict], fields) -> None:
    """A CSV table, atomically."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(fields), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, buf.getvalue())
