"""The fitted function's own pieces: its PCHIP against scipy's."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.interpolate import PchipInterpolator

from changecal.method.function import pchip_coefficients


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
