"""Fitting the change function: :func:`fit` turns the active tuples into a
:class:`~changecal.method.function.FittedFunction` of the kind asked for; "auto" picks the kind
by cross-validated error.

1. :func:`~changecal.method.knots.prepare_knots` adds the root ``(0, 0)``, chooses the monotone
   direction and runs an isotonic regression pinned to ``f(0) = 0``, so noisy, duplicated or
   contradicting tuples still give strictly monotone knots and a well-defined inverse.
2. The knots are interpolated linearly (the paper's estimator) or by a monotone cubic (PCHIP);
   outside the hull of the knots the function continues as a straight line whose slope is the
   chord of the outermost knots (see :func:`fit`), so the inverse is never NaN.

"rational" (:mod:`changecal.method.rational`) and "smooth" (:mod:`changecal.method.smooth`) fit
a curve instead and fall back to PCHIP where they cannot. The function itself and its error
model: :mod:`changecal.method.function`; using it (an estimate, points to plot, the noise band's
coverage): :mod:`changecal.method.readout`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .function import (
    ESTIMATOR_KINDS,
    EstimatorKind,
    FittedFunction,
    censoring_error,
    distance_error,
)
from .knots import _check_initial_slope, _fit_knots, _tuples
from .rational import _fit_rational
from .smooth import cv_miss, fit_smooth_spline, fold_of, span_of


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
    :mod:`changecal.method.rational`; ``domain`` is the range the function is used over). It
    falls back to "pchip" with fewer than 2 tuples or when the fit fails. ``domain`` is ignored
    by the other kinds.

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
        fn = _fit_auto(tuples, initial_slope, domain, noise_sigma)
    else:
        fn = _fit_kind(tuples, kind, initial_slope, domain, noise_sigma)
    return _with_censoring_error(fn, tuples)


def _with_censoring_error(fn: FittedFunction, t: _Tuples) -> FittedFunction:
    """``fn`` with what the confirmed tuples near each knot cannot tell
    (:func:`censoring_error`)."""
    if not np.any(t.u > 0) or len(fn.x_knots) < 2:
        return fn
    keep = t.x != 0.0
    floor = censoring_error(fn.x_knots, t.x[keep], t.u[keep], t.w[keep])
    floor[fn.x_knots == 0.0] = 0.0   # the reference's root is exact
    return replace(fn, censoring_error=floor)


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
                               domain=domain,
                               guess=(interpolated.x_knots, interpolated.s_knots))
    if spline is None:
        return None
    # its nodes span the whole domain: far from every tuple the local misses say nothing
    # (the fit is a guess there), so the error grows with the distance to the tuples
    knot_error = spline.knot_error + distance_error(spline.x_knots, np.append(t.x[keep], 0.0))
    try:
        # (a span at the floating-point floor overflows here; the check below falls back)
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            fn = FittedFunction(
                kind="smooth", x_knots=spline.x_knots, s_knots=spline.s_knots,
                increasing=interpolated.increasing, left_slope=spline.slope_left,
                right_slope=spline.slope_right, loo_error=knot_error,
                n_tuples=interpolated.n_tuples, initial=False, smoothing=spline.lam,
                cv_error=spline.cv_error,
            )
    except ValueError:
        return None
    # a signal span near the floating-point floor (1e-118 over a unit of x) leaves an inverse
    # whose slopes overflow: the interpolating fit merges such knots, the spline's nodes do not
    s_mid = np.concatenate([fn.s_knots, 0.5 * (fn.s_knots[1:] + fn.s_knots[:-1])])
    lo, hi = float(fn.x_knots[0]), float(fn.x_knots[-1])
    with np.errstate(all="ignore"):
        if not np.all(np.isfinite(fn.inverse(s_mid, lo, hi))):
            return None
    return fn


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
