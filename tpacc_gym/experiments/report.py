"""Reading a finished sweep: the q_P table with its bootstrap intervals (the P(B) figure is
`plots.plot_breakdown_curves`)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from tpacc_gym.metrics.breakdown import full_breakdowns
from tpacc_gym.metrics.probability import fit_logistic, q_p_interval


def read_table(path: Path) -> list[dict]:
    """A CSV table written by the sweep, values as strings."""
    with open(path) as f:
        return list(csv.DictReader(f))


def curve_points(summary: list[dict], curve: str) -> dict[str, np.ndarray]:
    """q_sum, p, low, high, breakdowns, runs of one curve (arrays, in flow order)."""
    rows = [r for r in summary if r["curve"] == curve]
    return {k: np.array([float(r[k]) for r in rows]) for k in
            ("q_sum", "p", "low", "high", "breakdowns", "runs")}


def full_breakdown_counts(out: Path, curve: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q_sum, breakdowns, runs) per flow of one curve of the sweep in `out` under the
    convention at_window_end="require_full" (only 5 full slow minutes inside the window count),
    restated from the stored runs by `metrics.breakdown.full_breakdowns`."""
    spec = json.loads((out / "spec.json").read_text())
    crit = spec["criterion"]
    if crit.get("at_window_end", "count") != "count":
        raise ValueError(f"{out}: the sweep already uses at_window_end = "
                         f"{crit['at_window_end']!r}")
    rows = [r for r in read_table(out / "runs.csv") if r["curve"] == curve]
    flags = np.array([r["breakdown"] == "True" for r in rows])
    times = np.array([float(r["breakdown_time_s"] or "nan") for r in rows])
    full, _ = full_breakdowns(flags, times, spec["duration"], crit["min_minutes"])
    q = np.array([float(r["q_sum"]) for r in rows])
    flows = np.unique(q)
    return (flows, np.array([int(full[q == f].sum()) for f in flows]),
            np.array([int((q == f).sum()) for f in flows]))


def q_p_table(out: Path, labels: dict[str, str]) -> str:
    """Markdown table of q_P (95 % bootstrap interval) and β per curve of the sweep in `out`,
    and q_P under the other breakdown convention (`full_breakdown_counts`)."""
    summary = read_table(out / "summary.csv")
    fits = {f["curve"]: f for f in read_table(out / "fits.csv")}
    lines = ["| curve | q_P (veh/h) | 95 % interval of q_P | β (h/veh) | flows × runs | "
             "q_P, 5 full slow minutes only (veh/h) |", "|---|---|---|---|---|---|"]
    for curve, name in labels.items():
        pts = curve_points(summary, curve)
        low, high = q_p_interval(pts["q_sum"], pts["breakdowns"].astype(int),
                                 pts["runs"].astype(int))
        f = fits[curve]
        flag = "" if f["converged"] == "True" else " (not converged)"
        full = fit_logistic(*full_breakdown_counts(out, curve))
        full_flag = "" if full.converged else " (not converged)"
        lines.append(f"| {name} | {float(f['q_p']):.1f}{flag} | [{low:.1f}, {high:.1f}] | "
                     f"{float(f['beta']):.4f} | {len(pts['q_sum'])} × {int(pts['runs'][0])} | "
                     f"{full.q_p:.1f}{full_flag} |")
    return "\n".join(lines) + "\n"
