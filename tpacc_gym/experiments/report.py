"""Reading a finished sweep: the q_P table (with bootstrap intervals) and the P(B) figure."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from tpacc_gym.metrics.probability import LogisticFit, q_p_interval


def read_table(path: Path) -> list[dict]:
    """A CSV table written by the sweep, values as strings."""
    with open(path) as f:
        return list(csv.DictReader(f))


def curve_points(summary: list[dict], curve: str) -> dict[str, np.ndarray]:
    """q_sum, p, low, high, breakdowns, runs of one curve (arrays, in flow order)."""
    rows = [r for r in summary if r["curve"] == curve]
    return {k: np.array([float(r[k]) for r in rows]) for k in
            ("q_sum", "p", "low", "high", "breakdowns", "runs")}


def q_p_table(out: Path, labels: dict[str, str]) -> str:
    """Markdown table of q_P (95 % bootstrap interval) and β per curve of the sweep in `out`."""
    summary = read_table(out / "summary.csv")
    fits = {f["curve"]: f for f in read_table(out / "fits.csv")}
    lines = ["| curve | q_P (veh/h) | 95 % interval of q_P | β (h/veh) | flows × runs |",
             "|---|---|---|---|---|"]
    for curve, name in labels.items():
        pts = curve_points(summary, curve)
        low, high = q_p_interval(pts["q_sum"], pts["breakdowns"].astype(int),
                                 pts["runs"].astype(int))
        f = fits[curve]
        flag = "" if f["converged"] == "True" else " (not converged)"
        lines.append(f"| {name} | {float(f['q_p']):.1f}{flag} | [{low:.1f}, {high:.1f}] | "
                     f"{float(f['beta']):.4f} | {len(pts['q_sum'])} × {int(pts['runs'][0])} |")
    return "\n".join(lines) + "\n"


def plot_curves(out: Path, labels: dict[str, str], title: str, path: Path) -> None:
    """P(B)(q_sum) of every curve with Wilson bars and its logistic fit, into `path`."""
    from matplotlib.figure import Figure

    from tpacc_gym.plots import plot_breakdown_curve, save_figure

    summary = read_table(out / "summary.csv")
    fits = {f["curve"]: f for f in read_table(out / "fits.csv")}
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.subplots()
    for curve, name in labels.items():
        pts = curve_points(summary, curve)
        f = fits[curve]
        fit = LogisticFit(q_p=float(f["q_p"]), beta=float(f["beta"]),
                          converged=f["converged"] == "True", n_points=int(f["n_points"]))
        plot_breakdown_curve(pts["q_sum"], pts["p"], pts["low"], pts["high"], fit=fit, ax=ax,
                             label=name)
    ax.set_title(title)
    ax.legend(loc="center right", fontsize="small")
    save_figure(fig, path)
