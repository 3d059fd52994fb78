"""tpacc-gym: car-following control in Kerner's three-phase traffic.

Public API: `Scenario` (with `KKParams`, `RoadParams`, `ACCParams`, `TPACCParams`,
`ExternalParams`), `simulate`, `breakdown_probability`. Importing the package registers the envs:
`gym.make("TPACC-OnRamp-v0")` after `import tpacc_gym`, or `gym.make("tpacc_gym:TPACC-OnRamp-v0")`
with nothing imported (gymnasium imports the package itself, also in spawned workers).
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

__version__ = "0.2.0"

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

# Registers TPACC-OnRamp-v0 and TPACC-HighwayMerge-v0 with gymnasium, like highway-env does on its
# import (idempotent; loads gymnasium, not the env modules).
from tpacc_gym.registration import register as _register_envs  # noqa: E402

_register_envs()

# Under rl-zoo3 (`python -m rl_zoo3.train ... --gym-packages tpacc_gym`): read the project's
# hyperparameters for TPACC-OnRamp-v0 (tpacc_gym/zoo.py; does nothing without rl_zoo3).
from tpacc_gym.zoo import install as _install_zoo_hook  # noqa: E402

_install_zoo_hook()
