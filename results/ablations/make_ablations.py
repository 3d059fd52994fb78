"""Ablations of the two model switches (docs/model.md 8): P(B) with Wilson intervals and q_P of
human-only traffic, 20 % TPACC and 20 % ACC (K2 = 0.6) at Fig. 4's points (q_on = 320 veh/h,
q_in = 1950-2100 veh/h) and of 2 % TPACC and 2 % ACC (τ_d = 1.3 s) at Fig. 3's points
(q_in = 2000 veh/h, q_on = 200-380 veh/h), for every combination of
  S1 KKParams.av_leader_drop        "b_max" (default) | "a"
  S2 RoadParams.av_merge_adaptation "b1" (default)    | "lane"
Human-only traffic does not depend on either switch (tests/core/test_switches.py), so it runs
once. q_P is given under both breakdown conventions (metrics.breakdown, at_window_end).

    python results/ablations/make_ablations.py              # full (resumes the sweep)
    python results/ablations/make_ablations.py --plot-only  # tables and figure from the data

Writes into --out (default: this folder): sweep/ (the resumable sweep), ablations.csv (one row
per point), table.md (q_P per variant and curve), ablations.png, meta.json.
"""

from __future__ import annotations

import csv
from pathlib import Path

import tpacc_gym as tg
from tpacc_gym.experiments import Curve, SweepSpec, run_sweep
from tpacc_gym.experiments.artefacts import result_parser, run_script
from tpacc_gym.experiments.report import curve_points, full_breakdown_counts, read_table
from tpacc_gym.metrics.probability import fit_logistic

HERE = Path(__file__).resolve().parent
FIG4_Q_ON, FIG4_Q_IN = 320.0, (1950.0, 2000.0, 2050.0, 2100.0)
FIG3_Q_IN, FIG3_Q_ON = 2000.0, tuple(float(q) for q in range(200, 381, 20))
VARIANTS = (("b_max", "b1"), ("a", "b1"), ("b_max", "lane"), ("a", "lane"))
# (key, label, share, av_model, ACC params, which figure's points)
MIXES = (("tpacc20", "20 % TPACC", 0.2, "tpacc", "fig4"),
         ("acc20", "20 % ACC", 0.2, "acc", "fig4"),
         ("tpacc2", "2 % TPACC", 0.02, "tpacc", "fig3"),
         ("acc2", "2 % ACC", 0.02, "acc", "fig3"))
ACC = tg.ACCParams(k2=0.6, tau_d=1.3)


def variant_key(drop: str, merge: str) -> str:
    return f"{drop}/{merge}"


def scenario(points: str, drop: str, merge: str, share: float = 0.0,
             model: str = "tpacc") -> tg.Scenario:
    """The base scenario of a curve: the figure's fixed flow, the variant's switches."""
    fixed = {"q_on": FIG4_Q_ON} if points == "fig4" else {"q_in": FIG3_Q_IN}
    return tg.Scenario(kk=tg.KKParams(av_leader_drop=drop),
                       road=tg.RoadParams(av_merge_adaptation=merge),
                       av_share=share, av_model=model, acc=ACC, **fixed)


def curves() -> tuple[Curve, ...]:
    """Every curve: human at both figures' points once, each mix under each variant."""
    axis = {"fig4": ("q_in", FIG4_Q_IN), "fig3": ("q_on", FIG3_Q_ON)}
    out = [Curve(f"human-{pts}", scenario(pts, "b_max", "b1"), *axis[pts])
           for pts in ("fig4", "fig3")]
    for drop, merge in VARIANTS:
        for key, _, share, model, pts in MIXES:
            out.append(Curve(f"{key}|{variant_key(drop, merge)}",
                             scenario(pts, drop, merge, share, model), *axis[pts]))
    return tuple(out)


def spec(runs: int, duration: int) -> SweepSpec:
    return SweepSpec(curves=curves(), runs=runs, duration=duration)


def make(args) -> None:
    run_sweep(spec(args.runs, args.duration), args.out / "sweep", workers=args.workers)


def _rows(sweep: Path) -> list[dict]:
    """One row per point: variant, mix, flows, runs, breakdowns, P(B) and its interval."""
    summary = read_table(sweep / "summary.csv")
    out = []
    for row in summary:
        mix, _, variant = row["curve"].partition("|")
        out.append({"variant": variant or "any", "mix": mix, "q_in": row["q_in"],
                    "q_on": row["q_on"], "q_sum": row["q_sum"], "runs": row["runs"],
                    "breakdowns": row["breakdowns"], "p": row["p"], "low": row["low"],
                    "high": row["high"], "throttled": row["throttled"]})
    return out


def _fits(sweep: Path) -> dict[str, tuple[float, float]]:
    """q_P (veh/h) per curve under at_window_end "count" and "require_full"."""
    out = {}
    for curve in sorted({r["curve"] for r in read_table(sweep / "summary.csv")}):
        pts = curve_points(read_table(sweep / "summary.csv"), curve)
        count = fit_logistic(pts["q_sum"], pts["breakdowns"].astype(int), pts["runs"].astype(int))
        full = fit_logistic(*full_breakdown_counts(sweep, curve))
        out[curve] = (count.q_p, full.q_p)
    return out


def table(out: Path) -> str:
    sweep = out / "sweep"
    rows = _rows(sweep)
    with open(out / "ablations.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    fits = _fits(sweep)
    lines = ["q_P (veh/h) per curve, breakdowns counted as `count` / `require_full` "
             "(docs/model.md 5.2):", "",
             "| curve | " + " | ".join(f"S1 {d}, S2 {m}" for d, m in VARIANTS) + " |",
             "|---|" + "---|" * len(VARIANTS)]
    for pts in ("fig4", "fig3"):
        c, f = fits[f"human-{pts}"]
        lines.append(f"| human only ({pts} points) | " + " | ".join(
            [f"{c:.1f} / {f:.1f}"] * len(VARIANTS)) + " |")
    for key, label, *_ in MIXES:
        cells = [fits[f"{key}|{variant_key(d, m)}"] for d, m in VARIANTS]
        lines.append(f"| {label} | " + " | ".join(f"{c:.1f} / {f:.1f}" for c, f in cells) + " |")
    lines += ["", "P(B) of 20 % TPACC at q_in = 2050, q_on = 320 veh/h:", "",
              "| variant | P(B) | 95 % Wilson interval | breakdowns / runs |", "|---|---|---|---|"]
    for r in rows:
        if r["mix"] in ("tpacc20", "human-fig4") and float(r["q_in"]) == 2050.0:
            lines.append(f"| {r['mix']} {r['variant']} | {float(r['p']):.3f} | "
                         f"[{float(r['low']):.3f}, {float(r['high']):.3f}] | "
                         f"{r['breakdowns']} / {r['runs']} |")
    return "\n".join(lines) + "\n"


def plot(out: Path) -> None:
    from matplotlib.figure import Figure

    from tpacc_gym.plots import plot_breakdown_curve, save_figure

    summary = read_table(out / "sweep" / "summary.csv")
    fig = Figure(figsize=(12, 4.5), layout="constrained")
    axes = fig.subplots(1, 4)
    for ax, (key, label, *_rest) in zip(axes, MIXES, strict=True):
        pts_name = _rest[-1]
        for curve in [f"human-{pts_name}"] + [f"{key}|{variant_key(d, m)}" for d, m in VARIANTS]:
            pts = curve_points(summary, curve)
            fit = fit_logistic(pts["q_sum"], pts["breakdowns"].astype(int),
                               pts["runs"].astype(int))
            plot_breakdown_curve(pts["q_sum"], pts["p"], pts["low"], pts["high"], fit=fit, ax=ax,
                                 label=curve.partition("|")[2] or "human")
        ax.set_title(label)
        ax.legend(fontsize="x-small")
    save_figure(fig, out / "ablations.png")


def report(args) -> str:
    text = table(args.out)
    (args.out / "table.md").write_text(text)
    plot(args.out)
    return text


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, runs=(int, 200, "realisations per flow"),
                           duration=(int, 1800, "T_ob, s"),
                           workers=(int, None, "worker processes (None: all cores)"))
    return run_script(parser, argv, "results/ablations/make_ablations.py", make, report)


if __name__ == "__main__":
    raise SystemExit(main())
