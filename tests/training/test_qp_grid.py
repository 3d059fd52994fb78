"""q_P per agent: the grid that brackets an agent's transition, its errors, and a real run."""

import subprocess
import sys
from pathlib import Path

import pytest

from tpacc_gym.training.eval_runs import Settings, make_agent, run_breakdowns
from tpacc_gym.training.qp_grid import BRACKET, MAX_ADD, more_flows, run_grid

ROOT = Path(__file__).parents[2]
S = Settings()                       # q_in 2000, q_ons 300/320/340, step 20


def _pt(q_on, k, n=100, full=None, throttled=False):
    return {"q_on": q_on, "q_sum": 2000.0 + q_on, "runs": n, "breakdowns": k,
            "breakdowns_full": k if full is None else full, "p": k / n,
            "throttled": throttled}


def test_a_bracketed_curve_needs_nothing():
    pts = [_pt(280, 5), _pt(300, 20), _pt(320, 50), _pt(340, 80), _pt(360, 95)]
    assert more_flows(pts, S, "x") == []


def test_the_grid_grows_where_it_is_open_by_the_fit():
    # P = 0.2, 0.5, 0.8: the fit puts 0.05 and 0.95 one or two steps beyond each end
    pts = [_pt(300, 20), _pt(320, 50), _pt(340, 80)]
    add = more_flows(pts, S, "x")
    assert add[0] < 300 < 340 < add[-1] and len(add) <= 2 * MAX_ADD
    assert all(abs((q - 300) / 20 - round((q - 300) / 20)) < 1e-9 for q in add)   # on the grid
    # no breakdown anywhere: the fit cannot say, the most steps upwards, none downwards
    assert more_flows([_pt(300, 0), _pt(320, 0), _pt(340, 0)], S, "x") == [360, 380, 400, 420]


def test_the_top_must_bracket_both_conventions():
    pts = [_pt(300, 0), _pt(320, 50), _pt(340, 95, full=70)]     # require_full: 0.70 < 0.9
    assert BRACKET[1] == 0.9 and min(more_flows(pts, S, "x")) == 360


def test_a_throttled_board_point_stops_the_grid():
    assert more_flows([_pt(300, 0, throttled=True), _pt(320, 0), _pt(340, 0)], S, "x") == []


def test_a_grid_that_cannot_bracket_names_grid_q_on():
    s = Settings(grid_q_on=(300.0, 340.0))
    with pytest.raises(ValueError, match=r"cannot bracket .* Settings.grid_q_on = \[300, 340\]"):
        more_flows([_pt(300, 0), _pt(320, 0), _pt(340, 0)], s, "safe speed at 20% share")
    # points beyond the limit are left out while some are inside
    assert more_flows([_pt(300, 0), _pt(320, 0), _pt(340, 0)],
                      Settings(grid_q_on=(300.0, 370.0)), "x") == [360]


def test_a_throttled_top_stops_the_grid_and_the_curve_is_throttled():
    from tpacc_gym.training.qp_grid import _status

    pts = [_pt(280, 2), _pt(300, 10), _pt(320, 30), _pt(340, 60), _pt(360, 0, throttled=True)]
    assert more_flows(pts, S, "x") == []                  # no growth past a starved top
    fits = {"count": {"q_p": 2335.0}}
    assert _status(pts, fits, S) == "throttled"           # open at its throttled end
    closed = pts[:4] + [_pt(360, 95), _pt(380, 0, throttled=True)]
    assert more_flows(closed, S, "x") == [] and _status(closed, fits, S) == "bracketed"


@pytest.mark.parametrize("kw, match", [
    ({"grid_step": 30.0}, r"Settings.grid_step = 30.0 is outside the allowed range \(0, 25\]"),
    ({"grid_q_on": (400.0, 800.0)}, r"Settings.q_ons = 300.0 is outside"),
    ({"grid_step": 15.0}, "do not lie on the q_P grid"),
    ({"envelope": {"min_time_gap_s": 9.0}}, r"Envelope.min_time_gap_s = 9.0 is outside"),
    ({"envelope": {"gap": 1.0}}, r"unknown field\(s\) \['gap'\]"),
])
def test_bad_settings_name_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        Settings(**kw)


def test_bad_grid_and_envelope_options_fail_in_one_line(tmp_path):
    for args, needle in ((["--grid-step", "30"], "grid_step = 30.0 is outside"),
                         (["--envelope", "max_jerk_mps3=99"], "max_jerk_mps3 = 99.0 is outside"),
                         (["--envelope", "max_jerk_mps3"], "expected FIELD=NUMBER")):
        out = subprocess.run([sys.executable, "-m", "tpacc_gym.training.evaluate",
                              "--agents", "human", "--out", str(tmp_path / "x"), *args],
                             capture_output=True, text=True, timeout=300)
        assert out.returncode == 2, out.stderr
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], out.stderr
    assert not (tmp_path / "x").exists()


def test_a_real_grid_brackets_tpacc_at_20_percent(tmp_path):
    s = Settings(runs=12, duration=900, shares=(0.2,), workers=1)
    agent = make_agent("tpacc-kdv-0.6")
    run_breakdowns(agent, s, tmp_path / "tpacc", progress=False)
    curve = run_grid(agent, s, tmp_path / "tpacc", progress=False)["0.2"]
    pts = curve["points"]
    assert curve["status"] == "bracketed" and curve["rounds"] >= 1
    assert pts[0]["p"] <= BRACKET[0] and pts[-1]["p"] >= BRACKET[1]
    assert pts[-1]["breakdowns_full"] / pts[-1]["runs"] >= BRACKET[1]
    assert all(b["q_on"] - a["q_on"] == s.grid_step for a, b in zip(pts, pts[1:], strict=False))
    assert all(p["breakdowns_full"] <= p["breakdowns"] for p in pts)
    fit = curve["fits"]["count"]
    assert fit["converged"] and fit["q_p_low"] < fit["q_p"] < fit["q_p_high"]
    assert pts[0]["q_sum"] < fit["q_p"] < pts[-1]["q_sum"]
    assert curve["fits"]["require_full"]["q_p"] >= fit["q_p"] - 5      # fewer breakdowns
    again = run_grid(agent, s, tmp_path / "tpacc", progress=False)["0.2"]   # from the cache
    assert again == curve


def test_breaking_down_at_the_lowest_flow_is_below_the_grid():
    from tpacc_gym.training.qp_grid import _status

    s = Settings(grid_q_on=(260.0, 800.0))
    pts = [_pt(260, 60), _pt(280, 70), _pt(300, 80), _pt(320, 90), _pt(340, 95)]
    assert more_flows(pts, s, "x") == []                 # nothing left below 260
    assert _status(pts, {"count": {"q_p": 2250.0}}, s) == "below_grid"
