"""The fitted function's own pieces: its PCHIP against scipy's."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.interpolate import PchipInterpolator

from changecal.method.estimator import fit
from changecal.method.pchip import pchip_coefficients


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(1e-6, 1e3), min_size=1, max_size=40),
    st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=41),
    st.floats(-6.0, 6.0),
)
def test_pchip_coefficients_are_scipys(gaps, values, exponent):
    """The same numbers as ``PchipInterpolator(t, y).c`` on any strictly increasing t, any y
    (monotone or not, flat stretches included), at any scale."""
    n = min(len(gaps) + 1, len(values))
    t = np.concatenate([[0.0], np.cumsum(gaps[: n - 1])]) * 10.0**exponent
    y = np.asarray(values[:n], float)
    assume(np.all(np.diff(t) > 0))   # (the cumulative sum may round two knots together)
    with np.errstate(over="ignore"):
        np.testing.assert_array_equal(pchip_coefficients(t, y), PchipInterpolator(t, y).c)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-240.0, 240.0), st.floats(-5.0, 5.0)), min_size=0, max_size=30),
    st.sampled_from(["linear", "pchip", "smooth"]),
    st.lists(st.floats(-2000.0, 2000.0), min_size=1, max_size=8),
    st.floats(0.0, 50.0),
    st.booleans(),
)
def test_one_signals_expected_error_is_the_arrays(pairs, kind, signals, band, censored):
    """The scalar path of ``expected_error`` (what an estimate asks) gives exactly the numbers
    of the array path, inside and beyond the knots, with and without the censoring term."""
    x = np.array([p[0] for p in pairs])
    s = np.array([-2.0 * p[0] + p[1] for p in pairs])
    u = np.full(len(x), 5.0 if censored else 0.0)
    fn = fit(x, s, kind=kind, initial_slope=-1.5, x_uncertainty=u, noise_sigma=1.0,
             domain=(-240.0, 240.0))
    q = np.array(signals)
    for censoring in (True, False):
        arr = fn.expected_error(q, band, censoring=censoring)
        one = [fn.expected_error(float(v), band, censoring=censoring) for v in q]
        assert all(isinstance(v, float) for v in one)
        np.testing.assert_array_equal(np.array(one), arr)
        np.testing.assert_array_equal(fn._forward.slope(q), [fn._forward.slope_scalar(float(v))
                                                           for v in q])
