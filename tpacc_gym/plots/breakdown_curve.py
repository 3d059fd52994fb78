"""P(B)(q_sum): measured breakdown probabilities with Wilson error bars and the logistic fit."""

from __future__ import annotations

import numpy as np

from tpacc_gym.metrics.probability import LogisticFit


def plot_breakdown_curve(q_sum, p, low, high, fit: LogisticFit | None = None, *, ax=None,
                         label=None):
    """Plot P(B) against q_sum and return the matplotlib Axes.

    q_sum: (F,) flows, veh/h; p, low, high: (F,) probabilities and their interval bounds in [0, 1]
        (e.g. from `wilson_interval`), low <= p <= high; NaN p (no runs) points are skipped.
    fit: a `LogisticFit`; if given, its curve is drawn over the flow range (extended to q_p) with a
        dotted vertical line at q_p; a non-converged fit is labelled as such.
    ax: Axes to draw into; None creates a new `matplotlib.figure.Figure` (no pyplot).
    label: legend label of the points.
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
    if fit is not None and not isinstance(fit, LogisticFit):
        raise TypeError(f"plot_breakdown_curve: fit = {fit!r} must be a LogisticFit or None, not "
                        f"{type(fit).__name__}")

    if ax is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6.0, 4.0))
        ax = fig.add_subplot()
    yerr = np.vstack((np.clip(pr[ok] - lo[ok], 0, None), np.clip(hi[ok] - pr[ok], 0, None)))
    points = ax.errorbar(q[ok], pr[ok], yerr=yerr, fmt="o", capsize=3, label=label)
    color = points[0].get_color()
    if fit is not None and np.isfinite(fit.q_p) and np.isfinite(fit.beta):
        span = [*q[ok], fit.q_p] if q[ok].size else [fit.q_p - 1.0, fit.q_p + 1.0]
        grid = np.linspace(min(span), max(span), 400)
        grid = np.sort(np.append(grid, fit.q_p))
        state = "" if fit.converged else " (not converged)"
        ax.plot(grid, fit.probability(grid), "-", color=color,
                label=f"fit{state}: $q_P$ = {fit.q_p:.0f} veh/h, β = {fit.beta:.3g} h/veh")
        ax.axvline(fit.q_p, color=color, linestyle=":", linewidth=1.0)
    ax.set_xlabel("$q_{sum}$ (veh/h)")
    ax.set_ylabel("$P^{(B)}$")
    ax.set_ylim(-0.03, 1.03)
    if label is not None or fit is not None:
        ax.legend(loc="best")
    return ax
