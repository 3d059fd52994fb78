"""The reward's acceptance check: before any long training, the return must rank the adversaries
(floor-it, hang-back) and classical ACC K2 = 0.3 below TPACC K_Δv = 0.6, on the same episodes,
in both envs (the fleet env at 20 % and 2 % share, TPACC-OnRamp-v0).

- Fleet env: one road per seed (its noise stream is the seed), the policy driving every AV,
  `max_steps` s; the return of a road is the sum of every AV's rewards over the episode (the
  cooperative objective), also given per AV-step.
- Single-ego env: `episodes` consecutive episodes on each of `seeds` sub-envs of the native
  vector env (sub-env i seeded seed0 + i), so later episodes meet the traffic that a long-run
  road ends up in, as in training; the return is the mean over all those episodes.

`table()` gives one row per (env, policy); `ranking_holds(rows)` whether TPACC tops its env.
`python -m tpacc_gym.training.acceptance` prints the table (results/reward_acceptance/ keeps it).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from tpacc_gym.agents import make_policy
from tpacc_gym.control.fleet import KEY_SHIFT, FleetRoads
from tpacc_gym.control.reward import (
    DEFAULT_WEIGHTS,
    FLEET_DEFAULT_WEIGHTS,
    FLEET_TERMS,
    REWARD_TERMS,
)
from tpacc_gym.envs.fleet.config import fleet_params, preset_config, scenario
from tpacc_gym.envs.fleet.spaces import accelerations, observations
from tpacc_gym.envs.vector_env import TPACCOnRampVectorEnv

REFERENCE = "tpacc-kdv-0.6"
RIVALS = ("acc-k2-0.3", "floor-it", "hang-back")
POLICIES = (REFERENCE, *RIVALS)
FLEET_PRESETS = ("20pct", "2pct")


def fleet_returns(policy, preset: str, seeds, max_steps: int = 1200) -> dict:
    """Returns of `policy` driving every AV of one fleet road per seed: per-road totals (n,),
    per-term sums (n, 10), AV-steps (n,)."""
    config = preset_config(preset) | {"max_steps": int(max_steps)}
    sc = scenario(config)
    roads = FleetRoads(sc, len(seeds), fleet_params(config, sc), config["max_steps"])
    roads.reset([int(s) for s in seeds])
    n = len(seeds)
    total, terms, steps = np.zeros(n), np.zeros((n, len(REWARD_TERMS))), np.zeros(n, np.int64)
    for _ in range(config["max_steps"]):
        road = (roads.keys >> KEY_SHIFT).astype(np.int64)
        accel = np.zeros(0)
        if roads.n_rows:
            actions, _ = policy.predict(observations(roads.rows), deterministic=True)
            accel = accelerations(actions, config)
        out = roads.step(accel)
        np.add.at(total, road, out.reward)
        np.add.at(terms, road, out.terms)
        np.add.at(steps, road, 1)
    return {"total": total, "terms": terms, "av_steps": steps}


def ego_returns(policy, seeds, episodes: int = 3, config: dict | None = None) -> dict:
    """Mean return of `policy` as the ego over `episodes` consecutive episodes of each of
    len(seeds) sub-envs (sub-env i seeded seeds[0] + i): returns (len(seeds) · episodes,),
    per-term sums (same, 10)."""
    env = TPACCOnRampVectorEnv(num_envs=len(seeds), config=config)
    obs, _ = env.reset(seed=int(seeds[0]))
    n = len(seeds)
    ret, terms = np.zeros(n), np.zeros((n, len(REWARD_TERMS)))
    done_returns, done_terms = [], []
    count = np.zeros(n, np.int64)
    while (count < episodes).any():
        actions, _ = policy.predict(obs, deterministic=True)
        obs, r, term, trunc, infos = env.step(np.asarray(actions, np.float32).reshape(n, 1))
        ended = term | trunc
        for i in range(n):          # an ended sub-env's infos are its next episode's start
            source = (env.final_infos[i]["rewards"] if ended[i] else
                      {t: infos["rewards"][t][i] for t in REWARD_TERMS})
            if count[i] < episodes:
                ret[i] += r[i]
                terms[i] += [source[t] for t in REWARD_TERMS]
            if ended[i]:
                if count[i] < episodes:
                    done_returns.append(ret[i])
                    done_terms.append(terms[i].copy())
                count[i] += 1
                ret[i], terms[i] = 0.0, 0.0
    return {"returns": np.array(done_returns), "terms": np.array(done_terms)}


def table(fleet_seeds=range(4), ego_seeds=range(8), fleet_steps: int = 1200,
          ego_episodes: int = 3, presets=FLEET_PRESETS, policies=POLICIES,
          progress=None) -> list[dict]:
    """One row per (env, policy): mean return, its sd over seeds/episodes, the term sums."""
    rows = []
    for name in policies:
        policy = make_policy(name)
        for preset in presets:
            t0 = time.perf_counter()
            res = fleet_returns(policy, preset, list(fleet_seeds), fleet_steps)
            rows.append(_row(f"fleet {preset}", name, res["total"], res["terms"],
                             res["av_steps"], FLEET_TERMS, time.perf_counter() - t0))
            if progress:
                progress(rows[-1])
        t0 = time.perf_counter()
        res = ego_returns(policy, list(ego_seeds), ego_episodes)
        rows.append(_row("single ego", name, res["returns"], res["terms"], None, REWARD_TERMS,
                         time.perf_counter() - t0))
        if progress:
            progress(rows[-1])
    return rows


def _row(env: str, policy: str, returns, terms, av_steps, names, seconds: float) -> dict:
    idx = [REWARD_TERMS.index(t) for t in names]
    row = {"env": env, "policy": policy, "return": float(np.mean(returns)),
           "returns": [float(r) for r in returns],
           "sd": float(np.std(returns, ddof=1)) if len(returns) > 1 else 0.0,
           "n": int(len(returns)), "seconds": seconds,
           "terms": dict(zip(names, np.asarray(terms)[:, idx].mean(axis=0).tolist(),
                             strict=True))}
    if av_steps is not None:
        row["per_av_step"] = float(np.sum(returns) / max(1, np.sum(av_steps)))
        row["av_steps"] = float(np.mean(av_steps))
    return row


def ranking_holds(rows: list[dict]) -> dict[str, list[str]]:
    """For each env, the rivals whose mean return is not below the reference's (empty: holds)."""
    out = {}
    for env in dict.fromkeys(r["env"] for r in rows):
        ret = {r["policy"]: r["return"] for r in rows if r["env"] == env}
        out[env] = [p for p in RIVALS if p in ret and ret[p] >= ret[REFERENCE]]
    return out


def safety_window(rows: list[dict], weights: dict[str, float]) -> dict[str, tuple[float, float]]:
    """For each env, the range (lo, hi) of the safety weight in which the ranking holds with the
    other weights as they are: for a fixed policy the return is linear in each weight,
    R(w) = R(w₀) + (w − w₀) · S with S the safety term's sum, so each rival gives one bound."""
    out = {}
    for env in dict.fromkeys(r["env"] for r in rows):
        w0 = weights[env]
        by = {r["policy"]: r for r in rows if r["env"] == env}
        ref = by[REFERENCE]
        lo, hi = 0.0, float("inf")
        for p in RIVALS:
            if p not in by:
                continue
            # ref(w) − rival(w) = d0 + (w − w0) · ds > 0
            d0 = ref["return"] - by[p]["return"]
            ds = ref["terms"]["safety"] - by[p]["terms"]["safety"]
            if ds > 0:
                lo = max(lo, w0 - d0 / ds)
            elif ds < 0:
                hi = min(hi, w0 - d0 / ds)
            elif d0 <= 0:
                lo, hi = float("inf"), -float("inf")
        out[env] = (lo, hi)
    return out


def paired_wins(rows: list[dict]) -> dict[tuple[str, str], tuple[int, int, int]]:
    """(env, rival) -> (episodes or roads in which the reference's return is higher, those
    within 1e-6 of each other (ties), all): the same seeds in the same order, so the
    comparison is paired."""
    ref = {r["env"]: r["returns"] for r in rows if r["policy"] == REFERENCE}
    out = {}
    for r in rows:
        if r["policy"] == REFERENCE or r["env"] not in ref:
            continue
        pairs = list(zip(ref[r["env"]], r["returns"], strict=True))
        ties = sum(abs(a - b) <= 1e-6 for a, b in pairs)
        out[(r["env"], r["policy"])] = (sum(a > b + 1e-6 for a, b in pairs), ties, r["n"])
    return out


def markdown(rows: list[dict]) -> str:
    """The table as markdown: return ± sd, the reference's paired wins, per-AV-step return,
    and the term sums."""
    terms = list(dict.fromkeys(t for r in rows for t in r["terms"]))
    wins = paired_wins(rows)
    lines = ["| env | policy | return (mean ± sd, n) | TPACC higher in | per AV-step | "
             + " | ".join(terms) + " |", "|---|---|---|---|---|" + "---|" * len(terms)]
    for r in rows:
        cells = [f"{r['terms'][t]:.1f}" if t in r["terms"] else "—" for t in terms]
        per = f"{r['per_av_step']:.4f}" if "per_av_step" in r else "—"
        k, ties, n = wins.get((r["env"], r["policy"]), (None, 0, None))
        won = "—" if k is None else f"{k}/{n}" + (f" ({ties} ties)" if ties else "")
        lines.append(f"| {r['env']} | {r['policy']} | {r['return']:.1f} ± {r['sd']:.1f} "
                     f"({r['n']}) | {won} | {per} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tpacc_gym.training.acceptance",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--fleet-seeds", type=int, default=4)
    parser.add_argument("--ego-seeds", type=int, default=8)
    parser.add_argument("--fleet-steps", type=int, default=1200)
    parser.add_argument("--ego-episodes", type=int, default=3)
    parser.add_argument("--out", default=None,
                        help="folder for table.md and acceptance.json (default: print only)")
    args = parser.parse_args(argv)
    for name in ("fleet_seeds", "ego_seeds", "fleet_steps", "ego_episodes"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} = {getattr(args, name)} must be >= 1")
    t0 = time.perf_counter()
    rows = table(range(args.fleet_seeds), range(args.ego_seeds), args.fleet_steps,
                 args.ego_episodes,
                 progress=lambda r: print(f"{r['env']:12s} {r['policy']:14s} "
                                          f"{r['return']:10.1f} ({r['seconds']:.1f} s)",
                                          flush=True))
    print(markdown(rows))
    broken = {k: v for k, v in ranking_holds(rows).items() if v}
    verdict = "ranking holds" if not broken else f"ranking broken: {broken}"
    window = safety_window(rows, {env: (FLEET_DEFAULT_WEIGHTS if env.startswith("fleet")
                                        else DEFAULT_WEIGHTS)["safety"]
                                  for env in {r["env"] for r in rows}})
    verdict += "; the ranking holds for safety weights " + ", ".join(
        f"{env} in ({lo:.2f}, {hi:.2f})" for env, (lo, hi) in sorted(window.items()))
    print(verdict)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        command = "python -m tpacc_gym.training.acceptance " + " ".join(
            f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items()
            if k != "out" and v is not None) + f" --out {args.out}"
        (out / "table.md").write_text(
            f"{markdown(rows)}\n\n{verdict} (command: `{command}`, "
            f"{time.perf_counter() - t0:.0f} s)\n")
        (out / "acceptance.json").write_text(json.dumps(
            {"command": command, "rows": rows, "broken": broken}, indent=1) + "\n")
    return 0 if not broken else 1


if __name__ == "__main__":
    raise SystemExit(main())
