"""The estimated change function f_est as fitted, its inverse and its error model: the expected
error of an estimate, from the knots' leave-one-out errors, the gaps between knots, the
distance to the tuples and beyond their hull.

Conventions: a tuple is ``(x, s)``; ``x`` is the displacement from the reference position in
task units (mm, deg), ``s`` the signal relative to the reference signal. The change function
``s = f(x)`` is monotone, increasing or decreasing, with ``f(0) = 0`` (paper §3.2).

Every evaluation is vectorised: scalars in give floats out, arrays give arrays of the same shape.
Interpolants are built once, when the function is constructed; evaluating a scalar costs a few
microseconds (binary search plus a Horner step, no numpy dispatch).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .pchip import pchip_coefficients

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

#: Width, as a fraction of the tuples' span, of the kernel that counts the confirmed (censored)
#: and the exact tuples near a knot for :func:`censoring_error`.
CENSORING_BANDWIDTH = 0.1
#: Coverage factor of the censoring error (≈ 9 of 10 inside, for a normal error).
CENSORING_COVERAGE = 1.645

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
        self._chord_list = self.chords.tolist()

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

    def slope_scalar(self, t: float) -> float:
        """dy/dt for one float t: :meth:`slope`'s numbers without numpy's dispatch."""
        t0, t1 = self.first[0], self.last[0]
        if t < t0:
            return self.below
        if t > t1:
            return self.above
        if not self._rows:
            return self.above
        i = min(max(bisect_right(self._break_list, t) - 1, 0), len(self._rows) - 1)
        c3, c2, c1, _ = self._rows[i]
        dt = t - self._break_list[i]
        chord = self._chord_list[i]
        derivative = (3.0 * c3 * dt + 2.0 * c2) * dt + c1
        inside = max(abs(derivative), SLOPE_FLOOR_FRACTION * abs(chord))
        return inside if chord > 0 else (-inside if chord < 0 else 0.0)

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
      interpolated by PCHIP, see :mod:`changecal.method.rational`).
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
    - ``censoring_error`` (m,) or None: at each knot what the confirmed estimates near it
      cannot tell (:func:`censoring_error`); None (no confirmed tuple) counts as 0.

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
    censoring_error: np.ndarray | None = None
    _forward: _Piecewise = field(init=False, repr=False)
    _inverse: _Piecewise = field(init=False, repr=False)
    _gap_error: np.ndarray = field(init=False, repr=False)
    _knot_list: list[float] = field(init=False, repr=False)
    _loo_list: list[float] = field(init=False, repr=False)
    _gap_list: list[float] = field(init=False, repr=False)
    _cens_list: list[float] | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.kind not in FITTED_KINDS:
            raise ValueError(f"unknown fitted kind {self.kind!r} (one of {FITTED_KINDS})")
        x, s, loo = (_frozen(a) for a in (self.x_knots, self.s_knots, self.loo_error))
        _check_knots(x, s, loo, self.increasing, self.left_slope, self.right_slope)
        for name, value in (("x_knots", x), ("s_knots", s), ("loo_error", loo)):
            object.__setattr__(self, name, value)
        if self.censoring_error is not None:
            cens = _frozen(self.censoring_error)
            if cens.shape != x.shape or not np.all(np.isfinite(cens)) or np.any(cens < 0):
                raise ValueError("censoring_error must be finite, >= 0 and of the knots' shape")
            object.__setattr__(self, "censoring_error", cens)
        object.__setattr__(self, "_forward", self._build_forward(x, s))
        object.__setattr__(self, "_inverse", self._build_inverse(x, s))
        object.__setattr__(self, "_gap_error", _frozen(_gap_error(x, s)))
        # plain lists for the scalar paths
        object.__setattr__(self, "_knot_list", x.tolist())
        object.__setattr__(self, "_loo_list", loo.tolist())
        object.__setattr__(self, "_gap_list", self._gap_error.tolist())
        object.__setattr__(self, "_cens_list", None if self.censoring_error is None
                           else self.censoring_error.tolist())

    def _coefficients(self, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(4, m-1) piecewise-cubic coefficients through (t, y), t strictly increasing."""
        if len(t) >= 2 and self.kind in ("pchip", "rational", "smooth"):
            return pchip_coefficients(t, y)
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
        if t is not None:
            if t != t:
                raise ValueError("x must not be NaN")
            return self._forward.slope_scalar(t)
        values = np.asarray(x, dtype=float)
        _no_nan(values, "x")
        return self._forward.slope(values)

    def expected_error(self, s: FloatOrArray, noise_band: float, *,
                       censoring: bool = True) -> FloatOrArray:
        """Expected error, in x units, of ``inverse(s)`` (unclamped).

        With ``x = inverse(s)``::

            noise  = max(|inverse(s + band) - inverse(s - band)| / 2, band / |slope_at(x)|)
            interp = max(loo_error[i], loo_error[i+1], gap_i, cens_i)  for x in [x_i, x_{i+1}]
                     (the end interval's value + 0.5 * distance beyond the hull, outside it)
            cens_i = max(censoring_error[i], censoring_error[i+1]): what confirmed
                     estimates cannot tell (left out with ``censoring=False``: what the noise
                     and the fit alone make of it, where a record of confirmations covers the
                     rest)
            gap_i  = |f''| h_i² / 8 / |d_i|: the error bound of linear interpolation over the
                     interval (width h_i, chord slope d_i), with f'' from the neighbouring chords
            error  = sqrt(noise² + interp²)

        The growth of 0.5 per unit distance beyond the hull is a heuristic
        (``EXTRAPOLATION_ERROR_GROWTH``). For the initial line (only the root knot) the error is
        ``noise + |x|``: without tuples anything between 0 and twice the estimate is possible.
        """
        _check_noise_band(noise_band)
        one = _scalar(s)
        if one is not None:
            return self._expected_error_scalar(one, noise_band, censoring)
        scalar = False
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
            local = np.maximum(np.maximum(loo[i], loo[i + 1]), self._gap_error[i])
            if censoring and self.censoring_error is not None:
                cens = self.censoring_error
                local = np.maximum(local, np.maximum(cens[i], cens[i + 1]))
            interp = local + EXTRAPOLATION_ERROR_GROWTH * beyond
            result = np.hypot(noise, interp)
        return float(result) if scalar else result


    def _expected_error_scalar(self, s: float, noise_band: float, censoring: bool) -> float:
        """:meth:`expected_error` of one float, the same numbers with Python floats (an
        estimate asks for one; numpy's dispatch costs more than the arithmetic)."""
        if s != s:
            raise ValueError("s must not be NaN")
        inv = self._inverse.scalar
        x = inv(s)
        spread = abs(inv(s + noise_band) - inv(s - noise_band)) / 2.0
        slope = abs(self._forward.slope_scalar(x))
        with np.errstate(divide="ignore"):
            noise = max(spread, float(np.float64(noise_band) / slope))
        knots = self._knot_list
        if len(knots) == 1:
            return noise + abs(x)
        i = min(max(bisect_right(knots, x) - 1, 0), len(knots) - 2)
        beyond = max(knots[0] - x, 0.0) + max(x - knots[-1], 0.0)
        loo, gap = self._loo_list, self._gap_list
        local = max(max(loo[i], loo[i + 1]), gap[i])
        if censoring and self.censoring_error is not None:
            cens = self._cens_list
            local = max(local, max(cens[i], cens[i + 1]))
        interp = local + EXTRAPOLATION_ERROR_GROWTH * beyond
        return float(np.hypot(noise, interp))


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


def censoring_error(knot_x: np.ndarray, data_x: np.ndarray, data_u: np.ndarray,
                    weights: np.ndarray | None = None) -> np.ndarray:
    """The error (m,) a fit carries at its knots ``knot_x`` (m,) for what confirmed estimates
    cannot tell, x units: a right guess says only that the part was within ``± u`` of its
    ``x_est``, so where the tuples near a knot are such windows the function may be off by
    anything within them and every guess would still have come out right.

    With a Gaussian kernel of width ``CENSORING_BANDWIDTH`` × the span of the tuples' windows
    and the knots around each
    knot, ``n_c`` and ``n_e`` the kernel-weighted counts of censored (u > 0) and exact (u = 0)
    tuples of ``data_x``, ``data_u`` (n,) (``weights`` (n,) scale them) and ``ū`` the windows'
    mean half-width there::

        error = CENSORING_COVERAGE · (ū / √3) · n_c / (n_c + n_e) / √(1 + n_e)

    (the spread of a position uniform in its window, pinned by the exact tuples nearby);
    0 where no tuple is censored."""
    knot_x = np.asarray(knot_x, dtype=float)
    x = np.asarray(data_x, dtype=float)
    u = np.asarray(data_u, dtype=float)
    w = np.ones_like(x) if weights is None else np.asarray(weights, dtype=float)
    censored = (u > 0) & (w > 0)
    if not censored.any():
        return np.zeros_like(knot_x)
    lo = min(float(np.min(x - u)), float(np.min(knot_x)))
    hi = max(float(np.max(x + u)), float(np.max(knot_x)))
    h = max(CENSORING_BANDWIDTH * (hi - lo), 1e-12)
    k = np.exp(-0.5 * ((knot_x[:, None] - x[None, :]) / h) ** 2)
    k = np.where(k > 1e-12, k, 0.0) * w[None, :]   # (no denormals: they divide badly)
    n_c = np.sum(k * censored, axis=1)
    n_e = np.sum(k * ((u == 0) & (w > 0)), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u_mean = np.where(n_c > 0, np.sum(k * censored * u, axis=1) / n_c, 0.0)
        share = np.where(n_c + n_e > 0, n_c / (n_c + n_e), 0.0)
    return CENSORING_COVERAGE * u_mean / math.sqrt(3.0) * share / np.sqrt(1.0 + n_e)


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
