"""The benchmarks' anchors: SUMO on the same road and highway-env's merge-v0.

SUMO (the `eclipse-sumo` wheel, extra `bench`) runs the paper's road as SUMO sees it: a
single-lane main road of `road.length` m at v_free, an on-ramp of `road.ramp_length` m at
v_free,on joining it over a two-lane merging section of `road.merge_length` m from x_on, and
the scenario's flows q_in from t = 0 and q_on from the end of the warm-up, 1-s steps. Vehicles
are 7.5 m long with the gaps measured as KK measures them (length 5 m + minGap 2.5 m = d). The
figure is SUMO's own "UPS" (vehicle updates per second of wall time) for the whole run, as it
prints with `--duration-log.statistics`.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from tpacc_gym.core.scenario import Scenario
from tpacc_gym.extras import MissingExtra, missing_message

# SUMO car-following models the anchor runs (its default first); the fastest one is the anchor.
SUMO_MODELS = ("Krauss", "IDM")
# Vehicle length and minimum gap in SUMO, m: together the KK vehicle length d.
SUMO_LENGTH_M, SUMO_MIN_GAP_M = 5.0, 2.5


def sumo_binary(name: str = "sumo") -> str | None:
    """Path of a SUMO program (`sumo`, `netconvert`): the eclipse-sumo wheel's, else on PATH."""
    try:
        import sumo

        path = Path(sumo.SUMO_HOME) / "bin" / name
        if path.exists():
            return str(path)
    except ImportError:
        pass
    return shutil.which(name)


def sumo_network_xml(scenario: Scenario) -> dict[str, str]:
    """The plain-XML node, edge and connection files of the road (file suffix -> text)."""
    road, v_free = scenario.road, scenario.kk.v_free
    merge_end = road.x_on + road.merge_length
    nodes = (f'<nodes>\n  <node id="A" x="0" y="0"/>\n  <node id="B" x="{road.x_on:g}" y="0"/>\n'
             f'  <node id="C" x="{merge_end:g}" y="0"/>\n'
             f'  <node id="D" x="{road.length:g}" y="0"/>\n'
             f'  <node id="R" x="{road.x_on - road.ramp_length:g}" y="-50"/>\n</nodes>\n')
    edges = (f'<edges>\n'
             f'  <edge id="up" from="A" to="B" numLanes="1" speed="{v_free:g}"/>\n'
             f'  <edge id="merge" from="B" to="C" numLanes="2" speed="{v_free:g}"/>\n'
             f'  <edge id="down" from="C" to="D" numLanes="1" speed="{v_free:g}"/>\n'
             f'  <edge id="ramp" from="R" to="B" numLanes="1" speed="{road.v_free_on:g}"/>\n'
             f'</edges>\n')
    connections = ('<connections>\n'
                   '  <connection from="up" to="merge" fromLane="0" toLane="1"/>\n'
                   '  <connection from="ramp" to="merge" fromLane="0" toLane="0"/>\n'
                   '  <connection from="merge" to="down" fromLane="1" toLane="0"/>\n'
                   '</connections>\n')
    return {"nod.xml": nodes, "edg.xml": edges, "con.xml": connections}


def sumo_routes_xml(scenario: Scenario, end_s: int, model: str) -> str:
    """Routes: q_in on the main road from t = 0, q_on on the ramp from the warm-up's end."""
    if model not in SUMO_MODELS:
        raise ValueError(f"model = {model!r} is not one of {list(SUMO_MODELS)}")
    warm = scenario.warmup_steps
    on_ramp = (f'  <flow id="on" type="car" route="r_on" begin="{warm}" end="{end_s}" '
               f'vehsPerHour="{scenario.q_on:g}" departSpeed="max"/>\n'
               if scenario.q_on > 0 and end_s > warm else "")
    return (f'<routes>\n'
            f'  <vType id="car" length="{SUMO_LENGTH_M:g}" minGap="{SUMO_MIN_GAP_M:g}" '
            f'maxSpeed="{scenario.kk.v_free:g}" carFollowModel="{model}"/>\n'
            f'  <route id="r_main" edges="up merge down"/>\n'
            f'  <route id="r_on" edges="ramp merge down"/>\n'
            f'  <flow id="main" type="car" route="r_main" begin="0" end="{end_s}" '
            f'vehsPerHour="{scenario.q_in:g}" departSpeed="max" departLane="best"/>\n'
            f'{on_ramp}</routes>\n')


def parse_ups(output: str) -> float:
    """SUMO's "UPS" (vehicle updates per second) from its `--duration-log.statistics` output."""
    match = re.search(r"^\s*UPS:\s*([0-9.]+)", output, re.MULTILINE)
    if match is None:
        raise RuntimeError(f"no 'UPS:' line in SUMO's output:\n{output[-2000:]}")
    return float(match.group(1))


def sumo_updates_per_s(scenario: Scenario, duration_s: int, model: str = "Krauss") -> float:
    """Vehicle updates per second of SUMO on the road for warm-up + duration_s s (one run)."""
    sumo, netconvert = sumo_binary("sumo"), sumo_binary("netconvert")
    if sumo is None or netconvert is None:
        raise MissingExtra(missing_message("bench", "the SUMO anchor", "no sumo/netconvert "
                                           "found"), "bench", "the SUMO anchor")
    end = scenario.warmup_steps + int(duration_s)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for suffix, text in sumo_network_xml(scenario).items():
            (folder / f"road.{suffix}").write_text(text)
        (folder / "road.rou.xml").write_text(sumo_routes_xml(scenario, end, model))
        subprocess.run([netconvert, "--node-files", "road.nod.xml", "--edge-files",
                        "road.edg.xml", "--connection-files", "road.con.xml", "-o",
                        "road.net.xml", "--no-turnarounds", "--no-warnings"], cwd=folder,
                       check=True, capture_output=True, text=True)
        run = subprocess.run([sumo, "-n", "road.net.xml", "-r", "road.rou.xml",
                              "--step-length", "1", "--end", str(end), "--no-step-log",
                              "--no-warnings", "--duration-log.statistics"], cwd=folder,
                             check=True, capture_output=True, text=True)
    return parse_ups(run.stdout + run.stderr)


def highway_merge_stepper():
    """A step function of highway-env's merge-v0 (random actions, resets itself), or None
    without highway-env."""
    try:
        import gymnasium as gym
        import highway_env
    except ImportError:
        return None
    gym.register_envs(highway_env)
    env = gym.make("merge-v0")
    env.reset(seed=0)

    def step() -> int:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
        return 0

    return step
