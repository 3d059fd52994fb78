"""Observables of a run: detector series, speed maps, breakdown detection and P(B) statistics.

Pure numpy (no matplotlib); see docs/model.md#observables "Observables".
"""

from tpacc_gym.metrics.breakdown import (
    DEFAULT_CRITERION,
    BreakdownCriterion,
    detect_breakdown,
    detect_breakdowns,
)
from tpacc_gym.metrics.detectors import detector_series, speed_map
from tpacc_gym.metrics.probability import (
    Interval,
    LogisticFit,
    fit_logistic,
    proportion_interval,
    q_p_interval,
    wilson_interval,
)
from tpacc_gym.metrics.string_stability import (
    StringStabilityReport,
    continuous_acc_gain,
    linear_gain,
    string_stability,
)

__all__ = [
    "DEFAULT_CRITERION",
    "BreakdownCriterion",
    "Interval",
    "LogisticFit",
    "proportion_interval",
    "q_p_interval",
    "detect_breakdown",
    "detect_breakdowns",
    "detector_series",
    "fit_logistic",
    "speed_map",
    "StringStabilityReport",
    "continuous_acc_gain",
    "linear_gain",
    "string_stability",
    "wilson_interval",
]
