"""Kerner–Klenov rules for one vehicle (docs/model.md#human-drivers), on the integer grid.

Every function is a pure numba kernel of integers in cm, cm/s, cm/s² (τ = 1 s is the number 1)
and float64 probabilities; `kp` is a `KernelParams`. Integer formulas: docs/model.md.
"""

from __future__ import annotations

import math

from tpacc_gym.core._jit import kernel

# "No leader": an infinite gap or speed (cm, cm/s). Far above any real gap or speed on a road.
INF = 10**12


@kernel
def sync_gap(u, w, k, a):
    """(A6) Synchronization gap G(u, w) = max(0, k·u + ⌊u(u − w)/a⌋), cm; u, w in cm/s.

    The floor of the quotient is taken in float64, exact for |u(u − w)| < 2**52 (see
    safe_speed) and far cheaper than numba's checked integer floor division."""
    g = k * u + math.floor(u * (u - w) / a)
    return g if g > 0 else 0


@kernel
def braking_distance(u, b):
    """(A10) X_d(u) = bτ²(αβ + α(α − 1)/2) = α·u − b·α(α + 1)/2 with α = ⌊u/b⌋, cm."""
    alpha = int(u / b)          # = u // b for u ≥ 0 (exact below 2**52; see safe_speed)
    return alpha * u - b * ((alpha * (alpha + 1)) >> 1)


@kernel
def safe_speed(g, v_l, b):
    """(A8, A9) ⌊v^(safe)⌋ for gap g (cm) behind a leader at v_l ≥ 0 (cm/s), cm/s.

    Exact integer results with cheap arithmetic: the quotients of non-negative integers below
    2**52 are taken in float64 (a correctly rounded n/d cannot reach the next integer, so its
    truncation is ⌊n/d⌋), the triangular sums are updated by addition in the correction loops,
    and halving is a shift. tests/core/test_kk_rules.py compares it with the integer formula.
    """
    y = g + braking_distance(v_l, b)
    if y <= 0:
        return 0
    # α_s = the largest integer with b·α_s(α_s + 1)/2 ≤ Y: float estimate, then exact correction
    # with t = b·α(α + 1)/2 kept in step with α.
    alpha = int(math.sqrt(2.0 * y / b + 0.25) - 0.5)
    t = b * ((alpha * (alpha + 1)) >> 1)
    if t > y:
        while alpha > 0 and t > y:
            t -= b * alpha
            alpha -= 1
    else:
        while t + b * (alpha + 1) <= y:
            alpha += 1
            t += b * alpha
    return int((t + y) / (alpha + 1))


@kernel
def anticipated_leader_speed(v_safe_l, v_l, g_l, drop):
    """(A11) v_ℓ^(a) = max(0, min(v_ℓ^(safe), v_ℓ, g_ℓ/τ) − drop), cm/s; drop = aτ for a human
    leader (docs/model.md: more for an automated one)."""
    m = min(v_safe_l, v_l, g_l) - drop
    return m if m > 0 else 0


@kernel
def p0_of_speed(v, kp):
    """(A15) p_0(v), v in cm/s (float64 expression fixed by docs/model.md)."""
    return kp.p0_low + (kp.p0_high - kp.p0_low) * min(1.0, v / kp.v01)


@kernel
def p2_of_speed(v, kp):
    """(A15) p_2(v) = p2_high if v ≥ v21 else p2_low, v in cm/s."""
    return kp.p2_high if v >= kp.v21 else kp.p2_low


@kernel
def speed_fluctuation(s_new, v, r, kp):
    """(A16)–(A18) ξ_n in cm/s² for the new state S_{n+1} = s_new, speed v (cm/s), uniform r."""
    if s_new == 1:
        return kp.a_accel if r <= kp.pa else 0
    if s_new == -1:
        return -kp.a_decel if r <= kp.pb else 0
    if r <= kp.p_zero:
        return -kp.a_zero
    if r <= 2.0 * kp.p_zero and v > 0:
        return kp.a_zero
    return 0


@kernel
def kk_new_speed(v, g, v_l, v_s, s, v_free, r1, r, kp):
    """New speed and state S of a human driver, (A1), (A3)–(A5), (A12)–(A14), (A16).

    v: own speed, g and v_l: the gap (cm) and speed (cm/s) that speed adaptation refers to
    (the leader's, or g⁺ and v̂⁺ of (B1)); v_s: safe speed (A7), cm/s; s: S_n; v_free: the lane's
    free speed; r1, r: the step's two uniforms. Returns (v_{n+1}, S_{n+1}).
    """
    big_p0 = 1.0 if s == 1 else p0_of_speed(v, kp)            # (A13)
    big_p1 = p2_of_speed(v, kp) if s == -1 else kp.p1         # (A13)
    a_n = kp.a if r1 <= big_p0 else 0                          # (A12)
    b_n = kp.a if r1 <= big_p1 else 0                          # (A12)
    if g <= sync_gap(v, v_l, kp.k, kp.a):                      # (A4), (A6)
        v_c = v + max(-b_n, min(a_n, v_l - v))                 # (A5)
    else:
        v_c = v + a_n
    v_tilde = max(0, min(v_free, v_s, v_c))                    # (A3)
    if v_tilde < v:                                            # (A14)
        s_new = -1
    elif v_tilde > v:
        s_new = 1
    else:
        s_new = 0
    xi = speed_fluctuation(s_new, v, r, kp)                    # (A16)
    v_new = max(0, min(v_free, v_tilde + xi, v + kp.a, v_s))   # (A1)
    return v_new, s_new
