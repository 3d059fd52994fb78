"""Slow, plain-Python, scalar reference of one realisation of the KK on-ramp simulation.

Used only by parity tests against the fast (numba) path. It follows `MODEL_SPEC.md` sections 1-3
(equations A1-A18, B1-B3, boundaries 3.4) and every implementation decision of `docs/model.md`
line by line: the order of one step, the order in which noise is consumed, the integer formulas,
the end-of-lane obstacle, the entrance rule, the merge rules, the due counts and the vehicle ids.

All state is Python `int` (arbitrary precision; `//` floors towards -inf) in cm, cm/s, cm/s².
float64 is used only where docs/model.md says so: p_0 (A15), the λ_b test (B3), the due counts and
the entrance spacing v·3600/q (3.4); and, of course, for the comparisons with the uniform numbers.

Every vehicle model here is the human-driver KK model. The entrance still draws the number u of
each entering vehicle and records `vtype = 1 if u < share else 0` (share = the automated share of
its inflow), but the update treats every vehicle as human.
"""

from __future__ import annotations

import math

import numpy as np

from tpacc_gym.core.scenario import Scenario

# Infinity (no leader), cm or cm/s (docs/model.md, "Units").
INF = 10**12

MAIN = "main"
RAMP = "ramp"

# Columns of the snapshot arrays.
SNAPSHOT_COLUMNS = ("x", "v", "S", "vtype", "vid", "x_prev")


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


class Vehicle:
    """One vehicle: position x (cm), speed v (cm/s), state S (A14), type, id, x at step n−1."""

    __slots__ = ("x", "v", "S", "vtype", "vid", "x_prev")

    def __init__(self, x: int, v: int, S: int, vtype: int, vid: int, x_prev: int):
        self.x = x
        self.v = v
        self.S = S
        self.vtype = vtype
        self.vid = vid
        self.x_prev = x_prev

    def row(self) -> list[int]:
        return [self.x, self.v, self.S, self.vtype, self.vid, self.x_prev]

    def __repr__(self) -> str:
        return (f"Vehicle(x={self.x}, v={self.v}, S={self.S}, vtype={self.vtype}, "
                f"vid={self.vid}, x_prev={self.x_prev})")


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
        self.next_id = 0

    # ---------------------------------------------------------------------------------------
    # Public interface
    # ---------------------------------------------------------------------------------------

    def step(self) -> None:
        """Advance one step n → n+1 in the order of docs/model.md ("Order of one time step")."""
        n_new = self.t + 1
        self._merge_phase()                  # 1. merges (B2, B3)
        new = self._speed_phase()            # 2., 3. safe speeds and new speeds
        self._move_phase(new)                # 4. move (A2)
        self._exit_phase()                   # 5. exit
        self._entrance_phase(n_new)          # 6. entrances (3.4)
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
        }

    # ---------------------------------------------------------------------------------------
    # Test helper
    # ---------------------------------------------------------------------------------------

    def place(self, lane: str, x: int, v: int, S: int = 0, x_prev: int | None = None,
              vtype: int = 0) -> Vehicle:
        """Put a vehicle on `lane` ("main" or "ramp") at x (cm) with speed v (cm/s): for tests.

        It gets the next id, x_prev = x unless given, and is inserted in downstream-first order.
        It does not count as entered (so entered = exited + on road does not hold after `place`).
        """
        if lane not in (MAIN, RAMP):
            raise ValueError(f"lane = {lane!r} must be 'main' or 'ramp'")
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

    def _in_merging_region(self, x: int) -> bool:
        return self.p.x_on <= x <= self.p.merge_end

    # ---------------------------------------------------------------------------------------
    # 1. Merges (B2, B3)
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

            # Merge: keeps S, x_prev, id and type; speed becomes v̂; inserted between "+" and "−".
            self.ramp.remove(veh)
            veh.x = new_x
            veh.v = v_hat
            self.main.insert(i_plus + 1, veh)
            self.merges += 1

    # ---------------------------------------------------------------------------------------
    # 2., 3. Safe speeds and new speeds (parallel update from the state after the merges)
    # ---------------------------------------------------------------------------------------

    def _lane_leaders(self, vehicles: list[Vehicle], is_ramp: bool):
        """Per vehicle: (gap g, leader speed v_ℓ, v^(safe)) (A8-A10), and per vehicle the
        leader's (v_ℓ^(safe), g_ℓ) for (A11). INF where there is no leader."""
        p = self.p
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
        # Leader's own safe speed and gap (A11); the obstacle and a head vehicle have none: ∞.
        lead_info = []
        for i in range(len(vehicles)):
            if i > 0:
                lead_info.append((v_safes[i - 1], gaps[i - 1]))
            else:
                lead_info.append((INF, INF))
        return gaps, v_leads, v_safes, lead_info

    def _speed_phase(self) -> list[tuple[Vehicle, int, int]]:
        """New speed and S of every vehicle (main first, then ramp; downstream to upstream),
        drawing r_1 then r for each in that order. Returns [(vehicle, v_new, S_new)]."""
        p = self.p
        out = []
        for vehicles, is_ramp in ((self.main, False), (self.ramp, True)):
            v_free = p.v_free_on if is_ramp else p.v_free   # (A1) the lane's v_free
            gaps, v_leads, v_safes, lead_info = self._lane_leaders(vehicles, is_ramp)
            for i, veh in enumerate(vehicles):
                r1 = self.rng.random()
                r = self.rng.random()
                g = gaps[i]
                v_lead = v_leads[i]
                if v_lead is None:
                    v_s = INF                  # no leader: v_s = ∞ (and g = ∞)
                else:
                    lead_safe, lead_gap = lead_info[i]
                    # (A11) v_ℓ^(a) = max(0, min(v_ℓ^(safe), v_ℓ, g_ℓ) − a)
                    v_lead_a = max(0, min(lead_safe, v_lead, lead_gap) - p.a)
                    # (A7) v_s = min(v^(safe), g + v_ℓ^(a))
                    v_s = min(v_safes[i], g + v_lead_a)
                # Gap and speed that (A4)-(A6) compare with. The end-of-lane obstacle acts only
                # through the safe speed (A7) (MODEL_SPEC 3.1: "see via (A7)"): no leader here.
                g_sync, v_sync = (INF, v_free) if (is_ramp and i == 0) else (g, v_lead)
                if is_ramp and self._in_merging_region(veh.x):
                    # (B1) adapt to "+" of the main road: g⁺ and v̂⁺ in (A4)-(A6)
                    i_plus, _ = self._main_neighbours(veh.x)
                    if i_plus >= 0:
                        plus = self.main[i_plus]
                        g_sync = plus.x - veh.x - p.d
                        v_sync = max(0, min(v_free, plus.v + p.dv_r2))
                    else:
                        g_sync = INF
                        v_sync = v_free
                v_new, s_new = self._kk_speed(veh, v_s, g_sync, v_sync, v_free, r1, r)
                out.append((veh, v_new, s_new))
        return out

    def _p0(self, v: int) -> float:
        """(A15) p_0(v) in float64, v and v01 in cm/s."""
        p = self.p
        return p.p0_low + (p.p0_high - p.p0_low) * min(1.0, float(v) / float(p.v01))

    def _p2(self, v: int) -> float:
        """(A15) p_2(v) = p2_high if v ≥ v21 else p2_low."""
        return self.p.p2_high if v >= self.p.v21 else self.p.p2_low

    def _kk_speed(self, veh: Vehicle, v_s: int, g: int, v_lead, v_free: int,
                  r1: float, r: float) -> tuple[int, int]:
        """(A1), (A3)-(A6), (A12)-(A18) for one vehicle; g, v_lead: what (A4)-(A6) compare with
        (v_lead None and g = ∞ without a leader). Returns (v_{n+1}, S_{n+1})."""
        p = self.p
        v = veh.v
        # (A13)
        big_p0 = 1.0 if veh.S == 1 else self._p0(v)
        big_p1 = self._p2(v) if veh.S == -1 else p.p1
        # (A12) one r_1 for both; θ(z) = 1 for z ≥ 0
        a_n = p.a if r1 <= big_p0 else 0
        b_n = p.a if r1 <= big_p1 else 0
        # (A4)-(A6)
        if v_lead is not None and g <= sync_gap(v, v_lead, p.k, p.a):    # (A6) G_n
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
    # 4. Move, 5. exit, 6. entrances
    # ---------------------------------------------------------------------------------------

    @staticmethod
    def _move_phase(new: list[tuple[Vehicle, int, int]]) -> None:
        for veh, v_new, s_new in new:
            veh.x_prev = veh.x
            veh.x = veh.x + v_new                                         # (A2)
            veh.v = v_new
            veh.S = s_new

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
            vtype = 1 if u < share else 0
            vehicles.append(Vehicle(x, v, 0, vtype, self.next_id, x))
            self.next_id += 1
            self.entered[j] += 1
