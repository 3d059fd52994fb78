"""Typed, immutable parameter groups with the seed paper's defaults (docs/model.md#human-parameters,
#road-geometry, #on-ramp-parameters).

Fields are in SI units (m, s, m/s, m/s², veh/h); `kernel_params` converts them once to the integer
grid of the kernels (cm, cm/s, cm/s²; docs/model.md#units). Validation lives here, in one place:
every error names the field, the value and the allowed range.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import numpy as np

# Largest inflow of one lane with τ = 1 s: one vehicle per step (docs/model.md, "Entrances").
MAX_FLOW_VEH_H = 3600.0
# One unit of the kernels' grid (0.01 m, m/s, m/s²): the smallest positive length, speed or
# acceleration (below it a value rounds to 0 and divides by zero in the kernels).
GRID = 0.01
# Smallest vehicle length d, m: lanes get L/d slots, so d -> 0 would need unbounded memory.
MIN_LENGTH_M = 1.0
# Smallest free speed, m/s: the default warm-up lasts L/v_free, unbounded as v_free -> 0.
MIN_FREE_SPEED_MPS = 1.0


def strict_fields(cls):
    """Make a dataclass reject unknown keyword arguments with a message listing the allowed ones."""
    init = cls.__init__
    names = tuple(f.name for f in dataclasses.fields(cls))

    @functools.wraps(init)
    def __init__(self, *args, **kwargs):
        unknown = sorted(set(kwargs) - set(names))
        if unknown:
            raise TypeError(
                f"{cls.__name__}: unknown field(s) {unknown}; allowed fields: {list(names)}"
            )
        init(self, *args, **kwargs)

    cls.__init__ = __init__
    return cls


def check_choice(owner: str, name: str, value, choices: tuple[str, ...]) -> None:
    """Raise ValueError naming `owner.name`, the value and the allowed choices."""
    if value not in choices:
        raise ValueError(f"{owner}.{name} = {value!r} is not one of {list(choices)}")


def switch(default: str, legacy: str | None = None):
    """A model switch (a named choice of the implementation, docs/model.md#decisions): a dataclass
    field left out of a sweep's identity while it has its legacy value, the one every sweep stored
    before the switch existed ran under (`experiments.spec`), so their scenarios and seeds stay
    what they were. legacy: that value when the default has changed since (None: the default)."""
    legacy = default if legacy is None else legacy
    return dataclasses.field(default=default, metadata={"identity": "if_changed",
                                                        "legacy": legacy})


def check_number(owner: str, name: str, value, low: float, high: float, *,
                 low_open: bool = False, integer: bool = False) -> None:
    """Raise TypeError/ValueError naming `owner.name`, the value and the allowed range."""
    kind = "an integer" if integer else "a number"
    bracket = "(" if low_open else "["
    allowed = f"{bracket}{low:g}, {high:g}]"
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 2**62:
        digits = str(abs(value))                    # too large for a float: out of range
        raise ValueError(f"{owner}.{name} = {digits[:12]}... ({len(digits)} digits) is outside "
                         f"the allowed range {allowed}")
    if isinstance(value, (bool, np.bool_)) or not isinstance(
        value, (int, float, np.integer, np.floating)
    ) or (
        integer and not float(value).is_integer()
    ):
        raise TypeError(f"{owner}.{name} = {value!r} ({type(value).__name__}) must be {kind}")
    if not math.isfinite(value) or value < low or value > high or (low_open and value == low):
        raise ValueError(f"{owner}.{name} = {value!r} is outside the allowed range {allowed}")


def check_group(owner: str, name: str, value, cls) -> None:
    """Raise TypeError naming `owner.name` unless `value` is a `cls`."""
    if not isinstance(value, cls):
        raise TypeError(
            f"{owner}.{name} = {value!r} must be {'an' if cls.__name__[0] in 'AEIOU' else 'a'} "
            f"{cls.__name__}, not {type(value).__name__}"
        )


# Choices of the two model switches (docs/model.md#decisions), the default first.
AV_LEADER_DROPS = ("a_floor", "b_max", "a")
S1_A, S1_B_MAX, S1_FLOOR = 0, 1, 2                 # KernelParams.av_s1
S1_CODES = {"a": S1_A, "b_max": S1_B_MAX, "a_floor": S1_FLOOR}
AV_MERGE_ADAPTATIONS = ("b1", "lane")


@strict_fields
@dataclasses.dataclass(frozen=True)
class KKParams:
    """Kerner–Klenov human-driver parameters (docs/model.md#human-parameters), SI units."""

    d: float = 7.5            # m, vehicle length incl. mean standing gap (docs/model.md#units)
    v_free: float = 30.0      # m/s, free speed on the main road (A1)
    a: float = 0.5            # m/s², maximum acceleration (A1, A4, A11, A12)
    b: float = 1.0            # m/s², deceleration of the safe-speed braking model (A10)
    k: int = 3                # synchronization-gap factor (A6)
    p1: float = 0.3           # probability of speed adaptation (A13)
    p0_low: float = 0.575     # p_0(0) (A15)
    p0_high: float = 0.7      # p_0(v >= v01) (A15)
    v01: float = 10.0         # m/s, speed at which p_0 saturates (A15)
    p2_low: float = 0.48      # p_2(v < v21) (A15)
    p2_high: float = 0.8      # p_2(v >= v21) (A15)
    v21: float = 15.0         # m/s, threshold of p_2 (A15)
    pa: float = 0.17          # probability of the random acceleration ξ_a (A17)
    pb: float = 0.1           # probability of the random deceleration ξ_b (A17)
    p_zero: float = 0.005     # p^(0), probability of each sign of ξ^(0) (A18)
    a_accel: float = 0.5      # m/s², a^(a) (A17)
    a_decel: float = 0.5      # m/s², a^(b) (A17)
    a_zero: float = 0.1       # m/s², a^(0) = 0.2 a (A18)
    # (A11) behind an automated or external leader (docs/model.md#model-switches, switch S1):
    # "a_floor" (A11) as written (aτ), and an automated vehicle never brakes by choice below what
    # its follower can absorb; "b_max" its type's b_max (at least a), the default before 0.2; "a"
    # aτ alone (not collision-free against a leader braking hard by choice)
    av_leader_drop: str = switch("a_floor", legacy="b_max")

    def __post_init__(self):
        own = "KKParams"
        check_choice(own, "av_leader_drop", self.av_leader_drop, AV_LEADER_DROPS)
        check_number(own, "d", self.d, MIN_LENGTH_M, 50.0)
        check_number(own, "v_free", self.v_free, MIN_FREE_SPEED_MPS, 60.0)
        for name in ("a", "b", "a_accel"):
            check_number(own, name, getattr(self, name), GRID if name in ("a", "b") else 0.0,
                         10.0)
        # The anticipation (A11) expects a leader to slow by at most aτ besides its safe speed:
        # random decelerations a^(b), a^(0) above a let vehicles collide (found by fuzzing,
        # tests/reliability/test_fuzz.py), so they are limited to a.
        for name in ("a_decel", "a_zero"):
            check_number(own, name, getattr(self, name), 0.0, self.a)
        check_number(own, "k", self.k, 0, 20, integer=True)
        for name in ("p1", "p0_low", "p0_high", "p2_low", "p2_high", "pa", "pb"):
            check_number(own, name, getattr(self, name), 0.0, 1.0)
        check_number(own, "p_zero", self.p_zero, 0.0, 0.5)
        check_number(own, "v01", self.v01, GRID, 60.0)
        check_number(own, "v21", self.v21, 0.0, 60.0)


@strict_fields
@dataclasses.dataclass(frozen=True)
class RoadParams:
    """Road and on-ramp geometry and merging parameters (docs/model.md#road-geometry,
    #on-ramp-parameters), SI units."""

    length: float = 15000.0       # m, main road [0, L]
    x_on: float = 10000.0         # m, start of the merging region
    merge_length: float = 300.0   # m, L_m: merging region [x_on, x_on + L_m]
    ramp_length: float = 500.0    # m, L_r: on-ramp lane starts at x_on - L_r
    v_free_on: float = 22.2       # m/s, free speed on the on-ramp lane
    lambda_b: float = 0.75        # s, gap factor of merging rule (ii) (B3)
    dv_r1: float = 10.0           # m/s, Δv_r^(1), speed gain on merging (B2)
    dv_r2: float = 5.0            # m/s, Δv_r^(2), speed adaptation to "+" (B1)
    # what automated and external vehicles in the merging region adapt to: "b1" (g⁺ and v̂⁺ of
    # (B1), like humans) or "lane" (their leader in the on-ramp lane) (docs/model.md#decisions,
    # switch S2)
    av_merge_adaptation: str = switch("b1")

    def __post_init__(self):
        own = "RoadParams"
        check_choice(own, "av_merge_adaptation", self.av_merge_adaptation, AV_MERGE_ADAPTATIONS)
        check_number(own, "length", self.length, 100.0, 100000.0)
        check_number(own, "merge_length", self.merge_length, GRID, self.length)
        check_number(own, "ramp_length", self.ramp_length, 0.0, self.length)
        check_number(own, "x_on", self.x_on, self.ramp_length,
                     self.length - self.merge_length)
        check_number(own, "v_free_on", self.v_free_on, GRID, 60.0)
        check_number(own, "lambda_b", self.lambda_b, 0.0, 10.0)
        check_number(own, "dv_r1", self.dv_r1, 0.0, 60.0)
        check_number(own, "dv_r2", self.dv_r2, 0.0, 60.0)


def _check_controller(own: str, obj, gains: tuple[str, ...], times: tuple[str, ...]) -> None:
    """Gains >= 0 (s⁻¹ or s⁻²), time constants >= 0 s, a_max and b_max in [0.01, 10] m/s²."""
    for name in gains:
        check_number(own, name, getattr(obj, name), 0.0, 10.0)
    for name in times:
        check_number(own, name, getattr(obj, name), 0.0, 10.0)
    check_number(own, "a_max", obj.a_max, GRID, 10.0)
    check_number(own, "b_max", obj.b_max, GRID, 10.0)


@strict_fields
@dataclasses.dataclass(frozen=True)
class ACCParams:
    """Classical ACC (docs/model.md#classical-acc, C1-C3); defaults of the seed paper's Figs.
    2-4."""

    k1: float = 0.3          # s⁻², gap gain K1 (C1)
    k2: float = 0.6          # s⁻¹, speed-difference gain K2 (C1); 0.3 in Fig. 1
    tau_d: float = 1.3       # s, desired time headway τ_d (C1)
    a_max: float = 3.0       # m/s², largest acceleration (C2)
    b_max: float = 3.0       # m/s², largest deceleration (C2)

    def __post_init__(self):
        _check_controller("ACCParams", self, ("k1", "k2"), ("tau_d",))


@strict_fields
@dataclasses.dataclass(frozen=True)
class TPACCParams:
    """Three-phase ACC (docs/model.md#tpacc: C4 with C2-C3); the seed paper's Figs. 2-4
    defaults."""

    k1: float = 0.3          # s⁻², gap gain K1 outside the synchronization range (C4)
    k2: float = 0.6          # s⁻¹, speed-difference gain K2 outside it (C4)
    k_dv: float = 0.6        # s⁻¹, speed-adaptation gain K_Δv inside it (C4); 0.3 in Fig. 1
    tau_p: float = 1.3       # s, time headway τ_p of the gap term (C4)
    tau_g: float = 1.4       # s, synchronization range G = v τ_G (C4)
    a_max: float = 3.0       # m/s² (C2)
    b_max: float = 3.0       # m/s² (C2)

    def __post_init__(self):
        _check_controller("TPACCParams", self, ("k1", "k2", "k_dv"), ("tau_p", "tau_g"))


@strict_fields
@dataclasses.dataclass(frozen=True)
class ExternalParams:
    """Limits of externally controlled vehicles (docs/model.md#external-vehicles): requests are
    clipped here."""

    a_max: float = 3.0       # m/s² (C2)
    b_max: float = 3.0       # m/s² (C2)

    def __post_init__(self):
        _check_controller("ExternalParams", self, (), ())


class KernelParams(NamedTuple):
    """Everything a kernel needs, on the integer grid (cm, cm/s, cm/s²) or as float probabilities.

    Built only by `kernel_params`; passed to numba kernels as an argument (never a global).
    """

    d: int
    v_free: int
    v_free_on: int
    a: int
    b: int
    k: int
    a_accel: int
    a_decel: int
    a_zero: int
    v01: int
    v21: int
    p1: float
    p0_low: float
    p0_high: float
    p2_low: float
    p2_high: float
    pa: float
    pb: float
    p_zero: float
    length: int
    x_on: int
    merge_end: int        # x_on + L_m
    ramp_start: int       # x_on - L_r
    dv_r1: int
    dv_r2: int
    lambda_b: float
    q_in: float           # veh/h
    q_on: float           # veh/h
    share_in: float       # automated share of the main inflow (0 for human-only)
    share_on: float       # automated share of the on-ramp inflow
    n_warm: int           # warm-up steps (s)
    av_type: int          # vehicle type given to automated vehicles that enter (state.VTYPE_*)
    acc_k1: float         # ACC (C1), SI: s⁻², s⁻¹, s
    acc_k2: float
    acc_tau_d: float
    acc_a_max: int        # cm/s² (C2)
    acc_b_max: int
    tp_k1: float          # TPACC (C4), SI
    tp_k2: float
    tp_k_dv: float
    tp_tau_p: float
    tp_tau_g: float
    tp_a_max: int         # cm/s² (C2)
    tp_b_max: int
    ext_a_max: int        # cm/s², externally controlled (docs/model.md#external-vehicles)
    ext_b_max: int
    # S1 (docs/model.md#model-switches): S1_A "a", S1_B_MAX "b_max" ((A11) anticipates b_max behind
    # automated leaders), S1_FLOOR "a_floor" (automated vehicles keep their follower safe).
    # One field for the three: a field more in this struct slows every step by ~6 %.
    av_s1: int
    av_merge_b1: int      # 1: automated vehicles in the merging region use (B1) (S2 "b1")


def to_grid(value_si: float) -> int:
    """SI value (m, m/s, m/s²) to the integer grid (0.01 units), rounded to nearest."""
    return int(round(value_si * 100.0))


def kernel_params(kk: KKParams, road: RoadParams, q_in: float, q_on: float, n_warm: int,
                  share_in: float = 0.0, share_on: float = 0.0, av_type: int = 0,
                  acc: ACCParams | None = None, tpacc: TPACCParams | None = None,
                  external: ExternalParams | None = None) -> KernelParams:
    """Derive the kernels' integer parameters from the SI groups (the only place this is done)."""
    acc = ACCParams() if acc is None else acc
    tpacc = TPACCParams() if tpacc is None else tpacc
    external = ExternalParams() if external is None else external
    return KernelParams(
        d=to_grid(kk.d), v_free=to_grid(kk.v_free), v_free_on=to_grid(road.v_free_on),
        a=to_grid(kk.a), b=to_grid(kk.b), k=int(kk.k), a_accel=to_grid(kk.a_accel),
        a_decel=to_grid(kk.a_decel), a_zero=to_grid(kk.a_zero), v01=to_grid(kk.v01),
        v21=to_grid(kk.v21), p1=float(kk.p1), p0_low=float(kk.p0_low),
        p0_high=float(kk.p0_high), p2_low=float(kk.p2_low), p2_high=float(kk.p2_high),
        pa=float(kk.pa), pb=float(kk.pb), p_zero=float(kk.p_zero),
        length=to_grid(road.length), x_on=to_grid(road.x_on),
        merge_end=to_grid(road.x_on + road.merge_length),
        ramp_start=to_grid(road.x_on - road.ramp_length),
        dv_r1=to_grid(road.dv_r1), dv_r2=to_grid(road.dv_r2), lambda_b=float(road.lambda_b),
        q_in=float(q_in), q_on=float(q_on), share_in=float(share_in), share_on=float(share_on),
        n_warm=int(n_warm), av_type=int(av_type),
        acc_k1=float(acc.k1), acc_k2=float(acc.k2), acc_tau_d=float(acc.tau_d),
        acc_a_max=to_grid(acc.a_max), acc_b_max=to_grid(acc.b_max),
        tp_k1=float(tpacc.k1), tp_k2=float(tpacc.k2), tp_k_dv=float(tpacc.k_dv),
        tp_tau_p=float(tpacc.tau_p), tp_tau_g=float(tpacc.tau_g),
        tp_a_max=to_grid(tpacc.a_max), tp_b_max=to_grid(tpacc.b_max),
        ext_a_max=to_grid(external.a_max), ext_b_max=to_grid(external.b_max),
        av_s1=S1_CODES[kk.av_leader_drop],
        av_merge_b1=int(road.av_merge_adaptation == "b1"),
    )
