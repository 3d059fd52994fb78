"""Automated-vehicle laws (docs/model.md#automated-vehicles): classical ACC, TPACC, external
requests.

The acceleration laws take SI floats (g in m, speeds in m/s) and return m/s²: a baseline policy
that evaluates them (or the same float expressions) on the observations of an externally
controlled vehicle reproduces the simulated ACC/TPACC vehicle exactly (tests/core). (C2)–(C3)
then work on the integer grid (cm/s, cm/s²). Float expressions and the grid floor: docs/model.md.
"""

from __future__ import annotations

import math

from tpacc_gym.core._jit import kernel

# Tolerance of the grid floor ⌊a⌋ in cm/s² (docs/model.md, "Automated ... vehicles").
GRID_FLOOR_TOL = 1e-9


@kernel
def acc_acceleration(g, v, v_l, k1, k2, tau_d):
    """(C1) Classical ACC: K1 (g − v τ_d) + K2 (v_ℓ − v), m/s²; g in m, v and v_l in m/s."""
    return k1 * (g - v * tau_d) + k2 * (v_l - v)


@kernel
def tpacc_acceleration(g, v, v_l, k1, k2, k_dv, tau_p, tau_g):
    """(C4) TPACC: K_Δv (v_ℓ − v) inside the range g ≤ v τ_G (no fixed headway), else the
    ACC-like law with τ_p; m/s², g in m, speeds in m/s."""
    if g <= v * tau_g:
        return k_dv * (v_l - v)
    return k1 * (g - v * tau_p) + k2 * (v_l - v)


@kernel
def grid_acceleration(a, a_max, b_max):
    """(C2) ⌊a⌋ on the 0.01 m/s² grid, clipped to [−b_max, a_max]; a in m/s², result and
    limits in cm/s² (integers)."""
    a_cm = a * 100.0
    if a_cm >= a_max:                    # clip in float first: a huge request cannot overflow
        return a_max
    if a_cm <= -b_max - 1:
        return -b_max
    a_grid = int(math.floor(a_cm + GRID_FLOOR_TOL))
    return max(-b_max, min(a_grid, a_max))


@kernel
def automated_new_speed(v, a_grid, v_s, v_free):
    """(C2), (C3) v_{n+1} = max(0, min(v_free, v + a τ, v_s)), cm/s."""
    return max(0, min(v_free, v + a_grid, v_s))


@kernel
def law_acceleration(vtype, g, v, v_l, a_ext, kp):
    """Acceleration request (m/s²) and its limits (cm/s²) of an automated vehicle of type vtype
    (1 ACC, 2 TPACC, 3 external with request a_ext), with g, v, v_l in cm and cm/s."""
    if vtype == 3:
        return a_ext, kp.ext_a_max, kp.ext_b_max
    g_m = g / 100.0
    v_m = v / 100.0
    vl_m = v_l / 100.0
    if vtype == 1:
        return (acc_acceleration(g_m, v_m, vl_m, kp.acc_k1, kp.acc_k2, kp.acc_tau_d),
                kp.acc_a_max, kp.acc_b_max)
    return (tpacc_acceleration(g_m, v_m, vl_m, kp.tp_k1, kp.tp_k2, kp.tp_k_dv, kp.tp_tau_p,
                               kp.tp_tau_g), kp.tp_a_max, kp.tp_b_max)


@kernel
def acc_accelerations(g, v, v_l, k1, k2, tau_d, out):
    """`acc_acceleration` of every entry of the arrays g (m), v, v_l (m/s), into out (m/s²)."""
    for i in range(g.shape[0]):
        out[i] = acc_acceleration(g[i], v[i], v_l[i], k1, k2, tau_d)
    return out


@kernel
def tpacc_accelerations(g, v, v_l, k1, k2, k_dv, tau_p, tau_g, out):
    """`tpacc_acceleration` of every entry of the arrays g (m), v, v_l (m/s), into out (m/s²)."""
    for i in range(g.shape[0]):
        out[i] = tpacc_acceleration(g[i], v[i], v_l[i], k1, k2, k_dv, tau_p, tau_g)
    return out
