"""Ablations of the two model switches (docs/model.md#decisions): P(B) with Wilson intervals and q_P
of human-only traffic, 20 % TPACC and 20 % ACC (K2 = 0.6) at Fig. 4's points (q_on = 320 veh/h,
q_in = 1950-2100 veh/h) and of 2 % TPACC and 2 % ACC (τ_d = 1.3 s) at Fig. 3's points
(q_in = 2000 veh/h, q_on = 200-380 veh/h), for every combination of
  S1 KKParams.av_leader_drop        "a_floor" (default) | "b_max" (default before 0.2) | "a"
  S2 RoadParams.av_merge_adaptation "b1" (default)      | "lane"
Human-only traffic does not depend on either switch (tests/core/test_switches.py), so it runs
once. q_P is given under both breakdown conventions (metrics.breakdown, at_window_end).
The "b_max" and "a" variants of a mix are one sweep (sweep_<mix>, stored before "a_floor"
existed); the "a_floor" variants are another (sweep_<mix>_floor).

    python results/ablations/make_ablations.py              # full (resumes the sweep)
    python results/ablations/make_ablations.py --plot-only  # tables and figure from the data

Writes into --out (default: this folder): sweep_<name>/ (one resumable sweep per name: tpacc20,
tpacc20_floor, human, acc20, ...; --mixes picks some), ablations.csv (one row per point of the
finished sweeps), table.md (q_P per variant and curve), ablations.png, meta.json.
"""

from __future__ import annotations

import csv
from pathlib import Path

import tpacc_gym as tg
from tpacc_gym.experiments import Curve, SweepSpec, run_sweep
from tpacc_gym.experiments.artefacts import result_parser, run_script
from tpacc_gym.experiments.report import curve_points, full_breakdown_counts, read_table
from tpacc_gym.metrics.probability import fit_logistic, wilson_interval

HERE = Path(__file__).resolve().parent
FIG4_Q_ON, FIG4_Q_IN = 320.0, (1950.0, 2000.0, 2050.0, 2100.0)
FIG3_Q_IN, FIG3_Q_ON = 2000.0, tuple(float(q) for q in range(200, 381, 20))
DISPUTED_Q_IN = 2050.0        # the point an independent implementation disputed (20 % TPACC)
# The variants of each sweep group: "" the first four (sweep_<mix>), "_floor" the S1 default's.
GROUPS = {"": (("b_max", "b1"), ("a", "b1"), ("b_max", "lane"), ("a", "lane")),
          "_floor": (("a_floor", "b1"), ("a_floor", "lane"))}
VARIANTS = GROUPS["_floor"] + GROUPS[""]            # table order: the defaults first
# (key, label, share, av_model, ACC params, which figure's points)
MIXES = (("tpacc20", "20 % TPACC", 0.2, "tpacc", "fig4"),
         ("acc20", "20 % ACC", 0.2, "acc", "fig4"),
         ("tpacc2", "2 % TPACC", 0.02, "tpacc", "fig3"),
         ("acc2", "2 % ACC", 0.02, "acc", "fig3"))
ACC = tg.ACCParams(k2=0.6, tau_d=1.3)
# Sweeps in the order they matter most: the 20 % TPACC point under test first.
MIX_ORDER = ("tpacc20_floor", "tpacc20", "human", "acc20_floor", "tpacc2_floor", "acc2_floor",
             "acc20", "tpacc2", "acc2")


def variant_key(drop: str, merge: str) -> str:
    return f"{drop}/{merge}"


def scenario(points: str, drop: str, merge: str, share: float = 0.0,
             model: str = "tpacc") -> tg.Scenario:
    """The base scenario of a curve: the figure's fixed flow, the variant's switches."""
    fixed = {"q_on": FIG4_Q_ON} if points == "fig4" else {"q_in": FIG3_Q_IN}
    return tg.Scenario(kk=tg.KKParams(av_leader_drop=drop),
                       road=tg.RoadParams(av_merge_adaptation=merge),
                       av_share=share, av_model=model, acc=ACC, **fixed)


def curves(name: str) -> tuple[Curve, ...]:
    """The curves of one sweep ("human": human-only at both figures' points, once; "<mix>" and
    "<mix>_floor": the mix under the variants of its group, GROUPS)."""
    axis = {"fig4": ("q_in", FIG4_Q_IN), "fig3": ("q_on", FIG3_Q_ON)}
    if name == "human":
        return tuple(Curve(f"human-{pts}", scenario(pts, "b_max", "b1"), *axis[pts])
                     for pts in ("fig4", "fig3"))
    mix, group = name.removesuffix("_floor"), "_floor" if name.endswith("_floor") else ""
    _, _, share, model, pts = next(m for m in MIXES if m[0] == mix)
    return tuple(Curve(f"{mix}|{variant_key(drop, merge)}",
                       scenario(pts, drop, merge, share, model), *axis[pts])
                 for drop, merge in GROUPS[group])


def spec(mix: str, runs: int, duration: int) -> SweepSpec:
    return SweepSpec(curves=curves(mix), runs=runs, duration=duration)


def sweeps_done(out: Path) -> list[Path]:
    """The finished sweep folders (one per mix), in MIX_ORDER."""
    return [out / f"sweep_{m}" for m in MIX_ORDER if (out / f"sweep_{m}" / "summary.csv").exists()]


def make(args) -> None:
    """One resumable sweep per mix, in the order asked for (--mixes)."""
    for mix in args.mixes.split(","):
        if mix not in MIX_ORDER:
            raise SystemExit(f"make_ablations: --mixes: {mix!r} is not one of {list(MIX_ORDER)}")
        run_sweep(spec(mix, args.runs, args.duration), args.out / f"sweep_{mix}",
                  workers=args.workers)


def _rows(sweeps: list[Path]) -> list[dict]:
    """One row per point: variant, mix, flows, runs, breakdowns, P(B) and its interval."""
    out = []
    for sweep in sweeps:
        for row in read_table(sweep / "summary.csv"):
            mix, _, variant = row["curve"].partition("|")
            out.append({"variant": variant or "any", "mix": mix, "q_in": row["q_in"],
                        "q_on": row["q_on"], "q_sum": row["q_sum"], "runs": row["runs"],
                        "breakdowns": row["breakdowns"], "p": row["p"], "low": row["low"],
                        "high": row["high"], "throttled": row["throttled"]})
    return out


def _q_p(fit) -> str:
    """q_P (veh/h) of a fit, starred where the maximum-likelihood estimate does not exist."""
    return f"{fit.q_p:.1f}" + ("" if fit.converged else "*")


def _fits(sweeps: list[Path]) -> dict[str, tuple[str, str]]:
    """q_P (veh/h) per curve under at_window_end "count" and "require_full"."""
    out = {}
    for sweep in sweeps:
        summary = read_table(sweep / "summary.csv")
        for curve in sorted({r["curve"] for r in summary}):
            pts = curve_points(summary, curve)
            count = fit_logistic(pts["q_sum"], pts["breakdowns"].astype(int),
                                 pts["runs"].astype(int))
            full = fit_logistic(*full_breakdown_counts(sweep, curve))
            out[curve] = (_q_p(count), _q_p(full))
    return out


def table(out: Path) -> str:
    sweeps = sweeps_done(out)
    if not sweeps:
        return "no finished sweep yet: run without --plot-only\n"
    rows = _rows(sweeps)
    with open(out / "ablations.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    fits = _fits(sweeps)
    lines = ["q_P (veh/h) per curve, breakdowns counted as `count` / `require_full` "
             "(docs/model.md#breakdown):", "",
             "| curve | " + " | ".join(f"S1 {d}, S2 {m}" for d, m in VARIANTS) + " |",
             "|---|" + "---|" * len(VARIANTS)]
    for pts in ("fig4", "fig3"):
        if f"human-{pts}" in fits:
            c, f = fits[f"human-{pts}"]
            lines.append(f"| human only ({pts} points) | " + " | ".join(
                [f"{c} / {f}"] * len(VARIANTS)) + " |")
    for key, label, *_ in MIXES:
        cells = [fits.get(f"{key}|{variant_key(d, m)}", ("not run", "")) for d, m in VARIANTS]
        lines.append(f"| {label} | " + " | ".join(f"{c} / {f}".rstrip(" /") for c, f in cells)
                     + " |")
    lines += ["", "* the maximum-likelihood fit does not exist (separated data); q_P is the "
              "stand-in of `fit_logistic`.", "",
              "P(B) of 20 % TPACC at q_in = 2050, q_on = 320 veh/h, under `count` and under "
              "`require_full`:", "",
              "| variant | P(B) `count` | 95 % Wilson interval | P(B) `require_full` | "
              "95 % Wilson interval | breakdowns / runs (count, full) |",
              "|---|---|---|---|---|---|"]
    full = _full_at(sweeps, DISPUTED_Q_IN)
    for r in rows:
        if r["mix"] in ("tpacc20", "human-fig4") and float(r["q_in"]) == DISPUTED_Q_IN:
            curve = r["mix"] if r["variant"] == "any" else f"{r['mix']}|{r['variant']}"
            n_full = full[curve]
            low, high = wilson_interval(n_full, int(r["runs"]))
            lines.append(f"| {r['mix']} {r['variant']} | {float(r['p']):.3f} | "
                         f"[{float(r['low']):.3f}, {float(r['high']):.3f}] | "
                         f"{n_full / int(r['runs']):.3f} | [{low:.3f}, {high:.3f}] | "
                         f"{r['breakdowns']}, {n_full} / {r['runs']} |")
    return "\n".join(lines) + "\n"


def _full_at(sweeps: list[Path], q_in: float) -> dict[str, int]:
    """Breakdowns under `require_full` at the Fig. 4 point q_in (q_on 320), per curve."""
    out = {}
    for sweep in sweeps:
        for curve in sorted({r["curve"] for r in read_table(sweep / "summary.csv")}):
            if not curve.startswith(("tpacc20", "human-fig4")):
                continue
            q_sum, full, _ = full_breakdown_counts(sweep, curve)
            out[curve] = int(full[q_sum == q_in + FIG4_Q_ON][0])
    return out


def plot(out: Path) -> None:
    """P(B) per mix: one panel each, a curve per variant (human-only for reference)."""
    from matplotlib.figure import Figure

    from tpacc_gym.plots import plot_breakdown_curves, save_figure

    rows = [row for sweep in sweeps_done(out) for row in read_table(sweep / "summary.csv")]
    done = {r["curve"] for r in rows}
    fig = Figure(figsize=(16, 6.5), layout="constrained")
    axes = fig.subplots(1, len(MIXES), sharey=True)
    for ax, (key, label, _, _, pts_name) in zip(axes, MIXES, strict=True):
        names = [f"human-{pts_name}"] + [f"{key}|{variant_key(d, m)}" for d, m in VARIANTS]
        labels = {c: c.partition("|")[2] or "human" for c in names if c in done}
        plot_breakdown_curves(rows, labels=labels, ax=ax, title=label, legend="below",
                              legend_kw={"ncols": 1, "fontsize": "x-small"})
    save_figure(fig, out / "ablations.png")


def report(args) -> str:
    text = table(args.out)
    (args.out / "table.md").write_text(text)
    plot(args.out)
    return text


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, runs=(int, 200, "realisations per flow"),
                           duration=(int, 1800, "T_ob, s"),
                           mixes=(str, ",".join(MIX_ORDER), "comma-separated mixes to sweep"),
                           workers=(int, None, "worker processes (None: all cores)"))
    return run_script(parser, argv, "results/ablations/make_ablations.py", make, report)


if __name__ == "__main__":
    raise SystemExit(main())
