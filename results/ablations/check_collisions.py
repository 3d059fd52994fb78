"""Collisions and follower floors under each S1 choice (docs/model.md#model-switches) on the paper's
road.

Native automated vehicles: ACC and TPACC × 20 % and 100 % share × q_on 320 and 700 veh/h ×
K2 = K_Δv 0.3 and 0.6 (16 configurations; q_in 2000 veh/h), invariants checked every 20 steps.
External brake-checkers: 20 % and 100 % share × q_on 320 and 700 veh/h (4 configurations); each
follows its leader gently (a = 0.6 (v_ℓ − v)) but brakes at b_max whenever a follower is closer
than 10 m, invariants checked after every step. Each configuration: --runs realisations of
800 s warm-up and 30 min, the same noise under every choice.

    python results/ablations/check_collisions.py              # about 4 min on 2 cores
    python results/ablations/check_collisions.py --plot-only  # the table from collisions.json

Writes collisions.json (per choice and configuration: vehicle-steps, collisions, AV-steps,
AV-steps floored) and collisions.md, with meta_collisions.json.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

import tpacc_gym as tg
from tpacc_gym.control.external import OBS_INDEX
from tpacc_gym.control.simulator import ControlledSimulator
from tpacc_gym.core.invariants import COLLISION, count_violations
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.step import T_AV_FLOORED, T_AV_STEPS
from tpacc_gym.experiments.artefacts import result_parser, run_script
from tpacc_gym.files import write_json_atomic
from tpacc_gym.progress import progress_bar

HERE = Path(__file__).resolve().parent
CHOICES = ("a_floor", "b_max", "a")
BRAKE_CHECK_GAP_M = 10.0
CHECK_EVERY = 20                       # steps between invariant checks of native runs


def configurations() -> list[tuple[str, tg.Scenario]]:
    """(name, scenario without S1) of every configuration, native first."""
    out = []
    for model in ("acc", "tpacc"):
        for share in (0.2, 1.0):
            for q_on in (320.0, 700.0):
                for k in (0.3, 0.6):
                    params = ({"acc": tg.ACCParams(k2=k)} if model == "acc"
                              else {"tpacc": tg.TPACCParams(k_dv=k, k2=k)})
                    out.append((f"{model} {share:.0%} q_on {q_on:g} K {k:g}",
                                tg.Scenario(q_in=2000, q_on=q_on, av_share=share,
                                            av_model=model, **params)))
    for share in (0.2, 1.0):
        for q_on in (320.0, 700.0):
            out.append((f"brake-checker {share:.0%} q_on {q_on:g}",
                        tg.Scenario(q_in=2000, q_on=q_on, av_share=share,
                                    av_model="external")))
    return out


def brake_check(sim: ControlledSimulator, obs: np.ndarray, where: np.ndarray,
                b_max: float) -> np.ndarray:
    """Requests (m/s²): gentle following, b_max with a follower within BRAKE_CHECK_GAP_M."""
    st = sim.state
    accel = 0.6 * (obs[:, OBS_INDEX["v_leader"]] - obs[:, OBS_INDEX["v"]])
    b, lane, slot = where[:, 0], where[:, 1], where[:, 2]
    has_follower = slot + 1 < st.head[b, lane] + st.count[b, lane]
    behind = np.where(has_follower, slot + 1, slot)
    gap = (st.x[b, lane, slot] - st.x[b, lane, behind] - sim.kp.d) / 100.0
    accel[has_follower & (gap < BRAKE_CHECK_GAP_M)] = -b_max
    return accel


def run(scenario: tg.Scenario, runs: int, bar, duration: int = 1800) -> dict:
    """Counts of one configuration under one S1 choice, T_ob = duration s."""
    sim = ControlledSimulator(scenario, [realisation_rng(31, i) for i in range(runs)],
                              duration=duration)
    external = scenario.av_model == "external"
    collisions = vehicle_steps = 0
    t = 0
    while t < sim.total_steps:
        if external:
            obs, where = sim.external_observations()
            sim.set_external_accelerations(brake_check(sim, obs, where,
                                                       scenario.external.b_max))
            n = 1
        else:
            n = min(CHECK_EVERY, sim.total_steps - t)
        sim.advance(n)
        t += n
        bar.update(n)
        vehicle_steps += n * int(sim.state.count.sum())
        collisions += int(count_violations(sim.state, sim.kp)[:, COLLISION].sum())
    traffic = sim.recorders.traffic
    return {"vehicle_steps": vehicle_steps, "collisions": collisions,
            "av_steps": int(traffic[:, T_AV_STEPS].sum()),
            "av_floored": int(traffic[:, T_AV_FLOORED].sum())}


def measure(runs: int, duration: int = 1800) -> dict:
    configs = configurations()
    total = len(CHOICES) * len(configs) * (800 + duration)
    bar = progress_bar(total, None, "collisions", "step")
    data = {"runs": runs, "seed": 31, "duration": duration, "choices": {}}
    for choice in CHOICES:
        kk = tg.KKParams(av_leader_drop=choice)
        data["choices"][choice] = {
            name: run(dataclasses.replace(sc, kk=kk), runs, bar, duration)
            for name, sc in configs}
    if bar is not None:
        bar.close()
    return data


def table(data: dict) -> str:
    """Markdown: per choice and configuration, collisions and floors."""
    lines = [f"{data['runs']} realisations × (800 s warm-up + "
             f"{data.get('duration', 1800) / 60:g} min) per configuration and "
             f"choice, seed {data['seed']}, q_in 2000 veh/h. Collisions: vehicle-slots with a "
             "gap < 0 at a check (native: every 20 steps; brake-checkers: every step).", "",
             "| configuration | " + " | ".join(f"S1 {c}: collisions, floored AV-steps"
                                              for c in CHOICES) + " |",
             "|---|" + "---|" * len(CHOICES)]
    names = list(data["choices"][CHOICES[0]])
    for name in names:
        cells = []
        for c in CHOICES:
            d = data["choices"][c][name]
            cells.append(f"{d['collisions']}, {d['av_floored']:,} of {d['av_steps']:,}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("| **total** | " + " | ".join(
        f"**{sum(d['collisions'] for d in data['choices'][c].values())}** in "
        f"{sum(d['vehicle_steps'] for d in data['choices'][c].values()):,} vehicle-steps"
        for c in CHOICES) + " |")
    return "\n".join(lines) + "\n"


def make(args) -> None:
    write_json_atomic(args.out / "collisions.json", measure(args.runs, args.duration), indent=1)


def report(args) -> str:
    text = table(json.loads((args.out / "collisions.json").read_text()))
    (args.out / "collisions.md").write_text(text)
    return text


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, runs=(int, 16, "realisations per configuration"),
                           duration=(int, 1800, "T_ob, s (after the 800-s warm-up)"))
    return run_script(parser, argv, "results/ablations/check_collisions.py", make, report,
                      meta_file="meta_collisions.json")


if __name__ == "__main__":
    raise SystemExit(main())
