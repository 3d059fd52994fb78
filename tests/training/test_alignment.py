"""The reward-alignment study: ranks and Spearman's ρ by hand, the board's order (flagged rows
last), and the script on two board rows."""

import json
import math

import pytest

from tpacc_gym.training.alignment import alignment, board_order, main, ranks, spearman


def test_ranks_and_spearman_by_hand():
    assert ranks([3.0, 1.0, 2.0, 2.0]).tolist() == [4.0, 1.0, 2.5, 2.5]
    assert ranks([-math.inf, 0.0]).tolist() == [1.0, 2.0]
    assert spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    # d = (0, 0, 1, -1): 1 − 6·2 / (4·15) = 0.8
    assert spearman([1, 2, 3, 4], [1, 2, 4, 3]) == pytest.approx(0.8)


def _row(spec, ret, q, flag=None):
    return {"spec": spec, "return": {"20pct": ret, "2pct": ret},
            "q_p": {"20pct": q, "2pct": q}, "flag": flag}


def test_the_board_order_puts_flagged_rows_last_and_the_best_return_must_be_unflagged():
    rows = [_row("law", -1.0, 2397.0), _row("tpacc", -5.0, 2338.0),
            _row("floor-it", -9.0, 2400.0, "leans_on_safety"), _row("hang-back", -8.0, None,
                                                                    "throttles")]
    assert board_order(rows, "20pct") == [4.0, 3.0, 2.0, 1.0]
    out = alignment(rows)
    assert out["rho"]["20pct"] == pytest.approx(0.8) and out["holds"]
    assert out["rho_q_p_only"]["20pct"] < 0.8           # floor-it's q_P is the highest
    gamed = rows[:2] + [_row("floor-it", 0.0, 2400.0, "leans_on_safety"), rows[3]]
    out = alignment(gamed)
    assert out["best"]["20pct"] == {"spec": "floor-it", "flag": "leans_on_safety"}
    assert not out["holds"]


def test_the_script_on_two_board_rows(tmp_path):
    code = main(["--out", str(tmp_path), "--controllers", "safe-speed-tuned", "acc-k2-0.3",
                 "--seeds", "2", "--steps", "120"])
    doc = json.loads((tmp_path / "alignment.json").read_text())
    assert [r["source"] for r in doc["rows"]] == ["board", "board"]
    assert doc["rho"]["20pct"] == pytest.approx(1.0) and code == 0
    assert (tmp_path / "alignment.png").stat().st_size > 5000
    assert "holds" in (tmp_path / "table.md").read_text()
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), "--seeds", "1"])
