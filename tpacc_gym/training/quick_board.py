"""The board in small, for choosing checkpoints while training: P(B) at the board's 2 % and 20 %
shares at q_in 2000 + q_on 320 veh/h (the fleet env's training traffic), with each point's
realised flow, entrance queue, cap share and throttled flag; the Fig. 2 bottleneck test's
throughput at 100 % share; the quick string-stability gain of a 4-vehicle platoon. A checkpoint
is scored by the leaderboard's verdict rule (`tpacc_gym.metrics.verdict`) against reference
agents measured the same way, and `selection_key` orders checkpoints by those verdicts.

The realisations are the board's with another seed (`QuickBoard.seed` = 1; the board uses 0):
choosing checkpoints on the realisations that then score them would be choosing on the test set.
"""

from __future__ import annotations

import dataclasses
import math
import time

import tpacc_gym as tg
from tpacc_gym.core.params import check_number
from tpacc_gym.experiments.spec import model_identity
from tpacc_gym.metrics.string_stability import string_stability
from tpacc_gym.metrics.verdict import Scores, verdict
from tpacc_gym.training.eval_runs import Agent, Settings, make_agent, run_bottleneck

# The references of the selection: the board's three and the second ACC of the bar.
REFERENCE_SPECS = ("human", "acc-k2-0.3", "acc-k2-0.6", "tpacc-kdv-0.6")
# Sine-sweep frequencies of the quick probe, rad/s (the board sweeps 10).
QUICK_OMEGAS = (0.1, 0.2, 0.4)
# Points per verdict: a checkpoint that loses honestly ranks above one that games the board.
VERDICT_RANK = {"beats": 3, "ties": 2, "loses": 1, "leans_on_safety": 0, "throttles": 0}


@dataclasses.dataclass(frozen=True)
class QuickBoard:
    """What a quick evaluation runs. Flows veh/h, times s.

    runs: realisations per P(B) point, 1..1000 (default 24: ~±0.2 on a P(B) near 0.5, so a
        selection tells a policy that breaks the road down from one that holds it, not TPACC
        from a close rival; the board's 100 runs do that);
    shares: automated shares scored, each in (0, 1]; q_in: the main inflow; q_ons: the ramp
        inflows, one point per share and q_on; share_q_ons: the ramp inflows per share instead
        (one non-empty tuple per share, in the order of `shares`), for an agent scored where it
        is not saturated (None: q_ons at every share; `key` then leaves the field out, so the
        boards without it keep their keys); duration: T_ob; seed: seed of the realisations
        (not the board's 0); platoon: followers of the string-stability probe, 2..16; omegas:
        its frequencies, rad/s (None: the board's ten).
    """

    runs: int = 24
    shares: tuple[float, ...] = (0.02, 0.2)
    q_in: float = 2000.0
    q_ons: tuple[float, ...] = (320.0,)
    duration: int = 1800
    seed: int = 1
    platoon: int = 4
    omegas: tuple[float, ...] | None = QUICK_OMEGAS
    share_q_ons: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self):
        check_number("QuickBoard", "runs", self.runs, 1, 1000, integer=True)
        check_number("QuickBoard", "duration", self.duration, 60, 7200, integer=True)
        check_number("QuickBoard", "seed", self.seed, 0, 2**31 - 1, integer=True)
        check_number("QuickBoard", "platoon", self.platoon, 2, 16, integer=True)
        check_number("QuickBoard", "q_in", self.q_in, 0.0, 3600.0)
        for name in ("shares", "q_ons"):
            if not getattr(self, name):
                raise ValueError(f"QuickBoard.{name} must hold at least one value")
        for s in self.shares:
            check_number("QuickBoard", "shares", s, 0.0, 1.0, low_open=True)
        for q in self.q_ons:
            check_number("QuickBoard", "q_ons", q, 0.0, 3600.0)
        if self.share_q_ons is not None:
            self._check_share_q_ons()

    def _check_share_q_ons(self) -> None:
        if len(self.share_q_ons) != len(self.shares):
            raise ValueError(f"QuickBoard.share_q_ons must hold one tuple of q_on per share "
                             f"({len(self.shares)}), not {len(self.share_q_ons)}")
        for qs in self.share_q_ons:
            if not qs:
                raise ValueError("QuickBoard.share_q_ons must hold at least one q_on per share")
            for q in qs:
                check_number("QuickBoard", "share_q_ons", q, 0.0, 3600.0)

    def points(self) -> list[tuple[float, float]]:
        """(share, q_on veh/h) of every P(B) point, in the order measured: the k-th q_on of each
        share before the (k+1)-th."""
        per_share = self.share_q_ons or (self.q_ons,) * len(self.shares)
        depth = max(len(qs) for qs in per_share)
        return [(s, qs[k]) for k in range(depth)
                for s, qs in zip(self.shares, per_share, strict=True) if k < len(qs)]

    def key(self) -> dict:
        """The settings and the default physics as JSON (what a cached reference must
        match); share_q_ons only when set."""
        fields = dataclasses.asdict(self)
        if fields["share_q_ons"] is None:
            del fields["share_q_ons"]
        return json_safe({**fields, "model": model_identity()})


def json_safe(x):
    """Tuples as lists, recursively (what a JSON round trip gives back)."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x


def policy_agent(policy, name: str = "checkpoint") -> Agent:
    """An evaluation `Agent` of a live policy (e.g. the model being trained), driven externally."""
    return Agent(spec=name, name=name, policy=policy, native=None)


def _point(agent: Agent, share: float, q_on: float, qb: QuickBoard) -> dict:
    """One P(B) point of the agent (human: share 0)."""
    kwargs = agent.scenario_kwargs() if agent.policy is not None else {}
    sc = tg.Scenario(q_in=qb.q_in, q_on=q_on,
                     av_share=share if agent.policy is not None else 0.0, **kwargs)
    controller = agent.policy if agent.policy is not None and agent.native is None else None
    est = tg.breakdown_probability(sc, runs=qb.runs, duration=qb.duration, seed=qb.seed,
                                   controller=controller, progress=False)
    return {"share": share, "q_sum": qb.q_in + q_on, "breakdowns": est.breakdowns,
            "runs": est.runs, "p": est.p, "throttled": bool(est.throttled),
            "realised_q_sum": float(est.realised_q_sum), "queue_max": int(est.queue_max),
            "cap_share": None if math.isnan(est.cap_share) else float(est.cap_share)}


def _gain(agent: Agent, qb: QuickBoard) -> dict:
    """The quick sine-sweep gain and its interval (None for human)."""
    if agent.policy is None:
        return {"gain": None, "gain_low": None, "gain_high": None, "stable": None}
    omegas = {} if qb.omegas is None else {"omegas": qb.omegas}
    if agent.native is not None:
        rep = string_stability(agent.native[0], agent.native[1], n_vehicles=qb.platoon,
                               **omegas)
    else:
        rep = string_stability(agent.policy, n_vehicles=qb.platoon, **omegas)
    return {"gain": rep.gain, "gain_low": rep.gain_low, "gain_high": rep.gain_high,
            "stable": bool(rep.stable)}


def measure(agent: Agent, qb: QuickBoard) -> dict:
    """The quick board's measurements of one agent, as JSON: points (`QuickBoard.points`;
    human only: the same runs for each share at a q_on), throughput veh/h at 100 % share,
    gain, seconds taken. An agent driven externally (native None) runs in this process, its
    policy the controller: no policy spec is resolved, so no factory needs to be trusted."""
    t0 = time.perf_counter()
    human = {}                                       # q_on -> the point at share 0
    points = []
    for share, q_on in qb.points():
        if agent.policy is None:
            if q_on not in human:
                human[q_on] = _point(agent, 0.0, q_on, qb)
            points.append({**human[q_on], "share": share})
        else:
            points.append(_point(agent, share, q_on, qb))
    bn = run_bottleneck(agent, Settings(seed=qb.seed, bottleneck_duration=qb.duration))
    return {"agent": agent.name, "points": points, "throughput_veh_h": bn["throughput_veh_h"],
            **_gain(agent, qb), "seconds": round(time.perf_counter() - t0, 1)}


def scores(m: dict) -> Scores:
    """What the verdict rule reads of a quick measurement."""
    caps = [p["cap_share"] for p in m["points"] if p["cap_share"] is not None]
    nan = math.nan
    return Scores(points={(p["share"], p["q_sum"]): (p["breakdowns"], p["runs"], p["throttled"])
                          for p in m["points"]},
                  cap_share=sum(caps) / len(caps) if caps else nan,
                  throughput=m["throughput_veh_h"],
                  gain=nan if m["gain"] is None else m["gain"],
                  gain_low=nan if m["gain_low"] is None else m["gain_low"],
                  gain_high=nan if m["gain_high"] is None else m["gain_high"],
                  stable=m["stable"])


def measure_references(qb: QuickBoard, specs=REFERENCE_SPECS) -> dict[str, dict]:
    """{spec: measurement} of the reference agents (presets run as the core's vehicles)."""
    return {spec: measure(make_agent(spec), qb) for spec in specs}


def judge(m: dict, references: dict[str, dict]) -> dict:
    """The verdicts of a measurement against each reference, and its `selection_key`."""
    a = scores(m)
    verdicts = {spec: verdict(a, scores(ref)) for spec, ref in references.items()}
    return {"verdicts": verdicts, "key": selection_key(m, verdicts)}


def selection_key(m: dict, verdicts: dict[str, str]) -> list[float]:
    """Larger is better: (Σ VERDICT_RANK of the verdicts, −mean P(B) over the points, −gain).
    The verdicts decide; among equal verdicts the lower P(B), then the lower gain."""
    p = sum(pt["p"] for pt in m["points"]) / len(m["points"])
    gain = m["gain"] if m["gain"] is not None else 0.0
    return [float(sum(VERDICT_RANK[v] for v in verdicts.values())), -float(p), -float(gain)]
