"""tpacc-gym: car-following control in Kerner's three-phase traffic.

Public API: `Scenario` (with `KKParams`, `RoadParams`, `ACCParams`, `TPACCParams`,
`ExternalParams`), `simulate`, `breakdown_probability`.
"""

from tpacc_gym.core.params import ACCParams, ExternalParams, KKParams, RoadParams, TPACCParams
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
    "ACCParams",
    "BreakdownEstimate",
    "ExternalParams",
    "KKParams",
    "RoadParams",
    "Scenario",
    "SimResult",
    "TPACCParams",
    "VehicleCounts",
    "breakdown_probability",
    "simulate",
    "__version__",
]

from tpacc_gym._gym_hook import install as _install_env_registration  # noqa: E402

_install_env_registration()
