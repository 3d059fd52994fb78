"""rl-zoo3 as users type it: `python -m rl_zoo3.train --algo ppo --env TPACC-OnRamp-v0
--gym-packages tpacc_gym` trains with the project's hyperparameters.

rl-zoo3 imports the modules of `--gym-packages` (that registers the env ids) and then reads
the hyperparameters of the env id from its own files (rl_zoo3/hyperparams/<algo>.yml), which
know nothing of this env. When tpacc_gym is imported in a process that has imported rl_zoo3,
`install()` makes rl-zoo3's ExperimentManager read the project's rl-zoo3 files instead
(tpacc_gym/training/hyperparams/<algo>.yml, shipped with the package), for this env's id
only and only when no `--conf-file` was given; it prints which file it read. Any
`--conf-file` wins, and other env ids are untouched. Nothing here imports rl_zoo3: without it, this
module does
nothing.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tpacc_gym.registration import ENV_ID

ZOO_ENV_IDS = (ENV_ID,)           # the fleet env is no Gymnasium id: rl-zoo3 cannot build it
_MARK = "_tpacc_gym_hyperparams"


def project_hyperparams(algo: str) -> Path | None:
    """tpacc_gym/training/hyperparams/<algo>.yml of the installed package (None if absent),
    found beside this module, without importing the training package."""
    path = Path(__file__).resolve().parent / "training" / "hyperparams" / f"{algo}.yml"
    return path if path.is_file() else None


def install() -> bool:
    """Hook rl-zoo3's hyperparameter lookup if rl_zoo3 is imported; True if hooked (once)."""
    exp_manager = sys.modules.get("rl_zoo3.exp_manager")
    if exp_manager is None:
        return False
    cls = exp_manager.ExperimentManager
    if getattr(cls.read_hyperparameters, _MARK, False):
        return True
    original = cls.read_hyperparameters
    zoo_default = Path(exp_manager.__file__).resolve().parent / "hyperparams"

    def read_hyperparameters(self):
        ours = project_hyperparams(self.algo)
        if (self.env_name.gym_id in ZOO_ENV_IDS and ours is not None
                and Path(self.config).resolve().parent == zoo_default):
            print(f"tpacc_gym: {self.env_name.gym_id}: hyperparameters from {ours} (the "
                  f"project's; pass --conf-file to use another file)")
            self.config = str(ours)
        return original(self)

    setattr(read_hyperparameters, _MARK, True)
    cls.read_hyperparameters = read_hyperparameters
    return True
