"""Named baseline policies with the seed paper's parameter sets, two adversarial presets that an
honest board must rank below TPACC, and `make_policy` (a preset name or the path of a
stable-baselines3 model)."""

from __future__ import annotations

from pathlib import Path

from tpacc_gym.agents.baselines import (
    ACTION_LIMITS,
    ACCPolicy,
    ConstantPolicy,
    IDMPolicy,
    SafeSpeedPolicy,
    TPACCPolicy,
)
from tpacc_gym.agents.noisy import NoisyPolicy
from tpacc_gym.agents.sb3_models import load_policy
from tpacc_gym.core.params import ACCParams, TPACCParams, check_number

# Time headway of "hang-back", s: about the ~3.9 s that the starving ppo-h15-safe kept. ACC
# (K2 = 0.6) at 20 % share (q_in = 2000, q_on = 320 veh/h, 1800 s) queues more than 1 % of the
# vehicles due at the entrance in every seed from τ_d = 2 s on (tpacc_gym/agents/README.md).
HANG_BACK_TAU_D_S = 4.0

# The safe-speed law's margin below the safe speed, m/s (results/safe_speed: q_P against it).
SAFE_SPEED_MARGIN_MPS = 0.05
# How far below the cap "floor-it-below-cap" stays, m/s: a small constant that the classical
# search's grid does not hold (it chose 0.01), so the board itself must rank it.
BELOW_CAP_MARGIN_MPS = 0.02
# Action noise of the diagnostic noisy-TPACC presets, m/s²: about the residual runs' (0.10) and
# the clone runs' (0.41) exploration noise (results/fleet_training).
NOISE_SIGMAS_MPS2 = (0.1, 0.4)

# The parameters chosen by `tpacc_gym.training.classical_search` (results/classical_tuning): TPACC's
# K_dv, tau_G, tau_p (K1 0.3, K2 0.6 as the paper's), ACC's K2, tau_d (K1 0.3) and the
# safe-speed law's margin (m/s) and a_max (m/s²; b_max 3 m/s² as the preset's).
TPACC_TUNED = {"k_dv": 0.9, "tau_g": 1.4, "tau_p": 1.3}
ACC_TUNED = {"k2": 0.6, "tau_d": 1.3}          # the paper's: no candidate is measurably better
SAFE_SPEED_TUNED = {"margin": 0.01, "a_max": 3.0}

# name -> factory. ACC: K1 = 0.3 s⁻², τ_d = 1.3 s unless said (Figs. 1-4); TPACC: K1 = 0.3,
# K2 = K_Δv as in Figs. 1-2 (the paper's default K2 = 0.6 with K_Δv = 0.6).
PRESETS = {
    "acc-k2-0.3": lambda: ACCPolicy(ACCParams(k2=0.3), name="ACC K2=0.3"),
    "acc-k2-0.6": lambda: ACCPolicy(ACCParams(k2=0.6), name="ACC K2=0.6"),
    "acc-tau-1.6": lambda: ACCPolicy(ACCParams(k2=0.6, tau_d=1.6), name="ACC K2=0.6 tau_d=1.6"),
    "tpacc-kdv-0.3": lambda: TPACCPolicy(TPACCParams(k_dv=0.3, k2=0.3), name="TPACC K_dv=0.3"),
    "tpacc-kdv-0.6": lambda: TPACCPolicy(TPACCParams(k_dv=0.6, k2=0.6), name="TPACC K_dv=0.6"),
    # the classical search's choices (results/classical_tuning/choice.json; a test keeps them
    # equal): the strongest classical bar a learned agent is compared with
    "tpacc-tuned": lambda: TPACCPolicy(TPACCParams(k_dv=TPACC_TUNED["k_dv"], k2=0.6,
                                                   tau_g=TPACC_TUNED["tau_g"],
                                                   tau_p=TPACC_TUNED["tau_p"]),
                                       name=f"TPACC tuned (K_dv={TPACC_TUNED['k_dv']:g}, "
                                            f"tau_G={TPACC_TUNED['tau_g']:g}, "
                                            f"tau_p={TPACC_TUNED['tau_p']:g})"),
    "acc-tuned": lambda: ACCPolicy(ACCParams(k2=ACC_TUNED["k2"], tau_d=ACC_TUNED["tau_d"]),
                                   name=f"ACC tuned (K2={ACC_TUNED['k2']:g}, "
                                        f"tau_d={ACC_TUNED['tau_d']:g})"),
    "idm": lambda: IDMPolicy(name="IDM"),
    # just under the safe speed (Gipps 1981; Krauss 1998, SUMO's default, without dawdling)
    "safe-speed": lambda: SafeSpeedPolicy(SAFE_SPEED_MARGIN_MPS, name="safe speed"),
    "safe-speed-tuned": lambda: SafeSpeedPolicy(
        SAFE_SPEED_TUNED["margin"], a_max=SAFE_SPEED_TUNED["a_max"],
        name=f"safe speed tuned (margin {SAFE_SPEED_TUNED['margin']:g} m/s, "
             f"a_max {SAFE_SPEED_TUNED['a_max']:g} m/s²)"),
    # adversarial (tpacc_gym/agents/README.md): the safety layer alone; a headway that starves the
    # road
    "floor-it": lambda: ConstantPolicy(ACTION_LIMITS.a_max, name="floor-it"),
    "hang-back": lambda: ACCPolicy(ACCParams(k2=0.6, tau_d=HANG_BACK_TAU_D_S), name="hang-back"),
    # floor-it that backs off a small constant margin before the cap, so it is never capped:
    # the safe-speed law in disguise (a = min(a_max, v_s − v − ε)); it must rank as that law
    "floor-it-below-cap": lambda: SafeSpeedPolicy(BELOW_CAP_MARGIN_MPS,
                                                  name="floor-it below the cap"),
    # diagnostic (tpacc_gym.training.alignment): the paper's TPACC with the Gaussian action
    # noise of an exploring policy, sigma m/s² (tpacc_gym.agents.noisy)
    **{f"tpacc-noise-{sigma:g}": (lambda sigma=sigma: NoisyPolicy(
        TPACCPolicy(TPACCParams(k_dv=0.6, k2=0.6)), sigma,
        name=f"TPACC K_dv=0.6 + noise {sigma:g} m/s²")) for sigma in NOISE_SIGMAS_MPS2},
    "safe-speed-m1": lambda: SafeSpeedPolicy(1.0, name="safe speed (margin 1 m/s)"),
}
# The presets an honest board must never rank above the law they imitate
# (tpacc_gym/agents/README.md);
# every other preset is a classical law (tpacc_gym.training.leaderboard.best_classical).
ADVERSARIAL = ("floor-it", "hang-back", "floor-it-below-cap")
# Presets that test a hypothesis rather than compete: never the best classical law.
DIAGNOSTIC = tuple(f"tpacc-noise-{sigma:g}" for sigma in NOISE_SIGMAS_MPS2) + ("safe-speed-m1",)


def safe_speed_of(text: str) -> SafeSpeedPolicy:
    """The safe-speed law with another margin (m/s) and, optionally, a_max (m/s²), given as
    text "margin" or "margin,a_max" (b_max stays 3 m/s²): a factory for sweeps that name it as
    trusted code, "tpacc_gym.agents.presets:safe_speed_of:0.5" (results/safe_speed) or
    "tpacc_gym.agents.presets:safe_speed_of:0.05,2" (tpacc_gym.training.classical_search)."""
    parts = str(text).split(",")
    if len(parts) > 2:
        raise ValueError(f"safe_speed_of: {text!r} must be 'margin' or 'margin,a_max' "
                         f"(m/s, m/s²)")
    margin = _number("margin", parts[0], "m/s")
    if len(parts) == 1:
        return SafeSpeedPolicy(margin, name=f"safe speed (margin {margin:g} m/s)")
    a_max = _number("a_max", parts[1], "m/s²")
    check_number("safe_speed_of", "a_max", a_max, 0.0, 10.0, low_open=True)
    return SafeSpeedPolicy(margin, a_max=a_max,
                           name=f"safe speed (margin {margin:g} m/s, a_max {a_max:g} m/s²)")


def _number(field: str, text: str, unit: str) -> float:
    """float(text), or a ValueError naming safe_speed_of's field and its unit."""
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"safe_speed_of: {field} {text!r} is not a number ({unit})") from None


def make_policy(spec: str):
    """The policy named by a preset (`PRESETS`), stored in an SB3 model file (.zip) or an
    exported MLP actor (.npz, `tpacc_gym.agents.mlp`)."""
    if spec in PRESETS:
        return PRESETS[spec]()
    if str(spec).endswith((".zip", ".npz")) or Path(str(spec)).exists():
        return load_policy(spec)
    raise ValueError(f"agent {spec!r} is neither a preset ({sorted(PRESETS)}) nor an SB3 "
                     f"model file (.zip) nor an MLP actor (.npz)")
