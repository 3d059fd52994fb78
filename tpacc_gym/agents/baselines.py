"""Baseline policies: classical ACC, TPACC, the Intelligent Driver Model and the safe-speed law,
batched, with stable-baselines3's `predict` (`tpacc_gym.control.policy.Policy`).

ACC and TPACC evaluate the very core functions that simulated ACC and TPACC vehicles use
(`core.acc_tpacc.acc_accelerations` / `tpacc_accelerations`, numba loops over the batch) on the
observation multiplied back to SI units; driving every automated vehicle through the
external-control path they give states identical to simulated vehicles (tests/agents).

Two sets of limits, kept apart:
- the law's own clip [-law_b_max, law_a_max] m/s²: what the law itself may ask for (IDM: its
  maximum acceleration `a` and b_max; ACC / TPACC: their parameters' a_max, b_max);
- the action contract [-b_max, a_max] of `ACTION_LIMITS` (`ExternalParams()`, 3 / 3 m/s²): the
  linear map between actions in [-1, 1] and accelerations that every reader of an action uses
  (`control.policy.PolicyController`, the env). Actions are always built with these, so that a
  reader gets back the law's (clipped) acceleration (tests/agents/test_round_trip.py).
"""

from __future__ import annotations

import numpy as np

from tpacc_gym.control import observation as obs_layout
from tpacc_gym.control.policy import DEFAULT_LAYOUT, accel_to_action, expected_shape
from tpacc_gym.core.acc_tpacc import acc_accelerations, tpacc_accelerations
from tpacc_gym.core.params import ACCParams, ExternalParams, TPACCParams, check_group, check_number

# The action contract: actions in [-1, 1] <-> accelerations in [-b_max, a_max] m/s², the limits
# PolicyController and the env map actions back with (ExternalParams defaults, 3 / 3 m/s²).
ACTION_LIMITS = ExternalParams()

_NAMES = obs_layout.feature_names(*DEFAULT_LAYOUT)
_SCALES = {f[0]: f[2] for f in obs_layout.layout(DEFAULT_LAYOUT[0])}
_GAP, _V, _VL, _VS = (_NAMES.index(n) for n in ("gap", "v", "v_leader", "v_safe"))


def _rows(observation) -> tuple[np.ndarray, bool]:
    """Observations (K, F) float64 and whether they came batched, from (K, F) or (F,)."""
    obs = np.asarray(observation, np.float64)
    batched = obs.ndim == 2
    obs = obs.reshape(-1, obs.shape[-1]) if obs.ndim else obs
    if obs.ndim != 2 or obs.shape[1:] != expected_shape():
        raise ValueError(f"observation must have shape (K, {expected_shape()[0]}) or "
                         f"{expected_shape()} (layout {list(_NAMES)}), got "
                         f"{np.shape(observation)}")
    return obs, batched


def _si(observation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """(gap m, v m/s, v_leader m/s, v_safe m/s, batched) of observations (K, F) or (F,)."""
    obs, batched = _rows(observation)
    return (obs[:, _GAP] * _SCALES["gap"], obs[:, _V] * _SCALES["v"],
            obs[:, _VL] * _SCALES["v_leader"], obs[:, _VS] * _SCALES["v_safe"], batched)


class _LawPolicy:
    """A car-following law as a policy: predict -> actions (K, 1) float64 in [-1, 1].

    law_a_max, law_b_max (m/s²): the law's own clip, accelerations in [-law_b_max, law_a_max];
    limits (`ExternalParams`, default `ACTION_LIMITS`): the action contract the clipped
    acceleration is mapped with (the readers' [-limits.b_max, limits.a_max])."""

    name = "law"

    def __init__(self, law_a_max: float, law_b_max: float, limits: ExternalParams | None = None):
        own = type(self).__name__
        check_number(own, "law_a_max", law_a_max, 0.0, 10.0, low_open=True)
        check_number(own, "law_b_max", law_b_max, 0.0, 10.0, low_open=True)
        self.limits = ACTION_LIMITS if limits is None else limits
        check_group(own, "limits", self.limits, ExternalParams)
        self.law_a_max, self.law_b_max = float(law_a_max), float(law_b_max)

    def accelerations(self, gap, v, v_leader, v_safe=None) -> np.ndarray:
        """The law's unclipped accelerations (m/s²) for gap (m), v, v_leader (m/s) arrays and
        v_safe (m/s, the safe speed (A7) that caps the next speed; only laws that read it
        need it)."""
        raise NotImplementedError

    def law_accelerations(self, gap, v, v_leader, v_safe=None) -> np.ndarray:
        """The law's accelerations (m/s²) clipped to its own [-law_b_max, law_a_max]."""
        return np.clip(self.accelerations(gap, v, v_leader, v_safe), -self.law_b_max,
                       self.law_a_max)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """Actions (K, 1) for observations (K, F) ((1,) for one (F,) observation) and state:
        the law's clipped acceleration on the action contract's map (clipped to [-1, 1] where
        the law may ask for more than the contract allows)."""
        gap, v, v_l, v_safe, batched = _si(observation)
        a = self.law_accelerations(gap, v, v_l, v_safe)
        actions = accel_to_action(a, self.limits.a_max, self.limits.b_max)
        actions = np.clip(actions, -1.0, 1.0).reshape(-1, 1)
        return (actions if batched else actions[0]), state

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class ACCPolicy(_LawPolicy):
    """Classical ACC (C1) with `params` (the paper's by default): accelerations clipped to the
    parameters' [-b_max, a_max] (C2), actions on the contract `limits` (default
    `ACTION_LIMITS`)."""

    native_model = "acc"

    def __init__(self, params: ACCParams | None = None, name: str | None = None,
                 limits: ExternalParams | None = None):
        self.params = ACCParams() if params is None else params
        check_group("ACCPolicy", "params", self.params, ACCParams)
        super().__init__(self.params.a_max, self.params.b_max, limits)
        p = self.params
        self.name = name or f"ACC (K2 = {p.k2:g}, tau_d = {p.tau_d:g} s)"

    def accelerations(self, gap, v, v_leader, v_safe=None) -> np.ndarray:
        p = self.params
        return acc_accelerations(gap, v, v_leader, p.k1, p.k2, p.tau_d, np.empty(gap.shape[0]))


class TPACCPolicy(_LawPolicy):
    """TPACC (C4) with `params` (the paper's by default): accelerations clipped to the
    parameters' [-b_max, a_max] (C2), actions on the contract `limits`."""

    native_model = "tpacc"

    def __init__(self, params: TPACCParams | None = None, name: str | None = None,
                 limits: ExternalParams | None = None):
        self.params = TPACCParams() if params is None else params
        check_group("TPACCPolicy", "params", self.params, TPACCParams)
        super().__init__(self.params.a_max, self.params.b_max, limits)
        p = self.params
        self.name = name or f"TPACC (K_dv = {p.k_dv:g}, K2 = {p.k2:g})"

    def accelerations(self, gap, v, v_leader, v_safe=None) -> np.ndarray:
        p = self.params
        return tpacc_accelerations(gap, v, v_leader, p.k1, p.k2, p.k_dv, p.tau_p, p.tau_g,
                                   np.empty(gap.shape[0]))


class IDMPolicy(_LawPolicy):
    """The Intelligent Driver Model (Treiber, Hennecke, Helbing 2000):
    a = a_max [1 − (v/v0)^δ − (s*/s)²], s* = s0 + max(0, v T + v (v − v_ℓ) / (2 √(a_max b))).

    Units m, m/s, s, m/s². The observation's gap g is net of the core's vehicle length d =
    7.5 m, which already holds the mean standing gap, so IDM's bumper gap is s = g + s0: a
    vehicle standing at g = 0 is at IDM's jam distance. The law's own clip is [-b_max, a]:
    IDM never asks for more than its maximum acceleration a (m/s²), and braking beyond b_max
    (3 m/s²) is clipped; the core's safe speed then caps what is left. Actions use the action
    contract `limits` (default `ACTION_LIMITS`, 3 / 3 m/s²), not [-b_max, a].
    """

    native_model = None

    def __init__(self, v0: float = 33.33, time_headway: float = 1.5, a: float = 1.0,
                 b: float = 1.5, s0: float = 2.0, delta: float = 4.0, b_max: float = 3.0,
                 name: str | None = None, limits: ExternalParams | None = None):
        for field, value, hi in (("v0", v0, 60.0), ("time_headway", time_headway, 10.0),
                                 ("a", a, 10.0), ("b", b, 10.0), ("delta", delta, 10.0)):
            check_number("IDMPolicy", field, value, 0.0, hi, low_open=True)
        check_number("IDMPolicy", "s0", s0, 0.0, 20.0)
        super().__init__(a, b_max, limits)
        self.v0, self.time_headway = float(v0), float(time_headway)
        self.a, self.b = float(a), float(b)
        self.s0, self.delta = float(s0), float(delta)
        self.name = name or f"IDM (T = {time_headway:g} s, a = {a:g}, b = {b:g})"

    def accelerations(self, gap, v, v_leader, v_safe=None) -> np.ndarray:
        s = np.maximum(gap + self.s0, 0.01)
        s_star = self.s0 + np.maximum(0.0, v * self.time_headway + v * (v - v_leader)
                                      / (2.0 * np.sqrt(self.a * self.b)))
        return self.a * (1.0 - (v / self.v0) ** self.delta - (s_star / s) ** 2)


class SafeSpeedPolicy(_LawPolicy):
    """Ask for just under the safe speed: a = (v_s − v − margin) / τ, clipped to [−b_max, a_max],
    with v_s the safe speed (A7) that caps the next speed (the observation's `v_safe`), τ = 1 s.

    Lineage: Gipps (1981, "A behavioural car-following model for computer simulation", Transp.
    Res. B 15) drives at the largest speed from which it can still stop behind its leader;
    Krauss (1998, the default car-following model of SUMO) does the same with a random
    "dawdling" term σ, which this law leaves out. Here the safe speed is the KK model's own
    (A7)–(A11), so the law rides just below the core's cap and is never capped by it: the
    margin (m/s, [0.01, 10]) keeps the request below v_s after the 0.01 m/s² grid. Units m/s,
    m/s²; a_max, b_max: the law's own clip (default 3 / 3 m/s²); actions on the contract
    `limits` (default `ACTION_LIMITS`)."""

    native_model = None

    def __init__(self, margin: float = 0.05, a_max: float = 3.0, b_max: float = 3.0,
                 name: str | None = None, limits: ExternalParams | None = None):
        check_number("SafeSpeedPolicy", "margin", margin, 0.01, 10.0)
        super().__init__(a_max, b_max, limits)
        self.margin = float(margin)
        self.name = name or f"safe speed (margin {margin:g} m/s)"

    def accelerations(self, gap, v, v_leader, v_safe=None) -> np.ndarray:
        """(v_s − v − margin) / 1 s (m/s²), unclipped; v_safe (m/s) is required."""
        if v_safe is None:
            raise ValueError("SafeSpeedPolicy.accelerations needs v_safe (m/s), the safe "
                             "speed (A7) of each row")
        return np.asarray(v_safe, np.float64) - v - self.margin


class ConstantPolicy(_LawPolicy):
    """The same request `accel` (m/s², within the contract's [-limits.b_max, limits.a_max]) for
    every row, whatever the traffic: with accel = limits.a_max ("floor-it", action +1) the
    core's safety layer (safe speed (C3), v_free) alone does the car-following."""

    native_model = None

    def __init__(self, accel: float, name: str | None = None,
                 limits: ExternalParams | None = None):
        limits = ACTION_LIMITS if limits is None else limits
        check_group("ConstantPolicy", "limits", limits, ExternalParams)
        check_number("ConstantPolicy", "accel", accel, -limits.b_max, limits.a_max)
        super().__init__(limits.a_max, limits.b_max, limits)
        self.accel = float(accel)
        self.name = name or f"constant {accel:g} m/s²"

    def accelerations(self, gap, v, v_leader, v_safe=None) -> np.ndarray:
        return np.full(np.shape(gap), self.accel)
