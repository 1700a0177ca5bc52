"""Knots from tuples, and the interpolating fits on them ("linear", "pchip").

The tuples are checked (finite, weights scaled to a maximum of 1). :func:`prepare_knots` adds
the root ``(0, 0)``, chooses the monotone direction and runs an isotonic regression pinned to
``f(0) = 0``, so noisy, duplicated or contradicting tuples still give strictly monotone knots and
a well-defined inverse. The knots are interpolated linearly (the paper's estimator) or by a
monotone cubic (PCHIP); outside the hull of the knots the function continues as a straight line
whose slope is the chord of the outermost knots (see :func:`changecal.method.estimator.fit`),
so the inverse is never NaN. Each knot's leave-one-out error is what the error model builds on.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import isotonic_regression

from .function import EstimatorKind, FittedFunction

#: Tuples must satisfy |x|, |s| <= MAX_MAGNITUDE (larger values overflow squared errors).
MAX_MAGNITUDE = 1e100
#: Neighbouring knots closer than this fraction of the largest |x| (or |s|) are merged.
KNOT_RESOLUTION = 1e-9
#: ... and closer than this fraction of the largest |s| (or |x|): this only bites for absurd
#: scale ratios and keeps every chord slope and its reciprocal below ~1e150 (finite in PCHIP).
SCALE_RATIO_LIMIT = 1e-150


def _tuples(
    x: np.ndarray, s: np.ndarray, weights: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated float arrays x, s, w of shape (n,); w is scaled to a maximum of 1."""
    x_arr = np.asarray(x, dtype=float)
    s_arr = np.asarray(s, dtype=float)
    if x_arr.ndim != 1 or x_arr.shape != s_arr.shape:
        raise ValueError(f"x and s must be 1-D of one length, got {x_arr.shape} and {s_arr.shape}")
    w_arr = np.ones_like(x_arr) if weights is None else np.asarray(weights, dtype=float)
    if w_arr.shape != x_arr.shape:
        raise ValueError(f"weights must have shape {x_arr.shape}, got {w_arr.shape}")
    if not (np.all(np.abs(x_arr) <= MAX_MAGNITUDE) and np.all(np.abs(s_arr) <= MAX_MAGNITUDE)):
        raise ValueError(f"tuples must be finite with |x|, |s| <= {MAX_MAGNITUDE:g}")
    if not np.all(np.isfinite(w_arr)) or np.any(w_arr < 0):
        raise ValueError("weights must be finite and >= 0")
    if len(w_arr) and w_arr.max() > 0:
        w_arr = w_arr / w_arr.max()  # only ratios matter; keeps weighted sums finite
    return x_arr, s_arr, w_arr


def _check_initial_slope(initial_slope: float) -> None:
    if not (math.isfinite(initial_slope) and initial_slope != 0):
        raise ValueError(f"initial_slope must be finite and non-zero, got {initial_slope}")


def _pinned_fit(
    s: np.ndarray, w: np.ndarray, *, increasing: bool, left: bool
) -> np.ndarray:
    """Isotonic fit of one side of the root, clipped so f stays on its side of f(0) = 0.

    Clipping the unconstrained isotonic solution is the exact solution of the isotonic
    problem with that bound. Shapes: s, w (k,) -> (k,).
    """
    if len(s) == 0:
        return s
    fitted = isotonic_regression(s, weights=w, increasing=increasing).x
    negative_side = left == increasing  # increasing: left of the root s <= 0
    return np.minimum(fitted, 0.0) if negative_side else np.maximum(fitted, 0.0)


def prepare_knots(
    x: np.ndarray, s: np.ndarray, weights: np.ndarray | None = None, *, initial_slope: float
) -> tuple[np.ndarray, np.ndarray]:
    """Strictly monotone knots (m,) from tuples x, s (n,) and optional weights (n,).

    Steps: drop zero-weight tuples; pool tuples with equal x (weighted mean s); drop those at
    x == 0 (the root is pinned there); fit an isotonic regression increasing and decreasing,
    each pinned to f(0) = 0 (left-of-root values kept on one side of 0, right-of-root values on
    the other), and keep the direction with the lower weighted squared error (a tie goes to the
    sign of ``initial_slope``); merge runs of neighbours with equal fitted s, or closer than
    ``KNOT_RESOLUTION`` times the largest |x| (|s|) (see also ``SCALE_RATIO_LIMIT``), into one
    knot at their weighted means (the run holding the root is the root, exactly (0, 0); closer
    knots would only give numerically meaningless slopes). The result is sorted by x, strictly
    increasing in x and strictly monotone in s, m >= 1, and contains (0, 0).
    """
    _check_initial_slope(initial_slope)
    return _knots(*_tuples(x, s, weights), initial_slope)


def _knots(
    x_arr: np.ndarray, s_arr: np.ndarray, w_arr: np.ndarray, initial_slope: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`prepare_knots` on validated arrays (n,)."""
    keep = (w_arr > 0) & (x_arr != 0.0)
    x_arr, s_arr, w_arr = x_arr[keep], s_arr[keep], w_arr[keep]
    ux, index = np.unique(x_arr, return_inverse=True)
    wx = np.bincount(index, weights=w_arr, minlength=len(ux))
    sx = np.bincount(index, weights=w_arr * s_arr, minlength=len(ux)) / wx
    split = int(np.searchsorted(ux, 0.0))
    sides = (sx[:split], wx[:split]), (sx[split:], wx[split:])

    fits = {
        increasing: np.concatenate([
            _pinned_fit(*sides[0], increasing=increasing, left=True),
            [0.0],
            _pinned_fit(*sides[1], increasing=increasing, left=False),
        ])
        for increasing in (True, False)
    }
    all_x = np.concatenate([ux[:split], [0.0], ux[split:]])
    all_s = np.concatenate([sx[:split], [0.0], sx[split:]])
    all_w = np.concatenate([wx[:split], [1.0], wx[split:]])
    sse = {d: float(np.sum(all_w * (all_s - f) ** 2)) for d, f in fits.items()}
    if math.isclose(sse[True], sse[False], rel_tol=1e-12, abs_tol=0.0):
        chosen = initial_slope > 0
    else:
        chosen = sse[True] < sse[False]
    fitted = fits[chosen]

    x_scale, s_scale = float(np.max(np.abs(all_x))), float(np.max(np.abs(fitted)))
    tol_x = max(KNOT_RESOLUTION * x_scale, SCALE_RATIO_LIMIT * s_scale)
    tol_s = max(KNOT_RESOLUTION * s_scale, SCALE_RATIO_LIMIT * x_scale)
    close = (np.diff(all_x) <= tol_x) | (np.abs(np.diff(fitted)) <= tol_s)
    starts = np.concatenate([[0], np.flatnonzero(~close) + 1])
    weight = np.add.reduceat(all_w, starts)
    knot_x = np.add.reduceat(all_w * all_x, starts) / weight
    knot_s = np.add.reduceat(all_w * fitted, starts) / weight
    root = int(np.searchsorted(starts, split, side="right")) - 1
    knot_x[root] = knot_s[root] = 0.0
    return knot_x, knot_s


#: The outer end slope is the chord over this fraction of a side's knots (at least one interval).
END_SLOPE_FRACTION = 0.25


def _side_slopes(x: np.ndarray, s: np.ndarray) -> tuple[float | None, float | None]:
    """End slopes on each side of the root (None: the side has no knot but the root).

    The chord from the outermost knot to the knot a quarter of the side's knots further in
    (the root itself when the side has few knots): the slope at the end of the curve, without
    the noise of a single end interval when tuples are dense.
    """
    root = int(np.searchsorted(x, 0.0))
    last = len(x) - 1

    def chord(outer: int, inner: int) -> float:
        return float((s[outer] - s[inner]) / (x[outer] - x[inner]))

    left = right = None
    if root >= 1:  # knots 0 .. root-1 lie left of the root
        left = chord(0, max(1, round(END_SLOPE_FRACTION * root)))
    if last > root:
        n_right = last - root
        right = chord(last, last - max(1, round(END_SLOPE_FRACTION * n_right)))
    return left, right


def _extrapolation_slopes(
    x: np.ndarray, s: np.ndarray, initial_slope: float
) -> tuple[float, float]:
    """(left_slope, right_slope); an empty side mirrors the other, no knots -> initial_slope."""
    left, right = _side_slopes(x, s)
    if left is None:
        left = right if right is not None else initial_slope
    return left, (right if right is not None else left)


def _loo_error(x: np.ndarray, s: np.ndarray, initial_slope: float) -> np.ndarray:
    """Leave-one-out error (m,) of each knot in x units.

    An interior knot is predicted by inverse linear interpolation between its two neighbours;
    an end knot by the straight continuation the fit would use without it (the extrapolation
    rules of :func:`fit` applied to the remaining knots). The root's error is 0.
    """
    m = len(x)
    error = np.zeros(m)
    if m >= 3:
        predicted = x[:-2] + (s[1:-1] - s[:-2]) * (x[2:] - x[:-2]) / (s[2:] - s[:-2])
        error[1:-1] = np.abs(x[1:-1] - predicted)
    for end, neighbour in ((0, 1), (m - 1, m - 2)):
        if m >= 2 and x[end] != 0.0:
            rest_x, rest_s = np.delete(x, end), np.delete(s, end)
            left, right = _extrapolation_slopes(rest_x, rest_s, initial_slope)
            slope = left if end == 0 else right
            predicted_end = x[neighbour] + (s[end] - s[neighbour]) / slope
            error[end] = abs(x[end] - predicted_end)
    error[x == 0.0] = 0.0
    return error


def _fit_knots(
    x_arr: np.ndarray, s_arr: np.ndarray, w_arr: np.ndarray, kind: EstimatorKind,
    initial_slope: float,
) -> FittedFunction:
    """The interpolating fit ("linear", "pchip") of validated tuples (n,)."""
    knot_x, knot_s = _knots(x_arr, s_arr, w_arr, initial_slope)
    increasing = bool(knot_s[-1] > knot_s[0]) if len(knot_x) > 1 else initial_slope > 0
    left, right = _extrapolation_slopes(knot_x, knot_s, initial_slope)
    n_tuples = int(np.count_nonzero(w_arr > 0))
    return FittedFunction(
        kind=kind,
        x_knots=knot_x,
        s_knots=knot_s,
        increasing=increasing,
        left_slope=left,
        right_slope=right,
        loo_error=_loo_error(knot_x, knot_s, initial_slope),
        n_tuples=n_tuples,
        initial=n_tuples == 0,
    )
