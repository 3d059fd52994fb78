"""Pure numerics of tpacc-gym: KK human drivers on a road with an on-ramp (numpy + numba).

Imports nothing of gymnasium, matplotlib or torch.
"""

from tpacc_gym.core.params import ACCParams, ExternalParams, KKParams, RoadParams, TPACCParams
from tpacc_gym.core.scenario import Scenario

__all__ = ["ACCParams", "ExternalParams", "KKParams", "RoadParams", "Scenario", "TPACCParams"]
