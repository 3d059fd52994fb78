"""The README's examples, as a newcomer meets them: every Python block runs on its own in a
fresh interpreter from the repo root and prints what the README shows below it; every
`tpacc-gym` command line parses; the two fresh-machine commands are those of .ci/run."""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
# what in a block needs which optional module; a block whose module is missing is skipped
# (the extra it needs is named in the README beside it)
NEEDS = {"stable_baselines3": ("stable_baselines3", "load_policy(", "FleetVecEnv"),
         "pettingzoo": ("pettingzoo", "parallel_env"),
         "highway_env": ("highway_env", "rgb_array"), "moviepy": ("moviepy", "Video"),
         "ray": ("ray", 'backend="ray"')}
FENCE = re.compile(r"```(\w+)\n(.*?)```", flags=re.S)


def code_blocks() -> list[tuple[str, str, str, str | None]]:
    """(id, language, code, expected output) of each fenced block; a python block's expected
    output is the ```text block right after it (nothing but blank lines between), if any."""
    found, section, count = [], "top", {}
    pos = 0
    matches = list(FENCE.finditer(README))
    for i, m in enumerate(matches):
        heads = re.findall(r"^#+ (.+)$", README[pos:m.start()], flags=re.M)
        section = heads[-1] if heads else section
        pos = m.end()
        lang, code = m.group(1), m.group(2)
        expected = None
        nxt = matches[i + 1] if i + 1 < len(matches) else None
        if (lang == "python" and nxt is not None and nxt.group(1) == "text"
                and not README[m.end():nxt.start()].strip()):
            expected = nxt.group(2)
        slug = re.sub(r"\W+", "-", section.lower()).strip("-")
        count[slug, lang] = count.get((slug, lang), 0) + 1
        found.append((f"{slug}-{count[slug, lang]}", lang, code, expected))
    return found


PYTHON = [(name, code, out) for name, lang, code, out in code_blocks() if lang == "python"]
BASH = [(name, code) for name, lang, code, _ in code_blocks() if lang == "bash"]


def test_the_readme_has_its_examples():
    sections = {name.rsplit("-", 1)[0] for name, _, _ in PYTHON}
    for part in ("quick-start-the-env", "pictures-and-video-extra-highway", "many-envs-at-once",
                 "the-fleet-env-one-policy-drives-every-automated-vehicle",
                 "evaluating-a-policy-or-a-model", "the-simulator", "p-b-sweeps-local-or-on-ray"):
        assert part in sections, part
    assert sum(out is not None for _, _, out in PYTHON) >= 8    # most show their output


@pytest.mark.parametrize("name, code, expected", PYTHON, ids=[p[0] for p in PYTHON])
def test_python_block_runs_alone_and_prints_what_the_readme_shows(name, code, expected,
                                                                  tmp_path):
    for module, signs in NEEDS.items():
        if any(sign in code for sign in signs) and importlib.util.find_spec(module) is None:
            pytest.skip(f"needs {module}")
    (tmp_path / "results").symlink_to(ROOT / "results")      # "from the repo root", read only
    script = tmp_path / "example.py"
    script.write_text(code)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]), "MPLBACKEND": "Agg"}
    run = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f"README block {name} failed:\n{run.stderr[-3000:]}"
    if expected is not None:
        assert run.stdout == expected, f"README block {name} prints\n{run.stdout}"
    if "plot_episode(" in code:
        assert (tmp_path / "episode.png").stat().st_size > 5000
    if "RecordSmoothVideo" in code:
        assert list((tmp_path / "videos").glob("*.mp4")), "no video written"


def command_lines(block: str) -> list[list[str]]:
    """The `tpacc-gym ...` commands of a bash block as argv lists (continuations joined,
    comments dropped)."""
    out = []
    for line in block.replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        if words[:1] == ["tpacc-gym"]:
            out.append(words[1:])
    return out


COMMANDS = [(name, argv) for name, block in BASH for argv in command_lines(block)]


@pytest.mark.parametrize("name, argv", COMMANDS, ids=[f"{n}:{' '.join(a[:2])}"
                                                      for n, a in COMMANDS])
def test_every_command_line_parses(name, argv):
    from tpacc_gym.cli.main import build_parser

    args = build_parser().parse_args(argv)            # a bad option or value exits here
    assert callable(args.func)


def test_ci_runs_the_readme_commands_as_written():
    part = README.split("**Two commands on a fresh machine.**", 1)[1].split("\n**", 1)[0]
    commands = [c.strip() for c in re.findall(r"```bash\n(.*?)```", part, flags=re.S)]
    commands = [" ".join(line.strip() for line in c.splitlines()) for c in commands]
    assert len(commands) == 2
    ci = (ROOT / ".ci" / "run").read_text()
    for command in commands:
        assert command in ci, command
