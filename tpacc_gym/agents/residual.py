"""Residual policies: TPACC's action plus a learned correction.

    action = clip(base(obs) + scale · correction(obs), −1, 1)

base: TPACC with the paper's parameters (preset "tpacc-kdv-0.6"); correction: an SB3 model with
actions in [−1, 1]; scale in (0, 1]: the correction's reach in action units (1 action unit =
3 m/s² on the action contract, so scale 0.25 lets it move TPACC's request by up to ±0.75 m/s²).
A model trained as a correction is stored with a sidecar `residual.json` ({"base", "scale"})
in its folder; `load_policy` reads it and returns the residual policy, so every evaluation
scores the policy that was trained, never the bare correction.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tpacc_gym.core.params import check_number

RESIDUAL_FILE = "residual.json"
RESIDUAL_BASES = ("tpacc-kdv-0.6",)


def base_policy(name: str):
    """The base law of a residual policy by preset name ("tpacc-kdv-0.6": TPACC with the
    paper's parameters, `TPACCParams()`, as the preset of that name)."""
    from tpacc_gym.agents.baselines import TPACCPolicy
    from tpacc_gym.core.params import TPACCParams

    if name not in RESIDUAL_BASES:
        raise ValueError(f"residual base = {name!r} must be one of {list(RESIDUAL_BASES)}")
    return TPACCPolicy(TPACCParams(), name="TPACC K_dv=0.6")


class ResidualPolicy:
    """See the module docstring. `model`: anything with SB3's predict (the correction)."""

    def __init__(self, model, base: str = "tpacc-kdv-0.6", scale: float = 0.25,
                 name: str | None = None):
        check_number("ResidualPolicy", "scale", scale, 0.0, 1.0, low_open=True)
        self.model, self.base_name, self.scale = model, base, float(scale)
        self.base = base_policy(base)
        self.name = name or f"residual {base} ±{scale:g}"
        self.observation_space = getattr(model, "observation_space", None)
        self.action_space = getattr(model, "action_space", None)

    def correction(self, observation, deterministic: bool = True) -> np.ndarray:
        """The scaled correction (K,) in action units."""
        c, _ = self.model.predict(observation, deterministic=deterministic)
        return self.scale * np.asarray(c, np.float64).reshape(-1)

    def combine(self, observation, correction) -> np.ndarray:
        """clip(base + scaled correction) as actions (K, 1) float32."""
        base, _ = self.base.predict(np.asarray(observation, np.float64).reshape(
            -1, np.shape(observation)[-1]))
        a = np.asarray(base, np.float64).reshape(-1) + np.asarray(correction).reshape(-1)
        return np.clip(a, -1.0, 1.0).astype(np.float32).reshape(-1, 1)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        actions = self.combine(observation, self.correction(observation, deterministic))
        if np.ndim(observation) == 1:
            actions = actions.reshape(1)
        return actions, state


def write_residual_file(folder: Path, base: str, scale: float) -> Path:
    """The sidecar that marks the models of `folder` as residual corrections."""
    from tpacc_gym.files import write_json_atomic

    base_policy(base)
    check_number("residual", "scale", scale, 0.0, 1.0, low_open=True)
    path = Path(folder) / RESIDUAL_FILE
    write_json_atomic(path, {"base": base, "scale": float(scale)}, indent=1)
    return path


def read_residual_file(folder: Path) -> dict | None:
    """{"base", "scale"} of the sidecar in `folder`, None if there is none; ValueError naming
    the file if it is damaged (a correction scored bare would be another policy)."""
    path = Path(folder) / RESIDUAL_FILE
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        base, scale = data["base"], data["scale"]
        base_policy(base)
        check_number("residual", "scale", scale, 0.0, 1.0, low_open=True)
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a residual policy record ({exc}); it must hold "
                         f'{{"base": one of {list(RESIDUAL_BASES)}, "scale": in (0, 1]}}'
                         ) from exc
    return {"base": base, "scale": float(scale)}
