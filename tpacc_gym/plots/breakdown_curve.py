"""P(B)(q_sum): measured breakdown probabilities with Wilson error bars and the logistic fit.

`plot_breakdown_curve` draws one curve; `plot_breakdown_curves` draws every curve of a sweep's
summary rows into one Axes (the figure of `tpacc-gym sweep --plot` and of Figs. 3-4). The legend
is always outside the data area (`legend_outside`), and each fit line is labelled by its curve.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from tpacc_gym.metrics.probability import LogisticFit, fit_logistic

LEGEND_PLACES = ("right", "below")


def legend_outside(ax, *, where: str = "right", fontsize="small", **kwargs):
    """The legend of `ax`, placed outside its data area so that it covers no point, and returned.

    where: "right" (centred beside the axes) or "below" (under the x-axis label, in columns).
    A figure with layout="constrained", or `save_figure` (bbox_inches="tight"), makes room for
    it. Further keyword arguments go to `Axes.legend`.
    """
    if where == "right":
        place = {"loc": "center left", "bbox_to_anchor": (1.02, 0.5), "borderaxespad": 0.0}
    elif where == "below":
        n = len(ax.get_legend_handles_labels()[1])
        place = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.18), "borderaxespad": 0.0,
                 "ncols": max(1, min(3, n))}
    else:
        raise ValueError(f"legend_outside: where = {where!r} must be one of {LEGEND_PLACES}")
    return ax.legend(**(place | {"fontsize": fontsize} | kwargs))


def fit_label(fit: LogisticFit, label=None) -> str:
    """Legend text of a fit line, naming its curve: "human only: fit $q_P$ = 2316 veh/h, β = ..."
    ("fit $q_P$ = ..." without a label; ending "(not converged)" when the fit did not converge)."""
    state = "" if fit.converged else " (not converged)"
    head = "fit" if label is None else f"{label}: fit"
    return f"{head} $q_P$ = {fit.q_p:.0f} veh/h, β = {fit.beta:.3g} h/veh{state}"


def _by_curve(ax) -> dict:
    """Legend handles and labels of `ax` grouped by curve: each curve's points, then its fit."""
    handles, texts = ax.get_legend_handles_labels()
    fits = [t for t in texts if ": fit $q_P$" in t]
    order = []
    for i, t in enumerate(texts):
        if t in fits:
            continue
        order.append(i)
        order += [j for j, f in enumerate(texts) if f in fits and f.startswith(f"{t}: fit ")]
    order += [i for i in range(len(texts)) if i not in order]
    return {"handles": [handles[i] for i in order], "labels": [texts[i] for i in order]}


def plot_breakdown_curve(q_sum, p, low, high, fit: LogisticFit | None = None, *, ax=None,
                         label=None, legend: bool | str = True):
    """Plot P(B) against q_sum and return the matplotlib Axes.

    q_sum: (F,) flows, veh/h; p, low, high: (F,) probabilities and their interval bounds in [0, 1]
        (e.g. from `wilson_interval`), low <= p <= high; NaN p (no runs) points are skipped.
    fit: a `LogisticFit`; if given, its curve is drawn over the flow range (extended to q_p) with a
        dotted vertical line at q_p, labelled by `fit_label` (so it names `label`); a
        non-converged fit is labelled as such.
    ax: Axes to draw into; None creates a new `matplotlib.figure.Figure` (no pyplot).
    label: legend label of the points (and of the fit line).
    legend: where to draw the legend when there is a label or a fit, outside the axes
        (`legend_outside`): "right" (or True) or "below"; False leaves it to the caller (e.g. one
        legend after several curves).
    """
    arrays = {}
    for name, values in (("q_sum", q_sum), ("p", p), ("low", low), ("high", high)):
        arr = np.asarray(values, dtype=float)
        if arr.ndim != 1:
            raise ValueError(f"plot_breakdown_curve: {name} must be 1-D; got shape {arr.shape}")
        arrays[name] = arr
    q, pr, lo, hi = arrays["q_sum"], arrays["p"], arrays["low"], arrays["high"]
    if not (q.size == pr.size == lo.size == hi.size):
        raise ValueError(f"plot_breakdown_curve: q_sum, p, low, high must have equal lengths; got "
                         f"{q.size}, {pr.size}, {lo.size}, {hi.size}")
    ok = np.isfinite(pr)
    for name, arr in (("p", pr), ("low", lo), ("high", hi)):
        if ((arr[ok] < 0) | (arr[ok] > 1)).any() or not np.isfinite(arr[ok]).all():
            raise ValueError(f"plot_breakdown_curve: {name} has values outside the allowed "
                             f"range [0, 1]")
    if ((lo[ok] > pr[ok] + 1e-12) | (hi[ok] < pr[ok] - 1e-12)).any():
        raise ValueError("plot_breakdown_curve: need low <= p <= high at every flow")
    if legend is not False and legend is not True and legend not in LEGEND_PLACES:
        raise ValueError(f"plot_breakdown_curve: legend = {legend!r} must be True, False or one "
                         f"of {LEGEND_PLACES}")
    if fit is not None and not isinstance(fit, LogisticFit):
        raise TypeError(f"plot_breakdown_curve: fit = {fit!r} must be a LogisticFit or None, not "
                        f"{type(fit).__name__}")

    if ax is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(8.0, 4.0), layout="constrained")
        ax = fig.add_subplot()
    yerr = np.vstack((np.clip(pr[ok] - lo[ok], 0, None), np.clip(hi[ok] - pr[ok], 0, None)))
    points = ax.errorbar(q[ok], pr[ok], yerr=yerr, fmt="o", capsize=3, label=label)
    color = points[0].get_color()
    if fit is not None and np.isfinite(fit.q_p) and np.isfinite(fit.beta):
        span = [*q[ok], fit.q_p] if q[ok].size else [fit.q_p - 1.0, fit.q_p + 1.0]
        grid = np.linspace(min(span), max(span), 400)
        grid = np.sort(np.append(grid, fit.q_p))
        ax.plot(grid, fit.probability(grid), "-", color=color, label=fit_label(fit, label))
        ax.axvline(fit.q_p, color=color, linestyle=":", linewidth=1.0)
    ax.set_xlabel("$q_{sum}$ (veh/h)")
    ax.set_ylabel("$P^{(B)}$")
    ax.set_ylim(-0.03, 1.03)
    if legend is not False and (label is not None or fit is not None):
        legend_outside(ax, where="right" if legend is True else legend, **_by_curve(ax))
    return ax


def _column(rows: Sequence[Mapping], key: str) -> np.ndarray:
    try:
        return np.array([float(r[key]) for r in rows])
    except KeyError:
        raise ValueError(f"plot_breakdown_curves: summary rows need a {key!r} column") from None


def plot_breakdown_curves(summary: Sequence[Mapping], *, labels: Mapping[str, str] | None = None,
                          fits: Mapping[str, LogisticFit | None] | None = None, ax=None,
                          title=None, legend: str = "right", legend_kw: Mapping | None = None):
    """P(B) against q_sum of every curve of a sweep's summary rows, with Wilson intervals and
    each curve's logistic fit (labelled by the curve), legend outside the data; returns the Axes.

    summary: rows of summary.csv or `SweepResult.summary` (dicts with curve, q_sum, p, low, high,
        breakdowns, runs; numbers or their strings).
    labels: curve -> legend name, in drawing order; only these curves are drawn (None: every
        curve in order of appearance, named as in the rows).
    fits: curve -> `LogisticFit` (None: no fit line); a curve missing here is fitted from its
        breakdowns / runs (`fit_logistic`), the fit the sweep writes to fits.csv.
    ax: Axes to draw into; None creates a new constrained-layout Figure.
    title: Axes title. legend: "right" or "below" (`legend_outside`); legend_kw: further
        `Axes.legend` arguments (e.g. {"ncols": 1, "fontsize": "x-small"}).
    """
    if legend not in LEGEND_PLACES:
        raise ValueError(f"plot_breakdown_curves: legend = {legend!r} must be one of "
                         f"{LEGEND_PLACES}")
    curves = list(dict.fromkeys(r["curve"] for r in summary))
    if labels is None:
        labels = {c: c for c in curves}
    unknown = [c for c in labels if c not in curves]
    if unknown:
        raise ValueError(f"plot_breakdown_curves: curves {unknown} are not in the summary rows "
                         f"(curves there: {curves})")
    fits = {} if fits is None else fits
    if ax is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(9.5, 4.5), layout="constrained")
        ax = fig.add_subplot()
    for curve, name in labels.items():
        rows = sorted((r for r in summary if r["curve"] == curve), key=lambda r: float(r["q_sum"]))
        col = {k: _column(rows, k) for k in ("q_sum", "p", "low", "high", "breakdowns", "runs")}
        fit = (fits[curve] if curve in fits else
               fit_logistic(col["q_sum"], col["breakdowns"].astype(int), col["runs"].astype(int)))
        plot_breakdown_curve(col["q_sum"], col["p"], col["low"], col["high"], fit=fit, ax=ax,
                             label=name, legend=False)
    if title is not None:
        ax.set_title(title)
    if labels:
        legend_outside(ax, where=legend, **(_by_curve(ax) | dict(legend_kw or {})))
    return ax
