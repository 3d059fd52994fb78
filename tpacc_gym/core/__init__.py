"""The physics of tpacc-gym (numpy + numba): KK human drivers, the on-ramp, ACC and TPACC
vehicles, the road's boundaries, the noise streams, the batch runner and the plain reference
(docs/model.md). Externally controlled vehicles are part of the physics (their requests go
through (C2)-(C3)); what drives them is the control layer above (`tpacc_gym.control`).

Imports nothing above itself, nor gymnasium, matplotlib or torch (tests/test_imports.py).
"""

from tpacc_gym.core.params import ACCParams, ExternalParams, KKParams, RoadParams, TPACCParams
from tpacc_gym.core.scenario import Scenario

__all__ = ["ACCParams", "ExternalParams", "KKParams", "RoadParams", "Scenario", "TPACCParams"]
