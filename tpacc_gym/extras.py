"""Optional libraries: import one, or say in one line which extra of tpacc-gym installs it.

A core install (`pip install tpacc-gym`) runs the simulator, the P(B) sweeps on local processes
and TPACC-OnRamp-v0. The rest needs an extra (pyproject.toml, [project.optional-dependencies]):

    train    stable-baselines3, torch, tensorboard, pyyaml, rich,  tpacc-gym train, SB3 agents,
             rl_zoo3                                               python -m rl_zoo3.train
    highway  highway-env (with pygame), moviepy                    TPACC-HighwayMerge-v0, frames
    ray      ray[tune]                                             sweeps with --backend ray,
                                                                   tpacc-gym study (Tune)
    fleet    pettingzoo                                            the fleet env's ParallelEnv
    rllib    ray[rllib], pettingzoo, torch                         tpacc_gym.training.rllib_fleet
    bench    eclipse-sumo, highway-env                             tpacc-gym bench anchors

`require(module, extra, feature)` imports and returns the module, or raises `MissingExtra`, an
ImportError whose message is the one line to show (the `tpacc-gym` command prints it without a
traceback). This module imports nothing of the package, so every layer may use it.
"""

from __future__ import annotations

import importlib
from types import ModuleType

EXTRAS = {
    "train": ("stable_baselines3", "torch", "tensorboard", "yaml", "rich", "rl_zoo3", "cma"),
    "highway": ("highway_env", "pygame", "moviepy"),
    "ray": ("ray",),
    "fleet": ("pettingzoo",),
    "rllib": ("ray.rllib", "pettingzoo", "torch"),
    "bench": ("sumo", "highway_env"),
}


class MissingExtra(ImportError):
    """An optional library is not installed (or does not import); the message says which extra
    installs it, in one line."""

    def __init__(self, message: str, extra: str, feature: str, name: str | None = None):
        super().__init__(message, name=name)
        self.extra = extra
        self.feature = feature


def install_hint(extra: str) -> str:
    return f'pip install "tpacc-gym[{extra}]"'


def missing_message(extra: str, feature: str, reason: str | None = None) -> str:
    """The one line: `<feature> needs the "<extra>" extra: pip install "tpacc-gym[<extra>]"`,
    with the import error's own words in brackets."""
    if extra not in EXTRAS:
        raise ValueError(f"unknown extra {extra!r}; one of {sorted(EXTRAS)}")
    why = f" ({' '.join(reason.split())})" if reason else ""
    return f'{feature} needs the "{extra}" extra: {install_hint(extra)}{why}'


def require(module: str, extra: str, feature: str) -> ModuleType:
    """Import `module` and return it; if it (or a library it needs) cannot be imported, raise
    MissingExtra naming `extra` and `feature` (e.g. "tpacc-gym train")."""
    if extra not in EXTRAS:
        raise ValueError(f"require: unknown extra {extra!r}; one of {sorted(EXTRAS)}")
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtra(missing_message(extra, feature, str(exc) or type(exc).__name__),
                           extra, feature, name=getattr(exc, "name", None) or module) from exc


def require_extra(extra: str, feature: str) -> None:
    """Import every library of `extra` (EXTRAS), so a command fails before it starts, naming the
    extra, rather than halfway through."""
    if extra not in EXTRAS:
        raise ValueError(f"require_extra: unknown extra {extra!r}; one of {sorted(EXTRAS)}")
    for module in EXTRAS[extra]:
        require(module, extra, feature)


def available(module: str) -> bool:
    """Whether `module` imports (for optional parts that are skipped when it is missing)."""
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True
