"""Plots render to non-empty PNGs with labelled axes; matplotlib stays out of `metrics`."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tpacc_gym.metrics import fit_logistic, wilson_interval
from tpacc_gym.plots import (
    SPEED_CMAP,
    fit_label,
    legend_outside,
    plot_breakdown_curve,
    plot_breakdown_curves,
    plot_speed_map,
    save_figure,
    speed_range,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path):
    assert path.exists() and path.stat().st_size > 1000
    assert path.read_bytes()[:8] == PNG_MAGIC


def demo_map():
    times = np.arange(30) * 60.0                     # 30 bins of 1 min
    positions = np.arange(40) * 250.0                # 40 bins of 250 m: 0..10 km
    speed = np.full((30, 40), 29.0)
    speed[10:, 25:33] = 12.0                         # synchronized flow upstream of the ramp
    speed[0, :3] = np.nan                            # empty cells
    return speed, times, positions


def test_speed_map_renders_with_labels_colorbar_and_merge_lines(tmp_path):
    speed, times, positions = demo_map()
    ax = plot_speed_map(speed, times, positions, title="q_in = 2000 veh/h",
                        x_on_m=8500.0, merge_end_m=9000.0)
    assert ax.get_xlabel() == "time (min)" and ax.get_ylabel() == "location (km)"
    assert ax.get_title() == "q_in = 2000 veh/h"
    assert ax.get_xlim() == pytest.approx((0.0, 30.0)) and ax.get_ylim() == pytest.approx((0, 10))
    colorbar_ax = [a for a in ax.figure.axes if a is not ax]
    assert len(colorbar_ax) == 1 and "m/s" in colorbar_ax[0].get_ylabel()
    dashed = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert sorted(ln.get_ydata()[0] for ln in dashed) == pytest.approx([8.5, 9.0])
    out = save_figure(ax.figure, tmp_path / "nested" / "dir" / "map.png")
    assert out == tmp_path / "nested" / "dir" / "map.png"
    assert_png(out)


def test_speed_map_into_given_axes_and_single_bins(tmp_path):
    from matplotlib.figure import Figure

    fig = Figure()
    ax = fig.add_subplot()
    speed, times, positions = demo_map()
    assert plot_speed_map(speed, times, positions, ax=ax) is ax
    ax2 = plot_speed_map([[20.0]], [0.0], [1000.0], time_bin_s=60.0, space_bin_m=500.0)
    assert ax2.get_ylim() == pytest.approx((1.0, 1.5))
    assert_png(save_figure(ax2, tmp_path / "one.png"))   # an Axes saves its figure


@pytest.mark.parametrize("args, kwargs, match", [
    ((np.ones((3, 4)), np.arange(3) * 60.0, np.arange(5) * 100.0), {}, "speed_map_mps shape"),
    ((np.ones(4), np.arange(4) * 60.0, np.arange(4) * 100.0), {}, r"shape \(T, X\)"),
    ((np.ones((3, 3)), [0.0, 60.0, 200.0], [0.0, 1.0, 2.0]), {}, "map_times_s must be increasing"),
    ((np.ones((1, 2)), [0.0], [0.0, 1.0]), {}, "map_times_s has 1 bin"),
    ((np.ones((2, 2)), [0.0, 60.0], [0.0, 1.0]), {"vmin": 30.0, "vmax": 0.0}, "vmin < vmax"),
])
def test_speed_map_errors_name_the_argument(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        plot_speed_map(*args, **kwargs)


def curve_data():
    q = np.linspace(2150.0, 2450.0, 8)
    k = np.array([2, 6, 14, 20, 27, 33, 37, 39])
    runs = np.full(8, 40)
    low, high = np.array([wilson_interval(a, b) for a, b in zip(k, runs, strict=True)]).T
    return q, k, runs, k / runs, low, high


def test_breakdown_curve_with_fit(tmp_path):
    q, k, runs, p, low, high = curve_data()
    fit = fit_logistic(q, k, runs)
    ax = plot_breakdown_curve(q, p, low, high, fit, label="KK, human drivers")
    assert ax.get_xlabel() == "$q_{sum}$ (veh/h)" and ax.get_ylabel() == "$P^{(B)}$"
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts[0] == "KK, human drivers"
    assert texts[1].startswith("KK, human drivers: fit $q_P$ = ")
    q_p_lines = [ln for ln in ax.get_lines() if ln.get_linestyle() == ":"]
    assert len(q_p_lines) == 1 and q_p_lines[0].get_xdata()[0] == pytest.approx(fit.q_p)
    assert_png(save_figure(ax.figure, tmp_path / "curve.png"))


def test_breakdown_curve_without_fit_and_with_separated_fit(tmp_path):
    q, _, runs, _, _, _ = curve_data()
    k = np.array([0, 0, 0, 0, 40, 40, 40, 40])
    low, high = np.array([wilson_interval(a, b) for a, b in zip(k, runs, strict=True)]).T
    ax = plot_breakdown_curve(q, k / runs, low, high)
    assert ax.get_legend() is None and ax.get_xlabel()
    assert_png(save_figure(ax.figure, tmp_path / "points.png"))
    ax = plot_breakdown_curve(q, k / runs, low, high, fit_logistic(q, k, runs))
    assert "not converged" in ax.get_legend().get_texts()[0].get_text()
    assert_png(save_figure(ax.figure, tmp_path / "separated.png"))


def test_breakdown_curve_errors():
    q, _, _, p, low, high = curve_data()
    with pytest.raises(ValueError, match="equal lengths"):
        plot_breakdown_curve(q[:-1], p, low, high)
    with pytest.raises(ValueError, match="low <= p <= high"):
        plot_breakdown_curve(q, p, high, low)
    with pytest.raises(ValueError, match="p has values outside"):
        plot_breakdown_curve(q, p * 3, low, high)
    with pytest.raises(TypeError, match="fit"):
        plot_breakdown_curve(q, p, low, high, fit=(2300.0, 0.02))


def rendered(fig):
    """Draw `fig` with Agg so that window extents are final (constrained layout included)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig).draw()
    return fig


def assert_legend_clear_of_axes(legend, axes):
    box = legend.get_window_extent()
    for ax in axes:
        area = ax.get_window_extent()
        assert not box.overlaps(area), f"legend {box} covers the data area {area}"


def sweep_rows():
    q, k, runs, _, _, _ = curve_data()
    rows = []
    for curve, shift in (("human", 0.0), ("tpacc", 25.0)):
        for qi, ki, ni in zip(q + shift, k, runs, strict=True):
            low, high = wilson_interval(int(ki), int(ni))
            rows.append({"curve": curve, "q_sum": str(qi), "p": str(ki / ni), "low": str(low),
                         "high": str(high), "breakdowns": str(ki), "runs": str(ni)})
    return rows


@pytest.mark.parametrize("where", ["right", "below"])
def test_breakdown_curves_legend_is_outside_the_data_and_fits_name_their_curves(where):
    labels = {"human": "human only", "tpacc": "2 % TPACC"}
    ax = plot_breakdown_curves(sweep_rows(), labels=labels, title="t", legend=where)
    fig = rendered(ax.figure)
    assert_legend_clear_of_axes(ax.get_legend(), [ax])
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    # each curve's points, then its fit, whose label names the curve and gives its q_P
    assert texts[0::2] == list(labels.values())
    for name, fit_text in zip(labels.values(), texts[1::2], strict=True):
        assert fit_text.startswith(f"{name}: fit $q_P$ = ") and "veh/h" in fit_text
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    points = {c.get_label(): c for c in ax.containers}
    for name, fit_text in zip(labels.values(), texts[1::2], strict=True):
        assert lines[fit_text].get_color() == points[name][0].get_color()
    assert ax.get_title() == "t" and fig.get_layout_engine() is not None


def test_breakdown_curves_fit_everything_by_default_and_take_given_fits():
    rows = sweep_rows()
    fit = fit_logistic(*curve_data()[:3])
    ax = plot_breakdown_curves(rows, fits={"tpacc": None, "human": fit})
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts == ["human", fit_label(fit, "human"), "tpacc"]
    assert f"{fit.q_p:.0f} veh/h" in texts[1]
    with pytest.raises(ValueError, match=r"curves \['acc'\] are not in the summary rows"):
        plot_breakdown_curves(rows, labels={"acc": "ACC"})
    with pytest.raises(ValueError, match="legend"):
        plot_breakdown_curves(rows, legend="inside")


def test_one_breakdown_curve_legend_is_outside_the_data():
    q, k, runs, p, low, high = curve_data()
    for where in (True, "right", "below"):
        ax = plot_breakdown_curve(q, p, low, high, fit_logistic(q, k, runs), label="KK",
                                  legend=where)
        assert_legend_clear_of_axes(rendered(ax.figure).axes[0].get_legend(), [ax])
    ax = plot_breakdown_curve(q, p, low, high, fit_logistic(q, k, runs), label="KK",
                              legend=False)
    assert ax.get_legend() is None
    with pytest.raises(ValueError, match="legend"):
        legend_outside(ax, where="best")


def test_fit_label_names_the_curve_and_flags_non_convergence():
    from tpacc_gym.metrics.probability import LogisticFit

    fit = LogisticFit(q_p=2330.4, beta=0.0912, converged=True, n_points=8)
    assert fit_label(fit, "human") == "human: fit $q_P$ = 2330 veh/h, β = 0.0912 h/veh"
    assert fit_label(fit) == "fit $q_P$ = 2330 veh/h, β = 0.0912 h/veh"
    bad = LogisticFit(q_p=2330.4, beta=0.0912, converged=False, n_points=2)
    assert fit_label(bad, "acc").endswith("(not converged)")


def test_speed_map_colours_are_perceptual_slow_dark_and_the_range_follows_the_data():
    import matplotlib

    cmap = matplotlib.colormaps[SPEED_CMAP]
    rgb = cmap(np.linspace(0, 1, 9))[:, :3]
    lightness = list(rgb @ [0.2126, 0.7152, 0.0722])
    assert SPEED_CMAP != "jet_r" and lightness == sorted(lightness)   # slow dark, fast light
    times, positions = np.arange(30) * 60.0, np.arange(40) * 250.0
    tpacc = np.full((30, 40), 30.0)
    tpacc[10:20, 25:30] = 29.563                # a string-stable TPACC dip of 0.44 m/s
    ax = plot_speed_map(tpacc, times, positions)
    mesh = ax.collections[0]
    assert mesh.get_clim() == pytest.approx((29.55, 30.0))
    assert np.ptp(mesh.norm(mesh.get_array())) > 0.8      # the dip spans the colour scale
    assert mesh.get_cmap().name == SPEED_CMAP
    acc = tpacc.copy()
    acc[10:20, 25:30] = 6.8
    assert speed_range(acc) == (5.0, 30.0) and speed_range(acc, tpacc) == (5.0, 30.0)
    shared = plot_speed_map(tpacc, times, positions, vmin=5.0, vmax=30.0).collections[0]
    assert shared.get_clim() == (5.0, 30.0)
    assert plot_speed_map(tpacc, times, positions, vmin=29.0).collections[0].get_clim() == (
        29.0, 30.0)
    assert speed_range([np.nan]) == (0.0, 30.0) and speed_range([20.0, 20.0]) == (19.5, 20.5)


def test_save_figure_rejects_non_figures(tmp_path):
    with pytest.raises(TypeError, match="fig"):
        save_figure("figure", tmp_path / "x.png")


def test_metrics_and_plots_import_without_matplotlib():
    code = ("import sys, tpacc_gym.metrics, tpacc_gym.plots; "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported eagerly'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).parents[2])
