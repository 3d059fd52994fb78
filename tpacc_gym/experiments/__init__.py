"""P(B) sweeps: curves of scenarios, resumable and exact, on local processes or Ray."""

from tpacc_gym.experiments.spec import Curve, SweepSpec, scenario_seed, spec_from_json
from tpacc_gym.experiments.sweep import SweepResult, run_sweep

__all__ = ["Curve", "SweepResult", "SweepSpec", "run_sweep", "scenario_seed", "spec_from_json"]
