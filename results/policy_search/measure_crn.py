"""Do common random numbers make the search's comparisons paired? J of two nearby laws (the
safe-speed law at margin 0.01 and 0.05 m/s, `tpacc_gym.agents.law` coordinates) on the same
six seed blocks (2000-2005, 16 runs a flow, the searches' settings): their correlation across
seed blocks and the sd of the paired difference beside the unpaired one.

    python results/policy_search/measure_crn.py      # 64 s on 2 cores; writes crn.json
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SEEDS = tuple(range(2000, 2006))


def _score(args) -> float:
    from tpacc_gym.training.policy_search import SearchSettings, score

    x, seed, runs = args
    return score(np.array(x), SearchSettings(policy="law", runs=runs), seed)["objective"]


def main(runs: int = 16, out: Path = HERE) -> dict:
    from tpacc_gym.agents.law import PARAM_SCALES

    a = np.zeros(9)                                     # margin 0.01 m/s (the start)
    b = np.zeros(9)
    b[0] = 0.04 / PARAM_SCALES["margin"]                # margin 0.05 m/s
    with ProcessPoolExecutor(2) as pool:
        ja = np.array(list(pool.map(_score, [(a.tolist(), s, runs) for s in SEEDS])))
        jb = np.array(list(pool.map(_score, [(b.tolist(), s, runs) for s in SEEDS])))
    d = ja - jb
    doc = {"seeds": list(SEEDS), "runs": runs, "j_margin_0.01": ja.tolist(),
           "j_margin_0.05": jb.tolist(),
           "correlation": float(np.corrcoef(ja, jb)[0, 1]),
           "paired_difference_mean": float(d.mean()),
           "paired_difference_sd": float(d.std(ddof=1)),
           "unpaired_difference_sd": float(np.sqrt(ja.var(ddof=1) + jb.var(ddof=1)))}
    out.mkdir(parents=True, exist_ok=True)
    (out / "crn.json").write_text(json.dumps(doc, indent=1) + "\n")
    return doc


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=16, help="realisations per flow (16)")
    parser.add_argument("--out", type=Path, default=HERE, help="folder for crn.json")
    args = parser.parse_args()
    if not 2 <= args.runs <= 1000:
        parser.error(f"--runs = {args.runs} must be in [2, 1000]")
    print(json.dumps(main(args.runs, args.out), indent=1))
