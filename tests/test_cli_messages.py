"""What the commands say: every --help shows the defaults; every error is one line in argparse's
format of the command ("tpacc-gym sweep: error: ..."); output folders are checked before any
work; a bad Ray address is refused in one line before any folder is made; benchmarks say what
they measure."""

import argparse
import json
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from tpacc_gym.cli.main import build_parser, main
from tpacc_gym.extras import available

ROOT = Path(__file__).parents[1]


def all_parsers() -> list[argparse.ArgumentParser]:
    """tpacc-gym, every subcommand (bench's too) and the training scripts' own parsers."""
    from tpacc_gym.training import evaluate, train

    found = []

    def walk(p):
        found.append(p)
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices.values():
                    walk(sub)

    for parser in (build_parser(), train.build_parser(), evaluate.build_parser()):
        walk(parser)
    return found


def test_every_help_shows_every_default():
    parsers = all_parsers()
    progs = {p.prog for p in parsers}
    for name in ("simulate", "probability", "sweep", "train", "study", "evaluate", "soak",
                 "bench core", "bench env", "bench train", "bench anchors", "bench sweep"):
        assert f"tpacc-gym {name}" in progs
    assert {"train", "evaluate"} <= progs
    checked = 0
    for parser in parsers:
        parser.format_help()                                    # renders without error
        for action in parser._actions:
            shown = " ".join(parser._get_formatter()._format_action(action).split())
            if action.nargs == 0:
                assert "(default: " not in shown, (parser.prog, shown)   # a flag is off
                continue
            if action.default in (None, argparse.SUPPRESS):         # the help says what then
                continue
            assert f"(default: {action.default})" in shown, (parser.prog, shown)
            assert shown.count("(default") == 1, (parser.prog, shown)   # not said twice
            checked += 1
    assert checked >= 75


def refused(capsys, *argv: str) -> str:
    """The one error line of a command that exits with 2 (argparse's usage line aside)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    captured = capsys.readouterr()
    assert code == 2, captured
    lines = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert "Traceback" not in captured.err
    if lines[0].startswith("usage:"):                           # argparse's own
        lines = [ln for ln in lines if ": error: " in ln]
    assert len(lines) == 1, lines
    return lines[0]


def test_the_commands_own_errors_have_argparses_prefix(tmp_path, capsys):
    ours = refused(capsys, "sweep", "--out", tmp_path / "o")
    theirs = refused(capsys, "sweep", "--out", tmp_path / "o", "--runs", "many")
    assert theirs.startswith("tpacc-gym sweep: error: argument --runs")
    assert ours == ("tpacc-gym sweep: error: --flows is empty; give the flows (veh/h) of the "
                    "varied axis, or --spec FILE")
    assert refused(capsys, "soak", "--config", "{bad").startswith(
        "tpacc-gym soak: error: --config is not valid JSON")
    assert refused(capsys, "simulate", "--q-in", "-5") == (
        "tpacc-gym simulate: error: Scenario.q_in = -5.0 is outside the allowed range [0, 3600]")
    assert refused(capsys, "evaluate", "--agents", "no-such-agent", "--out",
                   tmp_path / "e").startswith("tpacc-gym evaluate: error: agent "
                                              "'no-such-agent' is neither")
    assert refused(capsys, "study", tmp_path / "missing.json", "--out", tmp_path / "s") == (
        f"tpacc-gym study: error: study spec {tmp_path / 'missing.json'} does not exist")
    assert not (tmp_path / "o").exists() and not (tmp_path / "e").exists()
    assert not (tmp_path / "s").exists()


@pytest.mark.skipif(not available("stable_baselines3"), reason="needs the train extra")
def test_train_errors_have_the_prefix_of_their_program(tmp_path, capsys):
    from tpacc_gym.training.train import main as train_script

    assert refused(capsys, "train", "--algo", "ppo", "--out", tmp_path / "r", "--env-config",
                   "{bad").startswith("tpacc-gym train: error: --env-config is not valid JSON")
    assert refused(capsys, "bench", "train", "--steps", "0") == (
        "tpacc-gym bench train: error: --steps = 0 must be >= 1")
    assert train_script(["--algo", "ppo", "--out", str(tmp_path / "r"), "--env-config",
                         "{bad"]) == 2            # python -m tpacc_gym.training.train
    assert capsys.readouterr().err.startswith("train: error: --env-config is not valid JSON")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("argv", [
    ["simulate", "--duration", "60"],
    ["soak", "--steps", "100"],
    ["sweep", "--flows", "300", "--runs", "1", "--duration", "60", "--out", "{tmp}/sweep"],
])
def test_a_missing_plot_folder_is_refused_before_any_work(tmp_path, capsys, argv):
    argv = [a.format(tmp=tmp_path) for a in argv]
    line = refused(capsys, *argv, "--plot", tmp_path / "x" / "y" / "plot.png")
    assert line == (f"tpacc-gym {argv[0]}: error: --plot: folder '{tmp_path / 'x' / 'y'}' "
                    f"does not exist")
    assert list(tmp_path.iterdir()) == []                       # no folder, no sweep
    (tmp_path / "file").write_text("")
    line = refused(capsys, *argv, "--plot", tmp_path / "file" / "plot.png")
    assert line.endswith(f"--plot: folder '{tmp_path / 'file'}' is not a folder")


def test_soak_out_in_a_missing_folder_is_refused_before_the_soak(tmp_path, capsys):
    line = refused(capsys, "soak", "--steps", "100", "--out", tmp_path / "no" / "soak.json")
    assert line == f"tpacc-gym soak: error: --out: folder '{tmp_path / 'no'}' does not exist"


# ---- Ray addresses (tpacc_gym.experiments.sweep.check_reachable: no Ray needed)

def serve_once(answer: bytes | None):
    """A local TCP server of one connection that sends `answer` (None: says nothing);
    returns its "host:port"."""
    server = socket.create_server(("127.0.0.1", 0))

    def serve():
        conn, _ = server.accept()
        with conn:
            if answer is not None:
                conn.sendall(answer)
            conn.recv(100)
        server.close()

    threading.Thread(target=serve, daemon=True).start()
    return f"127.0.0.1:{server.getsockname()[1]}"


def test_check_reachable_tells_no_server_from_a_server_that_is_not_ray():
    from tpacc_gym.experiments.sweep import check_reachable

    with pytest.raises(ConnectionError, match=r"no Ray cluster reachable at '127.0.0.1:1' "):
        check_reachable("127.0.0.1:1")
    with pytest.raises(ConnectionError, match="does not answer as Ray's gRPC server"):
        check_reachable(serve_once(None), timeout_s=0.3)
    with pytest.raises(ConnectionError, match="does not answer as Ray's gRPC server"):
        check_reachable(serve_once(b"SSH-2.0-OpenSSH_9.6\r\n"), timeout_s=2)
    check_reachable(serve_once(b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"), timeout_s=2)  # HTTP/2
    for bad in ("nonsense", "host:", ":6379", "host:99999", "ray://host"):
        with pytest.raises(ValueError, match="must be host:port"):
            check_reachable(bad)


@pytest.mark.skipif(not available("ray"), reason="needs the ray extra")
@pytest.mark.parametrize("command", [
    ["sweep", "--flows", "300", "--runs", "2", "--duration", "60"],
    ["evaluate", "--agents", "human", "--runs", "2"],
])
def test_an_unreachable_ray_address_is_one_line_and_leaves_no_folder(tmp_path, command):
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "tpacc_gym.cli.main", *command, "--backend", "ray",
                        "--address", "127.0.0.1:1", "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 2
    assert r.stderr.splitlines() == [
        f"tpacc-gym {command[0]}: error: no Ray cluster reachable at '127.0.0.1:1' ([Errno 111] "
        f"Connection refused); start one with `ray start --head` or drop --address to run "
        f"locally"], r.stderr
    assert not out.exists() and not r.stdout


def test_evaluate_address_needs_the_ray_backend(tmp_path, capsys):
    assert refused(capsys, "evaluate", "--agents", "human", "--address", "127.0.0.1:1",
                   "--out", tmp_path / "e") == (
        "tpacc-gym evaluate: error: --address is for --backend ray")
    assert not (tmp_path / "e").exists()


# ---- benchmarks say what they measure (stderr; stdout keeps the figures or the JSON)

def test_bench_core_says_each_measurement_on_stderr(capsys):
    assert main(["bench", "core", "--batch", "1", "--steps", "20", "--repeats", "2",
                 "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["benchmark"] == "core"
    assert captured.err.splitlines() == [
        "bench core: batch 1: warm-up of 2 x 1 road(s), not timed",
        "bench core: batch 1: repeat 1/2, 20 steps of each of 2 scenarios",
        "bench core: batch 1: repeat 2/2, 20 steps of each of 2 scenarios"]


def test_bench_env_says_each_measurement_on_stderr(capsys):
    assert main(["bench", "env", "--steps", "5", "--vector-envs", "2", "--vector-steps", "3",
                 "--repeats", "1", "--fleet-steps", "0", "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["benchmark"] == "env"
    err = captured.err.splitlines()
    assert err[:4] == ["bench env: single env: make and reset",
                       "bench env: single env: repeat 1/1, 5 steps",
                       "bench env: vector env (2 sub-envs): make and reset",
                       "bench env: vector env: repeat 1/1, 3 steps"]
