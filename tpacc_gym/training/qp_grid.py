"""q_P for every agent: a P(B) curve per share on a flow grid that brackets the agent's own
transition (issue "The bar where it belongs").

The grid starts at the board's points (`Settings.q_ons`, the sweep of `run_breakdowns`) and
grows in steps of `Settings.grid_step` (veh/h of q_on, q_in fixed) until its lowest point has
P(B) <= `BRACKET[0]` and its highest P(B) >= `BRACKET[1]`. Each round adds up to `MAX_ADD`
points per side, as many as the current logistic fit says are needed (one step past where it
puts P(B) = 0.05 / 0.95), all realisations of one round in one resumable sweep
(out/sweeps/<agent>.grid/round<k>): a rerun measures only what is missing, and every point's
seed is derived from its scenario, so a point is the same whichever round added it.

The curve is then fitted under both breakdown conventions (docs/model.md#breakdown): q_P and β with
their 95 % parametric-bootstrap intervals (`metrics.probability.fit_with_intervals`).

- The upper end must reach P(B) >= 0.9 under both conventions (require_full counts fewer
  breakdowns), so that both fits are bracketed.
- A share with a throttled point (a starved entrance) among the board's points does not grow:
  its P(B) is not comparable and the verdict says `throttles` anyway; status "throttled", no
  fit. A throttled point the grid adds is left out of the bracket and the fit (its P(B) is
  lowered by the queue, which would pull q_P up); if it lies below the fitted q_P the status
  is "throttled" too, else it is kept, flagged, in `points` (status "bracketed").
- A grid whose open end stands at the limit of `Settings.grid_q_on`, or is still open after
  `grid_rounds` rounds, is an error naming the field: a row that never breaks down is not a
  result. (Points the grid would add beyond the limit are left out.)
- A grid that stops open at a throttled end is "throttled" (the starved entrance, not the
  road, set the upper end).
- A curve with P(B) > 0.1 even at the lowest flow grid_q_on allows is "below_grid": its q_P
  lies below that flow (`below_q_sum`, an upper bound; no fit). The agent breaks the road down
  on its own (a learned policy that does so even with the on-ramp closed, say); the verdict
  lets it lose to any q_P whose interval lies above the bound, and win against nothing.
- The rounds' folders hold the sweeps of one `grid_step`: a rerun with another step is refused
  by the sweep ("holds a different sweep"); delete out/sweeps/<agent>.grid to measure again.
"""

from __future__ import annotations

import math
from pathlib import Path

from tpacc_gym.experiments.report import full_breakdown_counts
from tpacc_gym.experiments.sweep import run_sweep
from tpacc_gym.metrics.probability import fit_logistic, fit_with_intervals
from tpacc_gym.training.eval_runs import Agent, Settings, agent_shares, breakdown_spec

BRACKET = (0.1, 0.9)       # the grid reaches P(B) <= 0.1 below and >= 0.9 above
MAX_ADD = 4                # points added per side and round
TARGETS = (0.05, 0.95)     # where the fit says the grid should reach, one step past
CONVENTIONS = ("count", "require_full")


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def _steps_to(points: list[dict], target: float, edge: float, step: float, up: bool,
              counts: str = "breakdowns") -> int:
    """How many grid steps beyond `edge` (q_on) the fit of `points` (their `counts`) puts
    P(B) = target, plus one, within [1, MAX_ADD]; MAX_ADD when the fit cannot say (no
    breakdown yet, or none free)."""
    if len({p["q_sum"] for p in points}) < 2:
        return MAX_ADD
    fit = fit_logistic([p["q_sum"] for p in points], [p[counts] for p in points],
                       [p["runs"] for p in points])
    if not fit.converged or fit.beta <= 0:
        return MAX_ADD
    q_target = fit.q_p + _logit(target) / fit.beta            # q_sum
    q_edge = edge + (points[0]["q_sum"] - points[0]["q_on"])  # q_on -> q_sum
    distance = (q_target - q_edge) if up else (q_edge - q_target)
    return int(min(MAX_ADD, max(1, math.ceil(distance / step) + 1)))


def more_flows(points: list[dict], s: Settings, where: str) -> list[float]:
    """The q_on values (veh/h) to add to a curve's `points` (sorted by q_on) so that it
    brackets its transition; [] when it does, or when it is throttled. ValueError naming
    grid_q_on when the grid would leave it."""
    board = [p for p in points if p["q_on"] in s.q_ons]
    if not points or any(p["throttled"] for p in board):
        return []
    edges = [p for p in points if not p["throttled"]]
    lo, hi = edges[0], edges[-1]
    add = []
    if _open_below(edges) and not points[0]["throttled"] and not _at_floor(points, s):
        n = _steps_to(edges, TARGETS[0], lo["q_on"], s.grid_step, up=False)
        add += _inside([points[0]["q_on"] - k * s.grid_step for k in range(n, 0, -1)], s,
                       where, lo)
    if _open_above(edges) and not points[-1]["throttled"]:   # throttled on top: it stops
        counts = "breakdowns" if hi["p"] < BRACKET[1] else "breakdowns_full"
        n = _steps_to(edges, TARGETS[1], hi["q_on"], s.grid_step, up=True, counts=counts)
        add += _inside([points[-1]["q_on"] + k * s.grid_step for k in range(1, n + 1)], s,
                       where, hi)
    return sorted(round(q, 6) for q in add)


def _at_floor(points: list[dict], s: Settings) -> bool:
    """The grid's lowest point is the lowest flow grid_q_on allows."""
    return points[0]["q_on"] - s.grid_step < s.grid_q_on[0] - 1e-9


def _open_below(edges: list[dict]) -> bool:
    """The lowest point not throttled has P(B) above the bracket."""
    return edges[0]["p"] > BRACKET[0]


def _open_above(edges: list[dict]) -> bool:
    """The highest point not throttled has P(B) below the bracket (either convention)."""
    top = edges[-1]
    return min(top["p"], top["breakdowns_full"] / top["runs"]) < BRACKET[1]


def _inside(flows: list[float], s: Settings, where: str, edge: dict) -> list[float]:
    """The flows within Settings.grid_q_on; ValueError naming it when none is (the grid
    stands at its limit and is still open)."""
    kept = [q for q in flows if s.grid_q_on[0] <= q <= s.grid_q_on[1]]
    if not kept:
        raise ValueError(
            f"the q_P grid of {where} cannot bracket its transition within Settings.grid_q_on "
            f"= [{s.grid_q_on[0]:g}, {s.grid_q_on[1]:g}] veh/h: P(B) = {edge['p']:.2f} at "
            f"q_on = {edge['q_on']:g} (it must reach <= {BRACKET[0]:g} below and >= "
            f"{BRACKET[1]:g} above); widen grid_q_on (--grid-q-on)")
    return kept


def _points(result, folder: Path, curve: str, q_in: float) -> list[dict]:
    """The points of `curve` in a finished sweep: flows, counts under both conventions."""
    q_full, k_full, _ = full_breakdown_counts(folder, curve)
    full = dict(zip(q_full.tolist(), k_full.tolist(), strict=True))
    return [{"q_on": r["q_sum"] - q_in, "q_sum": r["q_sum"], "runs": r["runs"],
             "breakdowns": r["breakdowns"], "breakdowns_full": int(full[r["q_sum"]]),
             "p": r["p"], "low": r["low"], "high": r["high"],
             "throttled": bool(r["throttled"])}
            for r in result.summary if r["curve"] == curve]


def _fits(points: list[dict]) -> dict:
    """q_P and β with intervals under both conventions, of the points not throttled."""
    pts = [p for p in points if not p["throttled"]]
    q = [p["q_sum"] for p in pts]
    n = [p["runs"] for p in pts]
    return {c: fit_with_intervals(q, [p["breakdowns" if c == "count" else "breakdowns_full"]
                                      for p in pts], n) for c in CONVENTIONS}


def _status(points: list[dict], fits: dict, s: Settings) -> str:
    """"throttled" if a board point is, or a grid point below the fitted q_P (count), or the
    grid stopped open at a throttled end; "below_grid" if it breaks down too often even at the
    lowest flow grid_q_on allows (q_P lies below it); else "bracketed"."""
    q_p = fits["count"]["q_p"]
    starved = [p for p in points if p["throttled"]
               and (p["q_on"] in s.q_ons or not p["q_sum"] > q_p)]
    edges = [p for p in points if not p["throttled"]]
    if starved or _open_above(edges) or (_open_below(edges) and not _at_floor(points, s)):
        return "throttled"
    return "below_grid" if _open_below(edges) else "bracketed"


def run_grid(agent: Agent, s: Settings, sweeps: Path, progress=None) -> dict:
    """The bracketing P(B) curve per share and its fits, keyed by share ("0.2"; human only
    "0", standing for every share): points, rounds, status ("bracketed" / "throttled") and
    fits {convention: fit_with_intervals or None}. `sweeps`: the agent's board sweep folder
    (finished), beside which the grid's rounds are kept."""
    shares = agent_shares(agent, s)
    curves = {share: f"share={share:g}" for share in shares}
    board = run_sweep(breakdown_spec(agent, s), sweeps, backend=s.backend, workers=s.workers,
                      progress=False)                  # finished: read, nothing to run
    points = {share: _points(board, sweeps, curves[share], s.q_in) for share in shares}
    rounds = 0
    for rounds in range(1, s.grid_rounds + 1):
        todo = {share: flows for share in shares
                if (flows := more_flows(points[share], s,
                                        f"{agent.name} at {share:.0%} share"))}
        if not todo:
            rounds -= 1
            break
        folder = sweeps.parent / f"{sweeps.name}.grid" / f"round{rounds}"
        res = run_sweep(breakdown_spec(agent, s, todo), folder, backend=s.backend,
                        workers=s.workers, progress=progress)
        for share in todo:
            points[share] = sorted(points[share] + _points(res, folder, curves[share], s.q_in),
                                   key=lambda p: p["q_on"])
    else:
        open_ = [f"{share:.0%}" for share in shares
                 if more_flows(points[share], s, f"{agent.name} at {share:.0%} share")]
        if open_:
            raise ValueError(f"the q_P grid of {agent.name} is still open at {open_} share "
                             f"after Settings.grid_rounds = {s.grid_rounds} rounds; raise "
                             f"grid_rounds (--grid-rounds)")
    out = {}
    for share in shares:
        pts = points[share]
        board = any(p["throttled"] for p in pts if p["q_on"] in s.q_ons)
        fits = None if board else _fits(pts)          # >= 3 points: the board's
        status = "throttled" if fits is None else _status(pts, fits, s)
        out[f"{share:g}"] = {"points": pts, "rounds": rounds, "status": status,
                             "fits": fits if status == "bracketed"
                             else {c: None for c in CONVENTIONS},
                             "below_q_sum": pts[0]["q_sum"] if status == "below_grid" else None}
    return out
