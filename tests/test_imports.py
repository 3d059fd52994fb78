"""Import direction (docs/architecture.md): layers that show in the folders, imports one way only.

Every module of tpacc_gym/ (tpacc_gym.agents and tpacc_gym.training included) and results/ is
read with `ast` (imports inside functions count too, and so do `importlib.import_module`,
`__import__` and `importlib.util.find_spec` with a literal name; nothing is exempt). A module
may import its own layer group and the layers below it, never a layer above nor a peer group of
the same rank.
"""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]

# (rank, group, module prefixes), lowest first. Groups of equal rank may not import each other.
LAYERS = (
    (0, "base", ("tpacc_gym.extras", "tpacc_gym.files", "tpacc_gym.provenance",
                 "tpacc_gym.progress", "tpacc_gym.registration", "tpacc_gym.zoo",
                 "tpacc_gym.processes")),
    (1, "core", ("tpacc_gym.core",)),
    (2, "control", ("tpacc_gym.control",)),
    (3, "metrics", ("tpacc_gym.metrics",)),
    (4, "plots", ("tpacc_gym.plots",)),
    (5, "simulation", ("tpacc_gym.simulation",)),
    (6, "package", ("tpacc_gym",)),           # tpacc_gym/__init__.py: the public facade
    # the policies the core's users need (sweep specs name them), below experiments and envs
    (6.5, "agents", ("tpacc_gym.agents",)),
    (7, "experiments", ("tpacc_gym.experiments",)),
    (7, "envs", ("tpacc_gym.envs",)),
    (8, "tools", ("tpacc_gym.bench", "tpacc_gym.soak", "tpacc_gym.anchors")),
    (10, "training", ("tpacc_gym.training",)),
    (11, "cli", ("tpacc_gym.cli",)),
    (12, "results", ("results",)),
)
PROJECT_ROOTS = ("tpacc_gym", "results")
# Calls that import a module named by their first argument (a literal string counts as an import).
STRING_IMPORTS = {("importlib", "import_module"), ("importlib.util", "find_spec"),
                  ("util", "find_spec"), (None, "__import__"), (None, "import_module"),
                  (None, "find_spec")}
# Libraries the physics core (and the control layer on it) must never import.
HEAVY = ("gymnasium", "matplotlib", "torch", "stable_baselines3", "yaml", "highway_env", "ray",
         "pettingzoo")


def layer_of(module: str) -> tuple[int, str]:
    """(rank, group) of a dotted module name: the longest matching prefix wins."""
    best = None
    for rank, group, prefixes in LAYERS:
        for prefix in prefixes:
            if module == prefix or module.startswith(prefix + "."):
                if best is None or len(prefix) > best[0]:
                    best = (len(prefix), rank, group)
    assert best is not None, f"{module} belongs to no layer: add it to LAYERS"
    return best[1], best[2]


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def project_modules() -> dict[str, Path]:
    out = {}
    for root in PROJECT_ROOTS:
        for path in sorted((ROOT / root).rglob("*.py")):
            out[module_name(path)] = path
    return out


def _string_import(node: ast.Call) -> str | None:
    """The module a call like importlib.import_module("x") names by a literal, else None."""
    func = node.func
    if isinstance(func, ast.Attribute):
        owner = ast.unparse(func.value)
        key = (owner, func.attr)
    elif isinstance(func, ast.Name):
        key = (None, func.id)
    else:
        return None
    if key not in STRING_IMPORTS or not node.args:
        return None
    arg = node.args[0]
    return arg.value if isinstance(arg, ast.Constant) and isinstance(arg.value, str) else None


def imports_of(path: Path, source: str | None = None) -> list[tuple[str, int]]:
    """Absolute imports of a file, (module, line); `from a import b` gives `a.b` if that is a
    project module, else `a`; a string import with a literal name counts as `import name`."""
    found = []
    for node in ast.walk(ast.parse(path.read_text() if source is None else source)):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found += [(f"{node.module}.{a.name}", node.lineno) for a in node.names]
        elif isinstance(node, ast.Call) and (name := _string_import(node)):
            found.append((name, node.lineno))
    return found


def resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The project module `name` refers to (dropping a trailing attribute), or None."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def violations(mod: str, path: Path, modules: dict[str, Path], source: str | None = None
               ) -> list[str]:
    """The imports of module `mod` (file `path`, or `source`) that go up or sideways."""
    rank, group = layer_of(mod)
    bad = []
    for name, line in imports_of(path, source):
        target = resolve(name, modules)
        if target is None:
            continue
        t_rank, t_group = layer_of(target)
        if t_rank > rank or (t_rank == rank and t_group != group):
            bad.append(f"{path.relative_to(ROOT)}:{line} ({group}) imports {target} "
                       f"({t_group})")
    return bad


def test_every_import_goes_down_the_layers():
    modules = project_modules()
    bad = [v for mod, path in modules.items() for v in violations(mod, path, modules)]
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


# What control/policy.py did before the one namespace (0.2.0, under today's names): loading the
# policies by
# string, which a reader of import statements never saw.
OLD_CONTROL_POLICY = """
import importlib

def policy_problem(spec):
    presets = importlib.import_module("tpacc_gym.agents.presets").PRESETS

def resolve_policy(spec, trusted=()):
    return importlib.import_module("tpacc_gym.agents").make_policy(spec)
"""


def test_a_string_import_up_the_layers_is_caught():
    modules = project_modules()
    path = ROOT / "tpacc_gym" / "control" / "policy.py"
    bad = violations("tpacc_gym.control.policy", path, modules, OLD_CONTROL_POLICY)
    assert len(bad) == 2 and all("imports tpacc_gym.agents" in b for b in bad), bad
    assert imports_of(path, "import importlib.util\nimportlib.util.find_spec('tpacc_gym')") \
        == [("importlib.util", 1), ("tpacc_gym", 2)]


def test_no_import_cycles_between_modules():
    modules = project_modules()
    graph = {m: {t for n, _ in imports_of(p) if (t := resolve(n, modules)) and t != m}
             for m, p in modules.items()}
    # a package's __init__ is imported by its submodules implicitly: not an edge here
    state, stack = {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycle = stack[stack.index(t):] + [t]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_the_core_and_control_import_no_heavy_library():
    for folder in ("core", "control"):
        for path in sorted((ROOT / "tpacc_gym" / folder).glob("*.py")):
            for name, line in imports_of(path):
                assert name.split(".")[0] not in HEAVY, f"{path.name}:{line} imports {name}"


def modules_after_import(code: str) -> set[str]:
    code += "; import sys; print('\\n'.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=300)
    return set(out.stdout.split())


def test_importing_the_package_loads_no_plotting_torch_or_env_code():
    loaded = modules_after_import("import tpacc_gym")
    for heavy in ("matplotlib", "torch", "stable_baselines3", "tpacc_gym.envs",
                  "tpacc_gym.training"):
        assert heavy not in loaded, f"import tpacc_gym loaded {heavy}"


def test_env_is_registered_whichever_is_imported_first():
    for code in ("import tpacc_gym, gymnasium as gym; assert 'TPACC-OnRamp-v0' in gym.registry",
                 "import gymnasium as gym, tpacc_gym; assert 'TPACC-OnRamp-v0' in gym.registry",
                 "import tpacc_gym.core, gymnasium as gym; "
                 "assert 'TPACC-OnRamp-v0' in gym.registry"):
        subprocess.run([sys.executable, "-c", code], check=True, timeout=300)
