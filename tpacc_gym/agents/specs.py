"""Policy specs: the plain-data names by which sweeps and spec files say what drives their
external vehicles (an agents preset, a model file, or trusted code), checked and resolved here,
in the policies' own package, so that nothing below it imports it by name.

Old spellings keep working: "agents:make_policy:X" (and the new "tpacc_gym.agents:make_policy:X")
is the same as "X", and "agents.<module>:<function>" / "training.<module>:<function>" are read
as "tpacc_gym.agents..." / "tpacc_gym.training..." (`canonical_policy`), so sweep folders,
leaderboard caches and spec files written before the one namespace resume as they were.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

from tpacc_gym.agents.presets import PRESETS, make_policy

PROJECT_FACTORY = "tpacc_gym.agents:make_policy"
LEGACY_FACTORIES = ("agents:make_policy",)       # what older spec files and sweep folders hold
_LEGACY_PACKAGES = ("agents", "training")        # top-level packages before the one namespace
_CODE_SPEC = re.compile(r"^([A-Za-z_][\w.]*):([A-Za-z_]\w*):(.*)$", re.DOTALL)


def canonical_policy(spec):
    """One spelling per policy: the project's factory prefix dropped ("X"), legacy module
    paths moved into tpacc_gym; anything else (and None) unchanged."""
    if not isinstance(spec, str):
        return spec
    for factory in (PROJECT_FACTORY, *LEGACY_FACTORIES):
        if spec.startswith(factory + ":"):
            return spec[len(factory) + 1:]
    match = _CODE_SPEC.match(spec)
    if match is not None and match.group(1).split(".")[0] in _LEGACY_PACKAGES:
        return "tpacc_gym." + spec
    return spec


def canonical_code(code: str) -> str:
    """A trusted "module:function" in the spelling `canonical_policy` gives its specs."""
    return code if code.split(".")[0] not in _LEGACY_PACKAGES else "tpacc_gym." + code


def policy_code(spec: str) -> str | None:
    """The "module:function" that a policy spec names as code, or None when it names an agents
    preset or a model file (or the project's own factory, PROJECT_FACTORY)."""
    spec = canonical_policy(spec)
    match = _CODE_SPEC.match(spec) if isinstance(spec, str) else None
    if match is None:
        return None
    return f"{match.group(1)}:{match.group(2)}"


def check_policy_spec(spec, trusted=(), where: str = "policy") -> None:
    """Raise ValueError unless `spec` is a non-empty string naming an agents preset or a model
    file, or code ("module:function:argument") whose "module:function" is in `trusted`."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"{where} = {spec!r} must name an agents preset (e.g. 'idm') or a "
                         f"model file (.zip, .npz)")
    code = policy_code(spec)
    if code is not None and code not in {canonical_code(c) for c in trusted}:
        raise ValueError(
            f"{where} = {spec!r} names Python code ({code}); a spec file may only name an "
            f"agents preset (e.g. 'idm') or a model file (.zip, .npz). To drive the vehicles "
            f"with your own factory, trust it on the command line: --trust-code {code} (this "
            f"imports and runs it)")


def policy_problem(spec: str) -> str | None:
    """What is wrong with a preset or model-file spec before it is loaded (None if nothing, or
    if it names code): an unknown preset, or a model file that is missing or not .zip/.npz."""
    if policy_code(spec) is not None:
        return None
    name = canonical_policy(spec)
    if name in PRESETS:
        return None
    path = Path(name)
    if path.suffix in (".zip", ".npz"):
        return None if path.is_file() else f"model file {name} does not exist"
    return (f"{name!r} is neither an agents preset ({sorted(PRESETS)}) nor a model file "
            f"(.zip, .npz)")


def resolve_policy(spec: str, trusted=()):
    """The policy a spec names: an agents preset or a model file (`make_policy`), or, only
    when its "module:function" is in `trusted` (the command line's --trust-code),
    function(argument) of "module:function:argument" (imported at call time: that is what
    trusting it means)."""
    check_policy_spec(spec, trusted)
    code = policy_code(spec)
    if code is None:
        return make_policy(canonical_policy(spec))
    module, function = code.split(":")
    factory = getattr(importlib.import_module(module), function, None)
    if factory is None:
        raise ValueError(f"policy spec {spec!r}: {module} has no {function}")
    return factory(canonical_policy(spec).split(":", 2)[2])
