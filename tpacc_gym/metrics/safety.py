"""Safety and comfort of automated vehicles as the field measures them
(docs/model.md#safety-and-comfort).

Per follower-step (a vehicle with a leader on its lane, τ = 1 s steps):
- time headway h = g / v (net gap over own speed, s; steps with v >= `MOVING_MPS` only);
- time to collision TTC = g / (v − v_ℓ) while closing in (v > v_ℓ, g >= 0), s;
- deceleration rate to avoid a crash DRAC = (v − v_ℓ)² / (2 g) while closing in, m/s²;
- acceleration a(t) = v(t+1) − v(t) (m/s², one step) and jerk a(t+1) − a(t) (m/s³).

`Envelope` is the project's comfort and safety envelope, anchored on the ACC performance
standard as it is usually cited (ISO 15622: smallest selectable time gap 0.8 s, automatic
deceleration at most 3.5 m/s², jerk at most 2.5 m/s³). The standard averages deceleration
over 2 s and jerk over 1 s; the model's step is 1 s, so here both are one-step figures (the
deceleration test is therefore the stricter). A step is outside the envelope when any of the
three is exceeded; `envelope_share` is the share of AV-steps outside it.

Pure numpy; the traffic figures come from recorded trajectories (`trajectory_steps`), the
platoon figures from the string-stability probe (`metrics.string_stability`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from tpacc_gym.core.params import check_number

MOVING_MPS = 1.0           # headways are taken where the vehicle moves at least this fast, m/s
TTC_LIMITS_S = (1.5, 3.0)  # the TTC shares reported
DRAC_LIMIT_MPS2 = 3.35     # a DRAC above this is a conflict (Archer 2005's threshold)
A_ABS_LIMIT_MPS2 = 2.0     # |a| above: uncomfortable
HARD_BRAKE_MPS2 = 3.5      # a below −this: hard braking
JERK_LIMIT_MPS3 = 2.5      # |jerk| above: uncomfortable


@dataclasses.dataclass(frozen=True)
class Envelope:
    """The safety and comfort envelope of an AV-step (units s, m/s², m/s³).

    min_time_gap_s: in (0, 5], a net time headway below it (while moving) is outside (0.8 s);
    max_decel_mps2: in (0, 10], a one-step deceleration above it is outside (3.5 m/s²);
    max_jerk_mps3: in (0, 20], a one-step |jerk| above it is outside (2.5 m/s³).
    """

    min_time_gap_s: float = 0.8
    max_decel_mps2: float = 3.5
    max_jerk_mps3: float = 2.5

    def __post_init__(self):
        check_number("Envelope", "min_time_gap_s", self.min_time_gap_s, 0.0, 5.0, low_open=True)
        check_number("Envelope", "max_decel_mps2", self.max_decel_mps2, 0.0, 10.0,
                     low_open=True)
        check_number("Envelope", "max_jerk_mps3", self.max_jerk_mps3, 0.0, 20.0, low_open=True)


DEFAULT_ENVELOPE = Envelope()

# The figures of `step_safety`, in the order tables show them.
SAFETY_FIELDS = ("steps", "headway_p1_s", "headway_p5_s", "headway_median_s",
                 "headway_below_1s", "headway_below_0p5s", "ttc_below_1p5s", "ttc_below_3s",
                 "drac_p99_mps2", "drac_above_3p35", "accel_above_2", "decel_below_3p5",
                 "jerk_above_2p5", "envelope_share", "collisions")


@dataclasses.dataclass(frozen=True)
class FollowerSteps:
    """Flat arrays over follower-steps: gap g (m), speed v and leader speed v_l (m/s), the
    step's acceleration a (m/s², NaN at a vehicle's last step) and jerk (m/s³, NaN where
    undefined)."""

    gap: np.ndarray
    v: np.ndarray
    v_leader: np.ndarray
    accel: np.ndarray
    jerk: np.ndarray


def _share(mask: np.ndarray, n: int) -> float:
    return float(mask.sum() / n) if n else math.nan


def step_safety(steps: FollowerSteps, envelope: Envelope = DEFAULT_ENVELOPE) -> dict:
    """`SAFETY_FIELDS` of a set of follower-steps: headway percentiles (s) over the moving
    steps, shares (0..1) of all steps, DRAC p99 (m/s², 0 on steps not closing in), collisions =
    steps with a negative gap."""
    g, v, vl = steps.gap, steps.v, steps.v_leader
    n = int(g.size)
    moving = v >= MOVING_MPS
    with np.errstate(divide="ignore", invalid="ignore"):
        headway = np.where(moving, g / np.where(moving, v, 1.0), np.inf)
        closing = (v > vl) & (g >= 0)                 # g = 0: TTC 0, DRAC infinite
        ttc = np.where(closing, g / np.where(closing, v - vl, 1.0), np.inf)
        drac = np.where(closing & (g > 0), (v - vl) ** 2 / (2.0 * np.where(g > 0, g, 1.0)),
                        np.where(closing, np.inf, 0.0))
    a = np.nan_to_num(steps.accel, nan=0.0)
    jerk = np.nan_to_num(steps.jerk, nan=0.0)
    h = headway[moving]
    outside = ((moving & (headway < envelope.min_time_gap_s))
               | (a < -envelope.max_decel_mps2) | (np.abs(jerk) > envelope.max_jerk_mps3))
    pct = (lambda q: float(np.percentile(h, q))) if h.size else (lambda q: math.nan)
    return {"steps": n, "headway_p1_s": pct(1), "headway_p5_s": pct(5),
            "headway_median_s": pct(50),
            "headway_below_1s": _share(moving & (headway < 1.0), n),
            "headway_below_0p5s": _share(moving & (headway < 0.5), n),
            "ttc_below_1p5s": _share(ttc < TTC_LIMITS_S[0], n),
            "ttc_below_3s": _share(ttc < TTC_LIMITS_S[1], n),
            "drac_p99_mps2": float(np.percentile(drac, 99)) if n else math.nan,
            "drac_above_3p35": _share(drac > DRAC_LIMIT_MPS2, n),
            "accel_above_2": _share(np.abs(a) > A_ABS_LIMIT_MPS2, n),
            "decel_below_3p5": _share(a < -HARD_BRAKE_MPS2, n),
            "jerk_above_2p5": _share(np.abs(jerk) > JERK_LIMIT_MPS3, n),
            "envelope_share": _share(outside, n), "collisions": int((g < 0).sum())}


def _accel_jerk(vid: np.ndarray, t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the vehicle's a(t) = v(t+1) − v(t) and jerk a(t+1) − a(t) (NaN where the next
    step of the same vehicle is missing), rows in any order."""
    order = np.lexsort((t, vid))
    vs, ts, ids = v[order], t[order], vid[order]
    nxt = np.zeros(order.size, bool)
    nxt[:-1] = (ids[1:] == ids[:-1]) & (ts[1:] == ts[:-1] + 1)
    a = np.full(order.size, np.nan)
    a[:-1][nxt[:-1]] = (vs[1:] - vs[:-1])[nxt[:-1]]
    jerk = np.full(order.size, np.nan)
    jerk[:-1][nxt[:-1]] = (a[1:] - a[:-1])[nxt[:-1]]
    out_a, out_j = np.empty_like(a), np.empty_like(jerk)
    out_a[order], out_j[order] = a, jerk
    return out_a, out_j


def trajectory_steps(traj: dict, length_m: float, vtypes) -> FollowerSteps:
    """The follower-steps on the main road of the vehicles whose vtype is in `vtypes`, from a
    run's trajectories (`SimResult.trajectories`: t s, vid, lane 0 main / 1 ramp, x m of the
    front, v m/s, vtype), with vehicle length `length_m` (m): gap = x_ℓ − x − length, rounded
    to the kernels' 0.01 m grid (positions are integer cm: a gap of 0 is a standing queue, the
    length including the standing gap, and no collision)."""
    t, vid, lane = traj["t"], traj["vid"], traj["lane"]
    x, v, vtype = traj["x"], traj["v"], traj["vtype"]
    a, jerk = _accel_jerk(vid, t, v)
    main = np.flatnonzero(lane == 0)
    order = main[np.lexsort((x[main], t[main]))]          # by time, then position
    has_leader = np.zeros(order.size, bool)
    has_leader[:-1] = t[order][1:] == t[order][:-1]
    rows, leaders = order[:-1][has_leader[:-1]], order[1:][has_leader[:-1]]
    mine = np.isin(vtype[rows], np.asarray(list(vtypes)))
    rows, leaders = rows[mine], leaders[mine]
    gap = np.round(x[leaders] - x[rows] - length_m, 2)    # the 0.01 m grid: no float dust
    return FollowerSteps(gap=gap, v=v[rows], v_leader=v[leaders], accel=a[rows], jerk=jerk[rows])


def concat_steps(parts: list[FollowerSteps]) -> FollowerSteps:
    """The follower-steps of several runs pooled."""
    return FollowerSteps(*(np.concatenate([getattr(p, f.name) for p in parts])
                           for f in dataclasses.fields(FollowerSteps)))


def platoon_steps(speeds: np.ndarray, headways: np.ndarray) -> FollowerSteps:
    """The follower-steps of platoon probes: speeds (T+1, P, N+1) m/s (vehicle 0 the leader)
    and net time headways (T+1, P, N) s of the followers (NaN after a probe ended)."""
    v, vl = speeds[:, :, 1:], speeds[:, :, :-1]
    valid = np.isfinite(headways)
    a = np.full(v.shape, np.nan)
    a[:-1] = np.where(valid[1:], v[1:] - v[:-1], np.nan)
    jerk = np.full(v.shape, np.nan)
    jerk[:-1] = a[1:] - a[:-1]
    with np.errstate(invalid="ignore"):                    # NaN headways: left out
        gap = np.round(headways * v, 2)                    # back on the 0.01 m grid
    return FollowerSteps(gap=gap[valid], v=v[valid], v_leader=vl[valid],
                         accel=a[valid], jerk=jerk[valid])
