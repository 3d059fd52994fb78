"""Slow, plain-Python, scalar reference of one realisation of the KK on-ramp simulation.

Used only by parity tests against the fast (numba) path. It follows `docs/model.md` from
#units to #automated-vehicles (equations A1-A18, B1-B3, #boundaries, automated vehicles C1-C4)
and every implementation decision of `docs/model.md` line by line: the order of one step (merges
last), the order in which noise is consumed, the integer formulas, the end-of-lane obstacle, the
entrance rule, the merge rules, the due counts, the vehicle ids, the float expressions of the
ACC/TPACC laws, the external requests with their safety interventions, and the observations of
external vehicles.

All state is Python `int` (arbitrary precision; `//` floors towards -inf) in cm, cm/s, cm/s².
float64 is used only where docs/model.md says so: p_0 (A15), the λ_b test (B3), the due counts,
the entrance spacing v·3600/q (3.4), the ACC/TPACC laws and external requests (C1, C2, C4) and
the observations; and, of course, for the comparisons with the uniform numbers.

Vehicle types (`tpacc_gym.core.state`): 0 human (KK), 1 ACC, 2 TPACC, 3 external. An entering
vehicle gets `kp.av_type` if its u < the automated share of its inflow, else 0.
"""

from __future__ import annotations

import math

import numpy as np

from tpacc_gym.core.params import S1_B_MAX, S1_FLOOR
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.core.state import (
    HISTORY_STEPS,
    VTYPE_ACC,
    VTYPE_EXTERNAL,
    VTYPE_HUMAN,
    VTYPE_TPACC,
)

# Infinity (no leader), cm or cm/s (docs/model.md, "Units").
INF = 10**12

MAIN = "main"
RAMP = "ramp"

# Columns of the snapshot arrays.
SNAPSHOT_COLUMNS = ("x", "v", "S", "vtype", "vid", "x_prev")

VTYPES = (VTYPE_HUMAN, VTYPE_ACC, VTYPE_TPACC, VTYPE_EXTERNAL)

# Columns of one observation row of an external vehicle; the same names and order as
# `tpacc_gym.control.external.OBS_FIELDS` (written down here again on purpose, so the reference
# stays independent of the fast path; a parity test compares the two).
OBS_FIELDS = (
    "v", "gap", "v_leader", "v_safe", "x_rel_merge", "lane", "in_merge",
    "other_dx", "other_v", "has_other",
) + tuple(f"v_leader_lag{k}" for k in range(1, HISTORY_STEPS))


# --------------------------------------------------------------------------------------------
# Pure integer rules (one per equation), usable on their own in unit tests.
# --------------------------------------------------------------------------------------------

def sync_gap(u: int, w: int, k: int, a: int) -> int:
    """(A6) G(u, w) = max(0, k·u + ⌊u·(u − w)/a⌋), τ = 1 (cm)."""
    return max(0, k * u + (u * (u - w)) // a)


def braking_distance(u: int, b: int) -> int:
    """(A10) X_d(u) = α·u − b·α·(α + 1)/2, α = ⌊u/b⌋ (exact integer form, cm)."""
    alpha = u // b
    return alpha * u - b * alpha * (alpha + 1) // 2  # α(α+1) is even: the division is exact


def safe_speed(g: int, v_lead: int, b: int) -> int:
    """(A8, A9) v^(safe) = ⌊(b·α_s(α_s+1)/2 + Y)/(α_s+1)⌋ with Y = g + X_d(v_ℓ) (cm/s).

    α_s is the largest integer with b·α_s·(α_s + 1)/2 ≤ Y (integer square root, then corrected).
    For Y < 0 (never reached by the model: gaps stay >= 0) α_s = 0 is used, i.e. v^(safe) = Y.
    """
    y = g + braking_distance(v_lead, b)  # (A9) right-hand side
    if y < 0:
        alpha_s = 0
    else:
        # α(α+1) ≤ 2Y/b  <=>  α ≈ (√(8Y/b + 1) − 1)/2; correct by ±1 until the bracket holds.
        alpha_s = (math.isqrt(8 * y // b + 1) - 1) // 2
        while b * (alpha_s + 1) * (alpha_s + 2) // 2 <= y:
            alpha_s += 1
        while alpha_s > 0 and b * alpha_s * (alpha_s + 1) // 2 > y:
            alpha_s -= 1
    return (b * alpha_s * (alpha_s + 1) // 2 + y) // (alpha_s + 1)  # (A8) floor


def grid_accel(a: float, a_max: int, b_max: int) -> int:
    """(C2) ⌊a⌋ on the 0.01 m/s² grid, `floor(a * 100.0 + 1e-9)` cm/s², clipped to [−b_max, a_max].

    a in m/s² (float64); a_max, b_max in cm/s² (integers).
    """
    return max(-b_max, min(math.floor(a * 100.0 + 1e-9), a_max))


def acc_law(g: int, v: int, v_l: int, k1: float, k2: float, tau_d: float) -> float:
    """(C1) a = k1 (g − v τ_d) + k2 (v_ℓ − v) in m/s², from g (cm), v, v_ℓ (cm/s)."""
    g_m = g / 100.0
    v_m = v / 100.0
    v_l_m = v_l / 100.0
    return k1 * (g_m - v_m * tau_d) + k2 * (v_l_m - v_m)


def tpacc_law(g: int, v: int, v_l: int, k1: float, k2: float, k_dv: float, tau_p: float,
              tau_g: float) -> float:
    """(C4) a = k_Δv (v_ℓ − v) if g ≤ v τ_G (exact float comparison), else
    k1 (g − v τ_p) + k2 (v_ℓ − v); m/s², from g (cm), v, v_ℓ (cm/s)."""
    g_m = g / 100.0
    v_m = v / 100.0
    v_l_m = v_l / 100.0
    if g_m <= v_m * tau_g:
        return k_dv * (v_l_m - v_m)
    return k1 * (g_m - v_m * tau_p) + k2 * (v_l_m - v_m)


class Vehicle:
    """One vehicle: position x (cm), speed v (cm/s), state S (A14), type, id, x at step n−1,
    the requested acceleration a_ext (m/s², used by external vehicles) and its own speed history
    `hist` (hist[k] = its speed k steps ago, k = 0 .. HISTORY_STEPS − 1; filled with the entry
    speed on entry)."""

    __slots__ = ("x", "v", "S", "vtype", "vid", "x_prev", "a_ext", "hist")

    def __init__(self, x: int, v: int, S: int, vtype: int, vid: int, x_prev: int):
        self.x = x
        self.v = v
        self.S = S
        self.vtype = vtype
        self.vid = vid
        self.x_prev = x_prev
        self.a_ext = 0.0
        self.hist = [v] * HISTORY_STEPS

    def row(self) -> list[int]:
        return [self.x, self.v, self.S, self.vtype, self.vid, self.x_prev]

    def __repr__(self) -> str:
        return (f"Vehicle(x={self.x}, v={self.v}, S={self.S}, vtype={self.vtype}, "
                f"vid={self.vid}, x_prev={self.x_prev})")


class SpeedInputs:
    """What the update of one vehicle reads from the state at n (docs/model.md): the safe speed
    v_s (A7), the gap and the speed ahead that (A4)-(A6), (C1), (C4) use (leader in the lane,
    (B1)'s g⁺ and v̂⁺ in the merging region, INF and the lane's v_free for the first vehicle of a
    lane), and the leader vehicle in the lane (None for the first one: no leader or the obstacle).
    """

    __slots__ = ("v_s", "g", "v_l", "leader", "floor")

    def __init__(self, v_s: int, g: int, v_l: int, leader: Vehicle | None):
        self.v_s = v_s
        self.g = g
        self.v_l = v_l
        self.leader = leader
        self.floor = 0           # S1 "a_floor": lowest next speed that spares the follower


class ReferenceSimulation:
    """One realisation of the single-lane road with an on-ramp, advanced one 1-s step at a time.

    scenario: the experiment (`Scenario`); its `kernel_params()` give every integer parameter.
    rng: anything with a `.random()` method returning one U[0, 1) float (a numpy Generator);
        it is called only one number at a time, in the order of docs/model.md ("Noise").

    State: `main` and `ramp` are lists of `Vehicle`, sorted downstream first; t = steps done.
    """

    def __init__(self, scenario: Scenario, rng):
        self.scenario = scenario
        self.p = scenario.kernel_params()
        self.rng = rng
        self.t = 0
        self.main: list[Vehicle] = []
        self.ramp: list[Vehicle] = []
        self.entered = [0, 0]    # main, ramp
        self.due = [0, 0]        # vehicles due by the end of the last step, main, ramp
        self.exited = 0
        self.merges = 0
        self.capped = 0          # safety interventions: external requests capped by v_s (A7)
        # Observation-period counts of core.step.TRAFFIC_FIELDS (t >= n_warm), in that order.
        self.traffic = [0] * 7 + [-1, -1, 0, 0, 0, 0]
        self.next_id = 0

    # ---------------------------------------------------------------------------------------
    # Public interface
    # ---------------------------------------------------------------------------------------

    def step(self) -> None:
        """Advance one step n → n+1 in the order of docs/model.md ("Order of one time step")."""
        n_new = self.t + 1
        new = self._speed_phase()            # 1., 2. safe speeds and new speeds (state at n)
        self._move_phase(new)                # 3. move (A2), speed history
        self._exit_phase()                   # 4. exit
        self._entrance_phase(n_new)          # 5. entrances (3.4)
        self._merge_phase()                  # 6. merges (B2, B3) from the state at n+1
        self.t = n_new

    def run(self, n_steps: int) -> None:
        """n_steps calls of `step()`."""
        for _ in range(n_steps):
            self.step()

    def snapshot(self) -> dict:
        """The state after `t` steps (arrays int64; rows downstream first, `SNAPSHOT_COLUMNS`)."""
        return {
            "t": self.t,
            "main": self._lane_array(self.main),
            "ramp": self._lane_array(self.ramp),
            "entered": np.array(self.entered, dtype=np.int64),
            "exited": self.exited,
            "queued": np.array([self.due[0] - self.entered[0], self.due[1] - self.entered[1]],
                               dtype=np.int64),
            "merges": self.merges,
            "capped": self.capped,
        }

    def set_vehicle_type(self, vid: int, vtype: int) -> None:
        """Change the type of the vehicle with id `vid` (KeyError if it is not on the road).

        Only the type changes (S, speed, history, request are kept); an automated type sets S
        to 0 at its next update.
        """
        if vtype not in VTYPES:
            raise ValueError(f"vtype = {vtype!r} must be one of {VTYPES}")
        self._find(vid).vtype = int(vtype)

    def set_external_accelerations(self, accel: dict[int, float]) -> None:
        """Requested accelerations (m/s²) by vehicle id, used by the next `step()`.

        A request persists until changed; a vehicle starts with 0.0. KeyError for an id not on
        the road, ValueError for a non-finite request.
        """
        for vid, a in accel.items():
            a = float(a)
            if not math.isfinite(a):
                raise ValueError(f"acceleration request {a!r} of vehicle {vid} is not finite")
            self._find(vid).a_ext = a

    def external_observations(self) -> list[tuple[int, int, list[float]]]:
        """(vid, lane, row) of every external vehicle: main road downstream to upstream, then the
        on-ramp; row follows `OBS_FIELDS` (float64, SI), from the state the next update reads."""
        p = self.p
        out = []
        for lane_no, vehicles, is_ramp in ((0, self.main, False), (1, self.ramp, True)):
            if not any(veh.vtype == VTYPE_EXTERNAL for veh in vehicles):
                continue
            inputs = self._lane_inputs(vehicles, is_ramp)
            for veh, inp in zip(vehicles, inputs, strict=True):
                if veh.vtype != VTYPE_EXTERNAL:
                    continue
                v_leader = inp.v_l / 100.0
                other = self._nearest_other(veh.x, is_ramp)
                if (is_ramp and self._in_merging_region(veh.x)
                    and (p.av_merge_b1 or veh.vtype == 0)):  # switch S2, docs/model.md#decisions
                    # (B1): the speed adapted to is v̂⁺ of the "+" vehicle; its lags likewise
                    if other is None:
                        lags = [v_leader] * (HISTORY_STEPS - 1)
                    else:
                        lags = [max(0, min(p.v_free_on, other.hist[k] + p.dv_r2)) / 100.0
                                for k in range(1, HISTORY_STEPS)]
                elif inp.leader is None:
                    lags = [v_leader] * (HISTORY_STEPS - 1)      # no leader / the obstacle
                else:
                    lags = [inp.leader.hist[k] / 100.0 for k in range(1, HISTORY_STEPS)]
                if other is None:
                    other_cols = [0.0, 0.0, 0.0]
                else:
                    other_cols = [(other.x - veh.x) / 100.0, other.v / 100.0, 1.0]
                row = [
                    veh.v / 100.0,
                    inp.g / 100.0,
                    v_leader,
                    inp.v_s / 100.0,
                    (veh.x - p.x_on) / 100.0,
                    float(lane_no),
                    1.0 if self._in_merging_region(veh.x) else 0.0,
                ] + other_cols + lags
                out.append((veh.vid, lane_no, row))
        return out

    # ---------------------------------------------------------------------------------------
    # Test helper
    # ---------------------------------------------------------------------------------------

    def place(self, lane: str, x: int, v: int, S: int = 0, x_prev: int | None = None,
              vtype: int = 0) -> Vehicle:
        """Put a vehicle on `lane` ("main" or "ramp") at x (cm) with speed v (cm/s): for tests.

        It gets the next id, x_prev = x unless given, a speed history full of v, request 0.0,
        and is inserted in downstream-first order. It does not count as entered (so
        entered = exited + on road does not hold after `place`).
        """
        if lane not in (MAIN, RAMP):
            raise ValueError(f"lane = {lane!r} must be 'main' or 'ramp'")
        if vtype not in VTYPES:
            raise ValueError(f"vtype = {vtype!r} must be one of {VTYPES}")
        veh = Vehicle(int(x), int(v), int(S), int(vtype), self.next_id,
                      int(x if x_prev is None else x_prev))
        self.next_id += 1
        vehicles = self.main if lane == MAIN else self.ramp
        i = 0
        while i < len(vehicles) and vehicles[i].x >= veh.x:
            i += 1
        vehicles.insert(i, veh)
        return veh

    # ---------------------------------------------------------------------------------------
    # Helpers
    # ---------------------------------------------------------------------------------------

    @staticmethod
    def _lane_array(vehicles: list[Vehicle]) -> np.ndarray:
        return np.array([veh.row() for veh in vehicles], dtype=np.int64).reshape(
            len(vehicles), len(SNAPSHOT_COLUMNS))

    def _find(self, vid: int) -> Vehicle:
        for veh in self.main + self.ramp:
            if veh.vid == vid:
                return veh
        raise KeyError(f"no vehicle with id {vid} on the road")

    def _main_neighbours(self, x: int) -> tuple[int, int]:
        """Indices in `main` of "+" (nearest, x⁺ ≥ x) and "−" (nearest, x⁻ < x); −1 if none."""
        i_plus = -1
        i_minus = -1
        for i, veh in enumerate(self.main):   # downstream first
            if veh.x >= x:
                i_plus = i
            else:
                i_minus = i
                break
        return i_plus, i_minus

    def _nearest_other(self, x: int, is_ramp: bool) -> Vehicle | None:
        """Nearest vehicle of the other lane (observations): for an on-ramp vehicle the "+" of
        the main road; for a main-road vehicle the on-ramp vehicle with the smallest |x_r − x|,
        the more downstream one on a tie. None if there is none."""
        if is_ramp:
            i_plus, _ = self._main_neighbours(x)
            return self.main[i_plus] if i_plus >= 0 else None
        best = None
        best_d = None
        for veh in self.ramp:                 # downstream first: strict < keeps the downstream
            dist = abs(veh.x - x)
            if best_d is None or dist < best_d:
                best, best_d = veh, dist
        return best

    def _in_merging_region(self, x: int) -> bool:
        return self.p.x_on <= x <= self.p.merge_end

    # ---------------------------------------------------------------------------------------
    # 6. Merges (B2, B3), from the state at n+1 (x = x_{n+1}, x_prev = x_n)
    # ---------------------------------------------------------------------------------------

    def _merge_phase(self) -> None:
        """Try each on-ramp vehicle in [x_on, x_on + L_m], downstream to upstream; apply at once."""
        p = self.p
        for veh in list(self.ramp):           # downstream first; merged ones leave self.ramp
            if not self._in_merging_region(veh.x):
                continue
            i_plus, i_minus = self._main_neighbours(veh.x)
            plus = self.main[i_plus] if i_plus >= 0 else None
            minus = self.main[i_minus] if i_minus >= 0 else None

            # (B2) v̂ = min(v⁺, v + Δv_r^(1)); without "+": min(v_free, v + Δv_r^(1)) (main road)
            if plus is not None:
                v_hat = min(plus.v, veh.v + p.dv_r1)
                g_plus = plus.x - veh.x - p.d
                plus_ok = g_plus > min(v_hat, sync_gap(v_hat, plus.v, p.k, p.a))
            else:
                v_hat = min(p.v_free, veh.v + p.dv_r1)
                plus_ok = True
            if minus is not None:
                g_minus = veh.x - minus.x - p.d
                minus_ok = g_minus > min(minus.v, sync_gap(minus.v, v_hat, p.k, p.a))
            else:
                minus_ok = True

            new_x = None
            if plus_ok and minus_ok:          # (B2) rule (i): keeps its position
                new_x = veh.x
            elif plus is not None and minus is not None:
                # (B3) rule (ii): x⁺ − x⁻ − d > λ_b v⁺ + d (float64) and passing the middle
                wide = float(plus.x - minus.x - 2 * p.d) > p.lambda_b * float(plus.v)
                d_now = 2 * veh.x - (plus.x + minus.x)
                d_prev = 2 * veh.x_prev - (plus.x_prev + minus.x_prev)
                passes = (d_prev <= 0 <= d_now) or (d_now <= 0 <= d_prev)
                if wide and passes:
                    new_x = (plus.x + minus.x) // 2   # x^(m), floored
            if new_x is None:
                continue

            # Merge: keeps S, x_prev, id, type, request and speed history (the history is not
            # rewritten: it holds the speeds of the moves, docs/model.md step 3); speed becomes v̂;
            # inserted between "+" and "−".
            self.ramp.remove(veh)
            veh.x = new_x
            veh.v = v_hat
            self.main.insert(i_plus + 1, veh)
            self.merges += 1

    # ---------------------------------------------------------------------------------------
    # 1., 2. Safe speeds and new speeds (parallel update from the state at n)
    # ---------------------------------------------------------------------------------------

    def _lane_inputs(self, vehicles: list[Vehicle], is_ramp: bool) -> list[SpeedInputs]:
        """Per vehicle of one lane (downstream first): v_s (A7)-(A11), the gap and speed ahead
        for (A4)-(A6)/(C1)/(C4) (with B1 in the merging region), and the leader in the lane."""
        p = self.p
        v_free = p.v_free_on if is_ramp else p.v_free   # (A1) the lane's v_free
        # Safe-speed leader per vehicle: gap, speed and v^(safe) (A8)-(A10); INF: no leader.
        gaps, v_leads, v_safes = [], [], []
        for i, veh in enumerate(vehicles):
            if i > 0:
                lead = vehicles[i - 1]
                g = lead.x - veh.x - p.d
                v_lead = lead.v
            elif is_ramp:
                # End of the on-ramp lane: standing virtual vehicle with its rear at x_on + L_m.
                g = p.merge_end - veh.x
                v_lead = 0
            else:
                gaps.append(INF)
                v_leads.append(None)
                v_safes.append(INF)           # no leader: v^(safe) = ∞
                continue
            gaps.append(g)
            v_leads.append(v_lead)
            v_safes.append(safe_speed(g, v_lead, p.b))   # (A8)-(A10)

        out = []
        for i, veh in enumerate(vehicles):
            g = gaps[i]
            v_lead = v_leads[i]
            if v_lead is None:
                v_s = INF                     # no leader: v_s = ∞ (and g = ∞)
            else:
                # Leader's own safe speed and gap (A11); the obstacle and a head vehicle: ∞.
                lead_safe, lead_gap = (v_safes[i - 1], gaps[i - 1]) if i > 0 else (INF, INF)
                # (A11) v_ℓ^(a) = max(0, min(v_ℓ^(safe), v_ℓ, g_ℓ) − drop): drop = a behind a
                # human; max(a, b_max of its type) behind an automated leader (docs/model.md,
                # "Followers of automated vehicles"). The obstacle is a standing "human".
                drop = p.a
                if i > 0 and p.av_s1 == S1_B_MAX:    # switch S1 "b_max" (docs/model.md#decisions)
                    lead_type = vehicles[i - 1].vtype
                    if lead_type == 1:
                        drop = max(p.a, p.acc_b_max)
                    elif lead_type == 2:
                        drop = max(p.a, p.tp_b_max)
                    elif lead_type == 3:
                        drop = max(p.a, p.ext_b_max)
                v_lead_a = max(0, min(lead_safe, v_lead, lead_gap) - drop)
                # (A7) v_s = min(v^(safe), g + v_ℓ^(a))
                v_s = min(v_safes[i], g + v_lead_a)
            # Gap and speed ahead for the laws. The end-of-lane obstacle acts only through the
            # safe speed (A7) (docs/model.md#road-geometry: "see via (A7)"): the first vehicle of a
            # lane has g = ∞ and v_ℓ = the lane's v_free.
            if i > 0:
                g_law, v_law, leader = g, v_lead, vehicles[i - 1]
            else:
                g_law, v_law, leader = INF, v_free, None
            if (is_ramp and self._in_merging_region(veh.x)
                    and (p.av_merge_b1 or veh.vtype == 0)):  # switch S2, docs/model.md#decisions
                # (B1) adapt to "+" of the main road: g⁺ and v̂⁺
                i_plus, _ = self._main_neighbours(veh.x)
                if i_plus >= 0:
                    plus = self.main[i_plus]
                    g_law = plus.x - veh.x - p.d
                    v_law = max(0, min(v_free, plus.v + p.dv_r2))
                else:
                    g_law = INF
                    v_law = v_free
            out.append(SpeedInputs(v_s, g_law, v_law, leader))
        if p.av_s1 == S1_FLOOR:                  # switch S1 "a_floor"
            self._follower_floors(vehicles, out, gaps, v_free)
        return out

    def _follower_floors(self, vehicles: list[Vehicle], inputs: list[SpeedInputs],
                         gaps: list[int], v_free: int) -> None:
        """S1 "a_floor" (docs/model.md#model-switches): for each vehicle with a follower, the lowest
        next speed that keeps the follower off it, max(0, follower's largest next speed − its gap).
        The follower's largest next speed is min(v_free, v_f + its acceleration limit, v_s,f):
        aτ for a human (A1), a_max of its type for an automated one (C2), and its own (A7)
        v_s,f, which anticipates aτ behind any leader under this switch."""
        p = self.p
        limit = {VTYPE_HUMAN: p.a, VTYPE_ACC: p.acc_a_max, VTYPE_TPACC: p.tp_a_max,
                 VTYPE_EXTERNAL: p.ext_a_max}
        for i in range(len(vehicles) - 1):
            follower = vehicles[i + 1]
            top = min(v_free, follower.v + limit[follower.vtype], inputs[i + 1].v_s)
            inputs[i].floor = max(0, top - gaps[i + 1])

    def _speed_phase(self) -> list[tuple[Vehicle, int, int]]:
        """New speed and S of every vehicle (main first, then ramp; downstream to upstream),
        drawing r_1 then r for each in that order, whatever its type.
        Returns [(vehicle, v_new, S_new)]."""
        out = []
        for vehicles, is_ramp in ((self.main, False), (self.ramp, True)):
            v_free = self.p.v_free_on if is_ramp else self.p.v_free   # (A1)
            inputs = self._lane_inputs(vehicles, is_ramp)
            for veh, inp in zip(vehicles, inputs, strict=True):
                r1 = self.rng.random()
                r = self.rng.random()
                if veh.vtype == VTYPE_HUMAN:
                    v_new, s_new = self._kk_speed(veh, inp.v_s, inp.g, inp.v_l, v_free, r1, r)
                else:
                    v_new = self._automated_speed(veh, inp, v_free)
                    s_new = 0                 # automated vehicles have no S
                out.append((veh, v_new, s_new))
        return out

    def _automated_speed(self, veh: Vehicle, inp: SpeedInputs, v_free: int) -> int:
        """(C1)/(C4) or the external request, then (C2), (C3). Counts safety interventions."""
        p = self.p
        v = veh.v
        if veh.vtype == VTYPE_ACC:
            a = acc_law(inp.g, v, inp.v_l, p.acc_k1, p.acc_k2, p.acc_tau_d)        # (C1)
            a_cm = grid_accel(a, p.acc_a_max, p.acc_b_max)                          # (C2)
        elif veh.vtype == VTYPE_TPACC:
            a = tpacc_law(inp.g, v, inp.v_l, p.tp_k1, p.tp_k2, p.tp_k_dv, p.tp_tau_p,
                          p.tp_tau_g)                                               # (C4)
            a_cm = grid_accel(a, p.tp_a_max, p.tp_b_max)                            # (C2)
        elif veh.vtype == VTYPE_EXTERNAL:
            a_cm = grid_accel(veh.a_ext, p.ext_a_max, p.ext_b_max)                  # (C2)
        else:
            raise ValueError(f"vehicle {veh.vid} has unknown type {veh.vtype}")
        v_c = v + a_cm                                                              # (C2) τ = 1
        if veh.vtype == VTYPE_EXTERNAL and inp.v_s < min(v_free, v_c):
            self.capped += 1              # safety intervention: v_s binds below the request
        v_law = max(0, min(v_free, v_c, inp.v_s))                                   # (C3)
        # S1 "a_floor": no braking by choice below what the follower can absorb (floor ≤ v_s)
        v_new = max(v_law, inp.floor)
        if self.t >= self.p.n_warm:       # every automated vehicle, as the fast path counts
            self.traffic[0] += 1
            if inp.v_s < min(v_free, v_c):
                self.traffic[1] += 1
                self.traffic[2] += max(0, min(v_free, v_c)) - v_law
            if inp.floor > v_law:
                self.traffic[11] += 1
                self.traffic[12] += inp.floor - v_law
        return v_new

    def _p0(self, v: int) -> float:
        """(A15) p_0(v) in float64, v and v01 in cm/s."""
        p = self.p
        return p.p0_low + (p.p0_high - p.p0_low) * min(1.0, float(v) / float(p.v01))

    def _p2(self, v: int) -> float:
        """(A15) p_2(v) = p2_high if v ≥ v21 else p2_low."""
        return self.p.p2_high if v >= self.p.v21 else self.p.p2_low

    def _kk_speed(self, veh: Vehicle, v_s: int, g: int, v_lead: int, v_free: int,
                  r1: float, r: float) -> tuple[int, int]:
        """(A1), (A3)-(A6), (A12)-(A18) for one vehicle; g, v_lead: what (A4)-(A6) compare with
        (g = ∞ without a leader, so g > G always). Returns (v_{n+1}, S_{n+1})."""
        p = self.p
        v = veh.v
        # (A13)
        big_p0 = 1.0 if veh.S == 1 else self._p0(v)
        big_p1 = self._p2(v) if veh.S == -1 else p.p1
        # (A12) one r_1 for both; θ(z) = 1 for z ≥ 0
        a_n = p.a if r1 <= big_p0 else 0
        b_n = p.a if r1 <= big_p1 else 0
        # (A4)-(A6)
        if g <= sync_gap(v, v_lead, p.k, p.a):                           # (A6) G_n
            delta = max(-b_n, min(a_n, v_lead - v))                       # (A5)
            v_c = v + delta                                               # (A4) adaptation
        else:
            v_c = v + a_n                                                 # (A4) acceleration
        # (A3)
        v_tilde = max(0, min(v_free, v_s, v_c))
        # (A14) from the noise-free ṽ
        if v_tilde < v:
            s_new = -1
        elif v_tilde > v:
            s_new = 1
        else:
            s_new = 0
        # (A16)-(A18) with one r
        if s_new == 1:
            xi = p.a_accel if r <= p.pa else 0                            # (A17) ξ_a
        elif s_new == -1:
            xi = -(p.a_decel if r <= p.pb else 0)                         # (A17) −ξ_b
        elif r <= p.p_zero:
            xi = -p.a_zero                                                # (A18)
        elif r <= 2.0 * p.p_zero and v > 0:
            xi = p.a_zero                                                 # (A18)
        else:
            xi = 0
        # (A1)
        v_new = max(0, min(v_free, v_tilde + xi, v + p.a, v_s))
        return v_new, s_new

    # ---------------------------------------------------------------------------------------
    # 3. Move, 4. exit, 5. entrances
    # ---------------------------------------------------------------------------------------

    @staticmethod
    def _move_phase(new: list[tuple[Vehicle, int, int]]) -> None:
        for veh, v_new, s_new in new:
            veh.x_prev = veh.x
            veh.x = veh.x + v_new                                         # (A2)
            veh.v = v_new
            veh.S = s_new
            veh.hist = [v_new] + veh.hist[:-1]                            # speed history

    def _exit_phase(self) -> None:
        """(3.4) main-road vehicles with x > L leave and are counted."""
        kept = [veh for veh in self.main if veh.x <= self.p.length]
        self.exited += len(self.main) - len(kept)
        self.main = kept

    def _entrance_phase(self, n: int) -> None:
        """(3.4) at most one vehicle per lane, main road first, against the due count at t = n."""
        p = self.p
        # Due counts in float64 (docs/model.md "Boundaries and time").
        self.due[0] = math.floor(p.q_in * n / 3600.0)
        self.due[1] = math.floor(p.q_on * (n - p.n_warm) / 3600.0) if n > p.n_warm else 0
        lanes = (
            (0, self.main, 0, p.v_free, p.q_in, p.share_in),
            (1, self.ramp, p.ramp_start, p.v_free_on, p.q_on, p.share_on),
        )
        for j, vehicles, x_b, v_free, q, share in lanes:
            if self.due[j] - self.entered[j] <= 0:
                continue
            if not vehicles:
                x, v = x_b, v_free                       # empty lane
            else:
                last = vehicles[-1]                      # farthest-upstream vehicle (x_ℓ, v_ℓ)
                if last.x - x_b < last.v + p.d:          # x_ℓ − x_b ≥ v_ℓτ + d fails: wait
                    continue
                spacing = math.floor(last.v * 3600.0 / q)            # ⌊v_ℓ·τ_in⌋, float64
                x = max(x_b, last.x - max(spacing, last.v + p.d))
                v = last.v
            u = self.rng.random()
            vtype = p.av_type if u < share else VTYPE_HUMAN
            vehicles.append(Vehicle(x, v, 0, vtype, self.next_id, x))  # history full of v
            self.next_id += 1
            self.entered[j] += 1
        if n - 1 >= p.n_warm:                            # queues of the observation period
            for j in (0, 1):
                queued = self.due[j] - self.entered[j]
                self.traffic[3 + j] += queued
                self.traffic[5 + j] = max(self.traffic[5 + j], queued)
                if queued > 0 and self.traffic[7 + j] < 0:
                    self.traffic[7 + j] = n - 1 - p.n_warm     # s of observation, step start
                if n - 1 == p.n_warm:                           # left by the warm-up
                    self.traffic[9 + j] = queued
