"""Import direction (STYLE.md): the core pulls in neither gymnasium, matplotlib nor torch."""

import subprocess
import sys


def modules_after_import(module: str) -> set[str]:
    code = f"import sys, {module}; print('\\n'.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_core_imports_no_gymnasium_matplotlib_or_torch():
    loaded = modules_after_import("tpacc_gym.core")
    for heavy in ("gymnasium", "matplotlib", "torch"):
        assert heavy not in loaded, f"tpacc_gym.core imported {heavy}"


def test_top_level_package_does_not_load_matplotlib():
    assert "matplotlib" not in modules_after_import("tpacc_gym")


def test_core_modules_import_nothing_above_the_core():
    from pathlib import Path

    core = Path(__file__).parents[1] / "tpacc_gym" / "core"
    for path in core.glob("*.py"):
        text = path.read_text()
        for upper in ("tpacc_gym.metrics", "tpacc_gym.envs", "tpacc_gym.plots",
                      "tpacc_gym.simulation", "tpacc_gym.cli"):
            assert upper not in text, f"{path.name} imports {upper}"


def test_env_is_registered_whichever_is_imported_first():
    for code in ("import tpacc_gym, gymnasium as gym; assert 'TPACC-OnRamp-v0' in gym.registry",
                 "import gymnasium as gym, tpacc_gym; assert 'TPACC-OnRamp-v0' in gym.registry",
                 "import tpacc_gym.core, sys; assert 'gymnasium' not in sys.modules; "
                 "import gymnasium as gym; assert 'TPACC-OnRamp-v0' in gym.registry"):
        subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_the_package_does_not_import_agents_or_training():
    """agents/ and training/ sit above tpacc_gym; the CLI (the application layer) imports
    training/ only inside the `evaluate` command and its parser."""
    from pathlib import Path

    pkg = Path(__file__).parents[1] / "tpacc_gym"
    for path in pkg.rglob("*.py"):
        if path.parent.name == "cli":
            continue
        text = path.read_text()
        for upper in ("import agents", "from agents", "import training", "from training"):
            assert upper not in text, f"{path.relative_to(pkg)} has '{upper}'"
    assert "agents" not in modules_after_import("tpacc_gym.envs")
