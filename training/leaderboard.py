"""The leaderboard from per-agent results: leaderboard.md (one row per agent, intervals in
brackets), leaderboard.csv, pb_bars.png (P(B) with Wilson intervals) and gain_vs_frequency.png."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from tpacc_gym.files import write_atomic


def _f(x, digits=2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    return f"{x:.{digits}f}"


def _pb(rows: list[dict], share: float, q_sum: float) -> dict | None:
    for r in rows:
        if abs(r["share"] - share) < 1e-9 and abs(r["q_sum"] - q_sum) < 1e-6:
            return r
    return None


def _pb_cell(r: dict | None) -> str:
    if r is None:
        return "—"
    return f"{r['p']:.2f} [{r['low']:.2f}, {r['high']:.2f}]"


def flat_row(res: dict, shares, q_sums) -> dict:
    """One CSV row of an agent's results (None where a part does not apply)."""
    ss, bn, env = res.get("string_stability"), res["bottleneck"], res.get("env")
    row = {"agent": res["agent"], "spec": res["spec"],
           "gain": ss and ss["gain"], "string_stable": ss and ss["stable"],
           "platoon_safety_caps": ss and ss["interventions"],
           "pulse_head_to_tail": ss and ss["pulse_head_to_tail"],
           "largest_drop_main_mps": bn["largest_drop_main_mps"],
           "largest_drop_mps": bn["largest_drop_mps"], "moving_jams": bn["moving_jams"],
           "throughput_veh_h": bn["throughput_veh_h"], "travel_time_s": bn["travel_time_s"]}
    for share in shares:
        for q in q_sums:
            r = _pb(res["breakdown"], share, q)
            key = f"pb_{share:g}_{q:g}"
            row[key] = r and r["p"]
            row[key + "_low"] = r and r["low"]
            row[key + "_high"] = r and r["high"]
    row.update({"env_return": env and env["return_mean"],
                "env_return_std": env and env["return_std"],
                "env_min_merge_speed_mps": env and env["min_merge_speed_mps"],
                "env_interventions": env and env["interventions_mean"]})
    return row


def write_tables(results: list[dict], out: Path, shares, q_sums, header: str) -> str:
    """Write leaderboard.md and leaderboard.csv; returns the markdown."""
    rows = [flat_row(r, shares, q_sums) for r in results]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    write_atomic(out / "leaderboard.csv", buf.getvalue())
    pb_cols = [(s, q) for s in shares for q in q_sums]
    lines = [header, "", "### Traffic: string stability, bottleneck, breakdown", "",
             "| agent | gain (stable?) | safe-speed caps (platoon) | pulse head/tail | "
             "merge drop main (all), m/s | "
             "moving jams | throughput veh/h | travel time s | "
             + " | ".join(f"P(B) {s:.0%} @{q:g}" for s, q in pb_cols) + " |",
             "|---" * (8 + len(pb_cols)) + "|"]
    for res, row in zip(results, rows, strict=True):
        ss = res.get("string_stability")
        gain = "—" if ss is None else f"{ss['gain']:.3f} ({'yes' if ss['stable'] else 'no'})"
        caps = "—" if ss is None else str(ss["interventions"])
        cells = [res["agent"], gain, caps, _f(row["pulse_head_to_tail"], 3),
                 f"{row['largest_drop_main_mps']:.2f} ({row['largest_drop_mps']:.2f})",
                 str(row["moving_jams"]), _f(row["throughput_veh_h"], 0),
                 _f(row["travel_time_s"], 1)]
        cells += [_pb_cell(_pb(res["breakdown"], s, q)) for s, q in pb_cols]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "### TPACC-OnRamp-v0: the agent drives the ego", "",
              "| agent | episodes | return (sd) | " + " | ".join(
                  ("efficiency", "comfort", "speed_dip", "disturbance", "headway", "safety"))
              + " | ego min speed at merge, m/s (lowest) | safety interventions |",
              "|---" * 11 + "|"]
    for res in results:
        env = res.get("env")
        if env is None:
            continue
        t = env["terms"]
        lines.append("| " + " | ".join([
            res["agent"], str(env["episodes"]),
            f"{env['return_mean']:.1f} ({env['return_std']:.1f})",
            *(f"{t[k]:.2f}" for k in ("efficiency", "comfort", "speed_dip", "disturbance",
                                      "headway", "safety")),
            f"{env['min_merge_speed_mps']:.2f} ({env['min_merge_speed_lowest_mps']:.2f})",
            f"{env['interventions_mean']:.2f}"]) + " |")
    text = "\n".join(lines) + "\n"
    write_atomic(out / "leaderboard.md", text)
    return text


def plot_all(results: list[dict], out: Path, shares, q_sums) -> None:
    """pb_bars.png and gain_vs_frequency.png."""
    import numpy as np
    from matplotlib.figure import Figure

    from tpacc_gym.plots import save_figure

    fig = Figure(figsize=(5.5 * len(shares), 4.2), layout="constrained")
    axes = fig.subplots(1, len(shares), squeeze=False)[0]
    width = 0.8 / max(1, len(results))
    for ax, share in zip(axes, shares, strict=True):
        for k, res in enumerate(results):
            pts = [_pb(res["breakdown"], share, q) for q in q_sums]
            p = np.array([r["p"] if r else np.nan for r in pts])
            lo = np.array([r["p"] - r["low"] if r else 0 for r in pts])
            hi = np.array([r["high"] - r["p"] if r else 0 for r in pts])
            x = np.arange(len(q_sums)) + (k - (len(results) - 1) / 2) * width
            ax.bar(x, p, width, yerr=[lo, hi], capsize=2, label=res["agent"])
        ax.set_xticks(np.arange(len(q_sums)), [f"{q:g}" for q in q_sums])
        ax.set_xlabel("q_sum (veh/h)")
        ax.set_ylabel("P(B), 95 % Wilson interval")
        ax.set_ylim(0, 1.05)
        ax.set_title(f"{share:.0%} automated vehicles")
    axes[0].legend(fontsize=7)
    save_figure(fig, out / "pb_bars.png")

    fig = Figure(figsize=(6.5, 4.2), layout="constrained")
    ax = fig.subplots()
    for res in results:
        ss = res.get("string_stability")
        if ss is not None:
            ax.plot(ss["omegas"], ss["gain_per_omega"], "o-", label=res["agent"])
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_xlabel("ω (rad/s)")
    ax.set_ylabel("largest |V_i| / |V_i−1| along the platoon")
    ax.set_title("string stability: sine-sweep gain")
    ax.legend(fontsize=7)
    save_figure(fig, out / "gain_vs_frequency.png")
