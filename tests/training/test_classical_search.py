"""The classical search: admissibility (string-stable, not throttled, throughput kept), the
choice of the lowest mean P(B), a search that resumes from its own rows (and from a file of one
board for every row), per-family board points that leave the old boards' keys alone, and the
tuned presets equal to the committed choice."""

import dataclasses
import json
from pathlib import Path

import pytest

import tpacc_gym.training.classical_search as cs

ROOT = Path(__file__).parents[2]
SAFE = {"margin": 0.05, "a_max": 3.0}                  # the safe-speed family's reference


def row(family, params, ps, throughput=2314.0, stable=True, throttled=False, cap=0.05):
    """A measured row of two points (2 % and 20 % at q_sum 2300)."""
    points = [{"share": s, "q_sum": q, "p": p, "breakdowns": int(p * 50), "runs": 50,
               "throttled": throttled, "cap_share": cap, "realised_q_sum": 2300.0,
               "queue_max": 0}
              for (s, q), p in zip([(0.02, 2300), (0.2, 2300)], ps, strict=True)]
    return {"family": family, "params": params, "agent": cs.label(family, params),
            "points": points, "throughput_veh_h": throughput, "gain": 1.0,
            "gain_low": 0.99 if stable else 1.02, "gain_high": 1.03, "stable": stable}


def test_the_choice_is_the_admissible_candidate_with_the_lowest_mean_pb():
    paper = {"k_dv": 0.6, "tau_g": 1.4, "tau_p": 1.3}
    rows = [row("tpacc", paper, [0.5, 0.5]),
            row("tpacc", {**paper, "k_dv": 0.9}, [0.3, 0.3]),
            row("tpacc", {**paper, "k_dv": 1.2}, [0.1, 0.1], stable=False),
            row("tpacc", {**paper, "tau_g": 1.8}, [0.0, 0.0], throughput=2200.0),
            row("tpacc", {**paper, "tau_p": 1.0}, [0.0, 0.0], throttled=True),
            row("tpacc", {**paper, "k_dv": 1.5}, [0.0, 0.0], cap=0.2),
            row("acc", {"k2": 0.6, "tau_d": 1.3}, [0.9, 0.9]),
            row("safe_speed", SAFE, [0.2, 0.3], cap=0.0002),
            row("safe_speed", {"margin": 0.01, "a_max": 3.0}, [0.1, 0.0], cap=0.0002)]
    done = {"rows": {r["agent"]: r for r in rows}}
    choice = cs.choose(done)
    assert choice["tpacc"]["params"]["k_dv"] == 0.9
    assert choice["acc"]["params"] == {"k2": 0.6, "tau_d": 1.3}     # the paper's: admissible
    why = {r["agent"]: r["why_not"] for r in rows}
    assert "not string-stable" in why[cs.label("tpacc", {**paper, "k_dv": 1.2})]
    assert "throughput 2200 < 2291" in why[cs.label("tpacc", {**paper, "tau_g": 1.8})]
    assert "throttled" in why[cs.label("tpacc", {**paper, "tau_p": 1.0})]
    # 0.2 > 1.5 × 0.05 + 0.01: the safe speed would do its car-following
    assert "leans on the safe speed (cap share 0.200 > 0.085" in why[
        cs.label("tpacc", {**paper, "k_dv": 1.5})]
    assert choice["safe_speed"]["params"] == {"margin": 0.01, "a_max": 3.0}
    text = cs.table(done, choice)
    # one table per family: a heading, a blank line, head, rule, rows; blank lines between
    assert text.count("(chosen)") == 3 and text.count("## ") == 3
    assert text.count("\n") == len(rows) + 5 * 3 - 1


def test_a_change_within_the_noise_is_a_tie_and_ties_go_to_the_paper():
    """Mean P(B) 0.50 against 0.48 on 2 points × 50 runs: the difference's standard error is
    √(4 · 0.25/50)/2 ≈ 0.071, so 0.02 is a tie and the paper's parameters stay; 0.30 is a real
    improvement; of two tied improvements the one that changes fewer parameters is taken."""
    paper = {"k_dv": 0.6, "tau_g": 1.4, "tau_p": 1.3}
    rows = [row("tpacc", paper, [0.5, 0.5]),
            row("tpacc", {**paper, "tau_p": 1.0}, [0.48, 0.48]),
            row("acc", {"k2": 0.6, "tau_d": 1.3}, [0.9, 0.9])]
    done = {"rows": {r["agent"]: r for r in rows}}
    assert cs.choose(done)["tpacc"]["params"] == paper
    better = row("tpacc", {**paper, "k_dv": 0.9}, [0.2, 0.2])
    both = row("tpacc", {**paper, "k_dv": 0.9, "tau_p": 1.0}, [0.18, 0.18])
    for r in (better, both):
        done["rows"][r["agent"]] = r
    assert cs.choose(done)["tpacc"]["params"] == {**paper, "k_dv": 0.9}


def small_families(safe_speed=True):
    """The search's families with a grid of one or two candidates each."""
    fams = {"tpacc": dataclasses.replace(cs.FAMILIES["tpacc"], grid={
                "k_dv": (0.6, 0.9), "tau_g": (1.4,), "tau_p": (1.3,)}),
            "acc": dataclasses.replace(cs.FAMILIES["acc"], grid={"k2": (0.6,), "tau_d": (1.3,)})}
    if safe_speed:
        fams["safe_speed"] = dataclasses.replace(cs.FAMILIES["safe_speed"], grid={
            "margin": (0.05,), "a_max": (3.0,)})
    return fams


def test_a_search_measures_only_what_is_missing(tmp_path, monkeypatch):
    monkeypatch.setattr(cs, "FAMILIES", small_families())
    cs.search(tmp_path, runs=1, duration=120, progress=False)
    first = json.loads((tmp_path / "search.json").read_text())
    assert len(first["rows"]) == 4
    safe = first["rows"][cs.label("safe_speed", SAFE)]
    assert [(p["share"], p["q_sum"]) for p in safe["points"]] == [
        (0.02, 2300.0), (0.2, 2380.0), (0.02, 2320.0), (0.2, 2400.0), (0.02, 2340.0),
        (0.2, 2420.0)]
    measured = []
    monkeypatch.setattr(cs, "measure", lambda agent, qb: measured.append(agent) or {})
    cs.search(tmp_path, runs=1, duration=120, progress=False)
    assert measured == []                                  # every row was there
    assert json.loads((tmp_path / "search.json").read_text()) == first


def test_rows_of_a_one_board_file_are_reused_and_a_new_family_is_measured(tmp_path,
                                                                         monkeypatch):
    """search.json as before per-family boards ({"board": key, "rows"}): its TPACC/ACC rows
    were measured on today's board (same key) and stay; only the new family is measured."""
    monkeypatch.setattr(cs, "FAMILIES", small_families())
    qb = cs.board(1, 120)
    old = [row("tpacc", cs.FAMILIES["tpacc"].reference, [0.5, 0.5]),
           row("tpacc", {**cs.FAMILIES["tpacc"].reference, "k_dv": 0.9}, [0.3, 0.3]),
           row("acc", cs.FAMILIES["acc"].reference, [0.9, 0.9])]
    (tmp_path / "search.json").write_text(json.dumps(
        {"board": qb.key(), "rows": {r["agent"]: r for r in old}}))
    measured = []
    monkeypatch.setattr(cs, "measure", lambda agent, qb: measured.append((agent, qb)) or {})
    done = cs.search(tmp_path, runs=1, duration=120, progress=False)
    [(agent, board)] = measured
    assert agent.native is None and agent.spec == "tpacc_gym.agents.presets:safe_speed_of:0.05,3"
    assert board.share_q_ons == ((300.0, 320.0, 340.0), (380.0, 400.0, 420.0))
    assert done["boards"]["tpacc"] == done["boards"]["acc"] == qb.key()
    assert all(done["rows"][r["agent"]] == r for r in old)


def test_the_old_board_keeps_its_key_and_per_share_points_are_checked():
    from tpacc_gym.training.quick_board import QuickBoard

    qb = cs.board(50)
    assert "share_q_ons" not in qb.key()
    committed = json.loads((ROOT / "results" / "classical_tuning" / "search.json").read_text())
    assert committed["boards"]["tpacc"] == committed["boards"]["acc"] == qb.key()
    assert qb.points() == [(s, q) for q in (300.0, 320.0, 340.0) for s in (0.02, 0.2)]
    with pytest.raises(ValueError, match=r"share_q_ons must hold one tuple of q_on per share"):
        QuickBoard(share_q_ons=((300.0,),))
    with pytest.raises(ValueError, match=r"QuickBoard\.share_q_ons = -1\.0 .*\[0, 3600\]"):
        QuickBoard(share_q_ons=((300.0,), (-1.0,)))


def test_safe_speed_of_takes_a_margin_and_an_a_max_and_names_bad_text():
    from tpacc_gym.agents.presets import safe_speed_of

    assert safe_speed_of("0.5").margin == 0.5 and safe_speed_of("0.5").law_a_max == 3.0
    policy = safe_speed_of("0.25,2")
    assert (policy.margin, policy.law_a_max, policy.law_b_max) == (0.25, 2.0, 3.0)
    with pytest.raises(ValueError, match=r"safe_speed_of: a_max 'y' is not a number \(m/s²\)"):
        safe_speed_of("0.1,y")
    with pytest.raises(ValueError, match=r"safe_speed_of\.a_max = 0\.0 .*\(0, 10\]"):
        safe_speed_of("0.1,0")
    with pytest.raises(ValueError, match=r"must be 'margin' or 'margin,a_max'"):
        safe_speed_of("0.1,2,3")


def test_the_tuned_presets_are_the_committed_choice():
    from tpacc_gym.agents import make_policy
    from tpacc_gym.agents.presets import SAFE_SPEED_TUNED

    path = ROOT / "results" / "classical_tuning" / "choice.json"
    choice = json.loads(path.read_text())
    for family in ("tpacc", "acc"):
        params = choice[f"{family}-tuned"]["params"]
        policy = make_policy(f"{family}-tuned")
        for k, v in params.items():
            assert getattr(policy.params, k) == v, (family, k)
    params = choice["safe-speed-tuned"]["params"]
    policy = make_policy("safe-speed-tuned")
    assert params == SAFE_SPEED_TUNED
    assert (policy.margin, policy.law_a_max) == (params["margin"], params["a_max"])
