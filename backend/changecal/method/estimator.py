"""The estimated change function f_est, its inverse and the expected error of an estimate.

Conventions: a tuple is ``(x, s)``; ``x`` is the displacement from the reference position in
task units (mm, deg), ``s`` the signal relative to the reference signal. The change function
``s = f(x)`` is monotone, increasing or decreasing, with ``f(0) = 0`` (paper §3.2).

:func:`fit` turns the active tuples into a :class:`FittedFunction`:

1. :func:`prepare_knots` adds the root ``(0, 0)``, chooses the monotone direction and runs an
   isotonic regression pinned to ``f(0) = 0``, so noisy, duplicated or contradicting tuples still
   give strictly monotone knots and a well-defined inverse.
2. The knots are interpolated linearly (the paper's estimator) or by a monotone cubic (PCHIP);
   outside the hull of the knots the function continues as a straight line whose slope is the
   chord of the outermost knots (see :func:`fit`), so the inverse is never NaN.

Every evaluation is vectorised: scalars in give floats out, arrays give arrays of the same shape.
Interpolants are built once, when the function is constructed; evaluating a scalar costs a few
microseconds (binary search plus a Horner step, no numpy dispatch).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.optimize import isotonic_regression

from .smooth import cv_miss, fit_smooth_spline, fold_of, local_mean, pooled, span_of

EstimatorKind = Literal["auto", "smooth", "linear", "pchip", "rational"]
#: What a mapping can ask for: "auto" picks one of the others by cross-validated error.
ESTIMATOR_KINDS: tuple[EstimatorKind, ...] = ("auto", "smooth", "linear", "pchip", "rational")
#: What a fitted function can be (the kind "auto" chose).
FITTED_KINDS: tuple[EstimatorKind, ...] = ("smooth", "linear", "pchip", "rational")

#: Beyond the hull the interpolation error is assumed to grow by this much per unit of
#: distance from the hull (a heuristic; see :meth:`FittedFunction.expected_error`).
EXTRAPOLATION_ERROR_GROWTH = 0.5
#: A knot far from every tuple is uncertain even where the curve fits its tuples (the curve
#: may be the wrong shape there): its error grows by this much per unit of distance to the
#: nearest tuple (beyond the hull by ``EXTRAPOLATION_ERROR_GROWTH`` in total). Used by the
#: fits whose knots span more than their tuples (rational, smooth): :func:`distance_error`.
GAP_ERROR_GROWTH = 0.1

#: Tuples must satisfy |x|, |s| <= MAX_MAGNITUDE (larger values overflow squared errors).
MAX_MAGNITUDE = 1e100
#: Neighbouring knots closer than this fraction of the largest |x| (or |s|) are merged.
KNOT_RESOLUTION = 1e-9
#: ... and closer than this fraction of the largest |s| (or |x|): this only bites for absurd
#: scale ratios and keeps every chord slope and its reciprocal below ~1e150 (finite in PCHIP).
SCALE_RATIO_LIMIT = 1e-150
#: ``slope_at`` never reports less than this fraction of the chord slope of the knot interval.
SLOPE_FLOOR_FRACTION = 0.1

FloatOrArray = float | np.ndarray


class _Piecewise:
    """A piecewise cubic y(t) on breaks (m,), continued linearly beyond the breaks.

    ``coefficients`` has shape (4, m-1): highest power first, local to each interval's left
    break (scipy ``PPoly`` layout). ``below``/``above`` are the slopes used for t < breaks[0]
    and t > breaks[-1]. With m == 1 the function is the two half-lines through the one point.
    """

    def __init__(
        self, breaks: np.ndarray, values: np.ndarray, coefficients: np.ndarray,
        below: float, above: float,
    ) -> None:
        self.breaks = breaks
        self.coefficients = coefficients
        self.chords = np.diff(values) / np.diff(breaks)
        self.first = (float(breaks[0]), float(values[0]))
        self.last = (float(breaks[-1]), float(values[-1]))
        self.below = below
        self.above = above
        self._break_list = breaks.tolist()
        self._rows = coefficients.T.tolist()

    def scalar(self, t: float) -> float:
        """y(t) for one float t."""
        t0, y0 = self.first
        if t < t0:
            return y0 + self.below * (t - t0)
        t1, y1 = self.last
        if t > t1:
            return y1 + self.above * (t - t1)
        if t == t1:
            return y1
        if not self._rows:
            return y0
        i = min(bisect_right(self._break_list, t) - 1, len(self._rows) - 1)
        c3, c2, c1, c0 = self._rows[i]
        dt = t - self._break_list[i]
        return ((c3 * dt + c2) * dt + c1) * dt + c0

    def _interval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interval index (clipped to the valid range) and local offset of each t."""
        i = np.clip(np.searchsorted(self.breaks, t, side="right") - 1, 0, len(self.chords) - 1)
        return i, t - self.breaks[i]

    def array(self, t: np.ndarray) -> np.ndarray:
        """y(t) for an array t (any shape)."""
        (t0, y0), (t1, y1) = self.first, self.last
        with np.errstate(invalid="ignore", over="ignore"):
            if len(self.chords) == 0:
                inside = np.full_like(t, y0)
            else:
                i, dt = self._interval(t)
                c = self.coefficients[:, i]
                inside = ((c[0] * dt + c[1]) * dt + c[2]) * dt + c[3]
            out = np.where(t < t0, y0 + self.below * (t - t0), inside)
            out = np.where(t > t1, y1 + self.above * (t - t1), out)
            return np.where(t == t1, y1, out)

    def slope(self, t: np.ndarray) -> np.ndarray:
        """dy/dt for an array t, never below SLOPE_FLOOR_FRACTION of the interval's chord."""
        t0, t1 = self.first[0], self.last[0]
        if len(self.chords) == 0:
            return np.where(t < t0, self.below, self.above)
        i, dt = self._interval(t)
        c = self.coefficients[:, i]
        chord = self.chords[i]
        with np.errstate(invalid="ignore", over="ignore"):
            derivative = (3.0 * c[0] * dt + 2.0 * c[1]) * dt + c[2]
            inside = np.sign(chord) * np.maximum(
                np.abs(derivative), SLOPE_FLOOR_FRACTION * np.abs(chord)
            )
        out = np.where(t < t0, self.below, inside)
        return np.where(t > t1, self.above, out)


def _scalar(value: object) -> float | None:
    """``value`` as a float when it is a scalar (Python or numpy, 0-d array), else None."""
    if isinstance(value, float | int):
        return float(value)
    if np.ndim(value) == 0:
        return float(value)  # type: ignore[arg-type]
    return None


def _no_nan(value: float | np.ndarray, name: str) -> None:
    if np.any(np.isnan(value)):
        raise ValueError(f"{name} must not be NaN")


@dataclass(frozen=True, eq=False)
class FittedFunction:
    """An estimated change function, built by :func:`fit` (or rebuilt from stored knots).

    Fields (m = number of knots, m >= 1; the root knot (0, 0) is always one of them):

    - ``kind``: "linear", "pchip" or "rational" (the rational curve sampled at knots and
      interpolated by PCHIP, see :func:`fit_rational`).
    - ``x_knots`` (m,): strictly increasing; ``s_knots`` (m,): strictly increasing when
      ``increasing`` else strictly decreasing.
    - ``left_slope``, ``right_slope``: ds/dx of the straight continuation left of the first
      and right of the last knot; non-zero, with the sign of the direction. With m == 1 the
      whole function is the initial line ``s = left_slope * x`` (both slopes are equal).
    - ``loo_error`` (m,): leave-one-out error of each knot in x units (0 for the root).
    - ``n_tuples``: tuples that went into the fit (the root excluded); ``initial``: True when
      there were none, i.e. this is the initial straight line.
    - ``cv_error``, ``candidates``: for an "auto" fit, the chosen kind's and every candidate's
      cross-validated RMS error in x; ``smoothing``: a "smooth" fit's relative penalty.

    The arrays are copied and made read-only; equality is identity (``eq=False``).
    """

    kind: EstimatorKind
    x_knots: np.ndarray
    s_knots: np.ndarray
    increasing: bool
    left_slope: float
    right_slope: float
    loo_error: np.ndarray
    n_tuples: int
    initial: bool
    cv_error: float | None = None
    candidates: dict[str, float] | None = None
    smoothing: float | None = None
    _forward: _Piecewise = field(init=False, repr=False)
    _inverse: _Piecewise = field(init=False, repr=False)
    _gap_error: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.kind not in FITTED_KINDS:
            raise ValueError(f"unknown fitted kind {self.kind!r} (one of {FITTED_KINDS})")
        x, s, loo = (_frozen(a) for a in (self.x_knots, self.s_knots, self.loo_error))
        _check_knots(x, s, loo, self.increasing, self.left_slope, self.right_slope)
        for name, value in (("x_knots", x), ("s_knots", s), ("loo_error", loo)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_forward", self._build_forward(x, s))
        object.__setattr__(self, "_inverse", self._build_inverse(x, s))
        object.__setattr__(self, "_gap_error", _frozen(_gap_error(x, s)))

    def _coefficients(self, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(4, m-1) piecewise-cubic coefficients through (t, y), t strictly increasing."""
        if len(t) >= 2 and self.kind in ("pchip", "rational", "smooth"):
            return PchipInterpolator(t, y).c
        slopes = np.diff(y) / np.diff(t)
        zeros = np.zeros_like(slopes)
        return np.vstack([zeros, zeros, slopes, y[:-1]])

    def _build_forward(self, x: np.ndarray, s: np.ndarray) -> _Piecewise:
        return _Piecewise(x, s, self._coefficients(x, s), self.left_slope, self.right_slope)

    def _build_inverse(self, x: np.ndarray, s: np.ndarray) -> _Piecewise:
        if self.increasing:
            return _Piecewise(
                s, x, self._coefficients(s, x), 1.0 / self.left_slope, 1.0 / self.right_slope
            )
        s_up, x_up = s[::-1].copy(), x[::-1].copy()
        return _Piecewise(
            s_up, x_up, self._coefficients(s_up, x_up),
            1.0 / self.right_slope, 1.0 / self.left_slope,
        )

    def forward(self, x: FloatOrArray) -> FloatOrArray:
        """s = f_est(x); x scalar or array (any shape), result of the same shape."""
        t = _scalar(x)
        if t is not None:
            if t != t:
                raise ValueError("x must not be NaN")
            return self._forward.scalar(t)
        values = np.asarray(x, dtype=float)
        _no_nan(values, "x")
        return self._forward.array(values)

    def inverse(
        self, s: FloatOrArray, lo: float = -math.inf, hi: float = math.inf
    ) -> FloatOrArray:
        """x = f_est⁻¹(s) clamped to [lo, hi]; monotone in s, never NaN.

        The inverse interpolates the swapped knots (s, x) with the same kind (for PCHIP this is
        its own monotone cubic, so ``forward(inverse(s)) == s`` holds exactly only at knots) and
        continues linearly with the reciprocal end slopes. The default bounds do not clamp.
        """
        if not lo <= hi:
            raise ValueError(f"need lo <= hi, got lo={lo}, hi={hi}")
        t = _scalar(s)
        if t is not None:
            if t != t:
                raise ValueError("s must not be NaN")
            return min(max(self._inverse.scalar(t), lo), hi)
        values = np.asarray(s, dtype=float)
        _no_nan(values, "s")
        return np.clip(self._inverse.array(values), lo, hi)

    def slope_at(self, x: FloatOrArray) -> FloatOrArray:
        """ds/dx of f_est at x; never 0.

        Inside the hull it is the interpolant's derivative, floored in magnitude at
        ``SLOPE_FLOOR_FRACTION`` of the knot interval's chord (a PCHIP end tangent can be 0);
        outside it is the extrapolation slope.
        """
        t = _scalar(x)
        values = np.asarray(x, dtype=float)
        _no_nan(values, "x")
        result = self._forward.slope(values)
        return float(result) if t is not None else result

    def expected_error(self, s: FloatOrArray, noise_band: float) -> FloatOrArray:
        """Expected error, in x units, of ``inverse(s)`` (unclamped).

        With ``x = inverse(s)``::

            noise  = max(|inverse(s + band) - inverse(s - band)| / 2, band / |slope_at(x)|)
            interp = max(loo_error[i], loo_error[i+1], gap_i)  for x in [x_i, x_{i+1}]
                     (the end interval's value + 0.5 * distance beyond the hull, outside it)
            gap_i  = |f''| h_i² / 8 / |d_i|: the error bound of linear interpolation over the
                     interval (width h_i, chord slope d_i), with f'' from the neighbouring chords
            error  = sqrt(noise² + interp²)

        The growth of 0.5 per unit distance beyond the hull is a heuristic
        (``EXTRAPOLATION_ERROR_GROWTH``). For the initial line (only the root knot) the error is
        ``noise + |x|``: without tuples anything between 0 and twice the estimate is possible.
        """
        _check_noise_band(noise_band)
        scalar = _scalar(s) is not None
        s_arr = np.asarray(s, dtype=float)
        x = np.asarray(self.inverse(s_arr), dtype=float)
        # how far x moves while the signal moves within its noise band (not the local slope
        # alone, which is noisy where many noisy tuples lie close together)
        spread = np.abs(np.asarray(self.inverse(s_arr + noise_band), dtype=float)
                        - np.asarray(self.inverse(s_arr - noise_band), dtype=float)) / 2.0
        noise = np.maximum(spread, noise_band / np.abs(self._forward.slope(x)))
        knots, loo = self.x_knots, self.loo_error
        if len(knots) == 1:
            result = noise + np.abs(x)
        else:
            i = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2)
            beyond = np.maximum(knots[0] - x, 0.0) + np.maximum(x - knots[-1], 0.0)
            interp = (np.maximum(np.maximum(loo[i], loo[i + 1]), self._gap_error[i])
                      + EXTRAPOLATION_ERROR_GROWTH * beyond)
            result = np.hypot(noise, interp)
        return float(result) if scalar else result


def distance_error(knot_x: np.ndarray, data_x: np.ndarray) -> np.ndarray:
    """The error (m,) a fit's knots at ``knot_x`` (m,) carry for being far from the tuples at
    ``data_x`` (n ≥ 1,; the reference's root among them), x units: ``GAP_ERROR_GROWTH`` × the
    distance to the nearest tuple, plus ``EXTRAPOLATION_ERROR_GROWTH − GAP_ERROR_GROWTH`` × the
    distance beyond their hull (so beyond it the error grows like the interpolating kinds').
    0 at a tuple."""
    sorted_x = np.sort(np.asarray(data_x, dtype=float))
    at = np.clip(np.searchsorted(sorted_x, knot_x), 1, max(len(sorted_x) - 1, 1))
    nearest = np.minimum(np.abs(knot_x - sorted_x[at - 1]),
                         np.abs(knot_x - sorted_x[np.minimum(at, len(sorted_x) - 1)]))
    beyond = np.maximum(sorted_x[0] - knot_x, 0.0) + np.maximum(knot_x - sorted_x[-1], 0.0)
    return GAP_ERROR_GROWTH * nearest + (EXTRAPOLATION_ERROR_GROWTH - GAP_ERROR_GROWTH) * beyond


def _gap_error(x: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Interpolation error bound (m-1,) in x units for each knot interval; knots x, s (m,).

    Linear interpolation over an interval of width h errs by at most |f''| h² / 8 in s; f'' is
    estimated from the change of the chord slopes to the neighbouring intervals (the larger
    of the two), and the error is converted to x by the interval's chord slope. A wide gap
    between tuples on a curved function is uncertain even where both ends fit well.
    """
    if len(x) < 2:
        return np.zeros(0)
    h = np.diff(x)
    d = np.diff(s) / h
    curvature = np.zeros_like(h)
    if len(h) >= 2:
        second = 2.0 * np.abs(np.diff(d)) / (x[2:] - x[:-2])  # (m-2,), between intervals
        curvature[:-1] = second
        curvature[1:] = np.maximum(curvature[1:], second)
    return curvature * h**2 / 8.0 / np.abs(d)


def _frozen(values: np.ndarray) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


def _check_knots(
    x: np.ndarray, s: np.ndarray, loo: np.ndarray, increasing: bool,
    left_slope: float, right_slope: float,
) -> None:
    """ValueError unless the knots and slopes describe a valid strictly monotone function."""
    if x.ndim != 1 or x.shape != s.shape or x.shape != loo.shape or len(x) == 0:
        raise ValueError("x_knots, s_knots and loo_error must be 1-D arrays of one length >= 1")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(s)) and np.all(np.isfinite(loo))):
        raise ValueError("knots must be finite")
    if not np.any((x == 0.0) & (s == 0.0)):
        raise ValueError("the root knot (0, 0) is missing")
    direction = 1.0 if increasing else -1.0
    if np.any(np.diff(x) <= 0) or np.any(direction * np.diff(s) <= 0):
        raise ValueError("knots must be strictly monotone")
    for slope in (left_slope, right_slope):
        if not (math.isfinite(slope) and direction * slope > 0):
            raise ValueError("extrapolation slopes must be finite, non-zero, along the direction")


def _check_noise_band(noise_band: float) -> None:
    if not (math.isfinite(noise_band) and noise_band >= 0):
        raise ValueError(f"noise_band must be finite and >= 0, got {noise_band}")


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


def fit(
    x: np.ndarray,
    s: np.ndarray,
    *,
    kind: EstimatorKind = "linear",
    initial_slope: float = 1.0,
    weights: np.ndarray | None = None,
    domain: tuple[float, float] | None = None,
    x_uncertainty: np.ndarray | None = None,
    noise_sigma: float | None = None,
) -> FittedFunction:
    """Fit f_est to tuples x, s (n,), n >= 0, with optional non-negative weights (n,).

    "linear" and "pchip": knots come from :func:`prepare_knots`. Beyond the hull the function
    continues linearly: on a side with non-root knots with the chord over the outer quarter of
    them (at least one interval: with one knot, the chord from the root to it), with none with
    the other side's slope (mirror assumption); without any knot besides the root it is the
    initial line ``s = initial_slope * x``.

    "rational": the weighted least-squares curve ``s = a·x / (1 + c·x)`` (see
    :func:`fit_rational`; ``domain`` is the range the function is used over). It falls back to
    "pchip" with fewer than 2 tuples or when the fit fails. ``domain`` is ignored by the other
    kinds.

    "smooth": the monotone penalised spline of f(x) (:mod:`changecal.method.smooth`), which
    learns from ``x_uncertainty`` (n,) >= 0: 0 for an exact tuple, ``u > 0`` for an
    interval-censored one (the truth lies within ``x ± u``: a confirmed estimate), with the
    signal noise ``noise_sigma`` (one tuple's signal, standard deviation; default: the
    tuples' own scatter); its smoothing is cross-validated, and ``cv_error`` says how well.
    It falls back to "pchip" with fewer than ``SMOOTH_MIN_TUPLES`` tuples.

    "auto": "smooth", "pchip", "linear" and "rational" are each fitted on all the tuples and
    the one with the smallest cross-validated error in x is kept ("smooth" brings its own,
    the others come from :func:`cross_validated_errors`, on the same folds and misses);
    ``cv_error`` and ``candidates`` say how they scored. The kinds other than "smooth" treat
    a censored tuple as the point at its centre.

    Raises ValueError for non-finite input (or |x|, |s| > ``MAX_MAGNITUDE``), mismatched
    shapes, negative weights or uncertainties, an unknown kind, a zero/non-finite
    ``initial_slope`` or a malformed ``domain``.
    """
    if kind not in ESTIMATOR_KINDS:
        raise ValueError(f"unknown estimator kind {kind!r} (use one of {ESTIMATOR_KINDS})")
    _check_initial_slope(initial_slope)
    x_arr, s_arr, w_arr = _tuples(x, s, weights)
    u_arr = np.zeros_like(x_arr) if x_uncertainty is None else np.asarray(x_uncertainty, float)
    if u_arr.shape != x_arr.shape or not np.all(np.isfinite(u_arr)) or np.any(u_arr < 0):
        raise ValueError("x_uncertainty must be finite, >= 0 and of the tuples' shape")
    if noise_sigma is not None and not (math.isfinite(noise_sigma) and noise_sigma > 0):
        raise ValueError(f"noise_sigma must be finite and > 0, got {noise_sigma}")
    if domain is not None:
        lo, hi = (float(v) for v in domain)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"domain must be finite (lo, hi) with lo <= hi, got {domain}")
        domain = (lo, hi)
    tuples = _Tuples(x_arr, s_arr, w_arr, u_arr)
    if kind == "auto":
        return _fit_auto(tuples, initial_slope, domain, noise_sigma)
    return _fit_kind(tuples, kind, initial_slope, domain, noise_sigma)


@dataclass(frozen=True)
class _Tuples:
    """Validated tuples (n,): x, s, weights, x uncertainties."""

    x: np.ndarray
    s: np.ndarray
    w: np.ndarray
    u: np.ndarray

    def take(self, mask: np.ndarray) -> _Tuples:
        return _Tuples(self.x[mask], self.s[mask], self.w[mask], self.u[mask])


def _fit_kind(
    t: _Tuples, kind: EstimatorKind, initial_slope: float,
    domain: tuple[float, float] | None, noise_sigma: float | None,
) -> FittedFunction:
    """One kind's fit (not "auto")."""
    interpolated = _fit_knots(t.x, t.s, t.w, "linear" if kind == "linear" else "pchip",
                              initial_slope)
    if kind in ("linear", "pchip"):
        return interpolated
    if kind == "rational":
        rational = _fit_rational(t.x, t.s, t.w, interpolated, domain)
        return interpolated if rational is None else rational
    smooth = _fit_smooth(t, interpolated, noise_sigma, domain)
    return interpolated if smooth is None else smooth


#: "smooth" needs at least this many tuples with weight (fewer: PCHIP).
SMOOTH_MIN_TUPLES = 3


def _default_noise_sigma(t: _Tuples) -> float:
    """The signal noise when none is given, from the tuples' own scatter: 1.4826 × the median
    absolute second difference of s in x order, / √6 (a curve's smooth part cancels), never
    below 1e-3 of the largest |s|."""
    order = np.argsort(t.x, kind="stable")
    s = t.s[order]
    scale = float(np.max(np.abs(s))) if len(s) else 1.0
    rough = 0.0
    if len(s) >= 3:
        rough = 1.4826 * float(np.median(np.abs(np.diff(s, 2)))) / math.sqrt(6.0)
    return max(rough, 1e-3 * scale, 1e-12)


def _fit_smooth(
    t: _Tuples, interpolated: FittedFunction, noise_sigma: float | None,
    domain: tuple[float, float] | None,
) -> FittedFunction | None:
    """The "smooth" FittedFunction, or None to fall back to ``interpolated``."""
    keep = (t.w > 0) & (t.x != 0.0)
    if np.count_nonzero(keep) < SMOOTH_MIN_TUPLES or len(interpolated.x_knots) < 2:
        return None
    sigma = noise_sigma if noise_sigma is not None else _default_noise_sigma(t)
    spline = fit_smooth_spline(t.x[keep], t.s[keep], t.w[keep], t.u[keep],
                               increasing=interpolated.increasing, noise_sigma=sigma,
                               domain=domain)
    if spline is None:
        return None
    # its nodes span the whole domain: far from every tuple the local misses say nothing
    # (the fit is a guess there), so the error grows with the distance to the tuples
    knot_error = spline.knot_error + distance_error(spline.x_knots, np.append(t.x[keep], 0.0))
    try:
        return FittedFunction(
            kind="smooth", x_knots=spline.x_knots, s_knots=spline.s_knots,
            increasing=interpolated.increasing, left_slope=spline.slope_left,
            right_slope=spline.slope_right, loo_error=knot_error,
            n_tuples=interpolated.n_tuples, initial=False, smoothing=spline.lam,
            cv_error=spline.cv_error,
        )
    except ValueError:
        return None


#: Above this many tuples the cross-validation uses an even subsample of them.
CV_MAX_TUPLES = 400
#: "auto" considers only the interpolating kinds below this many tuples.
AUTO_MIN_TUPLES = 4
AUTO_CANDIDATES: tuple[EstimatorKind, ...] = ("smooth", "pchip", "linear", "rational")


def cross_validated_errors(
    t: _Tuples, kinds: tuple[EstimatorKind, ...], initial_slope: float,
    domain: tuple[float, float] | None, noise_sigma: float | None,
) -> dict[str, float]:
    """RMS out-of-fold error in x (task units) of each kind: fitted without a fold, the
    inverse at each left-out tuple's signal against its x or its window (:func:`cv_miss`), on
    the folds "smooth" chooses its penalty with (:func:`fold_of`)."""
    t = t.take((t.w > 0) & (t.x != 0.0))
    if len(t.x) > CV_MAX_TUPLES:  # every k-th tuple in x order: the same shape, less work
        keep = np.zeros(len(t.x), dtype=bool)
        keep[np.argsort(t.x, kind="stable")[np.linspace(0, len(t.x) - 1, CV_MAX_TUPLES)
                                            .astype(int)]] = True
        t = t.take(keep)
    lo, hi = span_of(t.x, t.u, domain)
    folds = fold_of(t.x)
    clamp = () if domain is None else domain
    errors: dict[str, float] = {}
    for kind in kinds:
        miss = np.zeros(len(t.x))
        for f in np.unique(folds):
            test = folds == f
            fn = _fit_kind(t.take(~test), kind, initial_slope, domain, noise_sigma)
            pred = np.asarray(fn.inverse(t.s[test], *clamp), float)
            miss[test] = cv_miss(pred, t.x[test], t.u[test], hi - lo)
        errors[kind] = float(np.sqrt(np.sum(t.w * miss**2) / np.sum(t.w)))
    return errors


def _fit_auto(
    t: _Tuples, initial_slope: float, domain: tuple[float, float] | None,
    noise_sigma: float | None,
) -> FittedFunction:
    """The "auto" fit: each candidate kind on all tuples, the one with the smallest
    cross-validated error; a kind that fell back (to PCHIP) is not a candidate."""
    n = int(np.count_nonzero((t.w > 0) & (t.x != 0.0)))
    if n < AUTO_MIN_TUPLES:
        return _fit_kind(t, "pchip", initial_slope, domain, noise_sigma)
    full = {k: _fit_kind(t, k, initial_slope, domain, noise_sigma) for k in AUTO_CANDIDATES}
    full = {k: fn for k, fn in full.items() if fn.kind == k}
    own = {k: fn.cv_error for k, fn in full.items() if fn.cv_error is not None}
    rest = tuple(k for k in full if k not in own)
    errors = {**own, **cross_validated_errors(t, rest, initial_slope, domain, noise_sigma)}
    best = min(errors, key=lambda k: (errors[k], AUTO_CANDIDATES.index(k)))
    return replace(full[best], cv_error=errors[best], candidates=errors)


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


# ----------------------------------------------------------------------------- rational fit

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


@dataclass(frozen=True)
class Estimate:
    """The answer to one estimate request.

    ``x_est`` is clamped to [lo, hi]; ``clamped`` says whether that changed it;
    ``expected_error`` is in x units.
    """

    change_detected: bool
    x_est: float
    clamped: bool
    expected_error: float


def change_detected(s: float, noise_band: float) -> bool:
    """True when the relative signal lies outside the noise band: ``|s| > noise_band``."""
    _check_noise_band(noise_band)
    if s != s:
        raise ValueError("s must not be NaN")
    return abs(s) > noise_band


def estimate(fn: FittedFunction, s: float, *, noise_band: float, lo: float, hi: float) -> Estimate:
    """Estimate the displacement for one relative signal ``s``.

    ``x_est = inverse(s)`` clamped to [lo, hi], also inside the noise band: ``change_detected``
    says whether ``|s| > noise_band``, but the estimate is not forced to 0 there (on a flat
    signal the band covers more than the task's tolerance, and 0 is then a worse guess than the
    function's; on a steep one ``inverse(s)`` is as good as 0 in the band).
    ``expected_error`` is ``fn.expected_error(s)`` plus, when clamped, the distance clamped away,
    never more than the range's span ``hi - lo`` (a part within the range cannot be further
    from an estimate within it).
    """
    s = float(s)
    detected = change_detected(s, noise_band)
    unclamped = float(fn.inverse(s))
    x_est = float(fn.inverse(s, lo, hi))
    error = float(expected_error_in_range(fn, s, noise_band, lo, hi, clamped_by=abs(unclamped - x_est)))
    return Estimate(detected, x_est, x_est != unclamped, error)


def expected_error_in_range(fn: FittedFunction, s: FloatOrArray, noise_band: float, lo: float,
                            hi: float, *, clamped_by: FloatOrArray = 0.0) -> FloatOrArray:
    """``fn.expected_error(s)`` plus the distance an estimate was clamped by, never more than
    the range's span ``hi - lo`` (a part within the range is no further from an estimate
    within it). Shapes as ``s``."""
    error = np.asarray(fn.expected_error(s, noise_band), float) + clamped_by
    if math.isfinite(hi - lo):
        error = np.minimum(error, hi - lo)
    return float(error) if np.ndim(error) == 0 else error


def sample(fn: FittedFunction, lo: float, hi: float, n: int = 200) -> dict[str, np.ndarray]:
    """Points for plotting over [lo, hi].

    Keys: "x" (n,) evenly spaced over [lo, hi] with "s" = forward(x); "s_inv" (n,) evenly
    spaced over the forward range [min, max of forward(lo), forward(hi)] with
    "x_inv" = inverse(s_inv, lo, hi).
    """
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"need finite lo < hi, got lo={lo}, hi={hi}")
    if n < 2:
        raise ValueError(f"need n >= 2, got {n}")
    x = np.linspace(lo, hi, n)
    s = fn.forward(x)
    s_inv = np.linspace(min(s[0], s[-1]), max(s[0], s[-1]), n)
    return {"x": x, "s": s, "s_inv": s_inv, "x_inv": fn.inverse(s_inv, lo, hi)}


#: A noise band that covers more than this share of the signal's span over the range is
#: warned about: the signal then tells too few displacements apart from no change (issue 11:
#: a ±10-count band on a rotation signal of ±15–30 counts let a rod 8° off count as aligned).
NOISE_BAND_SHARE_WARN = 1.0 / 3.0


@dataclass(frozen=True)
class BandCoverage:
    """How much of a function's signal the noise band covers over a range.

    ``span`` = |f(hi) − f(lo)| (signal units; f is monotone); ``share`` = 2·band / span (inf for
    a flat function), the share of that span inside ``[−band, +band]``; ``no_change`` the
    displacements ``(x_lo, x_hi)`` whose signal reads as no change, clamped to the range;
    ``warn``: ``share > NOISE_BAND_SHARE_WARN``.
    """

    span: float
    share: float
    no_change: tuple[float, float]
    warn: bool


def band_coverage(fn: FittedFunction, lo: float, hi: float, noise_band: float) -> BandCoverage:
    """The noise band's coverage of ``fn``'s signal over [lo, hi] (see :class:`BandCoverage`)."""
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"need finite lo < hi, got lo={lo}, hi={hi}")
    if not (math.isfinite(noise_band) and noise_band >= 0):
        raise ValueError(f"need a finite noise_band >= 0, got {noise_band!r}")
    span = abs(float(fn.forward(hi)) - float(fn.forward(lo)))
    share = 2.0 * noise_band / span if span > 0 else math.inf
    ends = sorted((float(fn.inverse(-noise_band, lo, hi)), float(fn.inverse(noise_band, lo, hi))))
    return BandCoverage(span, share, (ends[0], ends[1]), share > NOISE_BAND_SHARE_WARN)
