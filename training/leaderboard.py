"""The leaderboard from per-agent results: leaderboard.md (verdicts first, then one row per
agent, intervals in brackets), leaderboard.csv, pb_curves.png (P(B) against q_sum with Wilson
intervals, one curve per agent, one panel per share) and gain_vs_frequency.png.

Verdicts (`tpacc_gym.metrics.verdict`) are against five references when they are on the
board: TPACC K_dv = 0.6 (`vs_tpacc`), the tuned TPACC (`vs_tpacc_tuned`, results/
classical_tuning), ACC K2 = 0.6 (`vs_acc`), ACC K2 = 0.3 (`vs_acc_k2_03`) and human only
(`vs_human`).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from tpacc_gym.files import write_atomic
from tpacc_gym.metrics.verdict import Scores, reasons, verdict

# Verdict column -> spec of the reference agent, and the column's heading.
REFERENCES = {"vs_tpacc": "tpacc-kdv-0.6", "vs_tpacc_tuned": "tpacc-tuned",
              "vs_acc": "acc-k2-0.6", "vs_acc_k2_03": "acc-k2-0.3", "vs_human": "human"}
REFERENCE_HEADINGS = {"vs_tpacc": "vs TPACC K_dv=0.6", "vs_tpacc_tuned": "vs TPACC tuned",
                      "vs_acc": "vs ACC K2=0.6", "vs_acc_k2_03": "vs ACC K2=0.3",
                      "vs_human": "vs human only"}


def cap_share_traffic(res: dict) -> float:
    """The agent's cap share in traffic: the mean over its P(B) points (2 % and 20 % share
    weighted alike) of each point's pooled share of AV-steps capped by the safe speed (NaN
    without automated vehicles: human only)."""
    shares = [r["cap_share"] for r in res["breakdown"]
              if r.get("cap_share") is not None and not math.isnan(r["cap_share"])]
    return sum(shares) / len(shares) if shares else math.nan


def _none_if_nan(x):
    return None if isinstance(x, float) and math.isnan(x) else x


def _num(x) -> float:
    """A stored number, NaN where it was undefined (null in the JSON)."""
    return math.nan if x is None else float(x)


def scores(res: dict) -> Scores:
    """What the verdict rule reads of one agent's results."""
    ss = res.get("string_stability")
    nan = math.nan
    return Scores(
        points={(r["share"], r["q_sum"]): (r["breakdowns"], r["runs"], bool(r["throttled"]))
                for r in res["breakdown"]},
        cap_share=cap_share_traffic(res), throughput=_num(res["bottleneck"]["throughput_veh_h"]),
        gain=_num(ss["gain"]) if ss else nan, gain_low=_num(ss["gain_low"]) if ss else nan,
        gain_high=_num(ss["gain_high"]) if ss else nan, stable=ss["stable"] if ss else None)


def verdicts(results: list[dict]) -> list[dict]:
    """Per agent {column: verdict or None (reference absent, or the agent itself)} for the
    columns of REFERENCES, with the grounds against TPACC under "why"."""
    by_spec = {r["spec"]: r for r in results}
    out = []
    for res in results:
        row, a = {}, scores(res)
        for col, ref in REFERENCES.items():
            b = by_spec.get(ref)
            row[col] = None if b is None or b is res else verdict(a, scores(b))
        b = by_spec.get(REFERENCES["vs_tpacc"])
        row["why"] = "; ".join(reasons(a, scores(b))) if b is not None and b is not res else ""
        out.append(row)
    return out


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


# Per P(B) point, the CSV's columns beside p, low and high: suffix -> key of the point's row.
POINT_COLUMNS = {"realised": "realised_q_sum", "queue": "queue_max",
                 "cap_share": "cap_share", "throttled": "throttled"}


def flat_row(res: dict, shares, q_sums, verdict_row: dict) -> dict:
    """One CSV row of an agent's results (None where a part does not apply)."""
    ss, bn, env = res.get("string_stability"), res["bottleneck"], res.get("env")
    row = {"agent": res["agent"], "spec": res["spec"],
           **{k: verdict_row[k] for k in REFERENCES},
           "cap_share_traffic": _none_if_nan(cap_share_traffic(res)),
           "gain": ss and ss["gain"], "gain_low": ss and ss["gain_low"],
           "gain_high": ss and ss["gain_high"], "string_stable": ss and ss["stable"],
           "platoon_safety_caps": ss and ss["interventions"],
           "platoon_cap_share": ss and ss["cap_share"],
           "pulse_head_to_tail": ss and ss["pulse_head_to_tail"],
           "largest_drop_main_mps": bn["largest_drop_main_mps"],
           "largest_drop_mps": bn["largest_drop_mps"], "moving_jams": bn["moving_jams"],
           "throughput_veh_h": bn["throughput_veh_h"],
           "throughput_share": bn["throughput_share"], "waiting_at_end": bn["waiting_at_end"],
           "entrance_delay_s": bn["entrance_delay_s"], "travel_time_s": bn["travel_time_s"]}
    for share in shares:
        for q in q_sums:
            r = _pb(res["breakdown"], share, q)
            key = f"pb_{share:g}_{q:g}"
            row[key] = r and r["p"]
            row[key + "_low"] = r and r["low"]
            row[key + "_high"] = r and r["high"]
            for suffix, k in POINT_COLUMNS.items():
                row[f"{key}_{suffix}"] = r and r[k]
    row.update({"env_return": env and env["return_mean"],
                "env_return_std": env and env["return_std"],
                "env_min_merge_speed_mps": env and env["min_merge_speed_mps"],
                "env_interventions": env and env["interventions_mean"]})
    return row


def _v(x) -> str:
    return "—" if x is None else x.replace("_", " ")


def _share(x, digits: int = 1) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}%}"


def verdict_table(results: list[dict], vrows: list[dict]) -> list[str]:
    """The board's first table: each agent's verdicts, cap share and grounds vs TPACC."""
    lines = ["### Verdicts", "",
             "| agent | " + " | ".join(REFERENCE_HEADINGS[c] for c in REFERENCES)
             + " | AV-steps capped by the safe speed (traffic) | throttled points | grounds vs "
             "TPACC |", "|---" * (4 + len(REFERENCES)) + "|"]
    for res, v in zip(results, vrows, strict=True):
        throttled = [f"{r['share']:.0%} @{r['q_sum']:g}" for r in res["breakdown"]
                     if r["throttled"]]
        if res["spec"] == "human":
            throttled = sorted(set(t.split(" ")[1] for t in throttled))
        lines.append("| " + " | ".join([
            res["agent"], *(_v(v[c]) for c in REFERENCES), _share(cap_share_traffic(res)),
            ", ".join(throttled) or "none",
            v["why"] or "—"]) + " |")
    return lines


def point_table(results: list[dict], vrows: list[dict], share: float, q_sum: float
                ) -> list[str]:
    """What traffic each agent's P(B) point (share, q_sum) saw and served."""
    lines = [f"### The point {share:.0%} share, q_sum {q_sum:g} veh/h: what traffic each "
             "agent's P(B) saw", "",
             "| agent | P(B) | realised flow downstream veh/h | flow at x_on − 500 m veh/h | "
             "largest entrance queue | mean entrance delay s | AV-steps capped | mean override "
             "m/s | throttled | vs TPACC |", "|---" * 10 + "|"]
    for res, v in zip(results, vrows, strict=True):
        r = _pb(res["breakdown"], share, q_sum)
        if r is None:
            continue
        lines.append("| " + " | ".join([
            res["agent"], _pb_cell(r), _f(r["realised_q_sum"], 0),
            _f(r["realised_q_detector"], 0), str(r["queue_max"]),
            _f(r["entrance_delay_s"], 1), _share(r["cap_share"]), _f(r["override_mps"], 2),
            "**yes**" if r["throttled"] else "no", _v(v["vs_tpacc"])]) + " |")
    return lines


def _gain_cell(ss: dict | None) -> str:
    if ss is None:
        return "—"
    return (f"{_f(ss['gain'], 3)} [{_f(ss['gain_low'], 3)}, {_f(ss['gain_high'], 3)}] "
            f"({'yes' if ss['stable'] else 'no'})")


def traffic_table(results: list[dict], rows: list[dict], pb_cols) -> list[str]:
    """String stability, the bottleneck test and P(B) at every point, one row per agent."""
    lines = ["### Traffic: string stability, bottleneck, breakdown", "",
             "| agent | gain [interval] (stable?) | platoon steps capped | pulse head/tail | "
             "merge drop main (all), m/s | moving jams | throughput veh/h (of demand) | "
             "waiting at end | travel time s (entrance delay) | "
             + " | ".join(f"P(B) {s:.0%} @{q:g}" for s, q in pb_cols) + " |",
             "|---" * (9 + len(pb_cols)) + "|"]
    for res, row in zip(results, rows, strict=True):
        ss = res.get("string_stability")
        caps = "—" if ss is None else f"{ss['interventions']} ({_share(ss['cap_share'])})"
        cells = [res["agent"], _gain_cell(ss), caps, _f(row["pulse_head_to_tail"], 3),
                 f"{_f(row['largest_drop_main_mps'])} ({_f(row['largest_drop_mps'])})",
                 str(row["moving_jams"]),
                 f"{_f(row['throughput_veh_h'], 0)} ({_share(row['throughput_share'], 0)})",
                 str(row["waiting_at_end"]),
                 f"{_f(row['travel_time_s'], 1)} ({_f(row['entrance_delay_s'], 1)})"]
        cells += [_pb_cell(_pb(res["breakdown"], s, q)) + (
            " T" if (_pb(res["breakdown"], s, q) or {}).get("throttled") else "")
            for s, q in pb_cols]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def env_table(results: list[dict]) -> list[str]:
    """TPACC-OnRamp-v0 episodes with the agent driving the ego."""
    lines = ["### TPACC-OnRamp-v0: the agent drives the ego", "",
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
    return lines


def write_tables(results: list[dict], out: Path, shares, q_sums, header: str) -> str:
    """Write leaderboard.md and leaderboard.csv; returns the markdown."""
    vrows = verdicts(results)
    rows = [flat_row(r, shares, q_sums, v) for r, v in zip(results, vrows, strict=True)]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    write_atomic(out / "leaderboard.csv", buf.getvalue())
    pb_cols = [(s, q) for s in shares for q in q_sums]
    headline = (shares[-1], q_sums[len(q_sums) // 2])
    lines = [header, "", *verdict_table(results, vrows), "",
             *point_table(results, vrows, *headline), "",
             *traffic_table(results, rows, pb_cols), "", *env_table(results)]
    text = "\n".join(lines) + "\n"
    write_atomic(out / "leaderboard.md", text)
    return text


MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "*")


def _is_model(res: dict) -> bool:
    """A trained model (spec: a model.zip / model.npz path), not a preset or human."""
    return str(res.get("spec", "")).endswith((".zip", ".npz"))


def _agent_styles(results: list[dict]) -> list[dict]:
    """Colour, marker and line style per agent, distinct for up to 20 agents (tab20 beyond 10);
    presets and human drawn solid, trained models dashed."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if len(results) <= 10 else "tab20"]
    return [{"color": cmap(k % cmap.N), "marker": MARKERS[k % len(MARKERS)],
             "linestyle": "--" if _is_model(res) else "-"} for k, res in enumerate(results)]


def plot_pb_curves(results: list[dict], shares, q_sums):
    """P(B) against q_sum with 95 % Wilson intervals: one panel per share, one curve per agent
    (points with error bars joined by lines; a zero P(B) is a point at 0 with its interval; a
    throttled point is an open marker; agents are offset a little along q_sum so that their
    intervals do not hide each other). The legend is outside the panels. Returns the Figure."""
    import numpy as np
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    q = np.unique(np.asarray(q_sums, dtype=float))     # sorted, once each (as given: any order)
    q_sums = [float(v) for v in q]
    spacing = float(np.diff(q).min()) if q.size > 1 else 20.0
    n = max(1, len(results))
    offsets = (np.arange(n) - (n - 1) / 2) * (0.7 * spacing / n)
    styles = _agent_styles(results)
    fig = Figure(figsize=(5.2 * len(shares) + 3.2, 4.4), layout="constrained")
    axes = fig.subplots(1, len(shares), squeeze=False, sharey=True)[0]
    for ax, share in zip(axes, shares, strict=True):
        for res, off, st in zip(results, offsets, styles, strict=True):
            pts = [_pb(res["breakdown"], share, x) for x in q_sums]
            p = np.array([r["p"] if r else np.nan for r in pts])
            lo = np.array([r["p"] - r["low"] if r else np.nan for r in pts])
            hi = np.array([r["high"] - r["p"] if r else np.nan for r in pts])
            thr = np.array([bool(r and r.get("throttled")) for r in pts])
            x = q + off
            ax.errorbar(x, p, yerr=[lo, hi], color=st["color"], linestyle=st["linestyle"],
                        linewidth=1.0, capsize=2, elinewidth=0.8)
            ax.plot(x[~thr], p[~thr], linestyle="none", marker=st["marker"], markersize=5,
                    color=st["color"])
            ax.plot(x[thr], p[thr], linestyle="none", marker=st["marker"], markersize=5,
                    markerfacecolor="white", markeredgecolor=st["color"])
        ax.set_xticks(q, [f"{v:g}" for v in q])
        ax.set_xlim(q.min() - 0.6 * spacing, q.max() + 0.6 * spacing)
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("q_sum (veh/h)")
        ax.set_title(f"{share:.0%} automated vehicles")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("P(B), 95 % Wilson interval")
    handles = [Line2D([], [], label=res["agent"], markersize=5, **st)
               for res, st in zip(results, styles, strict=True)]
    handles.append(Line2D([], [], color="0.4", marker="o", markerfacecolor="white",
                          linestyle="none", label="open marker: throttled point"))
    fig.legend(handles=handles, loc="outside right center", fontsize=7)
    return fig


def plot_all(results: list[dict], out: Path, shares, q_sums) -> None:
    """pb_curves.png (`plot_pb_curves`) and gain_vs_frequency.png."""
    from matplotlib.figure import Figure

    from tpacc_gym.plots import save_figure

    save_figure(plot_pb_curves(results, shares, q_sums), out / "pb_curves.png")

    fig = Figure(figsize=(9.0, 4.4), layout="constrained")
    ax = fig.subplots()
    for res, st in zip(results, _agent_styles(results), strict=True):   # pb_curves' styles
        ss = res.get("string_stability")
        if ss is not None:
            ax.plot(ss["omegas"], ss["gain_per_omega"], label=res["agent"], markersize=5,
                    linewidth=1.0, **st)
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_xlabel("ω (rad/s)")
    ax.set_ylabel("largest |V_i| / |V_i−1| along the platoon")
    ax.set_title("string stability: sine-sweep gain")
    if ax.get_legend_handles_labels()[0]:
        fig.legend(loc="outside right center", fontsize=7)
    save_figure(fig, out / "gain_vs_frequency.png")
