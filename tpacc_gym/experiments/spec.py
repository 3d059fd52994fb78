"""What a P(B) sweep is: curves of scenarios along one flow axis, runs, T_ob, seed, criterion.

A `SweepSpec` is plain data: it is written next to the results (`spec.json`) so that a sweep is
resumed only with the very spec that started it, and every realisation's seed is derived from
the scenario and its index (`scenario_seed`), never from the order of execution.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

from tpacc_gym.agents.specs import canonical_policy
from tpacc_gym.core.params import (
    ACCParams,
    ExternalParams,
    KKParams,
    RoadParams,
    TPACCParams,
    check_group,
    check_number,
    strict_fields,
)
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.metrics.breakdown import DEFAULT_CRITERION, BreakdownCriterion

AXES = ("q_on", "q_in")
GROUPS = {"kk": KKParams, "road": RoadParams, "acc": ACCParams, "tpacc": TPACCParams,
          "external": ExternalParams}


@strict_fields
@dataclasses.dataclass(frozen=True)
class Curve:
    """One P(B)(q_sum) curve: `base` with `axis` ("q_on" or "q_in") set to each of `flows`.

    policy: for av_model = "external", the policy that drives the automated vehicles: an agents
    preset name ("idm") or a model file (.zip, .npz); "agents:make_policy:X" (the old
    spelling) and "tpacc_gym.agents:make_policy:X" are the same as "X".
    Python code ("module:function:argument") runs only if the sweep is started with that
    "module:function" trusted (`run_sweep(trusted_code=...)`, `--trust-code`): a spec file is
    data and never names code by itself (`tpacc_gym.agents.specs.resolve_policy`).
    """

    label: str
    base: Scenario
    axis: str
    flows: tuple[float, ...]
    policy: str | None = None

    def __post_init__(self):
        if not isinstance(self.label, str) or not self.label:
            raise ValueError(f"Curve.label = {self.label!r} must be a non-empty string")
        check_group("Curve", "base", self.base, Scenario)
        if self.axis not in AXES:
            raise ValueError(f"Curve.axis = {self.axis!r} is not one of {list(AXES)}")
        flows = tuple(self.flows)
        if not flows:
            raise ValueError(f"Curve {self.label!r}: flows is empty; give at least one flow "
                             f"in [0, 3600] veh/h")
        for i, q in enumerate(flows):
            check_number(f"Curve {self.label!r}", f"flows[{i}]", q, 0.0, 3600.0)
        object.__setattr__(self, "flows", tuple(float(q) for q in flows))
        external = self.base.av_model == "external"
        if external and max(self.base.share_in, self.base.share_on) and self.policy is None:
            raise ValueError(f"Curve {self.label!r}: av_model = 'external' needs a policy to "
                             f"drive the vehicles (an agents preset such as 'idm' or a model "
                             f"file)")
        object.__setattr__(self, "policy", canonical_policy(self.policy))   # one spelling
        if self.policy is not None:
            if not external:
                raise ValueError(f"Curve {self.label!r}: a policy drives only av_model = "
                                 f"'external' vehicles, not {self.base.av_model!r}")
            if not isinstance(self.policy, str) or not self.policy.strip():
                raise ValueError(f"Curve {self.label!r}: policy = {self.policy!r} must name an "
                                 f"agents preset (e.g. 'idm') or a model file (.zip, .npz)")

    def scenarios(self) -> list[Scenario]:
        """The curve's scenarios, in the order of `flows`."""
        return [dataclasses.replace(self.base, **{self.axis: q}) for q in self.flows]


@strict_fields
@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """Curves, realisations per flow, T_ob (s), base seed, breakdown criterion, task size."""

    curves: tuple[Curve, ...]
    runs: int = 100
    duration: int = 1800
    seed: int = 0
    criterion: BreakdownCriterion = DEFAULT_CRITERION
    chunk: int = 25

    def __post_init__(self):
        curves = tuple(self.curves)
        if not curves:
            raise ValueError("SweepSpec.curves is empty: give at least one Curve")
        for i, c in enumerate(curves):
            check_group("SweepSpec", f"curves[{i}]", c, Curve)
        labels = [c.label for c in curves]
        if len(set(labels)) != len(labels):
            raise ValueError(f"SweepSpec.curves: labels must be unique, got {labels}")
        object.__setattr__(self, "curves", curves)
        check_number("SweepSpec", "runs", self.runs, 1, 100_000, integer=True)
        # T_ob must hold at least one detector interval (1 min) for P(B) to mean anything
        check_number("SweepSpec", "duration", self.duration, 60, 7 * 24 * 3600, integer=True)
        check_number("SweepSpec", "seed", self.seed, 0, 2**63 - 1, integer=True)
        check_group("SweepSpec", "criterion", self.criterion, BreakdownCriterion)
        check_number("SweepSpec", "chunk", self.chunk, 1, 10_000, integer=True)

    def to_json(self) -> str:
        """Canonical JSON (the identity of a sweep on disk)."""
        return json.dumps(_plain(self), sort_keys=True, indent=1)


def _plain(obj):
    """Dataclasses as dicts, tuples as lists. A field with metadata identity="if_changed" (one
    added after sweeps were stored) is left out while it has its legacy value (the value those
    sweeps ran under, `core.params.switch`), so the JSON, and with it a sweep's identity and its
    scenarios' seeds, is what it was before the field existed."""
    if dataclasses.is_dataclass(obj):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not (f.metadata.get("identity") == "if_changed"
                        and getattr(obj, f.name) == f.metadata.get("legacy", f.default))}
    if isinstance(obj, tuple | list):
        return [_plain(v) for v in obj]
    return obj


def model_identity() -> dict:
    """The default physics as JSON, the human-driver and road groups as a sweep's identity
    writes them (so {} entries for values every stored result ran under): what a cache of
    results measured under the defaults must match (S1's default changed in 0.2)."""
    return {"kk": _plain(KKParams()), "road": _plain(RoadParams())}


def scenario_from_dict(data: dict) -> Scenario:
    """Inverse of the JSON form of a Scenario (nested groups as dicts)."""
    kwargs = {k: (GROUPS[k](**v) if k in GROUPS else v) for k, v in data.items()}
    return Scenario(**kwargs)


SPEC_KEYS = ("curves", "runs", "duration", "seed", "chunk", "criterion")
CURVE_KEYS = ("label", "base", "axis", "flows", "policy")


def spec_from_json(text: str) -> SweepSpec:
    """A SweepSpec from `SweepSpec.to_json()` output; ValueError naming what is wrong (not
    JSON, not an object, a missing or unknown key, a curve that is not an object)."""
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not valid JSON ({exc})") from None
    if not isinstance(d, dict):
        raise ValueError(f"a sweep spec is a JSON object with keys {list(SPEC_KEYS)}, not a "
                         f"{type(d).__name__}")
    missing = [k for k in ("curves",) if k not in d]
    unknown = sorted(set(d) - set(SPEC_KEYS))
    if missing or unknown:
        raise ValueError(f"a sweep spec needs {missing} and may hold only {list(SPEC_KEYS)}"
                         if missing else f"unknown key(s) {unknown}; allowed: {list(SPEC_KEYS)}")
    if not isinstance(d["curves"], list):
        raise ValueError(f"curves = {d['curves']!r} must be a list of curve objects")
    curves = []
    for i, c in enumerate(d.pop("curves")):
        if not isinstance(c, dict) or not {"label", "base", "axis", "flows"} <= set(c) or (
                set(c) - set(CURVE_KEYS)):
            raise ValueError(f"curves[{i}] must be an object with keys label, base, axis, flows "
                             f"(and optionally policy), got {str(c)[:120]}")
        if not isinstance(c["base"], dict) or not isinstance(c["flows"], list):
            raise ValueError(f"curves[{i}]: base must be an object and flows a list")
        curves.append(Curve(label=c["label"], base=scenario_from_dict(c["base"]),
                            axis=c["axis"], flows=tuple(c["flows"]), policy=c.get("policy")))
    criterion = d.pop("criterion", None)
    if criterion is not None and not isinstance(criterion, dict):
        raise ValueError(f"criterion = {criterion!r} must be an object")
    return SweepSpec(curves=tuple(curves), **({} if criterion is None else {
        "criterion": BreakdownCriterion(**criterion)}), **d)


def scenario_seed(base_seed: int, scenario: Scenario) -> int:
    """Seed entropy of a scenario's realisations: a digest of the base seed and every field."""
    text = f"{int(base_seed)}|{json.dumps(_plain(scenario), sort_keys=True)}"
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little")
