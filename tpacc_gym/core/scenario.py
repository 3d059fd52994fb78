"""`Scenario`: the frozen, validated description of one on-ramp bottleneck experiment."""

from __future__ import annotations

import dataclasses
import math

from tpacc_gym.core.params import (
    MAX_FLOW_VEH_H,
    KernelParams,
    KKParams,
    RoadParams,
    check_group,
    check_number,
    kernel_params,
    strict_fields,
)

# Time the warm-up adds to the free-flow crossing time of the road (MODEL_SPEC.md 3.4), s.
WARMUP_MARGIN_S = 300.0


@strict_fields
@dataclasses.dataclass(frozen=True)
class Scenario:
    """Flows, model parameters and road of one experiment (defaults: the seed paper's).

    q_in, q_on: inflows of the main road and of the on-ramp, veh/h, each in [0, 3600].
    kk: human-driver parameters (`KKParams`); road: geometry (`RoadParams`).
    warmup: s of q_in-only traffic before q_on is switched on and observation starts;
        None means L / v_free + 300 s (800 s on the paper's road).
    """

    q_in: float = 2000.0
    q_on: float = 320.0
    kk: KKParams = dataclasses.field(default_factory=KKParams)
    road: RoadParams = dataclasses.field(default_factory=RoadParams)
    warmup: float | None = None

    def __post_init__(self):
        check_number("Scenario", "q_in", self.q_in, 0.0, MAX_FLOW_VEH_H)
        check_number("Scenario", "q_on", self.q_on, 0.0, MAX_FLOW_VEH_H)
        check_group("Scenario", "kk", self.kk, KKParams)
        check_group("Scenario", "road", self.road, RoadParams)
        if self.warmup is not None:
            check_number("Scenario", "warmup", self.warmup, 0.0, 86400.0)

    @property
    def q_sum(self) -> float:
        """Total demand q_in + q_on, veh/h."""
        return self.q_in + self.q_on

    @property
    def warmup_steps(self) -> int:
        """Number of 1-s warm-up steps (docs/model.md, "Boundaries and time")."""
        if self.warmup is not None:
            return int(math.ceil(self.warmup))
        return int(math.ceil(self.road.length / self.kk.v_free + WARMUP_MARGIN_S))

    def kernel_params(self) -> KernelParams:
        """The kernels' integer parameters for this scenario."""
        return kernel_params(self.kk, self.road, self.q_in, self.q_on, self.warmup_steps)
