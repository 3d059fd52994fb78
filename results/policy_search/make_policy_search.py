"""Learning by deterministic policy search on common random numbers: CMA-ES over the linear
actor (an MLP without hidden layers), the 4-unit MLP actor and the 9-parameter law
(`tpacc_gym.training.policy_search`), each search's policy then put on the board.

    python results/policy_search/make_policy_search.py              # runs or resumes SEARCHES
    python results/policy_search/make_policy_search.py --plot-only  # tables and figures

Each search is a `tpacc-gym train --algo cmaes` run folder under --out (its journal, state,
TensorBoard logs, policy.npz); a search resumes where it stopped, to the very candidates an
uninterrupted run asks (`--generations` raises its target). The policies are shipped to
results/models/<search>/ (policy.npz and the run's config) and scored on the board with
`make_leaderboard.py --models`. Writes searches.md (one row per search), curves.png (J of each
generation's mean and best candidate, P(B) and the cap share) and acceleration.png (each
learned policy's acceleration over v_s − v and Δv beside the safe-speed law and TPACC).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

from tpacc_gym.experiments.artefacts import result_parser, run_script  # noqa: E402
from tpacc_gym.files import read_json, write_atomic  # noqa: E402

HERE = Path(__file__).resolve().parent
MODELS = ROOT / "results" / "models"
# search name -> (algorithm, overrides of its hyperparameter file's settings)
SEARCHES = {
    # the linear actor (an MLP without hidden layers, as Mania et al. search), 18 parameters
    "search-linear-cmaes-s0": ("cmaes", {"hidden": [], "sigma0": 0.05, "init_scale": 0.0,
                                         "population": 10, "runs": 16}),
    # the 4-unit MLP, 77 parameters: stalled on the floor-it plateau (README), kept as run
    "search-mlp-cmaes-s0": ("cmaes", {"hidden": [4], "sigma0": 0.15, "population": 16,
                                      "runs": 16}),
    "search-law-cmaes-s0": ("cmaes", {"policy": "law", "population": 8, "sigma0": 0.3,
                                      "runs": 16}),
}


def make(args) -> dict:
    from tpacc_gym.training.config import HYPERPARAMS, _read_yaml
    from tpacc_gym.training.policy_search import ZOO_KEY, search, settings_from

    done = {}
    for name, (algo, overrides) in SEARCHES.items():
        folder = args.out / name
        if args.only and name not in args.only.split(","):
            continue
        data = _read_yaml(HYPERPARAMS / f"{algo}.yml")[ZOO_KEY]
        small = {k: v for k, v in (("runs", args.runs), ("duration", args.duration),
                                   ("population", args.population)) if v is not None}
        s = settings_from({**data, **overrides, **small, "workers": args.workers}, name)
        result = search(s, algo, folder, seed=0, resume=(folder / "search").exists(),
                        generations=args.generations)
        ship(folder, args.models_dir / name)
        done[name] = result
    return {"searches": done}


def ship(folder: Path, target: Path) -> None:
    """A search's policy (as model.npz, the board's name) and records into
    results/models/<name>/."""
    target.mkdir(parents=True, exist_ok=True)
    for f, to in (("policy.npz", "model.npz"), ("config.json", "config.json"),
                  ("train.json", "train.json"), ("search.md", "search.md")):
        if (folder / f).exists():
            shutil.copy2(folder / f, target / to)      # model.npz: the name the board reads


def curves(histories: dict[str, list[dict]], path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4), layout="constrained")
    ax_j, ax_p, ax_c = fig.subplots(1, 3)
    for name, hist in histories.items():
        g = [h["generation"] for h in hist]
        line, = ax_j.plot(g, [h["mean"]["objective"] for h in hist], label=f"{name}: mean")
        ax_j.plot(g, [h["best"]["objective"] for h in hist], ":", color=line.get_color(),
                  label=f"{name}: best candidate")
        ax_p.plot(g, [h["mean"]["pb"] for h in hist], color=line.get_color(), label=name)
        ax_c.plot(g, [h["mean"]["cap_share"] for h in hist], color=line.get_color(), label=name)
    ax_j.set(xlabel="generation", ylabel="J (its own seed block)", title="objective")
    ax_p.set(xlabel="generation", ylabel="P(B)", title="P(B) at the 20 % flows, the mean")
    ax_c.set(xlabel="generation", ylabel="share of AV-steps capped", title="cap share, the mean")
    ax_j.legend(fontsize=7)
    ax_p.legend(fontsize=7)
    fig.savefig(path, dpi=120)


def acceleration_maps(policies: dict, path: Path, v: float = 20.0, gap: float = 40.0) -> None:
    """Each policy's acceleration (m/s²) over v_s − v and Δv = v_ℓ − v at v = 20 m/s and a
    40 m gap, outside the merge, leader at constant speed (v_s is set directly: the map shows
    the policy's response to its inputs, not states the road visits equally)."""
    from matplotlib.figure import Figure

    from tpacc_gym.agents.baselines import _NAMES, _SCALES

    margins = np.linspace(-2.0, 4.0, 61)              # v_s − v, m/s
    dvs = np.linspace(-4.0, 4.0, 41)                  # v_ℓ − v, m/s
    mm, dd = np.meshgrid(margins, dvs)
    obs = np.zeros((mm.size, len(_NAMES)), np.float32)
    col = {n: i for i, n in enumerate(_NAMES)}
    lead = v + dd.ravel()
    obs[:, col["v"]] = v / 32.0
    obs[:, col["v_leader"]] = lead / 32.0
    obs[:, col["dv"]] = dd.ravel() / 32.0
    obs[:, col["gap"]] = gap / 128.0
    for k in range(1, 8):
        obs[:, col[f"v_leader_lag{k}"]] = lead / 32.0
    obs[:, col["v_safe"]] = (v + mm.ravel()) / _SCALES["v_safe"]
    obs[:, col["x_rel_merge"]] = -3.0                 # 3 km upstream of the merge
    fig = Figure(figsize=(4 * len(policies), 3.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(policies)))
    for ax, (name, policy) in zip(axes, policies.items(), strict=True):
        a = np.asarray(policy.predict(obs)[0], float).reshape(mm.shape) * 3.0
        im = ax.pcolormesh(margins, dvs, a, vmin=-3, vmax=3, cmap="RdBu", shading="auto")
        ax.contour(margins, dvs, a, levels=[0.0], colors="k", linewidths=0.8)
        ax.set(title=name, xlabel="v_s − v (m/s)", ylabel="Δv = v_ℓ − v (m/s)")
    fig.colorbar(im, ax=axes, label="acceleration (m/s²)")
    fig.savefig(path, dpi=120)


def report(args) -> str:
    from tpacc_gym.agents import load_policy, make_policy

    histories, rows, policies = {}, [], {}
    for name in SEARCHES:
        folder = args.out / name
        if not (folder / "search.json").exists():
            continue
        doc = read_json(folder / "search.json", "the policy search's record")
        histories[name] = doc["history"]
        r = doc["result"]
        best = r["best"]
        rows.append(f"| {name} | {r['algo']} | {r['policy']} ({r['dimension']}) | "
                    f"{r['generations']} | {r['candidate_evaluations']} | "
                    f"{r['cpu_seconds'] / 3600:.2f} | {r['evaluations_per_cpu_second']:.3f} | "
                    f"{100 * r['policy_share_of_time']:.1f} % | {r['best_generation']} | "
                    f"{best['objective']:.3f} | {best['pb']:.2f} | {best['cap_share']:.4f} |")
        policies[name] = load_policy(folder / "policy.npz")
    policies["safe-speed-tuned"] = make_policy("safe-speed-tuned")
    policies["TPACC K_dv 0.6"] = make_policy("tpacc-kdv-0.6")
    table = ("| search | algorithm | policy (parameters) | generations | candidate evaluations "
             "| CPU-hours | evaluations per CPU-s | policy forward | best mean at generation "
             "| its J | its P(B) 20 % | its cap share |\n|" + "---|" * 12 + "\n"
             + "\n".join(rows) + "\n")
    write_atomic(args.out / "searches.md", table)
    if histories:
        curves(histories, args.out / "curves.png")
    acceleration_maps(policies, args.out / "acceleration.png")
    return table + json.dumps({n: len(h) for n, h in histories.items()})


if __name__ == "__main__":
    parser = result_parser(
        __doc__, HERE, workers=(int, 2, "processes per search"),
        generations=(int, 40, "generations each search runs up to"),
        models_dir=(Path, MODELS, "where each search's policy is shipped"),
        runs=(int, None, "realisations per flow instead of the search's (smoke runs)"),
        duration=(int, None, "T_ob instead of 1800 s (smoke runs)"),
        population=(int, None, "candidates per generation instead of the search's"),
        only=(str, None, "comma-separated searches to run (default: all of SEARCHES)"))
    sys.exit(run_script(parser, sys.argv[1:], "results/policy_search/make_policy_search.py",
                        make, report))
