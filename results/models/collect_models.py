"""Copy trained models from their run folders into results/models/<name>/: model.zip (the run's
best_model.zip), config.json (resolved config, hyperparameters, commit, seed), train.json,
best.json, eval_history.json and the TensorBoard event files (tb/).

    python results/models/collect_models.py --runs-dir runs ppo-h15-safe sac-h15-w1-safe5
    python results/models/collect_models.py --runs-dir runs/fleet ppo-clone-20pct-s0 ...

Each run is reproduced by `tpacc-gym train` with the algorithm, env-config and reward-weight
overrides in its config.json (the first reward study, results/reward_study/make_reward_study.py
at commit f210a2b, lists them all).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

HERE = Path(__file__).resolve().parent
FILES = ("config.json", "train.json", "best.json", "eval_history.json")
# Copied when the run has them: a residual run's record (without it the model would load as
# the bare correction) and the quick board's references that chose the best model.
OPTIONAL = ("residual.json", "quick_references.json")


def collect(runs_dir: Path, names: list[str], out: Path = HERE) -> list[Path]:
    """Copy each run's best model and records; FileNotFoundError names a missing file."""
    done = []
    for name in names:
        run = runs_dir / name
        for f in ("best_model.zip", *FILES):
            if not (run / f).exists():
                raise FileNotFoundError(f"collect_models: {run / f} does not exist")
        dest = out / name
        dest.mkdir(parents=True, exist_ok=True)
        shutil.copy2(run / "best_model.zip", dest / "model.zip")
        for f in FILES:
            shutil.copy2(run / f, dest / f)
        for f in OPTIONAL:
            if (run / f).exists():
                shutil.copy2(run / f, dest / f)
        if (run / "tb").is_dir():                       # TensorBoard event files (< 1 MB)
            shutil.copytree(run / "tb", dest / "tb", dirs_exist_ok=True)
        done.append(dest / "model.zip")
        cfg = json.loads((run / "config.json").read_text())
        print(f"{name}: {cfg['algo']}, {cfg['total_timesteps']} steps, seed {cfg['seed']}, "
              f"commit {cfg['commit']}")
    return done


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs-dir", type=Path, required=True)
    p.add_argument("names", nargs="+")
    args = p.parse_args(argv)
    collect(args.runs_dir, args.names)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
