"""The examples of the README and of docs/, as a newcomer meets them: every Python block runs
on its own in a fresh interpreter from the repo root and prints what the page shows below it,
line for line and word for word, each number within a tolerance (`same_output`); every
`tpacc-gym` command line parses; the two fresh-machine commands are those of .ci/run; the
README's board table is the board's; every link to a page of docs/ and its anchor resolves.

Exact numbers are not checked here: a change to the physics or to a model's weights moves
them a little and a page should not need new numbers pasted in for that. Exact values live in
the tests of what computes them (determinism, parity, `tests/test_doc_numbers.py`)."""

from __future__ import annotations

import csv
import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["README.md", *sorted(f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md"))]
TEXT = {page: (ROOT / page).read_text() for page in PAGES}
README = TEXT["README.md"]
# what in a block needs which optional module; a block whose module is missing is skipped
# (the extra it needs is named in the page beside it)
NEEDS = {"stable_baselines3": ("stable_baselines3", "load_policy(", "FleetVecEnv"),
         "pettingzoo": ("pettingzoo", "parallel_env"),
         "highway_env": ("highway_env", "rgb_array"), "moviepy": ("moviepy", "Video"),
         "ray": ("ray", 'backend="ray"')}
FENCE = re.compile(r"```(\w+)\n(.*?)```", flags=re.S)
# A printed number: an optional sign, digits, an optional decimal part, not part of a word
# ("s0", "20pct", "K2" are words and must match exactly).
NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?![\w.])")
REL_TOL, UNIT_TOL = 0.10, 10     # each number: within 10 % or 10 units of its last digit


def same_output(actual: str, expected: str) -> str | None:
    """None if `actual` has `expected`'s shape (the same lines, and on each line the same
    words and the same count of numbers) with each number within REL_TOL of the page's or
    UNIT_TOL units of its last printed digit (0.01 for "0.78"); else what differs."""
    got, want = actual.splitlines(), expected.splitlines()
    if len(got) != len(want):
        return f"{len(got)} lines printed, the page shows {len(want)}"
    for k, (g, w) in enumerate(zip(got, want, strict=True), 1):
        if NUMBER.split(g) != NUMBER.split(w):
            return f"line {k} reads {g!r}, the page shows {w!r}"
        for a, e in zip(NUMBER.findall(g), NUMBER.findall(w), strict=True):
            unit = 10.0 ** -len(e.split(".")[1]) if "." in e else 1.0
            if abs(float(a) - float(e)) > max(REL_TOL * abs(float(e)), UNIT_TOL * unit):
                return f"line {k}: {a} where the page shows {e}"
    return None


def code_blocks(page: str) -> list[tuple[str, str, str, str | None]]:
    """(id, language, code, expected output) of each fenced block of a page; a python block's
    expected output is the ```text block right after it (nothing but blank lines between)."""
    text = TEXT[page]
    found, section, count = [], "top", {}
    pos = 0
    matches = list(FENCE.finditer(text))
    stem = Path(page).stem.lower()
    for i, m in enumerate(matches):
        heads = re.findall(r"^#+ (.+)$", text[pos:m.start()], flags=re.M)
        section = heads[-1] if heads else section
        pos = m.end()
        lang, code = m.group(1), m.group(2)
        expected = None
        nxt = matches[i + 1] if i + 1 < len(matches) else None
        if (lang == "python" and nxt is not None and nxt.group(1) == "text"
                and not text[m.end():nxt.start()].strip()):
            expected = nxt.group(2)
        slug = stem + ":" + re.sub(r"\W+", "-", section.lower()).strip("-")
        count[slug, lang] = count.get((slug, lang), 0) + 1
        found.append((f"{slug}-{count[slug, lang]}", lang, code, expected))
    return found


BLOCKS = [block for page in PAGES for block in code_blocks(page)]
PYTHON = [(name, code, out) for name, lang, code, out in BLOCKS if lang == "python"]
BASH = [(name, code) for name, lang, code, _ in BLOCKS if lang == "bash"]


def test_the_pages_have_their_examples():
    sections = {name.rsplit("-", 1)[0] for name, _, _ in PYTHON}
    for part in ("readme:quick-start-the-env", "envs:pictures-and-video-extra-highway",
                 "envs:many-envs-at-once",
                 "envs:the-fleet-env-one-policy-drives-every-automated-vehicle",
                 "ranking:evaluating-a-policy-or-a-model",
                 "simulator:runs-p-b-and-external-control",
                 "simulator:p-b-sweeps-local-or-on-ray"):
        assert part in sections, part
    assert sum(out is not None for _, _, out in PYTHON) >= 8    # most show their output


def test_same_output_takes_small_moves_and_refuses_other_shapes():
    page = "P(B) = 0.78, 95 % Wilson interval [0.69, 0.85]\n2234 veh/h, verdict: beats\n"
    assert same_output(page, page) is None
    assert same_output(page.replace("0.78", "0.85").replace("2234", "2240"), page) is None
    assert "0.95" in same_output(page.replace("0.78", "0.95"), page)       # 17 units off
    assert "2600" in same_output(page.replace("2234", "2600"), page)       # 16 % off
    assert "line 2" in same_output(page.replace("beats", "loses"), page)   # a word
    assert "line 1" in same_output(page.replace("[0.69, 0.85]", "[0.69]"), page)
    assert "lines" in same_output(page + "extra\n", page)
    assert same_output("(32, 17) float32, K_dv=0.6", "(32, 17) float32, K_dv=0.6") is None
    assert same_output("ppo-s1/model", "ppo-s0/model") is not None         # names are words


@pytest.mark.parametrize("name, code, expected", PYTHON, ids=[p[0] for p in PYTHON])
def test_python_block_runs_alone_and_prints_what_the_page_shows(name, code, expected,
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
    assert run.returncode == 0, f"block {name} failed:\n{run.stderr[-3000:]}"
    if expected is not None:
        differs = same_output(run.stdout, expected)
        assert differs is None, f"block {name} prints\n{run.stdout}\n{differs}"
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


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to dashes."""
    text = re.sub(r"[`*_]|<[^>]+>", lambda m: "_" if m.group(0) == "_" else "", heading)
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def anchors(page: str) -> set[str]:
    """Every anchor of a page: its explicit `<a id="...">` and its headings' slugs."""
    text = TEXT[page]
    return (set(re.findall(r'<a id="([\w-]+)"></a>', text))
            | {github_slug(h) for h in re.findall(r"^#+ (.+)$", text, flags=re.M)})


def tracked_text_files() -> list[Path]:
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    return [ROOT / f for f in files if f.endswith((".py", ".md", ".yml", ".toml", ".txt"))]


# `docs/<page>.md#anchor` in code and results; `](<page>.md#anchor)` and `](#anchor)` in links.
CITED = re.compile(r"docs/(\w+\.md)((?:#[\w-]+)(?:, #[\w-]+)*)")
LINKED = re.compile(r"\]\((?:docs/)?(\w+\.md)?#([\w-]+)\)")
BY_NUMBER = re.compile(r"docs/\w+\.md`?,? (?:§ ?|sections? )?\d+(?:\.\d+)?\b(?! ?%)")


def test_every_citation_of_a_docs_page_names_an_anchor_that_exists():
    """Docs are cited by the anchor of a heading, never by a section number: a renumbered or
    retitled section breaks no citation, and a citation of an anchor that is gone fails
    here, naming the file."""
    bad, by_number, count = [], [], 0
    for path in tracked_text_files():
        if path.name == "test_docs.py":
            continue
        text = path.read_text()
        here = str(path.relative_to(ROOT))
        for page, refs in CITED.findall(text):
            count += 1
            if f"docs/{page}" not in TEXT:
                bad.append(f"{here}: docs/{page} does not exist")
                continue
            bad += [f"{here}: docs/{page}{ref}" for ref in re.findall(r"#([\w-]+)", refs)
                    if ref not in anchors(f"docs/{page}")]
        if here in TEXT:                                # the pages' own links
            for page, ref in LINKED.findall(text):
                target = here if not page else ("README.md" if page == "README.md"
                                                else f"docs/{page}")
                count += 1
                if target not in TEXT or ref not in anchors(target):
                    bad.append(f"{here}: ({page}#{ref})")
        by_number += [f"{here}: {m.group(0)}" for m in BY_NUMBER.finditer(text)]
    assert count > 100, count                          # the citations are found at all
    assert not bad, bad
    assert not by_number, by_number


def test_the_citation_check_catches_a_number_and_a_lost_anchor():
    assert BY_NUMBER.search("the rule (docs/model.md 8.1) says") is not None
    assert BY_NUMBER.search("see `docs/training.md` 5") is not None
    assert BY_NUMBER.search("docs/model.md#model-switches") is None
    assert "model-switches" in anchors("docs/model.md")
    assert "no-such-section" not in anchors("docs/model.md")
    assert github_slug("How agents are ranked") == "how-agents-are-ranked"
    assert github_slug("P(B) sweeps, local or on Ray") == "pb-sweeps-local-or-on-ray"


def test_the_readme_leads_and_its_board_table_is_the_board():
    """At most ~250 lines; the table under "Where the board stands" is results/leaderboard's
    (q_P to 0.1 veh/h, the verdict against the best classical law)."""
    assert len(README.splitlines()) <= 250
    part = README.split("## Where the board stands", 1)[1].split("\n## ", 1)[0]
    table = [[c.strip() for c in line.strip("|").split("|")]
             for line in part.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert len(table) >= 8
    with open(ROOT / "results" / "leaderboard" / "leaderboard.csv", newline="") as f:
        board = {row["agent"]: row for row in csv.DictReader(f)}
    for agent, q20, q2, verdict in table:
        row = board[agent]
        for shown, key in ((q20, "q_p_20pct"), (q2, "q_p_2pct")):
            assert shown == (f"{float(row[key]):.1f}" if row[key] else "–"), (agent, key)
        assert verdict == (row["vs_best_classical"] or "(the bar)"), agent
