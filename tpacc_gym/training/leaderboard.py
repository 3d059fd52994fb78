"""The leaderboard from per-agent results: leaderboard.md (verdicts first, then one row per
agent, intervals in brackets), leaderboard.csv, pb_curves.png (P(B) against q_sum with Wilson
intervals, one curve per agent, one panel per share) and gain_vs_frequency.png.

Verdicts (`tpacc_gym.metrics.verdict`) are against five references when they are on the
board: TPACC K_dv = 0.6 (`vs_tpacc`), the tuned TPACC (`vs_tpacc_tuned`, results/
classical_tuning), ACC K2 = 0.6 (`vs_acc`), ACC K2 = 0.3 (`vs_acc_k2_03`) and human only
(`vs_human`); and against the best classical law the board finds (`vs_best_classical`,
`best_classical`). Then q_P per share with intervals (`q_p_table`), safety and comfort
(`safety_table`), and qp_curves.png (every agent's bracketing P(B) curve with its fit).
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
from pathlib import Path

from tpacc_gym.agents.presets import ADVERSARIAL, DIAGNOSTIC, PRESETS
from tpacc_gym.files import write_atomic
from tpacc_gym.metrics.probability import bootstrap_fits
from tpacc_gym.metrics.safety import SAFETY_FIELDS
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


def _shares_of(key: str, shares) -> list[float]:
    """The shares a stored share key stands for ("0", human only: every share)."""
    return list(shares) if float(key) == 0.0 else [float(key)]


def q_p_fits(res: dict, shares, convention: str = "count") -> dict:
    """{share: fit dict (`metrics.probability.fit_with_intervals`) or None (throttled)} of an
    agent's q_P grid under `convention`."""
    out = {}
    for key, curve in (res.get("q_p") or {}).items():
        for share in _shares_of(key, shares):
            out[share] = curve["fits"][convention]
    return out


def _bootstrap_seed(res: dict) -> int:
    """A seed of the agent's own (by its name), so two agents' bootstraps are independent."""
    return int.from_bytes(hashlib.sha256(res["agent"].encode()).digest()[:4], "little")


def _q_p_scores(res: dict, shares) -> dict:
    """{share: (q_P, bootstrap q_P values)} of the agent's bracketed curves (count)."""
    out = {}
    for key, curve in (res.get("q_p") or {}).items():
        if curve["status"] != "bracketed":
            continue
        pts = [p for p in curve["points"] if not p["throttled"]]    # as the fit (qp_grid)
        samples, _ = bootstrap_fits([p["q_sum"] for p in pts], [p["breakdowns"] for p in pts],
                                    [p["runs"] for p in pts], seed=_bootstrap_seed(res))
        for share in _shares_of(key, shares):
            out[share] = (curve["fits"]["count"]["q_p"], samples)
    return out


def envelope_share(res: dict) -> float:
    """The mean over shares of the share of AV-steps outside the safety envelope in traffic
    (NaN if not measured)."""
    vals = [v["envelope_share"] for v in (res.get("safety") or {}).values()]
    return sum(vals) / len(vals) if vals else math.nan


def collisions(res: dict) -> int:
    """Follower-steps with a negative gap: in traffic and in the platoon probe."""
    ss = res.get("string_stability") or {}
    return (sum(v["collisions"] for v in (res.get("safety") or {}).values())
            + int((ss.get("safety") or {}).get("collisions", 0)))


def scores(res: dict, shares=(0.02, 0.2)) -> Scores:
    """What the verdict rule reads of one agent's results."""
    ss = res.get("string_stability")
    nan = math.nan
    return Scores(
        points={(r["share"], r["q_sum"]): (r["breakdowns"], r["runs"], bool(r["throttled"]))
                for r in res["breakdown"]},
        cap_share=cap_share_traffic(res), throughput=_num(res["bottleneck"]["throughput_veh_h"]),
        gain=_num(ss["gain"]) if ss else nan, gain_low=_num(ss["gain_low"]) if ss else nan,
        gain_high=_num(ss["gain_high"]) if ss else nan, stable=ss["stable"] if ss else None,
        q_p=_q_p_scores(res, shares),
        q_p_below={share: c["below_q_sum"] for key, c in (res.get("q_p") or {}).items()
                   if c["status"] == "below_grid" for share in _shares_of(key, shares)},
        grid_throttled=any(c["status"] == "throttled" for c in (res.get("q_p") or {}).values()),
        envelope_share=envelope_share(res), collisions=collisions(res))


# A classical law: a preset of tpacc_gym.agents.PRESETS that is not adversarial (human only is no
# law).
def is_classical(res: dict) -> bool:
    return res["spec"] in PRESETS and res["spec"] not in ADVERSARIAL + DIAGNOSTIC


DISQUALIFIED = ("throttles", "unsafe", "leans_on_safety")


def best_classical(results: list[dict], vrows: list[dict], share: float = 0.2) -> dict | None:
    """The classical law (`is_classical`) with the highest q_P at `share` among those that are
    neither throttled, unsafe nor leaning on safety against human only (None if none)."""
    fit = []
    for res, v in zip(results, vrows, strict=True):
        q = q_p_fits(res, [share]).get(share)
        if (is_classical(res) and q is not None and q["converged"]
                and v.get("vs_human") not in DISQUALIFIED and not _flagged(scores(res))):
            fit.append((q["q_p"], res))
    return max(fit, key=lambda t: t[0])[1] if fit else None


def _flagged(sc: Scores) -> bool:
    """Throttled, collided or above the cap ceiling: disqualified whatever the reference
    (also when human only is not on the board)."""
    from tpacc_gym.metrics.verdict import DEFAULT_RULE

    throttled = sc.grid_throttled or any(p[2] for p in sc.points.values())
    leans = not math.isnan(sc.cap_share) and sc.cap_share > DEFAULT_RULE.cap_ceiling
    return throttled or bool(sc.collisions) or leans


def verdicts(results: list[dict], shares=(0.02, 0.2)) -> list[dict]:
    """Per agent {column: verdict or None (reference absent, or the agent itself)} for the
    columns of REFERENCES and vs_best_classical, with the grounds against TPACC under "why"
    and against the best classical law under "why_best"."""
    by_spec = {r["spec"]: r for r in results}
    sc = {r["spec"]: scores(r, shares) for r in results}
    out = []
    for res in results:
        row, a = {}, sc[res["spec"]]
        for col, ref in REFERENCES.items():
            b = by_spec.get(ref)
            row[col] = None if b is None or b is res else verdict(a, sc[ref])
        b = by_spec.get(REFERENCES["vs_tpacc"])
        row["why"] = ("; ".join(reasons(a, sc[b["spec"]])) if b is not None and b is not res
                      else "")
        out.append(row)
    best = best_classical(results, out, shares[-1])
    for res, row in zip(results, out, strict=True):
        mine = best is not None and best is not res
        row["vs_best_classical"] = verdict(sc[res["spec"]], sc[best["spec"]]) if mine else None
        row["why_best"] = "; ".join(reasons(sc[res["spec"]], sc[best["spec"]])) if mine else ""
        row["best_classical"] = best and best["agent"]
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
           "vs_best_classical": verdict_row["vs_best_classical"],
           **q_p_columns(res, shares),
           "cap_share_traffic": _none_if_nan(cap_share_traffic(res)),
           "envelope_share_traffic": _none_if_nan(envelope_share(res)),
           "collisions": collisions(res),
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
    for key, v in (res.get("safety") or {}).items():
        for share in _shares_of(key, shares):
            row.update({f"safety_{share:g}_{k}": v[k] for k in SAFETY_FIELDS})
    platoon = (ss or {}).get("safety") or {}
    row.update({f"safety_platoon_{k}": platoon.get(k) for k in SAFETY_FIELDS})
    row.update({"env_return": env and env["return_mean"],
                "env_return_std": env and env["return_std"],
                "env_min_merge_speed_mps": env and env["min_merge_speed_mps"],
                "env_interventions": env and env["interventions_mean"]})
    return row


def _pct_label(share: float) -> str:
    return f"{share * 100:g}pct"


def q_p_columns(res: dict, shares) -> dict:
    """q_p_<share>pct with _low/_high, beta with _low/_high, and the same under the
    require_full convention (q_p_full_...), None where the curve is not bracketed; the curve's
    status and, for "below_grid", the flow its q_P lies below (_below)."""
    row = {}
    curves = {share: c for key, c in (res.get("q_p") or {}).items()
              for share in _shares_of(key, shares)}
    for share in shares:                        # bracketed / throttled / below_grid / None
        c = curves.get(share)
        row[f"q_p_{_pct_label(share)}_status"] = c and c["status"]
        row[f"q_p_{_pct_label(share)}_below"] = c and c.get("below_q_sum")
    for conv, tag in (("count", ""), ("require_full", "full_")):
        fits = q_p_fits(res, shares, conv)
        for share in shares:
            f = fits.get(share) or {}
            name = f"q_p_{tag}{_pct_label(share)}"
            for suffix in ("", "_low", "_high"):
                row[name + suffix] = _none_if_nan(f.get("q_p" + suffix))
            if conv == "count":
                for suffix in ("", "_low", "_high"):
                    row[f"beta_{_pct_label(share)}{suffix}"] = _none_if_nan(
                        f.get("beta" + suffix))
    return row


def _v(x) -> str:
    return "—" if x is None else x.replace("_", " ")


def _share(x, digits: int = 1) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}%}"


def verdict_table(results: list[dict], vrows: list[dict]) -> list[str]:
    """The board's first table: each agent's verdicts, cap share and grounds vs TPACC and vs
    the best classical law."""
    best = vrows[0]["best_classical"] if vrows else None
    lines = ["### Verdicts", "",
             f"The best classical law (`vs_best_classical`): **{best or '—'}**, the classical "
             "law with the highest q_P at 20 % share that is neither throttled, unsafe nor "
             "leaning on safety (against human only).", "",
             "| agent | vs best classical | " + " | ".join(REFERENCE_HEADINGS[c]
                                                      for c in REFERENCES)
             + " | AV-steps capped by the safe speed (traffic) | outside the envelope "
             "(traffic) | throttled points | grounds vs the best classical | grounds vs "
             "TPACC |", "|---" * (7 + len(REFERENCES)) + "|"]
    for res, v in zip(results, vrows, strict=True):
        throttled = [f"{r['share']:.0%} @{r['q_sum']:g}" for r in res["breakdown"]
                     if r["throttled"]]
        if res["spec"] == "human":
            throttled = sorted(set(t.split(" ")[1] for t in throttled))
        lines.append("| " + " | ".join([
            res["agent"], _v(v["vs_best_classical"]), *(_v(v[c]) for c in REFERENCES),
            _share(cap_share_traffic(res)), _share(envelope_share(res), 2),
            ", ".join(throttled) or "none", v["why_best"] or "—",
            v["why"] or "—"]) + " |")
    return lines


def _q_p_cell(f: dict | None, digits: int = 1, curve: dict | None = None) -> str:
    if f is None and curve is not None and curve["status"] == "below_grid":
        return f"< {curve['below_q_sum']:g} (breaks down at every flow)"
    if f is None:
        return "throttled" if curve is not None else "—"
    return (f"{_f(f['q_p'], digits)} [{_f(f['q_p_low'], digits)}, {_f(f['q_p_high'], digits)}]"
            + ("" if f["converged"] else " (not converged)"))


def q_p_table(results: list[dict], shares) -> list[str]:
    """q_P and β per share with 95 % bootstrap intervals, under both conventions, and the
    grid each was fitted on."""
    head = " | ".join(f"q_P {s:.0%} [95 %] | β {s:.0%} h/veh [95 %] | q_P {s:.0%}, "
                      f"require_full | grid {s:.0%}" for s in shares)
    lines = ["### q_P: the flow at which P(B) = 0.5, per share", "",
             "| agent | " + head + " |", "|---" * (1 + 4 * len(shares)) + "|"]
    for res in results:
        count, full = q_p_fits(res, shares), q_p_fits(res, shares, "require_full")
        curves = {share: c for key, c in (res.get("q_p") or {}).items()
                  for share in _shares_of(key, shares)}
        cells = [res["agent"]]
        for share in shares:
            c, f = curves.get(share), count.get(share)
            beta = "—" if f is None else (f"{f['beta']:.4f} [{_f(f['beta_low'], 4)}, "
                                          f"{_f(f['beta_high'], 4)}]")
            grid = "—" if c is None else (
                f"{len(c['points'])} × {c['points'][0]['runs']}, "
                f"{c['points'][0]['q_sum']:g}-{c['points'][-1]['q_sum']:g}")
            cells += [_q_p_cell(f, curve=c), beta, _q_p_cell(full.get(share), curve=c), grid]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


SAFETY_COLUMNS = (("headway_p1_s", "h p1 s", 2), ("headway_p5_s", "h p5 s", 2),
                  ("headway_median_s", "h median s", 2), ("headway_below_1s", "h < 1 s", "%"),
                  ("headway_below_0p5s", "h < 0.5 s", "%"), ("ttc_below_1p5s", "TTC < 1.5 s",
                                                             "%"),
                  ("ttc_below_3s", "TTC < 3 s", "%"), ("drac_p99_mps2", "DRAC p99 m/s²", 3),
                  ("drac_above_3p35", "DRAC > 3.35", "%"), ("accel_above_2", "\\|a\\| > 2", "%"),
                  ("decel_below_3p5", "a < −3.5", "%"), ("jerk_above_2p5", "\\|jerk\\| > 2.5",
                                                         "%"),
                  ("envelope_share", "outside envelope", "%"), ("collisions", "collisions", 0))


def _safety_cells(v: dict) -> list[str]:
    out = []
    for key, _, digits in SAFETY_COLUMNS:
        x = v.get(key)
        out.append(_share(x, 2) if digits == "%" else str(x) if digits == 0 else _f(x, digits))
    return out


def safety_table(results: list[dict], shares) -> list[str]:
    """Safety and comfort per agent: in traffic at each share (AV-steps of the middle P(B)
    point; human only: every vehicle) and in the platoon probe."""
    lines = ["### Safety and comfort (metrics.safety; h: net time headway while moving)", "",
             "| agent | where | " + " | ".join(c[1] for c in SAFETY_COLUMNS)
             + " | AV-steps floored |", "|---" * (3 + len(SAFETY_COLUMNS)) + "|"]
    for res in results:
        for key, v in (res.get("safety") or {}).items():
            where = ("traffic, every vehicle" if float(key) == 0.0 else
                     f"traffic {float(key):.0%}") + f" @{v['q_sum']:g} ({v['runs']} runs)"
            floored = v.get("floored_share")
            lines.append("| " + " | ".join([res["agent"], where, *_safety_cells(v),
                                            _share(floored, 3)]) + " |")
        platoon = (res.get("string_stability") or {}).get("safety")
        if platoon:
            lines.append("| " + " | ".join([res["agent"], "platoon probe",
                                            *_safety_cells(platoon), "—"]) + " |")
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
    vrows = verdicts(results, shares)
    rows = [flat_row(r, shares, q_sums, v) for r, v in zip(results, vrows, strict=True)]
    buf = io.StringIO()
    fields = list(dict.fromkeys(k for r in rows for k in r))    # every row's, in order
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    write_atomic(out / "leaderboard.csv", buf.getvalue())
    pb_cols = [(s, q) for s in shares for q in q_sums]
    headline = (shares[-1], q_sums[len(q_sums) // 2])
    lines = [header, "", *verdict_table(results, vrows), "", *q_p_table(results, shares), "",
             *safety_table(results, shares), "",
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


SHARE_COLOURS = ("C0", "C3", "C2", "C1")


def plot_q_p_curves(results: list[dict], shares, columns: int = 4):
    """One panel per agent: its bracketing P(B) points (95 % Wilson intervals; open markers
    throttled) at every share against q_sum, the logistic fit (count convention) and q_P with
    its interval (a band at P = 0.5). Returns the Figure."""
    import numpy as np
    from matplotlib.figure import Figure

    rows = max(1, math.ceil(len(results) / columns))
    fig = Figure(figsize=(3.3 * columns, 2.5 * rows + 0.6), layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False, sharey=True).ravel()
    for ax, res in zip(axes, results, strict=False):
        curves = {share: c for key, c in (res.get("q_p") or {}).items()
                  for share in _shares_of(key, shares)}
        for k, share in enumerate(shares):
            c, col = curves.get(share), SHARE_COLOURS[k % len(SHARE_COLOURS)]
            if c is None:
                continue
            pts = c["points"]
            q = np.array([p["q_sum"] for p in pts])
            p = np.array([p["p"] for p in pts])
            err = [p - np.array([x["low"] for x in pts]), np.array([x["high"] for x in pts]) - p]
            thr = np.array([x["throttled"] for x in pts])
            off = (k - (len(shares) - 1) / 2) * 3.0       # veh/h, so the bars do not overlap
            ax.errorbar(q[~thr] + off, p[~thr], yerr=[e[~thr] for e in err], color=col,
                        fmt="o", markersize=3, elinewidth=0.7, capsize=1.5,
                        label=f"{share:.0%}" + (" (same runs)" if float(
                            next(iter(res["q_p"]))) == 0.0 else ""))
            ax.plot(q[thr] + off, p[thr], "o", markersize=3, markerfacecolor="white",
                    markeredgecolor=col)
            f = c["fits"]["count"]
            if f is not None and math.isfinite(f["q_p"]):
                grid = np.linspace(q.min(), q.max(), 200)
                ax.plot(grid, 1.0 / (1.0 + np.exp(-f["beta"] * (grid - f["q_p"]))), color=col,
                        lw=1.0)
                if math.isfinite(f["q_p_low"]):
                    ax.plot([f["q_p_low"], f["q_p_high"]], [0.5, 0.5], color=col, lw=3,
                            alpha=0.5)
        ax.set_title(res["agent"], fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.set_ylim(-0.03, 1.03)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6, loc="upper left", title="share", title_fontsize=6)
    for ax in axes[len(results):]:
        ax.set_visible(False)
    fig.supxlabel("q_sum (veh/h): q_in fixed, q_on varied", fontsize=9)
    fig.supylabel("P(B), 95 % Wilson interval", fontsize=9)
    fig.suptitle("P(B) on each agent's bracketing grid, logistic fit and q_P [95 %] (bar at "
                 "P = 0.5)", fontsize=10)
    return fig


def plot_all(results: list[dict], out: Path, shares, q_sums) -> None:
    """pb_curves.png (`plot_pb_curves`), qp_curves.png (`plot_q_p_curves`) and
    gain_vs_frequency.png."""
    from matplotlib.figure import Figure

    from tpacc_gym.plots import save_figure

    save_figure(plot_pb_curves(results, shares, q_sums), out / "pb_curves.png")
    if any(res.get("q_p") for res in results):
        save_figure(plot_q_p_curves(results, shares), out / "qp_curves.png")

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
