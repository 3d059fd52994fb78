"""On-ramp rules (docs/model.md#ramp-vehicles-in-merging-region, #merging): speed adaptation to the
main road and merging.

Numba kernels over a `TrafficState`; integer cm and cm/s; order and details: docs/model.md.
"""

from __future__ import annotations

from tpacc_gym.core._jit import kernel
from tpacc_gym.core.kk import INF, sync_gap
from tpacc_gym.core.road import copy_vehicle, open_slot
from tpacc_gym.core.state import MAIN, RAMP


@kernel
def adapted_speed(v_plus, kp):
    """(B1) v̂⁺ = max(0, min(v_free,on, v⁺ + Δv_r^(2))) (cm/s) for the "+" vehicle's speed v⁺."""
    return max(0, min(kp.v_free_on, v_plus + kp.dv_r2))


@kernel
def adaptation_target(x_plus, v_plus, has_plus, x, kp):
    """(B1) Gap g⁺ (cm) and speed v̂⁺ (cm/s) that an on-ramp vehicle at x adapts to; v_free is
    the on-ramp lane's (docs/model.md#ramp-vehicles-in-merging-region: "v_free → v_free,on")."""
    if not has_plus:
        return INF, kp.v_free_on
    return x_plus - x - kp.d, adapted_speed(v_plus, kp)


@kernel
def passes_middle(x, x_prev, xp_plus, xm_plus, xp_minus, xm_minus):
    """(B3) Did the vehicle pass the middle of the +/- gap between steps n−1 and n?

    x, x_prev: the on-ramp vehicle at n and n−1; x*_plus/x*_minus: "+"/"−" at n (xp) and n−1 (xm).
    """
    d_now = 2 * x - (xp_plus + xp_minus)
    d_before = 2 * x_prev - (xm_plus + xm_minus)
    return (d_before <= 0 <= d_now) or (d_now <= 0 <= d_before)


@kernel
def merge_target(st, b, j, p, kp):
    """Merging decision (B2, B3) for on-ramp slot j, with p main-road vehicles at x ≥ its x.

    Returns (merges, x_after, v_after) in cm and cm/s.
    """
    x = st.x[b, RAMP, j]
    v = st.v[b, RAMP, j]
    h = st.head[b, MAIN]
    has_plus = p > 0
    has_minus = p < st.count[b, MAIN]
    if has_plus:
        x_plus = st.x[b, MAIN, h + p - 1]
        v_plus = st.v[b, MAIN, h + p - 1]
        v_hat = min(v_plus, v + kp.dv_r1)                               # (B2)
        ok_plus = x_plus - x - kp.d > min(v_hat, sync_gap(v_hat, v_plus, kp.k, kp.a))
    else:
        x_plus = 0
        v_plus = 0
        v_hat = min(kp.v_free, v + kp.dv_r1)
        ok_plus = True
    if has_minus:
        x_minus = st.x[b, MAIN, h + p]
        v_minus = st.v[b, MAIN, h + p]
        ok_minus = x - x_minus - kp.d > min(v_minus, sync_gap(v_minus, v_hat, kp.k, kp.a))
    else:
        x_minus = 0
        ok_minus = True
    if ok_plus and ok_minus:                                            # (B2) rule (i)
        return True, x, v_hat
    if has_plus and has_minus:                                          # (B3) rule (ii)
        wide = float(x_plus - x_minus - 2 * kp.d) > kp.lambda_b * v_plus
        if wide and passes_middle(x, st.x_prev[b, RAMP, j], x_plus,
                                  st.x_prev[b, MAIN, h + p - 1], x_minus,
                                  st.x_prev[b, MAIN, h + p]):
            return True, (x_plus + x_minus) // 2, v_hat
    return False, x, v


@kernel
def apply_merges(st, b, kp):
    """Merge step of one realisation (docs/model.md#time-step-order, step 6): downstream to
    upstream, each merge applied at once; the on-ramp lane is compacted in place. Returns the number
    of merges."""
    n_merged = 0
    h_r = st.head[b, RAMP]
    c_r = st.count[b, RAMP]
    w = 0
    p = 0
    for i in range(c_r):
        j = h_r + i
        x = st.x[b, RAMP, j]
        merged = False
        if kp.x_on <= x <= kp.merge_end:
            h = st.head[b, MAIN]
            while p < st.count[b, MAIN] and st.x[b, MAIN, h + p] >= x:
                p += 1
            merged, x_new, v_new = merge_target(st, b, j, p, kp)
            if merged:
                slot = open_slot(st, b, MAIN, p)
                copy_vehicle(st, b, RAMP, j, MAIN, slot)     # keeps S, x_prev, id, type
                st.x[b, MAIN, slot] = x_new
                st.v[b, MAIN, slot] = v_new
                n_merged += 1
        if not merged:
            if w != i:
                copy_vehicle(st, b, RAMP, j, RAMP, h_r + w)
            w += 1
    st.count[b, RAMP] = w
    st.merges[b] += n_merged
    return n_merged
