"""tpacc-gym: car-following control in Kerner's three-phase traffic.

Public API: `Scenario` (with `KKParams`, `RoadParams`), `simulate`, `breakdown_probability`.
"""

from tpacc_gym.core.params import KKParams, RoadParams
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.simulation import (
    BreakdownEstimate,
    SimResult,
    VehicleCounts,
    breakdown_probability,
    simulate,
)

__version__ = "0.1.0"

__all__ = [
    "BreakdownEstimate",
    "KKParams",
    "RoadParams",
    "Scenario",
    "SimResult",
    "VehicleCounts",
    "breakdown_probability",
    "simulate",
    "__version__",
]
