"""stable-baselines3 models (.zip) as policies: `load_policy(path)` with clear errors for a
missing file, a file that is not an SB3 model, and a model whose spaces do not fit the env."""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from pathlib import Path

from tpacc_gym.control.policy import check_policy
from tpacc_gym.extras import require

# Algorithm of a saved model by the module of its policy class (SB3's own layout); PPO and A2C
# share `common.policies`: loaded as PPO (prediction is the same).
_ALGORITHMS = {"ppo": "PPO", "sac": "SAC", "td3": "TD3", "ddpg": "DDPG", "a2c": "A2C",
               "dqn": "DQN", "common": "PPO"}


class SB3Policy:
    """An SB3 model as a policy (delegates `predict`); `name` is "<folder>/<file stem>" (run
    folders hold best_model.zip and final_model.zip)."""

    def __init__(self, model, path: Path):
        self.model, self.path = model, path
        self.name = f"{path.parent.name}/{path.stem}" if path.parent.name else path.stem
        self.observation_space, self.action_space = model.observation_space, model.action_space

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.model.predict(observation, state=state, episode_start=episode_start,
                                  deterministic=deterministic)

    def __repr__(self) -> str:
        return f"SB3Policy({str(self.path)!r})"


def algorithm_of(path: Path) -> str:
    """The SB3 algorithm class name of a model file; ValueError if it is not an SB3 model."""
    if not zipfile.is_zipfile(path):
        raise ValueError(f"load_policy: {path} is not a stable-baselines3 model (not a whole "
                         f"zip archive: another kind of file, or one cut short)")
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
        module = data["policy_class"]["__module__"]
    except (KeyError, ValueError, TypeError, zipfile.BadZipFile, zlib.error, EOFError,
            OSError) as exc:                   # BadZipFile, zlib.error: a corrupt entry
        raise ValueError(f"load_policy: {path} is not a stable-baselines3 model (no readable "
                         f"'data' entry with a policy class: {exc})") from exc
    parts = module.split(".")
    if len(parts) < 2 or parts[0] != "stable_baselines3" or parts[1] not in _ALGORITHMS:
        raise ValueError(f"load_policy: {path}: unknown policy module {module!r}")
    return _ALGORITHMS[parts[1]]


def load_policy(path):
    """Load an SB3 model file as a policy on the CPU; checks its spaces against the env's. A
    model whose folder holds `residual.json` is a correction to TPACC: the policy returned is
    the `tpacc_gym.agents.residual.ResidualPolicy` of that record, named "<folder>/<stem>
    (residual)".
    An .npz file is an MLP actor (`tpacc_gym.agents.mlp`: exported from another library or
    found by the policy search) or a structured law of the policy search
    (`tpacc_gym.agents.law`).

    An SB3 zip holds pickles: loading one can run code. Load only models you trust
    (docs/security.md); an .npz actor is read without unpickling."""
    path = Path(path)
    if path.suffix == ".npz":
        from tpacc_gym.agents.law import FORMAT as LAW_FORMAT
        from tpacc_gym.agents.law import load_law, npz_format
        from tpacc_gym.agents.mlp import load_mlp

        return load_law(path) if npz_format(path) == LAW_FORMAT else load_mlp(path)
    if path.is_dir():
        raise ValueError(f"load_policy: {path} is a folder, not a model file; give the model "
                         f"zip in it (e.g. {path / 'model.zip'})")
    if not path.is_file():
        raise FileNotFoundError(f"load_policy: model file {path} does not exist")
    if not os.access(path, os.R_OK):
        raise PermissionError(f"load_policy: model file {path} cannot be read (permission "
                              f"denied)")
    name = algorithm_of(path)
    sb3 = require("stable_baselines3", "train", f"loading the SB3 model {path.name}")
    cls = getattr(sb3, name)
    try:
        model = cls.load(path, device="cpu")
    except Exception as exc:                      # SB3 raises many kinds on a damaged file
        raise ValueError(f"load_policy: {path} could not be loaded as an SB3 {name} model: "
                         f"{exc}") from exc
    policy = SB3Policy(model, path)
    try:
        check_policy(policy, where=f"load_policy: {path}")
    except ValueError as exc:
        raise ValueError(f"{exc} (the model was trained on another observation layout)") from exc
    from tpacc_gym.agents.residual import ResidualPolicy, read_residual_file

    residual = read_residual_file(path.parent)
    if residual is None:
        return policy
    return ResidualPolicy(policy, residual["base"], residual["scale"],
                          name=f"{policy.name} (residual)")
