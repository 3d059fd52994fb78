"""Every case of the bad-input catalogue (results/reliability/bad_inputs.py) is refused before
any work with one line naming the field, and results/reliability.md shows each of them."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("bad_inputs",
                                               ROOT / "results" / "reliability" / "bad_inputs.py")
bad_inputs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bad_inputs)


def test_the_catalogue_has_at_least_60_distinct_inputs():
    inputs = [case[1] for case in bad_inputs.CASES]
    assert len(inputs) >= 60 and len(set(inputs)) == len(inputs)


@pytest.mark.parametrize("case", bad_inputs.CASES, ids=[c[1][:60] for c in bad_inputs.CASES])
def test_bad_input_is_refused_in_one_line_naming_the_field(case, tmp_path):
    ok, message = bad_inputs.run_case(case, tmp_path)
    assert ok, f"{case[1]}: {message!r} (expected the words {case[3]})"
    assert not (tmp_path / "pwned").exists() and not Path("pwned").exists()


def test_reliability_md_lists_every_case():
    doc = (ROOT / "results" / "reliability.md").read_text()
    section = doc.split(bad_inputs.MARK_BEGIN, 1)[1].split(bad_inputs.MARK_END, 1)[0]
    for case in bad_inputs.CASES:
        assert f"`{case[1].replace('|', '/')}`" in section, case[1]
    assert "NOT REFUSED" not in section
