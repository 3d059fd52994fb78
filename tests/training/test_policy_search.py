"""The policy search (`tpacc_gym.training.policy_search`): common random numbers, the
objective, ARS's step, the exported policies, and a killed search that resumes to the very
history of an uninterrupted one."""

import json

import numpy as np
import pytest

from tpacc_gym.agents import load_policy, make_policy
from tpacc_gym.agents.law import SAFE_SPEED_START, LawPolicy, load_law, save_law
from tpacc_gym.training.policy_search import (
    ARS,
    SearchRun,
    SearchSettings,
    dimension,
    objective,
    policy_of,
    save_policy,
    search,
    settings_from,
)

# One flow, 2 runs of 60 s, 2 candidates: a generation in a few seconds.
TINY = dict(population=2, generations=2, runs=2, duration=60, q_ons=(400.0,), low_weight=0.0,
            workers=1)
OBS = np.random.default_rng(0).uniform(0.0, 1.2, (200, 17)).astype(np.float32)


def test_generations_use_fresh_seed_blocks_and_never_the_boards():
    s = SearchSettings()
    assert [s.generation_seed(k) for k in range(3)] == [1000, 1001, 1002]
    for bad in (0, 1):
        with pytest.raises(ValueError, match="seed_base"):
            SearchSettings(seed_base=bad)
    with pytest.raises(ValueError, match="unknown key.*'popsize'"):
        settings_from({"popsize": 3}, "cmaes.yml")
    with pytest.raises(ValueError, match="SearchSettings.policy"):
        SearchSettings(policy="rnn")


def test_the_objective_adds_survival_and_subtracts_each_penalty_beyond_its_free_level():
    s = SearchSettings()
    parts = {"survival": 0.8, "survival_low": 0.4, "override": 0.01, "cap_share": 0.03,
             "throttled": 1, "shortfall": 0.02, "envelope_share": 0.025, "gain": 1.015}
    # 0.8 + 0.25·0.4 − 10·0.01 − 1·0.02 − 1·1 − 5·0.02 − 5·0.01 − 5·0.01
    assert objective(parts, s) == pytest.approx(0.8 + 0.1 - 0.1 - 0.02 - 1.0 - 0.1 - 0.05
                                                - 0.05)
    calm = {**parts, "override": 0.0, "cap_share": 0.005, "throttled": 0, "shortfall": 0.0,
            "envelope_share": 0.01, "gain": 1.0}
    assert objective(calm, s) == pytest.approx(0.9)


def test_ars_steps_toward_the_better_directions():
    s = SearchSettings(population=8, top=4, sigma0=0.1, step_size=0.1)
    target = np.arange(5.0)
    opt = ARS(np.zeros(5), s, seed=0)
    for _ in range(300):
        cands = opt.ask()
        opt.tell(cands, [-float(np.sum((c - target) ** 2)) for c in cands])
    assert np.linalg.norm(opt.mean() - target) < 0.5 < np.linalg.norm(target)


def test_the_law_starts_as_the_safe_speed_law_and_round_trips_as_plain_arrays(tmp_path):
    start = LawPolicy(SAFE_SPEED_START).predict(OBS)[0]
    # bit for bit: the law's requests lie on the core's grid, where a rounding moves a step
    np.testing.assert_array_equal(start, make_policy("safe-speed-tuned").predict(OBS)[0])
    s = SearchSettings(policy="law")
    x = np.random.default_rng(1).normal(0, 1, dimension(s))
    path = save_policy(x, s, tmp_path / "law.npz", source="test")
    loaded = load_policy(path)
    assert isinstance(loaded, LawPolicy)
    np.testing.assert_allclose(loaded.predict(OBS)[0], policy_of(x, s).predict(OBS)[0],
                               atol=1e-6)
    with pytest.raises(ValueError, match="missing"):
        save_law(tmp_path / "bad.npz", {"margin": 0.1})
    np.savez(tmp_path / "nolaw.npz", values=np.zeros(3))
    with pytest.raises(ValueError, match="not a law file"):
        load_law(tmp_path / "nolaw.npz")


def test_the_mlp_is_exported_as_the_npz_actor_load_policy_reads(tmp_path):
    s = SearchSettings(policy="mlp", hidden=(4,))
    assert dimension(s) == 17 * 4 + 4 + 4 + 1
    x = np.random.default_rng(2).normal(0, 0.5, dimension(s))
    loaded = load_policy(save_policy(x, s, tmp_path / "mlp.npz", source="test"))
    np.testing.assert_allclose(loaded.predict(OBS)[0], policy_of(x, s).predict(OBS)[0],
                               atol=1e-5)


def _history(out):
    return json.loads(SearchRun(out).summary.read_text())["history"]


@pytest.mark.parametrize("algo", ["cmaes", "ars"])
def test_a_killed_search_resumes_to_the_history_of_an_uninterrupted_one(tmp_path, algo):
    pytest.importorskip("cma")
    s = SearchSettings(policy="law", **TINY)
    whole = search(s, algo, tmp_path / "whole", log=lambda _: None)
    per_generation = (2 if algo == "cmaes" else 4) + 1          # the candidates and the mean
    assert whole["generations"] == 2
    assert whole["candidate_evaluations"] == 2 * per_generation
    # stopped after generation 0, then killed during generation 1 with one candidate scored
    part = tmp_path / "part"
    search(s, algo, part, generations=1, log=lambda _: None)
    run = SearchRun(part)
    line = (SearchRun(tmp_path / "whole").journal(1)).read_text().splitlines()[0]
    run.journal(1).write_text(line + "\n" + '{"index": 1, "x": [0.0')    # cut mid-line
    with pytest.raises(FileExistsError, match="--resume"):
        search(s, algo, part, log=lambda _: None)
    search(s, algo, part, resume=True, log=lambda _: None)
    a, b = _history(tmp_path / "whole"), _history(part)
    strip = [{k: v for k, v in h.items() if not k.endswith("_s") and k != "seconds"}
             for h in a]
    assert strip == [{k: v for k, v in h.items() if not k.endswith("_s") and k != "seconds"}
                     for h in b]
    lines = run.journal(1).read_text().splitlines()
    assert lines[0] == line                                   # kept, not scored again
    assert sorted(json.loads(x)["index"] for x in lines) == list(range(per_generation))
    assert load_policy(part / "policy.npz").name == "part/policy"
