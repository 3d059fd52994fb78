"""Lane bookkeeping and the open boundaries (docs/model.md#boundaries): slots, entrances, exit.

Numba kernels over a `TrafficState` (see state.py for the slot layout); all in cm, cm/s.
"""

from __future__ import annotations

import math

from tpacc_gym.core._jit import kernel
from tpacc_gym.core.state import MAIN, VTYPE_HUMAN


@kernel
def copy_vehicle(st, b, lane_from, slot_from, lane_to, slot_to):
    """Copy every per-vehicle field of one slot to another (same realisation)."""
    st.x[b, lane_to, slot_to] = st.x[b, lane_from, slot_from]
    st.v[b, lane_to, slot_to] = st.v[b, lane_from, slot_from]
    st.x_prev[b, lane_to, slot_to] = st.x_prev[b, lane_from, slot_from]
    st.s[b, lane_to, slot_to] = st.s[b, lane_from, slot_from]
    st.vtype[b, lane_to, slot_to] = st.vtype[b, lane_from, slot_from]
    st.vid[b, lane_to, slot_to] = st.vid[b, lane_from, slot_from]
    st.a_ext[b, lane_to, slot_to] = st.a_ext[b, lane_from, slot_from]
    for k in range(st.v_hist.shape[2]):
        st.v_hist[b, lane_to, k, slot_to] = st.v_hist[b, lane_from, k, slot_from]


@kernel
def compact_lane(st, b, lane):
    """Move the vehicles of a lane to slots 0.. so that slots after them are free."""
    h = st.head[b, lane]
    if h == 0:
        return
    for i in range(st.count[b, lane]):
        copy_vehicle(st, b, lane, h + i, lane, i)
    st.head[b, lane] = 0


@kernel
def open_slot(st, b, lane, index):
    """Make lane position `index` (0 = most downstream) free by shifting the vehicles behind it
    upstream by one slot; returns the slot. Raises if the lane is full."""
    cap = st.x.shape[2]
    if st.head[b, lane] + st.count[b, lane] >= cap:
        compact_lane(st, b, lane)
        if st.count[b, lane] >= cap:
            raise ValueError("lane capacity exceeded")
    h = st.head[b, lane]
    slot = h + index
    for src in range(h + st.count[b, lane] - 1, slot - 1, -1):
        copy_vehicle(st, b, lane, src, lane, src + 1)
    st.count[b, lane] += 1
    return slot


@kernel
def remove_exited(st, b, length):
    """Exit: drop main-road vehicles with x > L from the downstream end; returns how many."""
    n = 0
    h = st.head[b, MAIN]
    while n < st.count[b, MAIN] and st.x[b, MAIN, h + n] > length:
        n += 1
    st.head[b, MAIN] = h + n
    st.count[b, MAIN] -= n
    st.exited[b] += n
    return n


@kernel
def vehicles_due(q_veh_h, steps):
    """Vehicles due after `steps` s of regular arrivals at q veh/h: ⌊q·n/3600⌋
    (docs/model.md#boundaries)."""
    if steps <= 0:
        return 0
    return int(math.floor(q_veh_h * steps / 3600.0))


@kernel
def set_vehicle(st, b, lane, slot, x, v, vtype, vid):
    """A new vehicle in `slot`: at x (cm) with speed v (cm/s) and that speed as its whole
    history, no previous move (x_prev = x), state S = 0, no external request."""
    st.x[b, lane, slot] = x
    st.x_prev[b, lane, slot] = x
    st.v[b, lane, slot] = v
    st.s[b, lane, slot] = 0
    st.vtype[b, lane, slot] = vtype
    st.vid[b, lane, slot] = vid
    st.a_ext[b, lane, slot] = 0.0
    for k in range(st.v_hist.shape[2]):
        st.v_hist[b, lane, k, slot] = v


@kernel
def try_enter(st, b, lane, due, x_b, v_free, q_veh_h, d, u, share, av_type, next_id):
    """Entrance of one lane (docs/model.md#boundaries): let at most one due vehicle in.

    u: the uniform deciding the vehicle type (av_type if u < share, else human). Returns 1 if a
    vehicle entered, else 0.
    """
    if due - st.entered[b, lane] <= 0:
        return 0
    c = st.count[b, lane]
    if c > 0:
        last = st.head[b, lane] + c - 1
        x_l = st.x[b, lane, last]
        v_l = st.v[b, lane, last]
        if x_l - x_b < v_l + d:
            return 0
        headway = int(math.floor(v_l * 3600.0 / q_veh_h))
        x_new = max(x_b, x_l - max(headway, v_l + d))
        v_new = v_l
    else:
        x_new = x_b
        v_new = v_free
    slot = open_slot(st, b, lane, c)
    set_vehicle(st, b, lane, slot, x_new, v_new, av_type if u < share else VTYPE_HUMAN, next_id)
    st.entered[b, lane] += 1
    return 1
