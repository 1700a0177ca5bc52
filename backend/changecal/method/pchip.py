"""The monotone piecewise-cubic Hermite interpolant (PCHIP) the fitted functions are built on:
its coefficients, computed directly on arrays of a few dozen knots."""

from __future__ import annotations

import numpy as np


def _pchip_end(h0: float, h1: float, m0: float, m1: float) -> float:
    """PCHIP's one-sided three-point end derivative, shape-preserving (scipy's rule)."""
    d = ((2.0 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    if np.sign(d) != np.sign(m0):
        return 0.0
    if np.sign(m0) != np.sign(m1) and abs(d) > 3.0 * abs(m0):
        return 3.0 * m0
    return d


def pchip_coefficients(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(4, m-1) coefficients of the monotone piecewise-cubic Hermite interpolant (PCHIP, Fritsch
    and Carlson with Moler's end rule) through (t, y) (m >= 2,), t strictly increasing, in the
    ``_Piecewise`` layout: the same numbers as ``scipy.interpolate.PchipInterpolator(t, y).c``
    (the same operations in the same order), without its input checks and array-API dispatch,
    which cost more than the arithmetic on a few dozen knots."""
    h = t[1:] - t[:-1]
    m = (y[1:] - y[:-1]) / h
    d = np.zeros_like(y)
    if len(t) == 2:
        d[0] = d[1] = m[0]
    else:
        sm = np.sign(m)
        condition = (sm[1:] != sm[:-1]) | (m[1:] == 0) | (m[:-1] == 0)
        w1 = 2 * h[1:] + h[:-1]
        w2 = h[1:] + 2 * h[:-1]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            whmean = (w1 / m[:-1] + w2 / m[1:]) / (w1 + w2)
        inner = d[1:-1]
        inner[~condition] = 1.0 / whmean[~condition]
        d[0] = _pchip_end(float(h[0]), float(h[1]), float(m[0]), float(m[1]))
        d[-1] = _pchip_end(float(h[-1]), float(h[-2]), float(m[-1]), float(m[-2]))
    dx = np.diff(t)
    slope = np.diff(y) / dx
    c3 = (d[:-1] + d[1:] - 2 * slope) / dx
    return np.stack((c3 / dx, (slope - d[:-1]) / dx - c3, d[:-1], y[:-1]))
