"""The benchmarks' anchors: SUMO's files for the paper's road, its UPS figure, the memory probes
and a tiny `bench anchors` (SUMO runs only where the bench extra is installed)."""

import json
import re
import subprocess
import sys

import pytest

from tpacc_gym import anchors, bench
from tpacc_gym.core.scenario import Scenario

SC = Scenario(q_in=2000.0, q_on=320.0)
HAS_SUMO = anchors.sumo_binary("sumo") is not None and anchors.sumo_binary("netconvert")


def test_sumo_network_is_the_papers_road():
    files = anchors.sumo_network_xml(SC)
    xs = {m[0]: float(m[1]) for m in re.findall(r'id="(\w)" x="([-0-9.]+)"', files["nod.xml"])}
    assert xs == {"A": 0.0, "B": 10000.0, "C": 10300.0, "D": 15000.0, "R": 10000.0 -
                  SC.road.ramp_length}
    edges = dict(re.findall(r'id="(\w+)".*?speed="([0-9.]+)"', files["edg.xml"]))
    assert edges == {"up": "30", "merge": "30", "down": "30", "ramp": "22.2"}
    assert 'numLanes="2"' in files["edg.xml"].split('id="merge"')[1].split("\n")[0]
    routes = anchors.sumo_routes_xml(SC, 2600, "IDM")
    assert 'vehsPerHour="2000"' in routes and 'begin="800" end="2600" vehsPerHour="320"' in routes
    assert 'length="5" minGap="2.5"' in routes and 'carFollowModel="IDM"' in routes
    assert 'id="on"' not in anchors.sumo_routes_xml(Scenario(q_in=2000.0, q_on=0.0), 2600,
                                                      "Krauss")
    with pytest.raises(ValueError, match="not one of"):
        anchors.sumo_routes_xml(SC, 2600, "W99")


def test_ups_is_read_from_sumos_statistics():
    out = "Performance:\n Duration: 10.91s\n Real time factor: 238.335\n UPS: 119064.625539\n"
    assert anchors.parse_ups(out) == pytest.approx(119064.625539)
    with pytest.raises(RuntimeError, match="no 'UPS:' line"):
        anchors.parse_ups("Simulation ended at time: 2600.00.\n")


def test_memory_probe_reads_the_childs_own_peak(monkeypatch):
    """The child's own memory: its 300 MiB (plus imports), not the 800 MiB its parent held
    when it forked (getrusage's ru_maxrss after exec would report the parent's)."""
    import numpy as np

    parent = np.ones(800 * 2**17)                        # 800 MiB, touched
    monkeypatch.setitem(bench.RSS_PROBES, "tiny", "import numpy\nx = numpy.ones(300 * 2**17)\n")
    child = bench.peak_rss_of_probe("tiny")
    assert 300 < child < bench.peak_rss_mib() - 300 and parent[-1] == 1.0


@pytest.mark.skipif(not HAS_SUMO, reason="SUMO not installed (the bench extra)")
def test_sumo_runs_the_road_and_bench_anchors_pairs_the_figures():
    assert anchors.sumo_updates_per_s(SC, 60, "Krauss") > 1000
    out = subprocess.run([sys.executable, "-m", "tpacc_gym.cli.main", "bench", "anchors",
                          "--repeats", "1", "--sumo-duration", "60", "--no-rss", "--json"],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["median"]["core"] > 0 and result["ratios_median"]["core_to_sumo"] > 0
    assert set(result["median"]) >= {"sumo_Krauss", "sumo_IDM", "env", "vector_env"}
    assert "repeat 1/1: SUMO IDM" in out.stderr                # progress on stderr
