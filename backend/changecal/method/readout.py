"""Using a fitted change function: the estimate for one relative signal (change detected or
not, ``x_est`` clamped to the range, its expected error), the expected error within a range,
points to plot it by, and how much of its signal the noise band covers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .function import FittedFunction, FloatOrArray, _check_noise_band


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


def estimate(fn: FittedFunction, s: float, *, noise_band: float, lo: float, hi: float,
             error_band: float | None = None) -> Estimate:
    """Estimate the displacement for one relative signal ``s``.

    ``x_est = inverse(s)`` clamped to [lo, hi], also inside the noise band: ``change_detected``
    says whether ``|s| > noise_band``, but the estimate is not forced to 0 there (on a flat
    signal the band covers more than the task's tolerance, and 0 is then a worse guess than the
    function's; on a steep one ``inverse(s)`` is as good as 0 in the band).
    ``expected_error`` is ``fn.expected_error(s)`` plus, when clamped, the distance clamped away,
    never more than the range's span ``hi - lo`` (a part within the range cannot be further
    from an estimate within it). ``error_band`` is the noise of ``s`` the expected error
    carries (:func:`changecal.method.readings.error_band`: narrower for several readings
    combined, from the measured σ); without it, the noise band.
    """
    s = float(s)
    band = noise_band if error_band is None else float(error_band)
    detected = change_detected(s, noise_band)
    unclamped = float(fn.inverse(s))
    x_est = float(fn.inverse(s, lo, hi))
    error = float(expected_error_in_range(fn, s, band, lo, hi, clamped_by=abs(unclamped - x_est)))
    return Estimate(detected, x_est, x_est != unclamped, error)


def expected_error_in_range(fn: FittedFunction, s: FloatOrArray, noise_band: float, lo: float,
                            hi: float, *, clamped_by: FloatOrArray = 0.0,
                            censoring: bool = True) -> FloatOrArray:
    """``fn.expected_error(s)`` plus the distance an estimate was clamped by, never more than
    the range's span ``hi - lo`` (a part within the range is no further from an estimate
    within it). Shapes as ``s``; ``censoring`` as in :meth:`FittedFunction.expected_error`."""
    error = np.asarray(fn.expected_error(s, noise_band, censoring=censoring), float) + clamped_by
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
    start = min(max(0.0, lo), hi)
    if abs(float(fn.forward(start))) <= noise_band:
        # where the signal, the forward function, stays inside the band: an interval around
        # the reference (f is monotone), found by bisection (the inverse is fitted on its own
        # and strays from the forward by up to a band's worth between knots)
        ends = [_band_edge(fn, start, end, noise_band) for end in (lo, hi)]
    else:
        ends = sorted((float(fn.inverse(-noise_band, lo, hi)),
                       float(fn.inverse(noise_band, lo, hi))))
    return BandCoverage(span, share, (ends[0], ends[1]), share > NOISE_BAND_SHARE_WARN)


def _band_edge(fn: FittedFunction, inside: float, end: float, band: float) -> float:
    """The point between ``inside`` (|f| ≤ band) and ``end`` where |f| leaves the band (``end``
    if it never does), to a millionth of the interval."""
    if abs(float(fn.forward(end))) <= band:
        return end
    a, b = inside, end
    for _ in range(60):
        mid = 0.5 * (a + b)
        if abs(float(fn.forward(mid))) <= band:
            a = mid
        else:
            b = mid
        if abs(b - a) <= 1e-9 * max(1.0, abs(end - inside)):
            break
    return a


@dataclass(frozen=True)
class MeasuredOffset:
    """What readings of a part at the reference pose say of a right guess's remaining offset.

    ``offset``: ``x_true - x_est`` (task units, within ± the tolerance), or None where the
    readings cannot tell it better than the tolerance already does (``reason`` says why);
    ``uncertainty``: the half-width of the window it is learned as, ``√3 σ`` (the uniform
    window with the offset's spread σ), or the tolerance when not measured."""

    offset: float | None
    uncertainty: float
    reason: str


#: A function needs this many tuples before its slope at the reference can measure an offset.
OFFSET_MIN_TUPLES = 2


def offset_at_reference(fn: FittedFunction, s: float, sigma: float, *, tolerance: float,
                        x_est: float, lo: float, hi: float) -> MeasuredOffset:
    """The remaining offset of a right guess from the relative signal ``s`` of the part read at
    the reference pose after the grasp (it sits there at ``x_true - x_est`` from it), ``sigma``
    the σ of that (combined) signal.

    The offset is ``inverse(s)`` (no change detection: an offset inside the noise band is as
    real as any, and the function is best known next to its pinned root), clamped to ±
    ``tolerance`` and so that ``x_est + offset`` stays in the range [lo, hi] (the part is in
    it: beyond is the noise); its σ is ``sigma / |slope at the reference|``. It is measured only where
    that σ is below a window of ± the tolerance's (``tolerance / √3``) and the function has
    learned a slope (``OFFSET_MIN_TUPLES``), and never from an offset beyond the tolerance by
    more than 3 σ (no right guess leaves the part there); otherwise the right guess stays the
    window."""
    if not (math.isfinite(s) and math.isfinite(sigma) and sigma >= 0):
        raise ValueError("the signal and its σ must be finite (σ >= 0)")
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be finite and > 0, got {tolerance!r}")
    if fn.n_tuples < OFFSET_MIN_TUPLES:
        return MeasuredOffset(None, tolerance, f"the function has {fn.n_tuples} tuple(s), "
                              f"its slope at the reference is not learned yet")
    slope = abs(float(fn.slope_at(0.0)))
    spread = sigma / slope if slope > 0 else math.inf
    if not spread < tolerance / math.sqrt(3.0):
        return MeasuredOffset(None, tolerance, f"the readings' spread at the reference "
                              f"(±{spread:.3g}) is no narrower than the tolerance window's "
                              f"(±{tolerance / math.sqrt(3.0):.3g}); send more readings")
    raw = float(fn.inverse(s))
    if abs(raw) > tolerance + 3.0 * spread:
        # no right guess leaves the part there: the readings were not of the part at the
        # reference (or the function is off there); learning the clamp would invent a point
        return MeasuredOffset(None, tolerance, f"the readings at the reference read an offset of "
                              f"{raw:+.3g}, beyond the tolerance ±{tolerance:.3g} by more than "
                              f"3 σ: not used (was the part held at the reference?)")
    offset = min(max(raw, -tolerance, lo - x_est), tolerance, hi - x_est)
    return MeasuredOffset(offset, math.sqrt(3.0) * spread, "measured")
