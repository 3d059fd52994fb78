"""Bad inputs, each refused before any work with a one-line message naming the field.

This catalogue is the table "Bad input" of results/reliability.md and the cases of
tests/reliability/test_bad_inputs.py. Each case is (group, the input as a user writes it, a
function of a scratch folder that passes it, words its message must hold). Python API calls
must raise ValueError, TypeError, OSError or RuntimeError; commands (`tpacc-gym ...`, run
in-process through `tpacc_gym.cli.main.main`) must exit with code 2 and one error line.

    python results/reliability/bad_inputs.py            # prints the table
    python results/reliability/bad_inputs.py --write    # and writes it into reliability.md
"""

from __future__ import annotations

import contextlib
import io
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

import tpacc_gym as tg  # noqa: E402

BIG = int("9" * 400)
MARK_BEGIN, MARK_END = "<!-- bad-inputs: begin -->", "<!-- bad-inputs: end -->"


class CommandRefused(Exception):
    """A command exited with code 2; the message is its last stderr line."""


def cli(*args: str) -> None:
    """Run `tpacc-gym args` in this process; raise CommandRefused with its error line if it
    exits with 2 (argparse's usage errors included)."""
    from tpacc_gym.cli.main import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(list(args))
        except SystemExit as exc:
            code = exc.code
    lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
    if code == 2:
        raise CommandRefused(lines[-1] if lines else "")
    raise AssertionError(f"exit code {code}: {err.getvalue()[-500:]}")


def env(config=None, **kw):
    import gymnasium as gym

    return gym.make("TPACC-OnRamp-v0", config=config, **kw)


def stepped(action, config=None):
    e = env(dict({"road": {"length": 6000.0, "x_on": 4000.0}}, **(config or {}))).unwrapped
    e.reset(seed=0)
    e.step(action)


def write(tmp: Path, name: str, text: str) -> str:
    path = tmp / name
    path.write_text(text)
    return str(path)


def spec_json(tmp: Path, policy: str) -> str:
    from tpacc_gym.experiments import Curve, SweepSpec

    sc = tg.Scenario(av_share=0.2, av_model="external")
    spec = SweepSpec(curves=(Curve("x", sc, "q_on", (300.0,), policy=policy),), runs=2)
    return write(tmp, "spec.json", spec.to_json())


def sweep(spec, tmp, **kw):
    from tpacc_gym.experiments import run_sweep

    return run_sweep(spec, tmp / "out", progress=False, **kw)


def one_curve(**kw):
    from tpacc_gym.experiments import Curve, SweepSpec

    return SweepSpec(curves=(Curve("x", tg.Scenario(), "q_on", (300.0,)),), **kw)


def hyperparams(tmp: Path, kwargs: str):
    import json

    from tpacc_gym.training.config import load_hyperparams

    path = write(tmp, "ppo.yml", "TPACC-OnRamp-v0:\n  n_timesteps: 1000\n  policy: MlpPolicy\n"
                 f"  policy_kwargs: {json.dumps(kwargs)}\n")
    load_hyperparams(Path(path), "ppo")


S = tg.Scenario
CASES = [
    # ---- the scenario and its parameters (Python API)
    ("scenario", "Scenario(q_in=-5)", lambda t: S(q_in=-5), ["Scenario.q_in", "[0, 3600]"]),
    ("scenario", "Scenario(q_on=nan)", lambda t: S(q_on=float("nan")), ["Scenario.q_on"]),
    ("scenario", "Scenario(q_in=<400-digit integer>)", lambda t: S(q_in=BIG),
     ["Scenario.q_in", "400 digits"]),
    ("scenario", "Scenario(av_share=1.5)", lambda t: S(av_share=1.5), ["av_share", "[0, 1]"]),
    ("scenario", "Scenario(av_share_on=-0.1)", lambda t: S(av_share_on=-0.1), ["av_share_on"]),
    ("scenario", "Scenario(av_share=0.3, av_share_in=0.1, av_share_on=0.2)",
     lambda t: S(av_share=0.3, av_share_in=0.1, av_share_on=0.2), ["would apply to no inflow"]),
    ("scenario", "Scenario(av_model='bus')", lambda t: S(av_model="bus"), ["av_model", "'bus'"]),
    ("scenario", "Scenario(acc={'k2': 1})", lambda t: S(acc={"k2": 1}), ["Scenario.acc",
                                                                           "ACCParams"]),
    ("scenario", "Scenario(q_in='2000')", lambda t: S(q_in="2000"), ["q_in", "must be a number"]),
    ("scenario", "Scenario(q_in=True)", lambda t: S(q_in=True), ["q_in", "must be a number"]),
    ("parameters", "ACCParams(k1=-0.1)", lambda t: tg.ACCParams(k1=-0.1), ["ACCParams.k1"]),
    ("parameters", "ACCParams(tau_d=inf)", lambda t: tg.ACCParams(tau_d=float("inf")),
     ["ACCParams.tau_d"]),
    ("parameters", "TPACCParams(k_dv='0.6')", lambda t: tg.TPACCParams(k_dv="0.6"),
     ["TPACCParams.k_dv", "must be a number"]),
    ("parameters", "KKParams(v_free=0)", lambda t: tg.KKParams(v_free=0.0), ["KKParams.v_free"]),
    ("parameters", "RoadParams(merge_length=-1)", lambda t: tg.RoadParams(merge_length=-1.0),
     ["merge_length"]),
    ("parameters", "RoadParams(length=2000, x_on=3000)",
     lambda t: tg.RoadParams(length=2000.0, x_on=3000.0), ["x_on"]),
    ("parameters", "ExternalParams(a_max=100)", lambda t: tg.ExternalParams(a_max=100.0),
     ["ExternalParams.a_max"]),
    # ---- runs (Python API)
    ("runs", "simulate(duration=0)", lambda t: tg.simulate(S(), duration=0), ["duration", "0"]),
    ("runs", "simulate(seed=-1)", lambda t: tg.simulate(S(), duration=60, seed=-1), ["seed"]),
    ("runs", "simulate(seed=<400-digit integer>)", lambda t: tg.simulate(S(), seed=BIG),
     ["seed", "400 digits"]),
    ("runs", "simulate(map_dt=0)", lambda t: tg.simulate(S(), duration=60, map_dt=0),
     ["map_dt"]),
    ("runs", "simulate(map_dt=1, map_dx=0.01) (a 40 GiB speed map)",
     lambda t: tg.simulate(S(), map_dt=1, map_dx=0.01), ["the speed map needs", "GiB"]),
    ("runs", "simulate of external AVs without a controller",
     lambda t: tg.simulate(S(av_share=0.1, av_model="external"), duration=60), ["controller"]),
    ("runs", "breakdown_probability(runs=0)", lambda t: tg.breakdown_probability(S(), runs=0),
     ["runs", "0"]),
    ("runs", "simulate(detectors=[-5])", lambda t: tg.simulate(S(), duration=60,
                                                               detectors=[-5.0]), ["-5"]),
    # ---- the env
    ("env", "config={'q_in': -1}", lambda t: env({"q_in": -1}), ["q_in", "-1"]),
    ("env", "config={'lanes': 2} (unknown key)", lambda t: env({"lanes": 2}), ["lanes"]),
    ("env", "config={'frames': 0}", lambda t: env({"frames": 0}), ["frames", "[1, 64]"]),
    ("env", "config={'ego_lane': 'left'}", lambda t: env({"ego_lane": "left"}), ["ego_lane"]),
    ("env", "config={'max_steps': 0}", lambda t: env({"max_steps": 0}), ["max_steps"]),
    ("env", "config={'warm_snapshots': 2000}", lambda t: env({"warm_snapshots": 2000}),
     ["warm_snapshots", "[0, 1024]"]),
    ("env", "config={'reward_weights': {'speed': 1}}",
     lambda t: env({"reward_weights": {"speed": 1.0}}), ["speed"]),
    ("env", "config={'headway_band': [3, 1]}", lambda t: env({"headway_band": [3.0, 1.0]}),
     ["headway_band"]),
    ("env", "TPACCOnRampEnv(render_mode='human')", lambda t: _onramp(render_mode="human"),
     ["render_mode"]),
    ("env", "reset(options={'seed': 1})",
     lambda t: env().reset(options={"seed": 1}), ["reset options", "'seed'"]),
    ("env", "step() before reset()", lambda t: env().unwrapped.step(np.zeros(1, np.float32)),
     ["reset"]),
    ("actions", "step([nan])", lambda t: stepped(np.array([np.nan], np.float32)), ["finite"]),
    ("actions", "step(None)", lambda t: stepped(None), ["action = None"]),
    ("actions", "step('0.5')", lambda t: stepped("0.5"), ["action = '0.5'", "dtype"]),
    ("actions", "step([True])", lambda t: stepped([True]), ["dtype bool"]),
    ("actions", "step([0.5+1j])", lambda t: stepped(np.array([0.5 + 1j])), ["complex"]),
    ("actions", "step(zeros((1, 1)))", lambda t: stepped(np.zeros((1, 1), np.float32)),
     ["shape (1,)", "(1, 1)"]),
    ("actions", "step(7) with action='discrete' (7 actions)",
     lambda t: stepped(7, {"action": "discrete"}), ["not in Discrete(7)"]),
    ("actions", "step(1.5) with action='discrete'", lambda t: stepped(1.5, {"action":
                                                                               "discrete"}),
     ["integer in Discrete(7)"]),
    ("actions", "vector env: 3 actions for 2 sub-envs",
     lambda t: _vector_step(np.zeros((3, 1), np.float32)), ["for 2 sub-envs"]),
    ("actions", "vector env: step(None)", lambda t: _vector_step(None), ["actions = None"]),
    ("env", "TPACCOnRampVectorEnv(num_envs=0)", lambda t: _vector(0), ["num_envs"]),
    # ---- sweeps (Python API)
    ("sweeps", "Curve(axis='q_off')", lambda t: _curve(axis="q_off"), ["axis", "'q_off'"]),
    ("sweeps", "Curve(flows=())", lambda t: _curve(flows=()), ["flows is empty"]),
    ("sweeps", "Curve(flows=(-5,))", lambda t: _curve(flows=(-5.0,)), ["flows[0]", "-5.0"]),
    ("sweeps", "SweepSpec(runs=-3)", lambda t: one_curve(runs=-3), ["runs", "-3"]),
    ("sweeps", "SweepSpec(duration=30)", lambda t: one_curve(duration=30), ["duration", "30"]),
    ("sweeps", "run_sweep(workers=0)", lambda t: sweep(one_curve(), t, workers=0), ["workers"]),
    ("sweeps", "run_sweep(backend='dask')", lambda t: sweep(one_curve(), t, backend="dask"),
     ["backend", "'dask'"]),
    ("security", "a curve's policy 'os:system:touch pwned'",
     lambda t: sweep(_external(policy="os:system:touch pwned"), t),
     ["names Python code (os:system)", "--trust-code"]),
    ("sweeps", "a curve's policy 'no-such-preset'",
     lambda t: sweep(_external(policy="no-such-preset"), t), ["neither an agents preset"]),
    ("sweeps", "a curve's policy 'missing.zip'",
     lambda t: sweep(_external(policy=str(t / "missing.zip")), t), ["does not exist"]),
    ("sweeps", "spec_from_json('{}')", lambda t: _spec_text("{}"), ["needs ['curves']"]),
    ("sweeps", "spec_from_json('[1, 2]')", lambda t: _spec_text("[1, 2]"), ["not a list"]),
    ("sweeps", "spec_from_json('{\"curves\": [')", lambda t: _spec_text('{"curves": ['),
     ["not valid JSON"]),
    ("sweeps", "spec_from_json('{\"curves\": [1]}')", lambda t: _spec_text('{"curves": [1]}'),
     ["curves[0] must be an object"]),
    # ---- hyperparameter files
    ("security", "policy_kwargs: \"nn.modules.module.torch.os.system('id') or dict()\"",
     lambda t: hyperparams(t, "nn.modules.module.torch.os.system('id') or dict()"),
     ["policy_kwargs", "not a dict(...)"]),
    ("security", "policy_kwargs: \"dict(net_arch=__import__('os').system('id'))\"",
     lambda t: hyperparams(t, "dict(net_arch=__import__('os').system('id'))"),
     ["is not a literal"]),
    ("training", "policy_kwargs: \"dict(features_extractor_class=nn.ReLU)\"",
     lambda t: hyperparams(t, "dict(features_extractor_class=nn.ReLU)"),
     ["'features_extractor_class' is not allowed"]),
    ("training", "policy_kwargs: \"dict(activation_fn=nn.Linear)\"",
     lambda t: hyperparams(t, "dict(activation_fn=nn.Linear)"), ["not nn.<activation>"]),
    # ---- commands
    ("commands", "tpacc-gym simulate --q-in -5", lambda t: cli("simulate", "--q-in", "-5"),
     ["q_in", "-5"]),
    ("commands", "tpacc-gym simulate --seed <400 digits>",
     lambda t: cli("simulate", "--seed", str(BIG)), ["seed", "400 digits"]),
    ("commands", "tpacc-gym simulate --duration <400 digits>",
     lambda t: cli("simulate", "--duration", str(BIG)), ["duration", "400 digits"]),
    ("commands", "tpacc-gym simulate --duration 10 --plot x.png",
     lambda t: cli("simulate", "--duration", "10", "--plot", str(t / "x.png")),
     ["--plot needs --duration >= 20"]),
    ("commands", "tpacc-gym bench core --batch 0", lambda t: cli("bench", "core", "--batch", "0"),
     ["--batch", "[1, 4096]"]),
    ("commands", "tpacc-gym bench core --repeats 0",
     lambda t: cli("bench", "core", "--repeats", "0"), ["--repeats"]),
    ("commands", "tpacc-gym bench env --vector-envs 0",
     lambda t: cli("bench", "env", "--vector-envs", "0"), ["--vector-envs"]),
    ("commands", "tpacc-gym bench anchors --repeats 0",
     lambda t: cli("bench", "anchors", "--repeats", "0"), ["--repeats"]),
    ("commands", "tpacc-gym sweep --spec <file holding {}>",
     lambda t: cli("sweep", "--spec", write(t, "s.json", "{}"), "--out", str(t / "o")),
     ["--spec", "s.json", "needs ['curves']"]),
    ("commands", "tpacc-gym sweep --spec <file holding a list>",
     lambda t: cli("sweep", "--spec", write(t, "s.json", "[1]"), "--out", str(t / "o")),
     ["s.json", "not a list"]),
    ("commands", "tpacc-gym sweep --spec <truncated file>",
     lambda t: cli("sweep", "--spec", write(t, "s.json", '{"curves": ['), "--out",
                   str(t / "o")), ["s.json", "not valid JSON"]),
    ("commands", "tpacc-gym sweep --spec missing.json",
     lambda t: cli("sweep", "--spec", str(t / "missing.json"), "--out", str(t / "o")),
     ["missing.json: no such file"]),
    ("security", "tpacc-gym sweep --spec <policy os:system:...>",
     lambda t: cli("sweep", "--spec", spec_json(t, "os:system:touch pwned"), "--out",
                   str(t / "o")), ["names Python code", "--trust-code os:system"]),
    ("commands", "tpacc-gym sweep --out x (no --flows, no --spec)",
     lambda t: cli("sweep", "--out", str(t / "o")), ["--flows is empty"]),
    ("commands", "tpacc-gym soak --window 0", lambda t: cli("soak", "--steps", "100",
                                                            "--window", "0"), ["window"]),
    ("commands", "tpacc-gym evaluate --agents no-such-agent",
     lambda t: cli("evaluate", "--agents", "no-such-agent", "--out", str(t / "e")),
     ["no-such-agent"]),
    ("commands", "tpacc-gym evaluate --agents <a folder>",
     lambda t: cli("evaluate", "--agents", str(t), "--out", str(t / "e")),
     ["is a folder, not a model file"]),
    ("commands", "tpacc-gym train --env-config '{bad'",
     lambda t: cli("train", "--algo", "ppo", "--out", str(t / "r"), "--env-config", "{bad"),
     ["--env-config"]),
]


def _onramp(**kw):
    from tpacc_gym.envs import TPACCOnRampEnv

    return TPACCOnRampEnv(**kw)


def _vector(n):
    from tpacc_gym.envs import TPACCOnRampVectorEnv

    return TPACCOnRampVectorEnv(num_envs=n, config={"road": {"length": 6000.0, "x_on": 4000.0}})


def _vector_step(actions):
    venv = _vector(2)
    venv.reset(seed=0)
    venv.step(actions)


def _curve(**kw):
    from tpacc_gym.experiments import Curve

    return Curve(**{"label": "x", "base": S(), "axis": "q_on", "flows": (300.0,), **kw})


def _external(policy):
    from tpacc_gym.experiments import Curve, SweepSpec

    return SweepSpec(curves=(Curve("x", S(av_share=0.2, av_model="external"), "q_on",
                                   (300.0,), policy=policy),), runs=2, duration=60)


def _spec_text(text):
    from tpacc_gym.experiments import spec_from_json

    spec_from_json(text)


REFUSALS = (ValueError, TypeError, OSError, RuntimeError, CommandRefused)


def run_case(case, tmp: Path) -> tuple[bool, str]:
    """(refused as documented, the message) of one case, run in folder tmp."""
    _, _, fn, words = case
    try:
        fn(tmp)
    except REFUSALS as exc:
        message = str(exc)
        one_line = "\n" not in message.strip() and "Traceback" not in message
        return one_line and all(w in message for w in words), message
    except Exception as exc:                                   # noqa: BLE001
        return False, f"{type(exc).__name__}: {exc}"
    return False, "accepted"


def table() -> tuple[str, int]:
    """The markdown table of every case with its message, and the number not refused."""
    rows, failed = ["| # | group | input | message |", "|---|---|---|---|"], 0
    for k, case in enumerate(CASES, start=1):
        with tempfile.TemporaryDirectory() as tmp:
            ok, message = run_case(case, Path(tmp))
        failed += not ok
        text = message.replace(tmp, "<tmp>").replace("|", "\\|")
        shown = text if len(text) <= 300 else text[:297] + "..."
        rows.append(f"| {k} | {case[0]} | `{case[1].replace('|', '/')}` | "
                    f"{'' if ok else '**NOT REFUSED AS DOCUMENTED** '}{shown} |")
    return "\n".join(rows), failed


def main(argv: list[str]) -> int:
    text, failed = table()
    print(text)
    print(f"{len(CASES)} cases, {len(CASES) - failed} refused as documented", file=sys.stderr)
    if "--write" in argv:
        path = ROOT / "results" / "reliability.md"
        doc = path.read_text()
        head, _, rest = doc.partition(MARK_BEGIN)
        _, _, tail = rest.partition(MARK_END)
        path.write_text(f"{head}{MARK_BEGIN}\n{text}\n{MARK_END}{tail}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
