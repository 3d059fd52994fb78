"""pb_curves.png: P(B) curves with Wilson intervals per agent and share, a zero P(B) drawn as a
point at 0 with its interval, throttled points open, the legend outside the panels."""

import numpy as np

from tpacc_gym.metrics import wilson_interval
from tpacc_gym.training.leaderboard import plot_all, plot_pb_curves

SHARES, Q_SUMS = (0.02, 0.2), (2300.0, 2320.0, 2340.0)


def agent(name, spec, counts, throttled=()):
    rows = []
    for share in SHARES:
        for q, k in zip(Q_SUMS, counts, strict=True):
            low, high = wilson_interval(k, 100)
            rows.append({"share": share, "q_sum": q, "p": k / 100, "low": low, "high": high,
                         "runs": 100, "breakdowns": k, "throttled": q in throttled})
    return {"agent": name, "spec": spec, "breakdown": rows,
            "string_stability": {"omegas": [0.1, 0.3], "gain_per_omega": [1.0, 0.9]}}


RESULTS = [agent("human only", "human", (11, 64, 91)),
           agent("TPACC K_dv=0.6", "tpacc-kdv-0.6", (0, 0, 37)),
           agent("hang-back", "hang-back", (0, 2, 5), throttled=(2300.0,)),
           agent("ppo/model", "/x/results/models/ppo/model.zip", (3, 40, 80))]


def test_pb_curves_points_intervals_and_legend_outside():
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = plot_pb_curves(RESULTS, SHARES, Q_SUMS)
    FigureCanvasAgg(fig).draw()
    axes = fig.axes
    assert len(axes) == len(SHARES) and not any(ax.patches for ax in axes)   # no bars
    legend = fig.legends[0]
    for ax in axes:
        assert not legend.get_window_extent().overlaps(ax.get_window_extent())
    texts = [t.get_text() for t in legend.get_texts()]
    assert texts[:len(RESULTS)] == [r["agent"] for r in RESULTS] and "throttled" in texts[-1]
    # TPACC's zero P(B) points are drawn at 0, each with its (non-empty) Wilson interval
    curves = axes[0].containers                            # one errorbar per agent
    x, y = curves[1].lines[0].get_data()
    assert list(y) == [0.0, 0.0, 0.37] and np.all(np.diff(x) > 0)
    bars = curves[1].lines[2][0].get_segments()            # [[x, low], [x, high]] per point
    assert [seg[1][1] > 0.03 for seg in bars] == [True] * 3   # 0/100 has an upper bound
    # the throttled point is an open marker, the trained model dashed, the presets solid
    open_points = [ln for ln in axes[0].get_lines()
                   if ln.get_markerfacecolor() == "white" and len(ln.get_xdata())]
    assert [len(ln.get_xdata()) for ln in open_points] == [1]
    assert [c.lines[0].get_linestyle() for c in curves] == ["-", "-", "-", "--"]


def test_plot_all_writes_pb_curves_png(tmp_path):
    plot_all(RESULTS, tmp_path, SHARES, Q_SUMS)
    assert (tmp_path / "pb_curves.png").stat().st_size > 1000
    assert (tmp_path / "gain_vs_frequency.png").stat().st_size > 1000
    assert not (tmp_path / "pb_bars.png").exists()


def test_q_sums_in_any_order_or_repeated_draw_the_same_sorted_curves():
    fig = plot_pb_curves(RESULTS, SHARES, (2340.0, 2300.0, 2320.0, 2300.0))
    ax = fig.axes[0]
    x, y = ax.containers[0].lines[0].get_data()
    assert np.all(np.diff(x) > 0) and list(y) == [0.11, 0.64, 0.91]
    low, high = ax.get_xlim()
    assert low < 2300 and high > 2340
