"""The README's Python examples run as written."""

import re
from pathlib import Path

import numpy as np
import pytest

from tpacc_gym.control.reward import DEFAULT_WEIGHTS, REWARD_TERMS

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def blocks(section: str) -> list[str]:
    part = README.split(section, 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", part, flags=re.S)


def test_quick_start_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (code,) = blocks("## Quick start")
    namespace: dict = {}
    exec(compile(code, "README quick start", "exec"), namespace)
    assert namespace["done"] and np.isfinite(namespace["ret"])
    terms = namespace["terms"]                   # every term's episode sum, all costs here
    assert set(terms) == set(REWARD_TERMS) and terms["efficiency"] <= 0.0
    assert sum(w * terms[t] for t, w in DEFAULT_WEIGHTS.items()) == pytest.approx(
        namespace["ret"])
    assert (tmp_path / "episode.png").stat().st_size > 5000
    assert list((tmp_path / "videos").glob("*.mp4"))


def test_fleet_env_example_runs(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("pettingzoo")
    monkeypatch.chdir(tmp_path)
    (code,) = blocks("## The fleet env")
    namespace: dict = {}
    exec(compile(code, "README fleet env", "exec"), namespace)
    assert namespace["total"] < 0.0 and not namespace["env"].agents
    assert namespace["model"].num_timesteps >= 3 * 64 * namespace["vec"].num_envs


def test_using_it_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = "\n".join(blocks("## Using it"))
    code = code.replace("duration=1800", "duration=120").replace("runs=100", "runs=2")
    namespace: dict = {"__name__": "readme"}            # the sweep example stays guarded
    exec(compile(code, "README using it", "exec"), namespace)
    assert namespace["est"].runs == 2
    assert namespace["est"].queue_max == 0 and not namespace["est"].throttled


def test_ci_runs_the_readme_commands_as_written():
    part = README.split("## Two commands on a fresh machine", 1)[1].split("\n## ", 1)[0]
    commands = [c.strip() for c in re.findall(r"```bash\n(.*?)```", part, flags=re.S)]
    assert len(commands) == 2
    ci = (Path(__file__).resolve().parents[1] / ".ci" / "run").read_text()
    for command in commands:
        assert command in ci, command
