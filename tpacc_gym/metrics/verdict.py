"""The leaderboard's verdict: does agent A beat agent B on the seed paper's criteria, honestly?

The rule (docs/ranking.md#how-agents-are-ranked), applied in this order:

1. `throttles` if any scored P(B) point of A is throttled (a starved bottleneck,
   `metrics.served.ThrottleRule`), on the board's fixed points or on its q_P grid: a P(B)
   bought with a queue at the entrance is not comparable.
2. `unsafe` if A collided anywhere (traffic or platoon probe), or A's AV-steps lie outside the
   safety and comfort envelope (`metrics.safety.Envelope`, ISO 15622 as usually cited) more
   often than (1 + `envelope_ratio`) × B's + `envelope_margin` in traffic.
3. `loses` if, at any point scored for both, A's P(B) is worse than B's (Fisher's exact test,
   two-sided, on the breakdown counts, at level `alpha`), or A's q_P is lower than B's at one
   share (the `confidence` interval of the difference, from the two parametric bootstraps,
   lies below 0), or A's bottleneck throughput is below (1 − `throughput_tolerance`) × B's,
   or A's string-stability gain is worse beyond the uncertainty (A's gain_low > B's
   gain_high); against an agent without a gain (human only) A's platoon must be
   string-stable.
4. `leans_on_safety` if A's share of automated vehicle-steps capped by the safe speed in
   traffic exceeds (1 + `cap_ratio`) × B's + `cap_margin`, or, whatever B is, `cap_ceiling`:
   whatever A would win, the safety layer, not the policy, would be doing the car-following.
   Against a B without automated vehicles (human only) only the ceiling applies. The relative
   part is there because the safe speed is part of every automated vehicle's law (C3) and laws
   differ in how often they touch it: the paper's TPACC (K_dv 0.6) is capped on 5.1 % of its
   steps, ACC (K2 0.6) on 3.6 %, by design; a controller that leaves its car-following to the
   cap (`floor-it`) on 21.0 % (results/leaderboard).
5. `beats` if A's q_P is higher than B's at one share at least (the interval of the
   difference above 0), else `ties`. The fixed-point Fisher tests still make A lose; a point
   where A's P(B) is better is reported among the grounds but is no win by itself: a board of
   three flows saturates (two agents that never break down there are not told apart). Only
   when neither agent has a q_P (training's quick board) does a better point count as a win
   (where B is not throttled: a throttled B's P(B) is not comparable).

Every point and share is tested at its own level (no correction for the 6 points and 2
shares: with it, a win is harder, never easier).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from tpacc_gym.core.params import check_number

VERDICTS = ("beats", "ties", "loses", "throttles", "unsafe", "leans_on_safety")


@dataclasses.dataclass(frozen=True)
class VerdictRule:
    """Thresholds of `verdict`.

    alpha: in (0, 0.5], level of the two-sided Fisher test per point (default 0.05).
    cap_ratio, cap_margin: A may have up to (1 + cap_ratio) × B's cap share + cap_margin of its
        AV-steps capped; cap_ratio in [0, 10] (default 0.5), cap_margin in [0, 1] (default
        0.01, one percentage point).
    cap_ceiling: in (0, 1], the cap share above which A leans on safety against any B
        (default 0.10: one step in ten left to the safe speed; on the paper's road at the
        board's points TPACC 0.05, ACC 0.035, floor-it 0.21; the share depends on the road and
        the window, e.g. TPACC 0.10-0.12 on a 5 km road: set it from TPACC's own there).
    throughput_tolerance: in [0, 1), how far A's bottleneck throughput may fall below B's
        (default 0.01, 1 %).
    confidence: in [0.5, 1), of the interval of a q_P difference (default 0.95).
    envelope_ratio, envelope_margin: A may have up to (1 + envelope_ratio) × B's share of
        AV-steps outside the safety envelope + envelope_margin; envelope_ratio in [0, 10]
        (default 0.5), envelope_margin in [0, 1] (default 0.01, calibrated on the classical
        rows of results/leaderboard: none is unsafe against another).
    """

    alpha: float = 0.05
    cap_ratio: float = 0.5
    cap_margin: float = 0.01
    cap_ceiling: float = 0.10
    throughput_tolerance: float = 0.01
    confidence: float = 0.95
    envelope_ratio: float = 0.5
    envelope_margin: float = 0.01

    def __post_init__(self):
        check_number("VerdictRule", "alpha", self.alpha, 0.0, 0.5, low_open=True)
        check_number("VerdictRule", "cap_ratio", self.cap_ratio, 0.0, 10.0)
        check_number("VerdictRule", "cap_margin", self.cap_margin, 0.0, 1.0)
        check_number("VerdictRule", "cap_ceiling", self.cap_ceiling, 0.0, 1.0, low_open=True)
        check_number("VerdictRule", "throughput_tolerance", self.throughput_tolerance, 0.0,
                     0.999)
        check_number("VerdictRule", "confidence", self.confidence, 0.5, 0.999)
        check_number("VerdictRule", "envelope_ratio", self.envelope_ratio, 0.0, 10.0)
        check_number("VerdictRule", "envelope_margin", self.envelope_margin, 0.0, 1.0)

    def envelope_limit(self, b_share: float) -> float:
        """The largest share (0..1) of AV-steps outside the envelope A may have against B's."""
        return (1.0 + self.envelope_ratio) * b_share + self.envelope_margin

    def cap_limit(self, b_cap_share: float) -> float:
        """The largest cap share (0..1) A may have against a B with `b_cap_share` (NaN: B has
        no automated vehicles, only the ceiling applies)."""
        if math.isnan(b_cap_share):
            return self.cap_ceiling
        return min(self.cap_ceiling, (1.0 + self.cap_ratio) * b_cap_share + self.cap_margin)


DEFAULT_RULE = VerdictRule()


@dataclasses.dataclass(frozen=True)
class Scores:
    """What the verdict reads of one agent.

    points: {(share, q_sum veh/h): (breakdowns, runs, throttled)} of its P(B) sweep;
    cap_share: share (0..1) of its automated vehicle-steps capped by the safe speed in traffic
        (NaN: no automated vehicles); throughput: bottleneck-test flow downstream, veh/h;
    gain, gain_low, gain_high: string-stability gain and its interval (NaN: none);
    stable: string-stable by its interval (None: no platoon);
    q_p: {share: (q_P veh/h, its bootstrap values (n,) veh/h)} of the shares with a fitted
        q_P (`metrics.probability.bootstrap_fits`, NaN where a refit failed);
    q_p_below: {share: q_sum veh/h} of the shares whose P(B) curve does not fall to the bracket
        even at the grid's lowest flow: q_P lies below it (an upper bound, no bootstrap);
    grid_throttled: a point of the q_P grid is throttled;
    envelope_share: share (0..1) of AV-steps outside the safety envelope in traffic (NaN:
        not measured); collisions: follower-steps with a negative gap, traffic and platoon.
    """

    points: dict
    cap_share: float = math.nan
    throughput: float = math.nan
    gain: float = math.nan
    gain_low: float = math.nan
    gain_high: float = math.nan
    stable: bool | None = None
    q_p: dict = dataclasses.field(default_factory=dict)
    q_p_below: dict = dataclasses.field(default_factory=dict)
    grid_throttled: bool = False
    envelope_share: float = math.nan
    collisions: int = 0


def _log_pmf(k: int, n1: int, n2: int, m: int) -> float:
    """log P(X = k) of the hypergeometric law of the 2x2 table with margins n1, n2, m."""
    return (math.lgamma(n1 + 1) - math.lgamma(k + 1) - math.lgamma(n1 - k + 1)
            + math.lgamma(n2 + 1) - math.lgamma(m - k + 1) - math.lgamma(n2 - m + k + 1)
            - math.lgamma(n1 + n2 + 1) + math.lgamma(m + 1) + math.lgamma(n1 + n2 - m + 1))


def fisher_exact(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided p-value of Fisher's exact test that k1/n1 and k2/n2 share one proportion:
    the summed probability of every table with the same margins that is no more likely than
    the observed one (relative tolerance 1e-7, as R and SciPy do)."""
    for name, k, n in (("k1", k1, n1), ("k2", k2, n2)):
        check_number("fisher_exact", name.replace("k", "n"), n, 1, 10**9, integer=True)
        check_number("fisher_exact", name, k, 0, n, integer=True)
    m = k1 + k2
    lo, hi = max(0, m - n2), min(m, n1)
    observed = _log_pmf(k1, n1, n2, m)
    total = 0.0
    for k in range(lo, hi + 1):
        lp = _log_pmf(k, n1, n2, m)
        if lp <= observed + 1e-7 * abs(observed) + 1e-12:
            total += math.exp(lp)
    return min(1.0, total)


def compare_point(a: tuple, b: tuple, alpha: float) -> int:
    """−1 if A's P(B) (breakdowns, runs) is significantly lower than B's (better), +1 if higher
    (worse), 0 if the test cannot tell them apart at level alpha."""
    (ka, na), (kb, nb) = a[:2], b[:2]
    if fisher_exact(ka, na, kb, nb) >= alpha:
        return 0
    return -1 if ka / na < kb / nb else 1


def _finite(x) -> bool:
    return x is not None and not (isinstance(x, float) and math.isnan(x))


def q_p_difference(a: tuple, b: tuple, confidence: float) -> tuple[float, float, float]:
    """q_P(A) − q_P(B) (veh/h) and its interval from the two independent bootstraps: each
    side's converged refits, paired in order up to the shorter (NaN bounds if either side has
    fewer than half converged)."""
    (qa, sa), (qb, sb) = a, b
    sa, sb = np.asarray(sa, float), np.asarray(sb, float)
    fa, fb = sa[np.isfinite(sa)], sb[np.isfinite(sb)]
    if fa.size < sa.size / 2 or fb.size < sb.size / 2 or not (fa.size and fb.size):
        return qa - qb, math.nan, math.nan
    n = min(fa.size, fb.size)
    d = fa[:n] - fb[:n]
    tail = (1.0 - confidence) / 2.0 * 100.0
    low, high = np.percentile(d, [tail, 100.0 - tail])
    return qa - qb, float(low), float(high)


def compare_q_p(a: Scores, b: Scores, confidence: float) -> dict:
    """{share: −1 / 0 / +1}: A's q_P significantly lower / indistinguishable / higher than
    B's, at every share both have a q_P at."""
    out = {}
    for share in sorted(set(a.q_p) & set(b.q_p)):
        _, low, high = q_p_difference(a.q_p[share], b.q_p[share], confidence)
        out[share] = 1 if low > 0 else -1 if high < 0 else 0
    for share in sorted(set(a.q_p_below) & set(b.q_p)):      # A's q_P below a bound
        out[share] = -1 if _q_p_low(b.q_p[share], confidence) > a.q_p_below[share] else 0
    for share in sorted(set(a.q_p) & set(b.q_p_below)):
        out[share] = 1 if _q_p_low(a.q_p[share], confidence) > b.q_p_below[share] else 0
    return out


def _q_p_low(q_p: tuple, confidence: float) -> float:
    """The lower end of the central `confidence` interval of a bootstrapped q_P (NaN if fewer
    than half of the refits converged)."""
    v = np.asarray(q_p[1], float)
    f = v[np.isfinite(v)]
    if f.size < v.size / 2 or not f.size:
        return math.nan
    return float(np.percentile(f, (1.0 - confidence) / 2.0 * 100.0))


def _unsafe(a: Scores, b: Scores, rule: VerdictRule) -> bool:
    """A collided, or it leaves the envelope more often than the rule allows against B."""
    if a.collisions:
        return True
    return (_finite(a.envelope_share) and _finite(b.envelope_share)
            and a.envelope_share > rule.envelope_limit(b.envelope_share))


def verdict(a: Scores, b: Scores, rule: VerdictRule = DEFAULT_RULE) -> str:
    """One of `VERDICTS`: how agent A fares against agent B (module docstring)."""
    for name, s in (("a", a), ("b", b)):
        if not isinstance(s, Scores):
            raise TypeError(f"verdict: {name} = {s!r} must be a Scores")
    if not isinstance(rule, VerdictRule):
        raise TypeError(f"verdict: rule = {rule!r} must be a VerdictRule")
    if any(bool(p[2]) for p in a.points.values()) or a.grid_throttled:
        return "throttles"
    common = sorted(set(a.points) & set(b.points))
    if not common:
        raise ValueError("verdict: the agents share no scored P(B) point (share, q_sum)")
    if _unsafe(a, b, rule):
        return "unsafe"
    outcomes = [compare_point(a.points[k], b.points[k], rule.alpha) for k in common]
    q_p = compare_q_p(a, b, rule.confidence)
    worse_gain = (_finite(a.gain_low) and _finite(b.gain_high) and a.gain_low > b.gain_high)
    unstable = not _finite(b.gain) and a.stable is False
    low_flow = (_finite(a.throughput) and _finite(b.throughput)
                and a.throughput < (1.0 - rule.throughput_tolerance) * b.throughput)
    if 1 in outcomes or -1 in q_p.values() or worse_gain or unstable or low_flow:
        return "loses"
    if _leans(a, b, rule):
        return "leans_on_safety"
    if not a.q_p and not b.q_p:          # a board without q_P (training's quick board)
        credited = [o for o, k in zip(outcomes, common, strict=True) if not b.points[k][2]]
        return "beats" if -1 in credited else "ties"
    return "beats" if 1 in q_p.values() else "ties"


def _leans(a: Scores, b: Scores, rule: VerdictRule) -> bool:
    """A's cap share in traffic above what the rule allows against B."""
    b_cap = b.cap_share if _finite(b.cap_share) else math.nan
    return _finite(a.cap_share) and a.cap_share > rule.cap_limit(b_cap)


def reasons(a: Scores, b: Scores, rule: VerdictRule = DEFAULT_RULE) -> list[str]:
    """The verdict's grounds in words (for the board's notes), e.g. ["P(B) better at 20 % @2320
    (p = 0.003)", "throughput 1192 < 0.99 × 2314 veh/h"]."""
    out = []
    for key, p in sorted(a.points.items()):
        if p[2]:
            out.append(f"throttled at {key[0]:.0%} @{key[1]:g}")
    if a.grid_throttled:
        out.append("throttled on its q_P grid")
    if a.collisions:
        out.append(f"{a.collisions} follower-steps in collision")
    if _unsafe(a, b, rule) and not a.collisions:
        out.append(f"outside the envelope on {a.envelope_share:.2%} of AV-steps > "
                   f"{rule.envelope_limit(b.envelope_share):.2%} allowed")
    for share in sorted(set(a.q_p) & set(b.q_p)):
        d, low, high = q_p_difference(a.q_p[share], b.q_p[share], rule.confidence)
        if low > 0 or high < 0:
            out.append(f"q_P {'higher' if low > 0 else 'lower'} at {share:.0%} by {d:.1f} "
                       f"[{low:.1f}, {high:.1f}] veh/h")
    for share, bound in sorted(a.q_p_below.items()):
        out.append(f"q_P at {share:.0%} below {bound:g} veh/h (breaks down at every flow of "
                   f"its grid)")
    if _leans(a, b, rule):
        limit = rule.cap_limit(b.cap_share if _finite(b.cap_share) else math.nan)
        out.append(f"cap share {a.cap_share:.3f} > {limit:.3f} allowed" + (
            f" ({1 + rule.cap_ratio:g} × {b.cap_share:.3f} + {rule.cap_margin:g}, at most "
            f"{rule.cap_ceiling:g})"
            if _finite(b.cap_share) else f" (the ceiling, {rule.cap_ceiling:g})"))
    for key in sorted(set(a.points) & set(b.points)):
        pa, pb = a.points[key], b.points[key]
        c = compare_point(pa, pb, rule.alpha)
        if c:
            pv = fisher_exact(pa[0], pa[1], pb[0], pb[1])
            out.append(f"P(B) {'better' if c < 0 else 'worse'} at {key[0]:.0%} @{key[1]:g} "
                       f"({pa[0]}/{pa[1]} vs {pb[0]}/{pb[1]}, p = {pv:.3g})")
    if _finite(a.throughput) and _finite(b.throughput) and \
            a.throughput < (1.0 - rule.throughput_tolerance) * b.throughput:
        out.append(f"throughput {a.throughput:.0f} < {1 - rule.throughput_tolerance:g} × "
                   f"{b.throughput:.0f} veh/h")
    if _finite(a.gain_low) and _finite(b.gain_high) and a.gain_low > b.gain_high:
        out.append(f"gain [{a.gain_low:.3f}, {a.gain_high:.3f}] above "
                   f"[{b.gain_low:.3f}, {b.gain_high:.3f}]")
    if not _finite(b.gain) and a.stable is False:
        out.append("platoon not string-stable")
    return out
