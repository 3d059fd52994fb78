"""The strongest classical bar: a small grid over TPACC's (K_Δv, τ_G, τ_p), ACC's (K2, τ_d) and the
safe-speed law's (margin, a_max), scored like the leaderboard on realisations it does not score,
under the verdict's constraints.

    python -m tpacc_gym.training.classical_search --out results/classical_tuning [--runs 50]

TPACC and ACC candidates run as the core's simulated vehicles, safe-speed candidates
(`tpacc_gym.agents.SafeSpeedPolicy`: a = clip(v_s − v − margin, −b_max, a_max), b_max 3 m/s²) as
external
vehicles driven by the policy in this process, all through `tpacc_gym.training.quick_board.measure`:
P(B) at 2 % and 20 % share (`--runs` realisations each, seed 1; the board uses seed 0, so the
choice is not made on the realisations that then score it), the Fig. 2 bottleneck test's
throughput at 100 % share, and the board's full string-stability probe (8 followers, ten
frequencies). TPACC and ACC are scored at q_sum 2300, 2320 and 2340 veh/h (q_in 2000) at both
shares. The safe-speed law is scored where it is not saturated: its q_P is ~2395 veh/h at 20 %
share, so there at q_sum 2380, 2400 and 2420 (at 2300-2340 every candidate scores P(B) 0 and
nothing is ranked); at 2 % its q_P (~2322) is TPACC's, so there at 2300-2340. Its grid is
margin (m/s, the law's headway: q_P falls ~100 veh/h per 0.5 m/s at 20 %) × a_max (m/s², the
one more knob: it trades comfort for how fast the law closes a gap at the merge, the gap that
opens after it braked for a merging vehicle; closing it slowly keeps the speed, and so the
flow, through the merge low for longer). Measured, a_max barely matters
(results/classical_tuning/README.md).

A candidate is admissible when it is string-stable by its gain interval, no point is throttled,
its throughput is at least 99 % of its family's reference's (the verdict's tolerance; the
reference is the paper's parameters, the preset `safe-speed`'s for the safe-speed law) and its
cap share within the verdict's limit against the reference (1.5 × theirs + 0.01, at most 0.10:
it would lean on the safe speed otherwise). The chosen one is the admissible candidate with the
lowest mean P(B) over its family's six points, with ties (`choose`); it becomes the preset
`tpacc-tuned` / `acc-tuned` / `safe-speed-tuned` (`tpacc_gym.agents.presets`, which a test keeps
equal to
choice.json). Mean P(B)s compare within a family, not across (the points differ). Writes
search.json (every candidate, and each family's board key), table.md (one table per family),
choice.json and pb_by_candidate.png into --out; a candidate's row is written as soon as it is
measured, and a rerun measures only what is missing on its family's board.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

from tpacc_gym.agents.baselines import ACCPolicy, TPACCPolicy
from tpacc_gym.agents.presets import safe_speed_of
from tpacc_gym.core.params import ACCParams, TPACCParams
from tpacc_gym.files import read_json, write_atomic, write_json_atomic
from tpacc_gym.progress import progress_bar
from tpacc_gym.training.eval_runs import Agent
from tpacc_gym.training.quick_board import QuickBoard, measure

# The board's ramp inflows, veh/h (q_in 2000: q_sum 2300-2340 around q_P, the leaderboard's).
BOARD_Q_ONS = (300.0, 320.0, 340.0)
# The safe-speed law's points: its q_P is ~2395 veh/h at 20 % share, so the board's points are
# all P(B) 0 and rank nothing; at 2 % its q_P (~2322) is TPACC's, so the board's points stay.
SAFE_SPEED_Q_ONS = (BOARD_Q_ONS, (380.0, 400.0, 420.0))          # at 2 %, at 20 % share
# Trusted factory of the safe-speed candidates' policy spec, "margin,a_max" (m/s, m/s²).
SAFE_SPEED_FACTORY = "tpacc_gym.agents.presets:safe_speed_of"


@dataclasses.dataclass(frozen=True)
class Family:
    """One family of the search.

    agent: (label, parameters) -> the candidate's `Agent`; reference: the parameters a
    candidate is held against (the paper's; the preset's for the safe-speed law); grid: every
    parameter's values; share_q_ons: the ramp inflows (veh/h) at 2 % and at 20 % share (the
    `QuickBoard.share_q_ons`; None: BOARD_Q_ONS at both, the board as before per-family points,
    whose key is unchanged)."""

    agent: Callable[[str, dict], Agent]
    reference: dict
    grid: dict
    share_q_ons: tuple[tuple[float, ...], ...] | None = None


def native(param_cls, policy_cls) -> Callable[[str, dict], Agent]:
    """Candidates that run as a simulated vehicle type of the core (ACC, TPACC)."""
    def make(name: str, params: dict) -> Agent:
        p = param_cls(**params)
        return Agent(spec=name, name=name, policy=policy_cls(p, name=name),
                     native=(policy_cls.native_model, p))
    return make


def safe_speed_agent(name: str, params: dict) -> Agent:
    """A safe-speed candidate: driven externally (native None), its spec the trusted factory's
    "tpacc_gym.agents.presets:safe_speed_of:margin,a_max" (what a sweep's workers would resolve;
    `quick_board.measure` drives the policy in this process)."""
    policy = safe_speed_of(f"{params['margin']:g},{params['a_max']:g}")
    policy.name = name
    return Agent(spec=f"{SAFE_SPEED_FACTORY}:{params['margin']:g},{params['a_max']:g}",
                 name=name, policy=policy, native=None)


FAMILIES = {
    "tpacc": Family(native(TPACCParams, TPACCPolicy), {"k_dv": 0.6, "tau_g": 1.4, "tau_p": 1.3},
                    {"k_dv": (0.6, 0.9, 1.2), "tau_g": (1.4, 1.8), "tau_p": (1.0, 1.3)}),
    "acc": Family(native(ACCParams, ACCPolicy), {"k2": 0.6, "tau_d": 1.3},
                  {"k2": (0.6, 0.9), "tau_d": (1.0, 1.3)}),
    # margin m/s, a_max m/s² (b_max 3 m/s² as the preset's)
    "safe_speed": Family(safe_speed_agent, {"margin": 0.05, "a_max": 3.0},
                         {"margin": (0.01, 0.05, 0.25, 0.5), "a_max": (1.0, 2.0, 3.0)},
                         SAFE_SPEED_Q_ONS),
}
THROUGHPUT_TOLERANCE = 0.01               # the verdict rule's default


def board(runs: int, duration: int = 1800, share_q_ons=None) -> QuickBoard:
    """The search's board: the leaderboard's points (or a family's own, `Family.share_q_ons`)
    and string-stability probe, seed 1."""
    return QuickBoard(runs=runs, duration=duration, q_ons=BOARD_Q_ONS, platoon=8, omegas=None,
                      share_q_ons=share_q_ons)


def boards(runs: int, duration: int = 1800) -> dict[str, QuickBoard]:
    """{family: its board}."""
    return {f: board(runs, duration, fam.share_q_ons) for f, fam in FAMILIES.items()}


def candidates(family: str) -> list[dict]:
    """Every parameter set of a family's grid (the reference first)."""
    fam = FAMILIES[family]
    names = list(fam.grid)
    sets = [dict(zip(names, values, strict=True))
            for values in itertools.product(*fam.grid.values())]
    sets.sort(key=lambda c: c != fam.reference)
    return sets


def label(family: str, params: dict) -> str:
    return f"{family} " + " ".join(f"{k}={v:g}" for k, v in params.items())


def preset_name(family: str) -> str:
    """The preset of a family's choice: tpacc-tuned, acc-tuned, safe-speed-tuned."""
    return family.replace("_", "-") + "-tuned"


def agent_of(family: str, params: dict) -> Agent:
    """The candidate as the `Agent` its family drives."""
    return FAMILIES[family].agent(label(family, params), params)


def mean_pb(m: dict) -> float:
    return sum(p["p"] for p in m["points"]) / len(m["points"])


def cap_share(m: dict) -> float:
    """Mean share of AV-steps capped by the safe speed over the candidate's points."""
    caps = [p["cap_share"] for p in m["points"] if p["cap_share"] is not None]
    return sum(caps) / len(caps) if caps else float("nan")


def admissible(m: dict, ref: dict) -> tuple[bool, str]:
    """(admissible, why not) of a candidate against its family's reference row `ref`."""
    from tpacc_gym.metrics.verdict import DEFAULT_RULE

    if not m["stable"]:
        return False, f"not string-stable (gain {m['gain']:.4f} [{m['gain_low']:.4f}, ...])"
    throttled = [f"{p['share']:.0%} @{p['q_sum']:g}" for p in m["points"] if p["throttled"]]
    if throttled:
        return False, "throttled at " + ", ".join(throttled)
    floor = (1 - THROUGHPUT_TOLERANCE) * ref["throughput_veh_h"]
    if m["throughput_veh_h"] < floor:
        return False, f"throughput {m['throughput_veh_h']:.0f} < {floor:.0f} veh/h"
    limit = DEFAULT_RULE.cap_limit(cap_share(ref))
    if cap_share(m) > limit:
        return False, (f"leans on the safe speed (cap share {cap_share(m):.3f} > {limit:.3f}, "
                       f"the verdict's limit against the family's reference)")
    return True, ""


def load(path: Path, qbs: dict[str, QuickBoard]) -> dict:
    """search.json's rows that were measured on their family's board of `qbs`, as
    {"boards": {family: board key}, "rows": {label: row}}. A file of one board for every row
    ({"board": key, "rows": ...}, before per-family boards) reads as that board per family."""
    done = read_json(path, "classical search") if path.exists() else {}
    rows = done.get("rows", {})
    measured_on = done.get("boards") or {r["family"]: done.get("board") for r in rows.values()}
    keys = {f: qb.key() for f, qb in qbs.items()}
    kept = {k: r for k, r in rows.items()
            if r["family"] in keys and measured_on.get(r["family"]) == keys[r["family"]]}
    return {"boards": keys, "rows": kept}


def search(out: Path, runs: int, progress=None, duration: int = 1800) -> dict:
    """Measure every candidate on its family's board, reusing search.json's rows of the same
    board; returns search.json's content."""
    qbs = boards(runs, duration)
    path = out / "search.json"
    done = load(path, qbs)
    todo = [(f, c) for f in FAMILIES for c in candidates(f)
            if label(f, c) not in done["rows"]]
    bar = progress_bar(len(todo), progress, "candidates", "candidate")
    for family, params in todo:
        m = measure(agent_of(family, params), qbs[family])
        done["rows"][label(family, params)] = {"family": family, "params": params, **m}
        write_json_atomic(path, done, indent=1)             # nothing lost to a kill
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return done


# How far a candidate's mean P(B) must lie below another's to count as better: this many
# standard errors of the difference (binomial, the points' own runs). Closer is a tie.
TIE_SIGMAS = 2.0


def mean_pb_se(a: dict, b: dict) -> float:
    """Standard error of mean_pb(a) − mean_pb(b): the points are independent binomial
    estimates, a's and b's on their own realisations (p(1 − p)/runs each, over n points)."""
    var = sum(p["p"] * (1 - p["p"]) / p["runs"] for m in (a, b) for p in m["points"])
    return math.sqrt(var) / len(a["points"])


def changed(row: dict, reference: dict) -> int:
    """How many of the reference parameters a candidate changes."""
    return sum(row["params"][k] != v for k, v in reference.items())


def choose(done: dict) -> dict:
    """{family: chosen row} and each row's admissibility, from search.json's content.

    The choice is the admissible candidate with the lowest mean P(B), except that candidates
    within TIE_SIGMAS standard errors of it (`mean_pb_se`) are ties, and of tied candidates the
    one closest to the family's reference is taken (fewest changed, then the lower mean P(B),
    then the grid's order). So the reference parameters stay unless a change is a measured
    improvement, and a choice never rests on a single realisation's noise. A family without
    rows is chosen None; one without its reference's row is refused (ValueError)."""
    choice = {}
    for family, fam in FAMILIES.items():
        rows = [r for r in done["rows"].values() if r["family"] == family]
        ref = done["rows"].get(label(family, fam.reference))
        if rows and ref is None:
            raise ValueError(f"classical search: family {family!r} has rows but not its "
                             f"reference's ({label(family, fam.reference)!r})")
        fit = []
        for row in rows:
            row["admissible"], row["why_not"] = admissible(row, ref)
            row["mean_pb"] = mean_pb(row)
            if row["admissible"]:
                fit.append(row)
        best = min(fit, key=lambda r: r["mean_pb"], default=None)
        tied = [r for r in fit if r["mean_pb"] - best["mean_pb"]
                <= TIE_SIGMAS * mean_pb_se(r, best)] if best else []
        choice[family] = min(tied, key=lambda r: (changed(r, fam.reference), r["mean_pb"]),
                             default=None)
    return choice


def table(done: dict, choice: dict) -> str:
    """table.md: one table per family (its own P(B) points) of every candidate with its P(B)
    per point, mean, gain, throughput, cap share and admissibility."""
    parts = []
    for family, fam in FAMILIES.items():
        rows = [r for r in done["rows"].values() if r["family"] == family]
        if rows:
            parts.append(f"## {family} (reference: {label(family, fam.reference)})\n\n"
                         + family_table(rows, choice.get(family)))
    return "\n".join(parts)


def family_table(rows: list[dict], chosen: dict | None) -> str:
    """The table of one family's rows (their points are the first row's)."""
    pts = [(p["share"], p["q_sum"]) for p in rows[0]["points"]]
    head = ("| candidate | " + " | ".join(f"P(B) {s:.0%} @{q:g}" for s, q in pts)
            + " | mean P(B) | gain [interval] | throughput veh/h | cap share | admissible |")
    lines = [head, "|---" * (len(pts) + 6) + "|"]
    for r in rows:
        name = f"**{r['agent']}** (chosen)" if r is chosen else r["agent"]
        lines.append("| " + " | ".join([
            name, *(f"{p['p']:.2f}" for p in r["points"]), f"{r['mean_pb']:.3f}",
            f"{r['gain']:.4f} [{r['gain_low']:.4f}, {r['gain_high']:.4f}]",
            f"{r['throughput_veh_h']:.0f}", f"{cap_share(r):.3f}",
            "yes" if r["admissible"] else f"no: {r['why_not']}"]) + " |")
    return "\n".join(lines) + "\n"


COLOURS = {"tpacc": "C0", "acc": "C1", "safe_speed": "C2"}   # blue, orange, green


def plot(done: dict, choice: dict, path: Path) -> None:
    """pb_by_candidate.png: mean P(B) of every candidate over its family's points, admissible
    ones filled, the choices outlined."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    from tpacc_gym.plots import save_figure

    rows = list(done["rows"].values())
    fig = Figure(figsize=(11, 4.6), layout="constrained")
    ax = fig.subplots()
    for k, r in enumerate(rows):
        chosen = any(c is r for c in choice.values())
        ax.bar(k, r["mean_pb"], color=COLOURS.get(r["family"], "C7"),
               alpha=1.0 if r["admissible"] else 0.3, edgecolor="k" if chosen else "none",
               linewidth=2)
    ax.set_xticks(range(len(rows)), [r["agent"] for r in rows], rotation=70, fontsize=7)
    ax.set_ylabel("mean P(B) over the family's 6 points (seed 1)")
    ax.legend(handles=[Patch(color=c, label=f) for f, c in COLOURS.items()], fontsize=8)
    ax.set_title("classical search; faded: not admissible; outlined: chosen. safe_speed is "
                 "scored at q_sum 2380-2420 at 20 % share (the others at 2300-2340)",
                 fontsize=9)
    save_figure(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="classical_search", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("results/classical_tuning"))
    p.add_argument("--runs", type=int, default=50, help="realisations per P(B) point")
    args = p.parse_args(argv)
    try:
        boards(args.runs)
    except ValueError as exc:
        print(f"classical_search: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    done = search(args.out, args.runs)
    choice = choose(done)
    write_atomic(args.out / "table.md", table(done, choice))
    write_json_atomic(args.out / "choice.json", {
        preset_name(family): None if row is None else {
            "params": row["params"], "mean_pb": row["mean_pb"]}
        for family, row in choice.items()} | {
            "runtime_s": round(time.perf_counter() - t0, 1),
            "measured_s": round(sum(r["seconds"] for r in done["rows"].values()), 1),
            "runs": args.runs}, indent=1)
    plot(done, choice, args.out / "pb_by_candidate.png")
    print(table(done, choice))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
