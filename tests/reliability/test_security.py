"""Data that cannot run code: a sweep spec naming Python, a hyperparameter file's policy_kwargs,
and the documentation of the files that are pickles (model zips, replay buffers)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

import tpacc_gym as tg
from tpacc_gym.agents.specs import check_policy_spec, policy_code, resolve_policy
from tpacc_gym.experiments import Curve, SweepSpec, run_sweep

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
ROAD = tg.RoadParams(length=4000.0, x_on=3000.0)
EXTERNAL = tg.Scenario(q_in=2000, road=ROAD, warmup=100, av_share=0.2, av_model="external")


def spec_with_policy(policy: str) -> SweepSpec:
    return SweepSpec(curves=(Curve("x", EXTERNAL, "q_on", (300.0,), policy=policy),),
                     runs=2, duration=60, chunk=2)


def test_a_sweep_spec_naming_os_system_is_refused_before_any_work(tmp_path):
    proof = tmp_path / "pwned"
    spec = tmp_path / "spec.json"
    spec.write_text(spec_with_policy(f"os:system:touch {proof}").to_json())
    out = subprocess.run([sys.executable, "-m", "tpacc_gym.cli.main", "sweep", "--spec",
                          str(spec), "--out", str(tmp_path / "out"), "--workers", "1"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "names Python code (os:system)" in out.stderr and "--trust-code os:system" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert not proof.exists() and not (tmp_path / "out").exists()
    with pytest.raises(ValueError, match="names Python code"):
        resolve_policy(f"os:system:touch {proof}")
    assert not proof.exists()


@pytest.mark.parametrize("spec, code", [
    ("idm", None), ("agents:make_policy:idm", None), ("results/models/x/model.zip", None),
    ("tpacc_gym.agents:make_policy:idm", None),
    ("agents:make_policy:/abs/model.npz", None), ("os:system:ls", "os:system"),
    ("subprocess:getoutput:id", "subprocess:getoutput"), ("a.b_c:f:", "a.b_c:f"),
])
def test_what_a_policy_spec_names(spec, code):
    assert policy_code(spec) == code


def test_a_trusted_factory_runs_and_unknown_presets_or_missing_models_fail_first(tmp_path):
    sys.path.insert(0, str(HERE))
    try:
        result = run_sweep(spec_with_policy("trusted_factory:make:0.0"), tmp_path / "ok",
                           workers=1, progress=False, trusted_code=["trusted_factory:make"])
        assert result.ran == 2
    finally:
        sys.path.remove(str(HERE))
    with pytest.raises(ValueError, match="names Python code .trusted_factory:make."):
        run_sweep(spec_with_policy("trusted_factory:make:0.0"), tmp_path / "no",
                  progress=False)
    with pytest.raises(ValueError, match="neither an agents preset"):
        run_sweep(spec_with_policy("no-such-preset"), tmp_path / "p", progress=False)
    with pytest.raises(ValueError, match="model file .*missing.zip does not exist"):
        run_sweep(spec_with_policy(str(tmp_path / "missing.zip")), tmp_path / "m",
                  progress=False)
    for folder in ("no", "p", "m"):
        assert not (tmp_path / folder).exists()
    with pytest.raises(ValueError, match="must name an agents preset"):
        check_policy_spec("  ")


def write_hyperparams(tmp_path, policy_kwargs: str) -> Path:
    path = tmp_path / "ppo.yml"
    path.write_text("TPACC-OnRamp-v0:\n  n_timesteps: 1000\n  policy: MlpPolicy\n"
                    f"  policy_kwargs: {json.dumps(policy_kwargs)}\n")
    return path


@pytest.mark.parametrize("text", [
    "nn.modules.module.torch.os.system('touch {proof}') or dict()",
    "dict(net_arch=[64], activation_fn=nn.modules.module.torch.os.system('touch {proof}'))",
    "dict(net_arch=__import__('os').system('touch {proof}'))",
    "dict(net_arch=[64], features_extractor_class=nn.ReLU)",
    "dict(**{{'net_arch': [1]}})",
])
def test_policy_kwargs_that_would_run_code_are_refused(tmp_path, text):
    pytest.importorskip("torch")
    from tpacc_gym.training.config import load_hyperparams

    proof = tmp_path / "pwned"
    path = write_hyperparams(tmp_path, text.format(proof=proof))
    with pytest.raises(ValueError, match="policy_kwargs"):
        load_hyperparams(path, "ppo")
    assert not proof.exists()


def test_policy_kwargs_of_the_whitelist_are_read_without_eval(tmp_path):
    torch = pytest.importorskip("torch")
    from tpacc_gym.training.config import load_hyperparams

    path = write_hyperparams(tmp_path, "dict(net_arch=dict(pi=[32, 32], vf=[16]), "
                                       "activation_fn=nn.Tanh, log_std_init=-2.0, "
                                       "ortho_init=False)")
    kwargs = load_hyperparams(path, "ppo")["policy_kwargs"]
    assert kwargs == {"net_arch": {"pi": [32, 32], "vf": [16]},
                      "activation_fn": torch.nn.Tanh, "log_std_init": -2.0, "ortho_init": False}


def test_the_files_that_are_pickles_are_documented():
    section = (ROOT / "docs" / "security.md").read_text()
    assert "docs/security.md" in (ROOT / "README.md").read_text()      # linked from the README
    for words in ("pickle", "model zip", "replay buffer", "only files you trust", "--trust-code",
                  "policy_kwargs"):
        assert words in section, words
    from tpacc_gym.agents.sb3_models import load_policy

    assert "pickle" in load_policy.__doc__ and "trust" in load_policy.__doc__


def test_trust_code_on_the_command_line_runs_the_named_factory(tmp_path):
    import os

    spec = tmp_path / "spec.json"
    spec.write_text(spec_with_policy("trusted_factory:make:0.0").to_json())
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), str(ROOT)])}
    out = subprocess.run([sys.executable, "-m", "tpacc_gym.cli.main", "sweep", "--spec",
                          str(spec), "--out", str(tmp_path / "out"), "--workers", "1",
                          "--trust-code", "trusted_factory:make", "--json"],
                         capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["ran"] == 2
