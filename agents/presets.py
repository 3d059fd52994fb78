"""Named baseline policies with the seed paper's parameter sets, and `make_policy` (a preset
name or the path of a stable-baselines3 model)."""

from __future__ import annotations

from pathlib import Path

from agents.baselines import ACCPolicy, IDMPolicy, TPACCPolicy
from agents.sb3_models import load_policy
from tpacc_gym.core.params import ACCParams, TPACCParams

# name -> factory. ACC: K1 = 0.3 s⁻², τ_d = 1.3 s unless said (Figs. 1-4); TPACC: K1 = 0.3,
# K2 = K_Δv as in Figs. 1-2 (the paper's default K2 = 0.6 with K_Δv = 0.6).
PRESETS = {
    "acc-k2-0.3": lambda: ACCPolicy(ACCParams(k2=0.3), name="ACC K2=0.3"),
    "acc-k2-0.6": lambda: ACCPolicy(ACCParams(k2=0.6), name="ACC K2=0.6"),
    "acc-tau-1.6": lambda: ACCPolicy(ACCParams(k2=0.6, tau_d=1.6), name="ACC K2=0.6 tau_d=1.6"),
    "tpacc-kdv-0.3": lambda: TPACCPolicy(TPACCParams(k_dv=0.3, k2=0.3), name="TPACC K_dv=0.3"),
    "tpacc-kdv-0.6": lambda: TPACCPolicy(TPACCParams(k_dv=0.6, k2=0.6), name="TPACC K_dv=0.6"),
    "idm": lambda: IDMPolicy(name="IDM"),
}


def make_policy(spec: str):
    """The policy named by a preset (`PRESETS`) or stored in an SB3 model file (.zip)."""
    if spec in PRESETS:
        return PRESETS[spec]()
    if str(spec).endswith(".zip") or Path(str(spec)).exists():
        return load_policy(spec)
    raise ValueError(f"agent {spec!r} is neither a preset ({sorted(PRESETS)}) nor an SB3 "
                     f"model file (.zip)")
