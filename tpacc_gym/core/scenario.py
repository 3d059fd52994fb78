"""`Scenario`: the frozen, validated description of one on-ramp bottleneck experiment."""

from __future__ import annotations

import dataclasses
import math

from tpacc_gym.core.params import (
    MAX_FLOW_VEH_H,
    ACCParams,
    ExternalParams,
    KernelParams,
    KKParams,
    RoadParams,
    TPACCParams,
    check_group,
    check_number,
    kernel_params,
    strict_fields,
)
from tpacc_gym.core.state import AV_MODELS

# Time the warm-up adds to the free-flow crossing time of the road (docs/model.md#boundaries), s.
WARMUP_MARGIN_S = 300.0


@strict_fields
@dataclasses.dataclass(frozen=True)
class Scenario:
    """Flows, model parameters and road of one experiment (defaults: the seed paper's).

    q_in, q_on: inflows of the main road and of the on-ramp, veh/h, each in [0, 3600].
    av_share: share of automated vehicles in both inflows, [0, 1] (docs/model.md#boundaries: each
        entering vehicle is automated with this probability, independently);
        av_share_in / av_share_on override it for one inflow (None: av_share), so
        Scenario(av_share=0.5, av_share_in=0.2) has 0.2 on the main road and 0.5 on the ramp
        (`share_in`, `share_on`); with both overrides given av_share must be 0.
    av_model: what automated vehicles are: "acc" (docs/model.md#classical-acc), "tpacc"
        (#tpacc) or "external" (#external-vehicles: driven through the external-control
        interface, e.g. by one policy).
    acc, tpacc, external: their parameters (`ACCParams`, `TPACCParams`, `ExternalParams`).
    kk: human-driver parameters (`KKParams`); road: geometry (`RoadParams`).
    warmup: s of q_in-only traffic before q_on is switched on and observation starts;
        None means L / v_free + 300 s (800 s on the paper's road).
    """

    q_in: float = 2000.0
    q_on: float = 320.0
    av_share: float = 0.0
    av_share_in: float | None = None
    av_share_on: float | None = None
    av_model: str = "tpacc"
    acc: ACCParams = dataclasses.field(default_factory=ACCParams)
    tpacc: TPACCParams = dataclasses.field(default_factory=TPACCParams)
    external: ExternalParams = dataclasses.field(default_factory=ExternalParams)
    kk: KKParams = dataclasses.field(default_factory=KKParams)
    road: RoadParams = dataclasses.field(default_factory=RoadParams)
    warmup: float | None = None

    def __post_init__(self):
        check_number("Scenario", "q_in", self.q_in, 0.0, MAX_FLOW_VEH_H)
        check_number("Scenario", "q_on", self.q_on, 0.0, MAX_FLOW_VEH_H)
        check_number("Scenario", "av_share", self.av_share, 0.0, 1.0)
        for name in ("av_share_in", "av_share_on"):
            if getattr(self, name) is not None:
                check_number("Scenario", name, getattr(self, name), 0.0, 1.0)
        if None not in (self.av_share_in, self.av_share_on) and self.av_share != 0.0:
            raise ValueError(f"Scenario: av_share = {self.av_share!r} would apply to no inflow: "
                             f"av_share_in = {self.av_share_in!r} and av_share_on = "
                             f"{self.av_share_on!r} override it for both; drop av_share")
        if not isinstance(self.av_model, str) or self.av_model not in AV_MODELS:
            raise ValueError(f"Scenario.av_model = {self.av_model!r} is not one of "
                             f"{sorted(AV_MODELS)}")
        check_group("Scenario", "acc", self.acc, ACCParams)
        check_group("Scenario", "tpacc", self.tpacc, TPACCParams)
        check_group("Scenario", "external", self.external, ExternalParams)
        check_group("Scenario", "kk", self.kk, KKParams)
        check_group("Scenario", "road", self.road, RoadParams)
        if self.warmup is not None:
            check_number("Scenario", "warmup", self.warmup, 0.0, 86400.0)

    @property
    def share_in(self) -> float:
        """Automated share of the main-road inflow."""
        return self.av_share if self.av_share_in is None else self.av_share_in

    @property
    def share_on(self) -> float:
        """Automated share of the on-ramp inflow."""
        return self.av_share if self.av_share_on is None else self.av_share_on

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
        return kernel_params(self.kk, self.road, self.q_in, self.q_on, self.warmup_steps,
                             share_in=self.share_in, share_on=self.share_on,
                             av_type=AV_MODELS[self.av_model], acc=self.acc, tpacc=self.tpacc,
                             external=self.external)
