"""The classical search: admissibility (string-stable, not throttled, throughput kept), the
choice of the lowest mean P(B), a search that resumes from its own rows, and the tuned presets
equal to the committed choice."""

import json
from pathlib import Path

import training.classical_search as cs

ROOT = Path(__file__).parents[2]


def row(family, params, ps, throughput=2314.0, stable=True, throttled=False, cap=0.05):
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
            row("acc", {"k2": 0.6, "tau_d": 1.3}, [0.9, 0.9])]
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
    text = cs.table(done, choice)
    assert "(chosen)" in text and text.count("\n") == len(rows) + 2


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


def test_a_search_measures_only_what_is_missing(tmp_path, monkeypatch):
    fams = {"tpacc": (*cs.FAMILIES["tpacc"][:3], {"k_dv": (0.6, 0.9), "tau_g": (1.4,),
                                                  "tau_p": (1.3,)}),
            "acc": (*cs.FAMILIES["acc"][:3], {"k2": (0.6,), "tau_d": (1.3,)})}
    monkeypatch.setattr(cs, "FAMILIES", fams)
    cs.search(tmp_path, runs=1, duration=120, progress=False)
    first = json.loads((tmp_path / "search.json").read_text())
    assert len(first["rows"]) == 3
    measured = []
    monkeypatch.setattr(cs, "measure", lambda agent, qb: measured.append(agent) or {})
    cs.search(tmp_path, runs=1, duration=120, progress=False)
    assert measured == []                                  # every row was there
    assert json.loads((tmp_path / "search.json").read_text()) == first


def test_the_tuned_presets_are_the_committed_choice():
    from agents import make_policy

    path = ROOT / "results" / "classical_tuning" / "choice.json"
    choice = json.loads(path.read_text())
    for family in ("tpacc", "acc"):
        params = choice[f"{family}-tuned"]["params"]
        policy = make_policy(f"{family}-tuned")
        for k, v in params.items():
            assert getattr(policy.params, k) == v, (family, k)
