"""The sensor-shaped curve fit ("rational"): the weighted least-squares curve
``s = a·x / (1 + c·x)`` of the tuples, its leave-one-out errors, and the fitted function sampled
from it, or None where it does no better than interpolating the knots (then the fit falls back
to PCHIP).
"""

from __future__ import annotations

import math

import numpy as np

from .function import FittedFunction, distance_error
from .knots import KNOT_RESOLUTION
from .smooth import local_mean, pooled

#: The rational function is sampled at this many points evenly spaced in x over the domain ∪
#: the data hull, and as many evenly spaced in s (so the knots are dense where it is steep).
RATIONAL_SAMPLES = 49
#: |c| <= RATIONAL_POLE_MARGIN / max |x| over the sampled span: 1 + c·x stays >= 0.05.
RATIONAL_POLE_MARGIN = 0.95
#: Candidate values of c tried before the bounded 1-D minimisation refines the best one.
RATIONAL_GRID = 41
#: Up to this many tuples the leave-one-out errors are exact refits, beyond it linearised.
RATIONAL_EXACT_LOO = 30
#: Width of the kernel that localises the leave-one-out errors, as a fraction of the span.
RATIONAL_ERROR_BANDWIDTH = 0.1
#: The local RMS leave-one-out error is scaled by this to bound about 9 of 10 errors
#: (1.645: the 90 % two-sided quantile of a normal error).
RATIONAL_ERROR_COVERAGE = 1.645
#: The global RMS enters the local one with the weight of this many tuples (few tuples nearby).
RATIONAL_ERROR_PRIOR = 1.0
#: More tuples than this are pooled (sorted by x, in equal-count groups) before the curve
#: fit and the error kernel: the weighted group means fit the same curve at a fraction of
#: the cost.
RATIONAL_POOL = 2000


def _rational_a(x: np.ndarray, s: np.ndarray, w: np.ndarray, c: np.ndarray) -> tuple[
    np.ndarray, np.ndarray
]:
    """For each c (k,): the best a (k,) and the weighted squared error (k,) of a·x/(1+c·x).

    For a fixed c the model is linear in a, so a and the error have closed forms.
    """
    g = x[None, :] / (1.0 + c[:, None] * x[None, :])  # (k, n)
    gg = np.sum(w * g * g, axis=1)
    gs = np.sum(w * g * s, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(gg > 0, gs / gg, 0.0)
    sse = np.sum(w * (a[:, None] * g - s) ** 2, axis=1)
    return a, sse


def rational_parameters(
    x: np.ndarray, s: np.ndarray, w: np.ndarray, c_max: float
) -> tuple[float, float]:
    """Weighted least-squares (a, c) of ``s = a·x / (1 + c·x)`` with |c| <= c_max.

    The error is minimised over c (a follows in closed form): first on a grid, then by a
    bounded Brent search between the grid neighbours of the best grid value. Shapes (n,).
    """
    from scipy.optimize import minimize_scalar

    grid = np.linspace(-c_max, c_max, RATIONAL_GRID)
    _, sse = _rational_a(x, s, w, grid)
    best = int(np.argmin(sse))
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    c, c_sse = float(grid[best]), float(sse[best])
    if hi > lo:
        result = minimize_scalar(
            lambda v: float(_rational_a(x, s, w, np.array([v]))[1][0]),
            bounds=(lo, hi), method="bounded", options={"xatol": 1e-6 * c_max},
        )
        if result.success and math.isfinite(result.fun) and result.fun <= c_sse:
            c = float(result.x)
    a = float(_rational_a(x, s, w, np.array([c]))[0][0])
    return a, c


#: With at least this many interpolation knots, the curve fit must match their leave-one-out
#: error (mean square, in x) or the estimator falls back to PCHIP.
RATIONAL_SELECT_MIN_KNOTS = 3


def _rational_loo(
    x: np.ndarray, s: np.ndarray, w: np.ndarray, a: float, c: float, c_max: float
) -> np.ndarray:
    """Leave-one-out error (n,) of each tuple in x units.

    Exact refits for up to ``RATIONAL_EXACT_LOO`` tuples (one tuple left: the line through
    the root and it), else the linearised residual r_i / (1 - h_ii) with the leverage h of
    the weighted Gauss-Newton Jacobian. The s error is converted to x by the local slope.
    """
    n = len(x)
    slope = np.abs(a / (1.0 + c * x) ** 2)
    if n <= RATIONAL_EXACT_LOO:
        error_s = np.empty(n)
        for i in range(n):
            keep = np.arange(n) != i
            xi, si, wi = x[keep], s[keep], w[keep]
            if len(xi) >= 2:
                ai, ci = rational_parameters(xi, si, wi, c_max)
            else:
                ai, ci = float(si[0] / xi[0]), 0.0
            error_s[i] = s[i] - ai * x[i] / (1.0 + ci * x[i])
    else:
        g = x / (1.0 + c * x)
        jac = np.column_stack([g, -a * g * g])  # d/da, d/dc
        if abs(c) >= c_max * (1.0 - 1e-9):
            jac = jac[:, :1]  # c sits on its bound: only a is free
        normal = (jac * w[:, None]).T @ jac
        try:
            inv = np.linalg.inv(normal)
        except np.linalg.LinAlgError:
            inv = np.linalg.pinv(normal)
        leverage = w * np.einsum("ij,jk,ik->i", jac, inv, jac)
        residual = s - a * g
        error_s = residual / np.maximum(1.0 - leverage, 0.05)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(error_s) / slope


def _fit_rational(
    x: np.ndarray, s: np.ndarray, w: np.ndarray, interpolated: FittedFunction,
    domain: tuple[float, float] | None,
) -> FittedFunction | None:
    """The "rational" FittedFunction of validated tuples (n,), or None to fall back.

    ``s = a·x/(1+c·x)`` is sampled at ``RATIONAL_SAMPLES`` points evenly spaced in x and as many
    in s over the domain ∪ the data hull (plus the root) and the samples are interpolated by
    PCHIP; beyond them the function continues with the curve's tangent at the outermost sample.
    The knots' ``loo_error`` is ``RATIONAL_ERROR_COVERAGE`` times the kernel-weighted RMS of the
    tuples' leave-one-out errors in x, plus a growth with the distance to the nearest tuple (and
    beyond the data hull), so ``expected_error`` reflects the real residuals (and the model's
    error where the curve is the wrong shape), not the zero error of the sampled knots. None
    (fall back to ``interpolated``) with fewer than 2 usable
    tuples, when the fit's direction contradicts the isotonic knots' or when the sampled
    function is not strictly monotone and finite.
    """
    keep = (w > 0) & (x != 0.0)
    x, s, w = x[keep], s[keep], w[keep]
    if len(x) < 2 or len(interpolated.x_knots) < 2:
        return None
    lo, hi = float(np.min(x)), float(np.max(x))
    if domain is not None:
        lo, hi = min(lo, domain[0]), max(hi, domain[1])
    span = max(abs(lo), abs(hi))
    c_max = RATIONAL_POLE_MARGIN / span
    with np.errstate(all="ignore"):
        order = np.argsort(x, kind="stable") if len(x) > RATIONAL_POOL // 10 else None
        px, (ps,), pw = pooled(x, (s,), w, RATIONAL_POOL, order)
        a, c = rational_parameters(px, ps, pw, c_max)
        if not (math.isfinite(a) and math.isfinite(c)) or a == 0.0:
            return None
        if (a > 0) != interpolated.increasing:
            return None
        # evenly spaced in x and in s (dense where the curve is steep, near the pole)
        s_ends = a * np.array([lo, hi]) / (1.0 + c * np.array([lo, hi]))
        s_grid = np.linspace(s_ends[0], s_ends[1], RATIONAL_SAMPLES)
        grid = np.concatenate([np.linspace(lo, hi, RATIONAL_SAMPLES), s_grid / (a - c * s_grid)])
        tol = 1e3 * KNOT_RESOLUTION * span
        grid = np.sort(np.concatenate([grid[np.abs(grid) > tol], [0.0]]))
        grid = grid[(grid >= lo) & (grid <= hi)]
        knot_x = grid[np.concatenate([[True], np.diff(grid) > tol])]
        knot_s = a * knot_x / (1.0 + c * knot_x)
        knot_s[knot_x == 0.0] = 0.0
        left = a / (1.0 + c * knot_x[0]) ** 2
        right = a / (1.0 + c * knot_x[-1]) ** 2
        loo = _rational_loo(x, s, w, a, c, c_max)
        if not np.all(np.isfinite(loo)):
            return None
        width = RATIONAL_ERROR_BANDWIDTH * max(hi - lo, tol)
        kx, (k_sq,), kw = pooled(x, (loo**2,), w, RATIONAL_POOL // 10, order)
        mean_sq = float(np.sum(w * loo**2) / np.sum(w))
        local = np.sqrt(local_mean(knot_x, kx, k_sq, kw, width, RATIONAL_ERROR_PRIOR))
        knot_error = RATIONAL_ERROR_COVERAGE * local + distance_error(knot_x, np.append(kx, 0.0))
        knot_error[knot_x == 0.0] = 0.0
        # model selection: keep the curve fit only where it predicts left-out tuples at least
        # as well as interpolation does (a saturating arcus-tangens is not a/(d+b)-shaped)
        inner = interpolated.loo_error[interpolated.x_knots != 0.0]
        if (len(inner) >= RATIONAL_SELECT_MIN_KNOTS
                and mean_sq > float(np.mean(inner**2)) + (1e-6 * span) ** 2):
            return None
    try:
        fn = FittedFunction(
            kind="rational",
            x_knots=knot_x,
            s_knots=knot_s,
            increasing=a > 0,
            left_slope=float(left),
            right_slope=float(right),
            loo_error=knot_error,
            n_tuples=interpolated.n_tuples,
            initial=False,
        )
    except ValueError:
        return None
    with np.errstate(all="ignore"):
        slopes = np.asarray(fn.slope_at(knot_x), dtype=float)
    # knots packed too tightly for floating point (a degenerate data span): interpolate instead
    return fn if np.all(np.isfinite(slopes)) and np.all(slopes != 0.0) else None
