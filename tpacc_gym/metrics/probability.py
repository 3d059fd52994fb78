"""Breakdown probability P(B) = n_B / N_p, its Wilson interval, and the logistic fit of P(B)(q_sum).

docs/model.md#observables: P(B)(q_sum) = 1 / (1 + exp(β (q_P − q_sum))), with q_P (veh/h) the flow
at which P(B) = 0.5 and β (1/(veh/h) = h/veh) its steepness.
"""

from __future__ import annotations

import dataclasses
import math
import statistics

import numpy as np

from tpacc_gym.core.params import check_number

# Slope returned for separated data: P rises from 1 % to 99 % over the smallest flow spacing h,
# i.e. β = _SEPARATED_SLOPE / h (see `fit_logistic`).
_SEPARATED_SLOPE = 2.0 * math.log(99.0)


def _check_count(owner: str, name: str, value) -> int:
    """`value` as a non-negative int (core validation: names owner, field, value, range)."""
    check_number(owner, name, value, 0, 1e15, integer=True)
    return int(value)


@dataclasses.dataclass(frozen=True)
class Interval:
    """An estimated probability with a confidence interval: p, low, high in [0, 1] (p NaN if no
    trials)."""

    p: float
    low: float
    high: float


def wilson_interval(successes, trials, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval (low, high) for a binomial proportion successes / trials.

    successes: int in [0, trials]; trials: int >= 0; confidence: in (0, 1).
    With p̂ = successes/trials, n = trials and z the two-sided normal quantile,
        centre = (p̂ + z²/(2n)) / (1 + z²/n),
        half   = z / (1 + z²/n) · sqrt(p̂(1 − p̂)/n + z²/(4n²)).
    trials = 0 gives (0.0, 1.0). The bounds are exactly 0 / 1 when successes is 0 / trials.
    """
    k = _check_count("wilson_interval", "successes", successes)
    n = _check_count("wilson_interval", "trials", trials)
    if k > n:
        raise ValueError(f"wilson_interval: successes = {successes!r} is outside the allowed "
                         f"range [0, trials = {n}]")
    if isinstance(confidence, (bool, np.bool_)) or not isinstance(
        confidence, (int, float, np.integer, np.floating)
    ):
        raise TypeError(f"wilson_interval: confidence = {confidence!r} "
                        f"({type(confidence).__name__}) must be a number")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"wilson_interval: confidence = {confidence!r} is outside the allowed "
                         f"range (0, 1)")
    if n == 0:
        return 0.0, 1.0
    z = statistics.NormalDist().inv_cdf(0.5 + confidence / 2.0)
    p_hat = k / n
    z2n = z * z / n
    centre = (p_hat + z2n / 2.0) / (1.0 + z2n)
    half = z / (1.0 + z2n) * math.sqrt(p_hat * (1.0 - p_hat) / n + z2n / (4.0 * n))
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n else min(1.0, centre + half)
    return low, high


def proportion_interval(n_breakdowns, n_runs, confidence: float = 0.95) -> Interval:
    """P(B) = n_breakdowns / n_runs with its Wilson interval; p is NaN when n_runs = 0."""
    low, high = wilson_interval(n_breakdowns, n_runs, confidence)
    p = n_breakdowns / n_runs if n_runs else math.nan
    return Interval(p=float(p), low=low, high=high)


@dataclasses.dataclass(frozen=True)
class LogisticFit:
    """Result of `fit_logistic`.

    q_p: veh/h, flow at which the fitted P(B) = 0.5.
    beta: 1/(veh/h), steepness of P(B)(q_sum) = 1 / (1 + exp(beta (q_p − q_sum))).
    converged: True only when the maximum-likelihood estimate exists and Newton converged to it.
    n_points: number of flows with at least one run that entered the fit.
    note: why converged is False ("" when it is True).
    """

    q_p: float
    beta: float
    converged: bool
    n_points: int
    note: str = ""

    def probability(self, q_sum) -> np.ndarray:
        """Fitted P(B) at flows `q_sum` (veh/h, any shape); same shape, values in [0, 1]."""
        eta = self.beta * (np.asarray(q_sum, dtype=float) - self.q_p)
        return np.exp(-np.logaddexp(0.0, -eta))


def _as_1d(owner: str, name: str, values, *, integer: bool) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{owner}: {name} must be a 1-D array of numbers; "
                        f"got {type(values).__name__}") from exc
    if arr.ndim != 1:
        raise ValueError(f"{owner}: {name} must be 1-D; got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{owner}: {name} contains non-finite values; allowed: finite numbers")
    if integer:
        if (arr != np.round(arr)).any():
            raise ValueError(f"{owner}: {name} must hold integers; got {arr.tolist()}")
        if (arr < 0).any():
            raise ValueError(f"{owner}: {name} = {arr.tolist()} has values outside the allowed "
                             f"range [0, inf)")
    return arr


def _loglik(theta: np.ndarray, x_mat: np.ndarray, k: np.ndarray, n: np.ndarray) -> float:
    eta = x_mat @ theta
    return float(np.sum(k * eta - n * np.logaddexp(0.0, eta)))


def _newton(x_mat, k, n, max_iter: int) -> tuple[np.ndarray, bool]:
    """Maximise the binomial log-likelihood in (a, b) by Newton–Raphson with step halving."""
    frac = k.sum() / n.sum()
    theta = np.array([math.log(frac / (1.0 - frac)), 0.0])
    grad_tol = 1e-9 * n.sum()
    for _ in range(max_iter):
        eta = x_mat @ theta
        p = np.exp(-np.logaddexp(0.0, -eta))
        grad = x_mat.T @ (k - n * p)
        if np.max(np.abs(grad)) <= grad_tol:
            return theta, True
        info = x_mat.T @ ((n * p * (1.0 - p))[:, None] * x_mat)
        try:
            step = np.linalg.solve(info, grad)
        except np.linalg.LinAlgError:
            return theta, False
        if not np.isfinite(step).all():
            return theta, False
        ll0 = _loglik(theta, x_mat, k, n)
        for _halving in range(60):
            new = theta + step
            if _loglik(new, x_mat, k, n) >= ll0 - 1e-12 * abs(ll0):
                break
            step = step / 2.0
        else:
            return theta, False
        theta = new
        if np.max(np.abs(step)) < 1e-12:
            return theta, True
    return theta, False


def fit_logistic(q_sum, breakdowns, runs, *, max_iter: int = 100) -> LogisticFit:
    """Maximum-likelihood binomial fit of P(B)(q) = 1 / (1 + exp(beta (q_p − q))).

    q_sum: shape (F,), flows in veh/h (finite); breakdowns: shape (F,), integer counts n_B;
    runs: shape (F,), integer counts N_p with 0 <= breakdowns <= runs. Flows with runs = 0 are
    ignored; at least 2 distinct flows with runs > 0 are required (ValueError otherwise).

    The fit runs Newton–Raphson (IRLS) with step halving on q centred and scaled by the run-weighted
    mean and standard deviation of the flows, then maps back to (q_p, beta).

    Separated data do not raise; the maximum-likelihood estimate does not exist there (|beta| → ∞),
    so a finite stand-in is returned with converged = False and an explanatory `note`:
      * no breakdowns at all: q_p = max(q) (q_p lies above every tested flow; a lower bound);
      * breakdowns in every run: q_p = min(q) (an upper bound);
      * complete or quasi-complete separation (every run below some flow is free, every run above it
        breaks down): q_p = the middle of the gap between the highest flow with a free run and the
        lowest flow with a breakdown (the shared flow in the quasi-complete case);
      in all three cases |beta| = 2 ln 99 / h, h = smallest spacing of the tested flows (P rises
      from 1 % to 99 % within one spacing); beta < 0 only when P decreases with q.
    A fitted slope of exactly 0 (P equal at all flows) gives q_p = NaN, converged = False; Newton
    not converging within `max_iter` returns the last iterate with converged = False.
    """
    owner = "fit_logistic"
    q = _as_1d(owner, "q_sum", q_sum, integer=False)
    k = _as_1d(owner, "breakdowns", breakdowns, integer=True)
    n = _as_1d(owner, "runs", runs, integer=True)
    if not (q.size == k.size == n.size):
        raise ValueError(f"{owner}: q_sum, breakdowns and runs must have equal lengths; got "
                         f"{q.size}, {k.size}, {n.size}")
    if (k > n).any():
        i = int(np.argmax(k > n))
        raise ValueError(f"{owner}: breakdowns[{i}] = {k[i]:g} is outside the allowed range "
                         f"[0, runs[{i}] = {n[i]:g}]")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"{owner}: max_iter = {max_iter!r} must be an integer in [1, inf)")
    used = n > 0
    q, k, n = q[used], k[used], n[used]
    distinct = np.unique(q)
    if distinct.size < 2:
        raise ValueError(f"{owner}: need at least 2 distinct flows with runs > 0; got "
                         f"{distinct.size} ({distinct.tolist()})")
    n_points = int(q.size)
    slope = _SEPARATED_SLOPE / float(np.min(np.diff(distinct)))

    def separated(q_p: float, sign: float, why: str) -> LogisticFit:
        return LogisticFit(q_p=float(q_p), beta=sign * slope, converged=False, n_points=n_points,
                           note=f"{why}; the maximum-likelihood estimate does not exist "
                                "(|beta| -> inf), returned a finite stand-in")

    if (k == 0).all():
        return separated(q.max(), 1.0, "no breakdown at any flow: q_p > max(q_sum)")
    if (k == n).all():
        return separated(q.min(), 1.0, "breakdown in every run: q_p < min(q_sum)")
    free, broke = k < n, k > 0
    if q[free].max() <= q[broke].min():
        return separated((q[free].max() + q[broke].min()) / 2.0, 1.0,
                         "data separated: all runs below a flow free, all above broke down")
    if q[broke].max() <= q[free].min():
        return separated((q[broke].max() + q[free].min()) / 2.0, -1.0,
                         "data separated with P decreasing in q")

    mean = float(np.average(q, weights=n))
    scale = float(np.sqrt(np.average((q - mean) ** 2, weights=n)))
    x_mat = np.column_stack((np.ones_like(q), (q - mean) / scale))
    theta, converged = _newton(x_mat, k, n, max_iter)
    a, b = float(theta[0]), float(theta[1])
    beta = b / scale
    if b == 0.0:
        return LogisticFit(q_p=math.nan, beta=0.0, converged=False, n_points=n_points,
                           note="fitted slope is 0 (P equal at all flows): q_p undefined")
    q_p = mean - a * scale / b
    note = "" if converged else f"Newton did not converge within max_iter = {max_iter}"
    return LogisticFit(q_p=q_p, beta=beta, converged=converged, n_points=n_points, note=note)


def bootstrap_fits(q_sum, breakdowns, runs, *, n_boot: int = 400, seed: int = 0
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Parametric bootstrap of the logistic fit: the counts at each flow redrawn `n_boot` times
    from Binomial(runs, observed P) and refitted. Returns (q_p, beta) arrays of shape (n_boot,)
    in veh/h and h/veh, NaN where a refit did not converge (separated data)."""
    q = np.asarray(q_sum, float)
    k = np.asarray(breakdowns, int)
    n = np.asarray(runs, int)
    check_number("bootstrap_fits", "n_boot", n_boot, 1, 10**6, integer=True)
    rng = np.random.default_rng(seed)
    p = np.where(n > 0, k / np.maximum(n, 1), 0.0)
    q_p, beta = np.full(int(n_boot), np.nan), np.full(int(n_boot), np.nan)
    for i in range(int(n_boot)):
        fit = fit_logistic(q, rng.binomial(n, p), n)
        if fit.converged:
            q_p[i], beta[i] = fit.q_p, fit.beta
    return q_p, beta


def percentile_interval(values: np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
    """The central `confidence` share of the finite `values` ((nan, nan) if fewer than half of
    them are finite: the bootstrap mostly failed)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size < np.asarray(values).size / 2 or v.size == 0:
        return math.nan, math.nan
    tail = (1.0 - confidence) / 2.0 * 100.0
    low, high = np.percentile(v, [tail, 100.0 - tail])
    return float(low), float(high)


def q_p_interval(q_sum, breakdowns, runs, *, confidence: float = 0.95, n_boot: int = 400,
                 seed: int = 0) -> tuple[float, float]:
    """Parametric-bootstrap interval of the fitted q_P (veh/h, `bootstrap_fits`): the central
    `confidence` share of the converged q_P values ((nan, nan) if fewer than half converge)."""
    q_p, _ = bootstrap_fits(q_sum, breakdowns, runs, n_boot=n_boot, seed=seed)
    return percentile_interval(q_p, confidence)


def fit_with_intervals(q_sum, breakdowns, runs, *, confidence: float = 0.95,
                       n_boot: int = 400, seed: int = 0) -> dict:
    """The logistic fit with parametric-bootstrap intervals (`bootstrap_fits`), JSON-ready:
    q_p, q_p_low, q_p_high (veh/h), beta, beta_low, beta_high (h/veh), converged, note."""
    fit = fit_logistic(q_sum, breakdowns, runs)
    q_p, beta = bootstrap_fits(q_sum, breakdowns, runs, n_boot=n_boot, seed=seed)
    (q_lo, q_hi), (b_lo, b_hi) = (percentile_interval(q_p, confidence),
                                  percentile_interval(beta, confidence))
    return {"q_p": fit.q_p, "q_p_low": q_lo, "q_p_high": q_hi, "beta": fit.beta,
            "beta_low": b_lo, "beta_high": b_hi, "converged": fit.converged, "note": fit.note}
