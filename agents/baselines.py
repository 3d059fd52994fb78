"""Baseline policies: classical ACC, TPACC and the Intelligent Driver Model, batched, with
stable-baselines3's `predict` (`tpacc_gym.control.policy.Policy`).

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
_GAP, _V, _VL = (_NAMES.index(n) for n in ("gap", "v", "v_leader"))


def _si(observation) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """(gap m, v m/s, v_leader m/s, batched) of observations (K, F) or (F,)."""
    obs = np.asarray(observation, np.float64)
    batched = obs.ndim == 2
    obs = obs.reshape(-1, obs.shape[-1]) if obs.ndim else obs
    if obs.ndim != 2 or obs.shape[1:] != expected_shape():
        raise ValueError(f"observation must have shape (K, {expected_shape()[0]}) or "
                         f"{expected_shape()} (layout {list(_NAMES)}), got "
                         f"{np.shape(observation)}")
    return (obs[:, _GAP] * _SCALES["gap"], obs[:, _V] * _SCALES["v"],
            obs[:, _VL] * _SCALES["v_leader"], batched)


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

    def accelerations(self, gap, v, v_leader) -> np.ndarray:
        """The law's unclipped accelerations (m/s²) for gap (m), v, v_leader (m/s) arrays."""
        raise NotImplementedError

    def law_accelerations(self, gap, v, v_leader) -> np.ndarray:
        """The law's accelerations (m/s²) clipped to its own [-law_b_max, law_a_max]."""
        return np.clip(self.accelerations(gap, v, v_leader), -self.law_b_max, self.law_a_max)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """Actions (K, 1) for observations (K, F) ((1,) for one (F,) observation) and state:
        the law's clipped acceleration on the action contract's map (clipped to [-1, 1] where
        the law may ask for more than the contract allows)."""
        gap, v, v_l, batched = _si(observation)
        a = self.law_accelerations(gap, v, v_l)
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

    def accelerations(self, gap, v, v_leader) -> np.ndarray:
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

    def accelerations(self, gap, v, v_leader) -> np.ndarray:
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

    def accelerations(self, gap, v, v_leader) -> np.ndarray:
        s = np.maximum(gap + self.s0, 0.01)
        s_star = self.s0 + np.maximum(0.0, v * self.time_headway + v * (v - v_leader)
                                      / (2.0 * np.sqrt(self.a * self.b)))
        return self.a * (1.0 - (v / self.v0) ** self.delta - (s_star / s) ** 2)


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

    def accelerations(self, gap, v, v_leader) -> np.ndarray:
        return np.full(np.shape(gap), self.accel)
