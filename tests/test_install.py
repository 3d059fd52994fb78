"""The package installs anywhere: version, package data, licence, and a core install without the
extras (optional libraries blocked) whose commands work or say in one line which extra they need.
`.ci/wheel_check` does the same with the built wheel in a fresh venv."""

import ast
import fnmatch
import importlib.metadata
import json
import subprocess
import sys
from pathlib import Path

import pytest

import tpacc_gym
from tpacc_gym import extras
from tpacc_gym.cli.main import build_parser, main
from tpacc_gym.extras import MissingExtra, require

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("tpacc_gym",)          # one namespace: tpacc_gym.agents, tpacc_gym.training

# The optional libraries (top-level module names) and the pip distributions that bring them.
BLOCKED = ("yaml", "stable_baselines3", "torch", "tensorboard", "rich", "highway_env", "pygame",
           "moviepy", "ray", "pettingzoo", "rl_zoo3", "sumo", "cma")
DISTRIBUTION = {"stable-baselines3": "stable_baselines3", "torch": "torch",
                "tensorboard": "tensorboard", "pyyaml": "yaml", "rich": "rich",
                "highway-env": "highway_env", "moviepy": "moviepy", "ray": "ray",
                "pettingzoo": "pettingzoo", "rl_zoo3": "rl_zoo3", "eclipse-sumo": "sumo",
                "cma": "cma"}

# Python run before the code under test: every import of an optional library fails as if it were
# not installed; each attempt is recorded in ATTEMPTS as (module, file that imports it).
BLOCKER = f"""
import sys
BLOCKED = {BLOCKED!r}
ATTEMPTS = []
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLOCKED:
            f = sys._getframe(1)
            while f is not None and (f.f_code.co_filename.startswith("<frozen")
                                     or "importlib" in f.f_code.co_filename):
                f = f.f_back
            ATTEMPTS.append((name, f.f_code.co_filename if f is not None else "?"))
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None
sys.meta_path.insert(0, _Block())
for _m in BLOCKED:
    try:
        __import__(_m)
    except ImportError:
        pass
    else:
        raise SystemExit(f"the blocker let {{_m}} through")
ATTEMPTS.clear()
"""


def run_core_only(code: str, *args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCKER + code, *args], capture_output=True,
                          text=True, timeout=600, cwd=cwd)


def run_cli_core_only(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return run_core_only("from tpacc_gym.cli.main import main\n"
                         "raise SystemExit(main(sys.argv[1:]))", *args, cwd=cwd)


def pyproject() -> dict:
    tomllib = pytest.importorskip("tomllib", reason="tomllib is in Python 3.11+")
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


# ---------------------------------------------------------------- version ------------------


def test_version_flag(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out == f"tpacc-gym {tpacc_gym.__version__}\n"


def test_version_has_one_source_and_the_installed_metadata_agrees():
    toml = pyproject()
    project = toml["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert toml["tool"]["setuptools"]["dynamic"]["version"] == {
        "attr": "tpacc_gym.__version__"}
    # setuptools reads it without importing the package (numpy and numba are not in the build
    # env): a plain string assigned at the top level of tpacc_gym/__init__.py
    tree = ast.parse((ROOT / "tpacc_gym" / "__init__.py").read_text())
    literal = [n.value.value for n in tree.body if isinstance(n, ast.Assign)
               and [getattr(t, "id", None) for t in n.targets] == ["__version__"]
               and isinstance(n.value, ast.Constant)]
    assert literal == [tpacc_gym.__version__]
    assert importlib.metadata.version("tpacc-gym") == tpacc_gym.__version__, \
        "the installed metadata is stale: reinstall (pip install -e .)"


# ---------------------------------------------------------------- pyproject ----------------


def test_package_data_covers_every_data_file_of_the_packages():
    patterns = pyproject()["tool"]["setuptools"]["package-data"]
    data = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*") if p.is_file()
            and p.suffix not in (".py", ".pyc") and "__pycache__" not in p.parts
            and p.name != "README.md"]                  # the READMEs are not read at run time
    assert any(p.name == "ppo.yml" for p in data)
    missing = []
    for path in data:
        rel = path.relative_to(ROOT)
        pkg, inside = rel.parts[0], "/".join(rel.parts[1:])
        if not any(fnmatch.fnmatch(inside, pat) for pat in patterns.get(pkg, [])):
            missing.append(str(rel))
    assert not missing, f"not in [tool.setuptools.package-data], so not in the wheel: {missing}"


def test_licence_and_classifiers():
    project = pyproject()["project"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "2026 the tpacc-gym authors" in text
    assert project["license"] == "MIT" and project["license-files"] == ["LICENSE"]
    assert project["requires-python"] == ">=3.10"
    # classifiers name only the Python versions CI tests
    versions = [c.rsplit(" :: ", 1)[1] for c in project["classifiers"]
                if c.startswith("Programming Language :: Python :: 3.")]
    assert versions == ["3.11"]
    # PEP 639: with a licence expression, setuptools refuses "License ::" classifiers
    assert not [c for c in project["classifiers"] if c.startswith("License ::")]


def test_extras_module_knows_every_optional_dependency():
    optional = pyproject()["project"]["optional-dependencies"]
    for extra, modules in extras.EXTRAS.items():
        for requirement in optional[extra]:
            name = requirement.split(">")[0].split("=")[0].split("[")[0].strip().lower()
            assert DISTRIBUTION[name] in {m.partition(".")[0] for m in modules}, (
                f"{name} of [{extra}] not in EXTRAS")
    assert set(extras.EXTRAS) == set(optional) - {"dev", "all"}
    assert set(BLOCKED) == {m.partition(".")[0] for mods in extras.EXTRAS.values()
                            for m in mods}


# ---------------------------------------------------------------- extras.require -----------


def test_require_returns_the_module():
    import json

    assert require("json", "train", "x") is json


def test_require_names_the_extra_in_one_line():
    with pytest.raises(MissingExtra) as exc_info:
        require("tpacc_gym_no_such_module", "train", "tpacc-gym train")
    exc = exc_info.value
    assert isinstance(exc, ImportError) and exc.extra == "train"
    assert exc.feature == "tpacc-gym train" and exc.name == "tpacc_gym_no_such_module"
    assert str(exc) == ('tpacc-gym train needs the "train" extra: pip install '
                        '"tpacc-gym[train]" (No module named \'tpacc_gym_no_such_module\')')


def test_require_reports_a_missing_dependency_of_an_installed_library(tmp_path, monkeypatch):
    (tmp_path / "fake_optional_lib.py").write_text("import fake_missing_dependency\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(MissingExtra) as exc_info:
        require("fake_optional_lib", "highway", "TPACC-HighwayMerge-v0")
    message = str(exc_info.value)
    assert "\n" not in message and 'pip install "tpacc-gym[highway]"' in message
    assert "fake_missing_dependency" in message and message.startswith("TPACC-HighwayMerge-v0")


def test_require_refuses_an_unknown_extra():
    with pytest.raises(ValueError, match="unknown extra 'gpu'"):
        require("json", "gpu", "x")
    with pytest.raises(ValueError, match="unknown extra"):
        extras.require_extra("gpu", "x")


def test_extras_imports_nothing_of_the_project():
    tree = ast.parse((ROOT / "tpacc_gym" / "extras.py").read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [n for n in names if n.split(".")[0] in PACKAGES]


def test_the_parser_builds_without_optional_libraries():
    out = run_core_only("from tpacc_gym.cli.main import build_parser\nbuild_parser()\n"
                        "import tpacc_gym.training.train, tpacc_gym.training.evaluate\n"
                        "import tpacc_gym.training.config, tpacc_gym.agents\n"
                        "try:\n    import yaml\nexcept ImportError:\n    pass\n"
                        "print(repr(ATTEMPTS))")
    assert out.returncode == 0, out.stderr
    attempts = ast.literal_eval(out.stdout.strip())
    assert ("yaml", "<string>") in attempts, f"the blocker does not record: {attempts}"
    ours = [(name, f) for name, f in attempts
            if any(Path(f).is_relative_to(ROOT / pkg) for pkg in PACKAGES)]
    assert not ours, f"the project tried optional libraries: {ours}"
    build_parser()                                      # and with them, as before


# ---------------------------------------------------------------- a core install -----------


# Commands run in one core-only process, one after the other (main() as the command calls it;
# an exception escaping main() fails the process with its traceback).
HELP = [["--help"], ["train", "--help"], ["evaluate", "--help"], ["sweep", "--help"],
        ["bench", "env", "--help"]]
SIMULATE = ["simulate", "--duration", "60", "--q-on", "0"]
NEEDS_EXTRA = [
    (["evaluate", "--agents", "human", "--out", "{tmp}/ev", "--world", "highway"], "highway",
     "tpacc-gym evaluate --world highway"),
    (["evaluate", "--agents", "{tmp}/model.zip", "--out", "{tmp}/ev"], "train",
     "tpacc-gym evaluate of an SB3 model"),
    (["sweep", "--backend", "ray", "--flows", "100", "--runs", "1", "--out", "{tmp}/sw"], "ray",
     "tpacc-gym sweep --backend ray"),
]
BATCH = """
import contextlib, io, json
from tpacc_gym.cli.main import main
results = []
for argv in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    results.append({"code": code, "out": out.getvalue(), "err": err.getvalue()})
print(json.dumps(results))
"""


@pytest.fixture(scope="module")
def core_only(tmp_path_factory):
    """{tuple(argv): (exit code, stdout, stderr)} of the commands above on a core install."""
    tmp = tmp_path_factory.mktemp("core_only")
    argvs = [*HELP, SIMULATE, *([a.format(tmp=tmp) for a in args] for args, _, _ in NEEDS_EXTRA)]
    out = run_core_only(BATCH, json.dumps(argvs))
    assert out.returncode == 0, out.stderr
    results = json.loads(out.stdout)
    return tmp, {tuple(argv): (r["code"], r["out"], r["err"])
                 for argv, r in zip(argvs, results, strict=True)}


@pytest.mark.parametrize("args", HELP)
def test_help_works_without_the_extras(core_only, args):
    code, out, err = core_only[1][tuple(args)]
    assert code == 0 and not err
    assert out.startswith("usage: tpacc-gym")


def test_simulate_works_without_the_extras(core_only):
    code, out, err = core_only[1][tuple(SIMULATE)]
    assert code == 0, err
    assert "no breakdown" in out


def test_train_without_the_train_extra_says_so_in_one_line(tmp_path):
    out = run_cli_core_only("train", "--algo", "ppo", "--out", str(tmp_path / "run"))
    assert out.returncode == 2
    assert "Traceback" not in out.stderr and not out.stdout
    assert out.stderr == ('tpacc-gym: tpacc-gym train needs the "train" extra: pip install '
                          '"tpacc-gym[train]" (No module named \'stable_baselines3\')\n')
    assert not list(tmp_path.iterdir()), "it started before saying the extra is missing"


@pytest.mark.parametrize(("args", "extra", "feature"), NEEDS_EXTRA)
def test_a_command_that_needs_an_extra_says_which_in_one_line(core_only, args, extra, feature):
    tmp, results = core_only
    code, out, err = results[tuple(a.format(tmp=tmp) for a in args)]
    assert code == 2 and not out
    (line,) = err.splitlines()
    assert line.startswith(f"tpacc-gym: {feature}")
    assert f'needs the "{extra}" extra: pip install "tpacc-gym[{extra}]"' in line
    assert not list(tmp.iterdir()), "a command started before saying the extra is missing"


def test_script_entry_points_say_which_extra_in_one_line(tmp_path):
    out = run_core_only("from tpacc_gym.training.train import main\n"
                        "raise SystemExit(main(sys.argv[1:]))",
                        "--algo", "ppo", "--out", str(tmp_path / "run"))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.startswith("train: tpacc-gym train needs the \"train\" extra")


def test_the_envs_without_the_highway_extra():
    code = """
import gymnasium as gym
from tpacc_gym.extras import MissingExtra
env = gym.make("tpacc_gym:TPACC-OnRamp-v0")
env.reset(seed=0)
env.step(env.action_space.sample())
env = gym.make("TPACC-OnRamp-v0", render_mode="rgb_array")
env.reset(seed=0)
try:
    env.render()
except MissingExtra as exc:
    print(exc)
try:
    gym.make("TPACC-HighwayMerge-v0")
except MissingExtra as exc:
    print(exc)
"""
    out = run_core_only(code)
    assert out.returncode == 0, out.stderr
    render, highway = out.stdout.splitlines()
    assert render.startswith('render_mode="rgb_array" needs the "highway" extra: pip install '
                             '"tpacc-gym[highway]"')
    assert highway.startswith('TPACC-HighwayMerge-v0 needs the "highway" extra: pip install '
                              '"tpacc-gym[highway]"')
