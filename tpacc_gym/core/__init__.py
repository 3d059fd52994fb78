"""Pure numerics of tpacc-gym: KK human drivers on a road with an on-ramp (numpy + numba).

Imports nothing of gymnasium, matplotlib or torch.
"""

from tpacc_gym.core.params import KKParams, RoadParams
from tpacc_gym.core.scenario import Scenario

__all__ = ["KKParams", "RoadParams", "Scenario"]
