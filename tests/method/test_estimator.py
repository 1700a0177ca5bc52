"""Tests of the change-function estimator: knots, forward, inverse, extrapolation, errors."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from changecal.method.estimator import fit
from changecal.method.function import ESTIMATOR_KINDS, FittedFunction
from changecal.method.knots import prepare_knots
from changecal.method.readout import (
    NOISE_BAND_SHARE_WARN,
    band_coverage,
    change_detected,
    estimate,
    offset_at_reference,
    sample,
)

LO, HI = -150.0, 150.0
#: The kinds that interpolate the isotonic knots ("rational" is a least-squares curve fit).
INTERPOLATING = ("linear", "pchip")
PROPS = settings(max_examples=150, deadline=None)

values = st.one_of(
    st.floats(min_value=-100, max_value=100, allow_subnormal=False),
    st.sampled_from([-10.0, -1.0, 0.0, 1.0, 2.0, 10.0]),  # duplicates and exact zeros
)
tuple_sets = st.lists(st.tuples(values, values), min_size=0, max_size=50)
slopes = st.floats(min_value=0.05, max_value=20) | st.floats(min_value=-20, max_value=-0.05)


def arrays(pairs):
    x = np.array([p[0] for p in pairs], dtype=float)
    s = np.array([p[1] for p in pairs], dtype=float)
    return x, s


def monotone_steps(values, increasing):
    steps = np.diff(values)
    return bool(np.all(steps >= 0) if increasing else np.all(steps <= 0))


@PROPS
@given(tuple_sets, st.sampled_from(ESTIMATOR_KINDS), slopes)
def test_any_tuple_set_gives_a_monotone_finite_clamped_inverse(pairs, kind, initial_slope):
    x, s = arrays(pairs)
    fn = fit(x, s, kind=kind, initial_slope=initial_slope)
    xk, sk = fn.x_knots, fn.s_knots
    assert np.all(np.diff(xk) > 0)
    assert np.all(np.diff(sk) > 0) if fn.increasing else np.all(np.diff(sk) < 0)
    assert np.any((xk == 0) & (sk == 0))
    assert fn.forward(0.0) == 0.0
    assert fn.n_tuples == len(pairs) and fn.initial == (len(pairs) == 0)

    grid = np.linspace(-300, 300, 601)
    x_inv = fn.inverse(grid, LO, HI)
    assert np.all(np.isfinite(x_inv)) and np.all((x_inv >= LO) & (x_inv <= HI))
    assert monotone_steps(x_inv, fn.increasing)
    s_fwd = fn.forward(grid)
    assert np.all(np.isfinite(s_fwd)) and monotone_steps(s_fwd, fn.increasing)
    slope = fn.slope_at(grid)
    assert np.all(slope != 0) and np.all(np.sign(slope) == (1 if fn.increasing else -1))
    error = fn.expected_error(grid, 0.5)
    assert np.all(np.isfinite(error)) and np.all(error >= 0)
    # scalar and array evaluation agree
    for value in (-300.0, -1.0, 0.0, 0.5, 42.0):
        as_array = np.array([value])
        assert fn.inverse(value, LO, HI) == pytest.approx(fn.inverse(as_array, LO, HI)[0])
        assert fn.forward(value) == pytest.approx(fn.forward(as_array)[0])


@PROPS
@given(tuple_sets, slopes)
def test_prepare_knots_keeps_the_root_on_its_own_side(pairs, initial_slope):
    x, s = arrays(pairs)
    xk, sk = prepare_knots(x, s, initial_slope=initial_slope)
    left, right = sk[xk < 0], sk[xk > 0]
    assert len(left) == 0 or len(right) == 0 or np.sign(left[0]) == -np.sign(right[0])
    assert np.all(left != 0) and np.all(right != 0)
    assert len(set(np.sign(left))) <= 1 and len(set(np.sign(right))) <= 1


def monotone_function(draw):
    sign = draw(st.sampled_from([-1.0, 1.0]))
    family = draw(st.sampled_from(["tanh", "cubic"]))
    a = draw(st.floats(min_value=0.2, max_value=5))
    b = draw(st.floats(min_value=0.05, max_value=0.5))
    c = draw(st.floats(min_value=0.01, max_value=1))
    if family == "tanh":
        return lambda x: sign * (a * np.tanh(b * x) + c * x)
    return lambda x: sign * (c * x + 0.001 * a * x**3)


@st.composite
def exact_samples(draw):
    f = monotone_function(draw)
    xs = draw(st.lists(st.floats(min_value=-20, max_value=20), min_size=1, max_size=30,
                       unique=True))
    x = np.unique(np.round([v for v in xs if abs(v) > 1e-3], 4))  # resolvable, distinct
    assume(len(x) > 0)
    return f, x, f(x)


@PROPS
@given(exact_samples(), st.sampled_from(INTERPOLATING))
def test_exact_samples_are_interpolated(sampled, kind):
    f, x, s = sampled
    fn = fit(x, s, kind=kind, initial_slope=1.0)
    assert len(fn.x_knots) == len(x) + 1
    np.testing.assert_allclose(fn.inverse(s), x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fn.forward(x), s, rtol=1e-9, atol=1e-12)
    assert fn.increasing == bool(f(1.0) > 0)


def test_decreasing_sensor_like_ir_distance():
    x = np.array([-200.0, -100.0, -50.0, 50.0, 100.0, 200.0])
    s = -2.0 * np.tanh(x / 100.0)
    for kind in INTERPOLATING:
        fn = fit(x, s, kind=kind)
        assert not fn.increasing
        assert fn.left_slope < 0 and fn.right_slope < 0
        assert fn.inverse(float(s[3])) == pytest.approx(50.0)
        assert fn.inverse(-1.0) < fn.inverse(-1.5)


def test_noisy_tuples_are_pooled():
    xk, sk = prepare_knots(np.array([1.0, 2.0]), np.array([2.0, 1.0]), initial_slope=1.0)
    np.testing.assert_allclose(xk, [0.0, 1.5])
    np.testing.assert_allclose(sk, [0.0, 1.5])


def test_tuple_on_the_wrong_side_of_the_root_merges_into_it():
    xk, sk = prepare_knots(np.array([1.0, 2.0]), np.array([-0.1, 5.0]), initial_slope=1.0)
    np.testing.assert_array_equal(xk, [0.0, 2.0])
    np.testing.assert_array_equal(sk, [0.0, 5.0])


def test_equal_x_is_pooled_and_zero_weights_are_ignored():
    xk, sk = prepare_knots(
        np.array([1.0, 1.0, 3.0]), np.array([1.0, 3.0, 100.0]),
        weights=np.array([1.0, 3.0, 0.0]), initial_slope=1.0,
    )
    np.testing.assert_allclose(xk, [0.0, 1.0])
    np.testing.assert_allclose(sk, [0.0, 2.5])
    assert fit([1.0, 3.0], [1.0, 2.0], weights=[1.0, 0.0]).n_tuples == 1


def test_direction_follows_the_data_and_a_tie_the_initial_slope():
    assert not fit([1.0], [-1.0], initial_slope=1.0).increasing
    assert fit([-1.0], [-1.0], initial_slope=-1.0).increasing
    flat = fit([1.0, -2.0], [0.0, 0.0], initial_slope=-3.0)
    assert not flat.increasing and len(flat.x_knots) == 1
    assert flat.forward(2.0) == -6.0


def test_initial_line():
    fn = fit([], [], initial_slope=2.0)
    assert fn.initial and fn.n_tuples == 0
    assert fn.forward(3.0) == 6.0 and fn.inverse(-4.0) == -2.0
    assert fn.inverse(100.0, -10.0, 10.0) == 10.0
    # no tuples: the noise term plus |x| (anything between 0 and 2x is possible)
    assert fn.expected_error(4.0, 1.0) == pytest.approx(0.5 + 2.0)


def test_extrapolation_is_linear_with_chord_slopes():
    x = np.array([1.0, 2.0, 4.0])
    s = np.array([2.0, 3.0, 4.0])
    for kind in INTERPOLATING:
        fn = fit(x, s, kind=kind)
        assert fn.right_slope == pytest.approx(0.5)  # chord of the outermost two knots
        assert fn.left_slope == pytest.approx(0.5)  # no knot left of the root: mirrored
        far = np.array([4.0, 10.0, 16.0, 22.0])
        assert np.diff(fn.forward(far), 2) == pytest.approx([0.0, 0.0], abs=1e-12)
        assert fn.forward(10.0) == pytest.approx(4.0 + 0.5 * 6.0)
        assert fn.forward(-2.0) == pytest.approx(-1.0)
        assert fn.inverse(7.0) == pytest.approx(10.0)
        assert fn.slope_at(50.0) == pytest.approx(0.5)
    one = fit([2.0], [4.0])
    assert one.left_slope == one.right_slope == pytest.approx(2.0)  # chord root -> knot
    both = fit([-3.0, -1.0, 1.0], [-9.0, -2.0, 3.0])
    assert both.left_slope == pytest.approx(3.5) and both.right_slope == pytest.approx(3.0)


def test_extrapolation_of_a_decreasing_function_keeps_its_sign():
    fn = fit([-2.0, 2.0], [1.0, -3.0], kind="pchip")
    assert fn.left_slope == pytest.approx(-0.5) and fn.right_slope == pytest.approx(-1.5)
    assert fn.forward(-100.0) > fn.forward(-50.0) > 0 > fn.forward(50.0) > fn.forward(100.0)
    assert fn.inverse(1e6) < fn.inverse(1e3) < 0 < fn.inverse(-1e3) < fn.inverse(-1e6)


def test_loo_error():
    fn = fit([1.0, 2.0, 3.0], [1.0, 3.0, 4.0])
    # knot 1 from (0, 0)-(2, 3) at s=1: x̂ = 2/3; knot 2 from (1, 1)-(3, 4) at s=3: x̂ = 7/3;
    # knot 3 (end): without it the right slope is the chord (1, 1)-(2, 3) = 2, so x̂ = 2.5
    np.testing.assert_allclose(fn.loo_error, [0.0, 1 / 3, 1 / 3, 0.5])


def f_true(x):
    return 3.0 * np.tanh(np.asarray(x) / 4.0)


def test_expected_error_shrinks_as_tuples_are_added_near_a_point():
    s_query = float(f_true(2.0))
    x = [8.0, 12.0]
    errors = []
    for extra in ([], [1.0, 3.0], [1.5, 2.5], [1.8, 2.2]):
        x = x + extra
        fn = fit(np.array(x), f_true(np.array(x)))
        errors.append(fn.expected_error(s_query, 0.01))
    assert errors == sorted(errors, reverse=True) and errors[-1] < 0.2 * errors[0]
    assert errors[-1] >= 0.01 / abs(fn.slope_at(2.0)) * 0.999


def test_expected_error_grows_beyond_the_hull():
    fn = fit(np.array([1.0, 2.0, 3.0]), f_true(np.array([1.0, 2.0, 3.0])))
    inside = fn.expected_error(float(f_true(2.5)), 0.0)
    edge = fn.expected_error(float(fn.forward(3.0)), 0.0)
    beyond = fn.expected_error(float(fn.forward(5.0)), 0.0)
    assert inside <= edge < beyond
    assert beyond == pytest.approx(edge + 0.5 * 2.0)


@PROPS
@given(tuple_sets, st.sampled_from(ESTIMATOR_KINDS),
       st.floats(min_value=-300, max_value=300), st.floats(min_value=0, max_value=5))
def test_estimate_agrees_with_inverse(pairs, kind, s, noise_band):
    x, s_arr = arrays(pairs)
    fn = fit(x, s_arr, kind=kind)
    result = estimate(fn, s, noise_band=noise_band, lo=-50.0, hi=80.0)
    assert result.change_detected == change_detected(s, noise_band) == (abs(s) > noise_band)
    # inside the band too the estimate is the function's (not forced to 0)
    assert result.x_est == fn.inverse(s, -50.0, 80.0)
    unclamped = fn.inverse(s)
    assert result.clamped == (not -50.0 <= unclamped <= 80.0)
    expected = fn.expected_error(s, noise_band) + abs(unclamped - result.x_est)
    # ... never more than the range's span: a part in the range is no further from x_est
    assert result.expected_error == pytest.approx(min(expected, 80.0 - -50.0))


def test_sample():
    fn = fit([10.0, 20.0], [-1.0, -3.0], kind="pchip")
    data = sample(fn, -30.0, 30.0, n=50)
    assert set(data) == {"x", "s", "s_inv", "x_inv"}
    assert all(v.shape == (50,) for v in data.values())
    np.testing.assert_allclose(data["s"], fn.forward(data["x"]))
    assert data["s_inv"][0] == pytest.approx(fn.forward(30.0))
    assert data["s_inv"][-1] == pytest.approx(fn.forward(-30.0))
    assert np.all(np.diff(data["x_inv"]) <= 0)
    with pytest.raises(ValueError):
        sample(fn, 1.0, 1.0)


@PROPS
@given(tuple_sets, st.sampled_from(ESTIMATOR_KINDS), slopes,
       st.floats(min_value=0.0, max_value=500.0))
def test_band_coverage_is_what_the_band_covers_of_the_signal(pairs, kind, slope, band):
    x, s = arrays(pairs)
    fn = fit(x, s, kind=kind, initial_slope=slope)
    cover = band_coverage(fn, LO, HI, band)
    ends = fn.forward(np.array([LO, HI]))
    assert cover.span == pytest.approx(abs(ends[1] - ends[0]))
    if cover.span > 0:
        assert cover.share == pytest.approx(2 * band / cover.span)
    assert cover.warn == (cover.share > NOISE_BAND_SHARE_WARN)
    x_lo, x_hi = cover.no_change
    assert LO <= x_lo <= x_hi <= HI
    # inside the no-change interval the signal is within the band (the forward function's)
    inside = fn.forward(np.linspace(x_lo, x_hi, 21))
    if abs(float(fn.forward(min(max(0.0, LO), HI)))) <= band:
        assert np.all(np.abs(inside) <= band + 1e-9 * max(1.0, cover.span))


def test_band_coverage_of_a_flat_rotation_signal_warns_and_a_steep_one_does_not():
    # the Rotation pair: about ±20 counts over ±10°, a ±10-count band
    flat = fit([-10.0, -5.0, 5.0, 10.0], [-20.0, -12.0, 12.0, 20.0], kind="linear")
    cover = band_coverage(flat, -10.0, 10.0, 10.0)
    assert cover.span == pytest.approx(40.0)
    assert cover.share == pytest.approx(0.5) and cover.warn
    assert cover.no_change[0] == pytest.approx(-4.1666, abs=1e-3)
    assert cover.no_change[1] == pytest.approx(4.1666, abs=1e-3)
    steep = fit([-10.0, 10.0], [-200.0, 200.0], kind="linear")
    assert not band_coverage(steep, -10.0, 10.0, 10.0).warn
    assert band_coverage(steep, -10.0, 10.0, 0.0).share == 0.0
    with pytest.raises(ValueError):
        band_coverage(steep, -10.0, 10.0, math.nan)


@pytest.mark.parametrize(
    ("args", "kwargs"),
    [
        (([1.0, math.nan], [1.0, 2.0]), {}),
        (([1.0, 2.0], [1.0, math.inf]), {}),
        (([1.0, 2.0], [1.0]), {}),
        (([[1.0]], [[1.0]]), {}),
        (([1.0], [1.0]), {"initial_slope": 0.0}),
        (([1.0], [1.0]), {"initial_slope": math.nan}),
        (([1.0], [1.0]), {"kind": "spline"}),
        (([1.0], [1.0]), {"weights": [-1.0]}),
        (([1.0], [1.0]), {"weights": [1.0, 2.0]}),
    ],
)
def test_fit_rejects_bad_input(args, kwargs):
    with pytest.raises(ValueError):
        fit(np.array(args[0]), np.array(args[1]), **kwargs)


def test_nan_never_comes_out():
    fn = fit([1.0, 2.0], [1.0, 2.0])
    for call in (lambda: fn.inverse(math.nan), lambda: fn.forward(np.array([0.0, math.nan])),
                 lambda: fn.inverse(1.0, 2.0, 1.0)):
        with pytest.raises(ValueError):
            call()
    assert fn.inverse(math.inf, -5.0, 5.0) == 5.0
    assert fn.inverse(-math.inf) == -math.inf


def test_fitted_function_validates_direct_construction():
    good = dict(kind="linear", x_knots=[0.0, 1.0], s_knots=[0.0, 2.0], increasing=True,
                left_slope=2.0, right_slope=2.0, loo_error=[0.0, 0.0], n_tuples=1, initial=False)
    assert FittedFunction(**good).inverse(1.0) == 0.5
    for change in ({"s_knots": [0.0, -2.0]}, {"x_knots": [0.5, 1.0]}, {"right_slope": -1.0},
                   {"loo_error": [0.0]}, {"kind": "cubic"}):
        with pytest.raises(ValueError):
            FittedFunction(**{**good, **change})


def test_fit_handles_a_hundred_thousand_tuples():
    """Every kind fits 100,000 noisy tuples to a monotone, finite function (their speed is
    measured by ``bench/bench_method.py``, not asserted here)."""
    rng = np.random.default_rng(1)
    x = rng.uniform(-240, 240, 100_000)
    s = -2.0 * np.tanh(x / 100.0) + rng.normal(0, 0.05, x.size)
    grid = np.linspace(-200.0, 200.0, 41)
    for kind in ESTIMATOR_KINDS:
        fn = fit(x, s, kind=kind, domain=(-240.0, 240.0))
        inv = np.asarray(fn.inverse(-2.0 * np.tanh(grid / 100.0), -240.0, 240.0))
        assert np.all(np.isfinite(inv)) and np.all(np.diff(inv) >= 0)
        assert np.max(np.abs(inv - grid)) < 5.0


def test_extrapolation_slope_is_robust_to_dense_noisy_tuples():
    """With many noisy tuples the slope beyond the hull is still near the curve's end slope."""
    rng = np.random.default_rng(3)
    x = rng.uniform(-200.0, 200.0, 20_000)
    s = 100.0 * np.tanh(x / 150.0) + rng.normal(0.0, 2.0, x.shape)
    fn = fit(x, s, kind="pchip")
    true_end_slope = 100.0 / 150.0 / np.cosh(200.0 / 150.0) ** 2  # d/dx at |x| = 200
    for slope in (fn.left_slope, fn.right_slope):
        assert 0.3 * true_end_slope < slope < 3.0 * true_end_slope


@pytest.mark.parametrize("kind", ESTIMATOR_KINDS)
@pytest.mark.parametrize("n_tuples", [5, 15, 60, 500])
def test_expected_error_is_honest(kind, n_tuples):
    """Most real errors lie within the expected error, which is not wildly pessimistic."""
    rng = np.random.default_rng(n_tuples)
    band = 5.0

    def f(x):
        return -120.0 * np.tanh(x / 110.0) - 0.05 * x

    x = rng.uniform(-240.0, 240.0, n_tuples)
    fn = fit(x, f(x) + rng.normal(0.0, band / 2.5, n_tuples), kind=kind)
    x_true = rng.uniform(-200.0, 200.0, 400)
    s = f(x_true) + rng.normal(0.0, band / 2.5, x_true.shape)
    est = fn.inverse(s, -240.0, 240.0)
    err = np.abs(est - x_true)
    expected = fn.expected_error(s, band)
    assert np.mean(err <= expected) >= 0.85
    assert np.median(err / expected) > 0.05


# ----------------------------------------------------------------------------- rational


def sensor_change(a, c):
    """The relative change function of an A/(d+B)+C sensor: s = a·x / (1 + c·x)."""
    return lambda x: a * np.asarray(x, dtype=float) / (1.0 + c * np.asarray(x, dtype=float))


@PROPS
@given(
    st.floats(min_value=0.05, max_value=5) | st.floats(min_value=-5, max_value=-0.05),
    st.floats(min_value=-0.9, max_value=0.9),
    st.lists(st.floats(min_value=-240, max_value=240), min_size=2, max_size=30, unique=True),
)
def test_rational_recovers_an_exact_sensor_change_function(a, c_fraction, xs):
    c = c_fraction / 240.0
    x = np.array([v for v in xs if abs(v) > 1.0])
    assume(len(x) >= 2 and np.ptp(x) > 5.0)
    f = sensor_change(a, c)
    fn = fit(x, f(x), kind="rational", domain=(-240.0, 240.0))
    assert fn.kind == "rational" and fn.n_tuples == len(x) and not fn.initial
    assert fn.increasing == (a > 0)
    assert fn.forward(0.0) == 0.0
    grid = np.linspace(-240.0, 240.0, 97)
    # the curve is sampled at ~100 knots and interpolated: tiny errors between them
    np.testing.assert_allclose(fn.forward(grid), f(grid), rtol=2e-3, atol=1e-2 * abs(a))
    inside = f(np.linspace(-200.0, 200.0, 41))
    np.testing.assert_allclose(fn.inverse(inside), np.linspace(-200.0, 200.0, 41), atol=0.5)


def test_rational_is_a_line_through_the_root_when_the_data_are_straight():
    x = np.array([-100.0, -40.0, 20.0, 90.0, 150.0])
    fn = fit(x, -0.5 * x, kind="rational", domain=(-200.0, 200.0))
    assert fn.kind == "rational"
    grid = np.linspace(-300.0, 300.0, 61)  # beyond the domain too
    np.testing.assert_allclose(fn.forward(grid), -0.5 * grid, rtol=1e-6, atol=1e-6)
    assert fn.left_slope == pytest.approx(-0.5) and fn.right_slope == pytest.approx(-0.5)


def test_rational_keeps_the_pole_outside_the_domain():
    # data that want a pole at x = 50 (c = -1/50): |c| is bounded by 0.95 / 100
    x = np.linspace(-100.0, 45.0, 30)
    x = x[x != 0]
    s = x / (1.0 - x / 50.0)
    fn = fit(x, s, kind="rational", domain=(-100.0, 100.0))
    grid = np.linspace(-100.0, 100.0, 201)
    values = fn.forward(grid)
    assert np.all(np.isfinite(values)) and np.all(np.diff(values) > 0)
    # the extrapolation beyond the domain is the straight tangent at the domain's end
    far = fn.forward(np.array([100.0, 150.0, 200.0, 250.0]))
    assert np.diff(far, 2) == pytest.approx([0.0, 0.0], abs=1e-9)


def test_rational_weights_pull_the_fit():
    x = np.array([-100.0, -50.0, 50.0, 100.0, 100.0])
    s = np.array([-50.0, -25.0, 25.0, 50.0, 90.0])  # the last tuple contradicts the line
    trusted = fit(x, s, kind="rational", weights=[1, 1, 1, 1, 0.001], domain=(-100.0, 100.0))
    equal = fit(x, s, kind="rational", domain=(-100.0, 100.0))
    assert trusted.forward(100.0) == pytest.approx(50.0, abs=0.5)
    assert equal.forward(100.0) > trusted.forward(100.0) + 5.0
    assert trusted.n_tuples == equal.n_tuples == 5


@pytest.mark.parametrize(
    ("x", "s"),
    [
        ([], []),  # no tuples: the initial line
        ([10.0], [5.0]),  # one tuple
        ([0.0, 0.0, 10.0], [1.0, -1.0, 5.0]),  # one usable tuple besides x == 0
        ([10.0, 20.0], [0.0, 0.0]),  # flat: no direction
    ],
)
def test_rational_falls_back_to_pchip_with_too_few_tuples(x, s):
    fn = fit(np.array(x), np.array(s), kind="rational", initial_slope=2.0)
    ref = fit(np.array(x), np.array(s), kind="pchip", initial_slope=2.0)
    assert fn.kind == "pchip"
    np.testing.assert_array_equal(fn.x_knots, ref.x_knots)
    np.testing.assert_array_equal(fn.s_knots, ref.s_knots)
    assert fn.n_tuples == len(x)


def test_rational_falls_back_when_the_fit_contradicts_the_monotone_direction():
    # isotonic: increasing (the big tuples at x > 0 dominate); the least-squares line through
    # the root is decreasing because of the far tuples at x < 0 on the "wrong" side
    x = np.array([-200.0, -190.0, 1.0, 2.0, 3.0])
    s = np.array([1.0, 1.0, 3.0, 4.0, 5.0])
    fn = fit(x, s, kind="rational", domain=(-200.0, 200.0))
    iso = fit(x, s, kind="pchip")
    assert fn.increasing == iso.increasing
    assert fn.kind == "pchip" or fn.forward(3.0) > fn.forward(1.0)


def test_fit_rejects_a_bad_domain():
    for domain in ((1.0, -1.0), (math.nan, 1.0), (-math.inf, 1.0)):
        with pytest.raises(ValueError):
            fit(np.array([1.0, 2.0]), np.array([1.0, 2.0]), kind="rational", domain=domain)


def test_rational_falls_back_where_the_curve_is_the_wrong_shape():
    """An arcus-tangens (the paper's rotation signal) is interpolated, not forced into a/(d+b)."""
    x = np.linspace(-9.0, 9.0, 13)
    s = 90.0 * np.arctan(x / 4.0)
    fn = fit(x, s, kind="rational", domain=(-10.0, 10.0))
    assert fn.kind == "pchip"
    sensor = 6787.0 / (450.0 + np.linspace(-240, 240, 25) + 4.0) - 6787.0 / 454.0
    fn = fit(np.linspace(-240, 240, 25), sensor, kind="rational", domain=(-240.0, 240.0))
    assert fn.kind == "rational"


def test_a_signal_span_at_the_floating_point_floor_still_has_a_finite_inverse():
    """Found by hypothesis: the smooth spline's nodes over a signal span of 1e-117 gave an
    inverse whose slopes overflowed (NaN); such a fit falls back to the interpolating kind."""
    fn = fit(np.array([1.0, 1.0, 2.0]), np.array([0.0, 1.62e-117, 0.0]), kind="smooth")
    for s in (0.0, 1e-117, -1.0, 1.0):
        assert math.isfinite(fn.inverse(s, -10.0, 10.0))


# ----------------------------------------------------------------------------- censoring


@PROPS
@given(st.lists(st.floats(min_value=-240, max_value=240), min_size=2, max_size=40),
       st.floats(min_value=0.5, max_value=30), st.integers(min_value=0, max_value=2**31))
def test_confirmed_tuples_carry_what_they_cannot_tell_and_exact_ones_pin_it(xs, u, seed):
    from changecal.method.function import CENSORING_COVERAGE, censoring_error
    x = np.array(xs)
    knots = np.unique(np.concatenate([np.linspace(-240.0, 240.0, 25), x]))
    exact = censoring_error(knots, x, np.zeros_like(x))
    assert np.all(exact == 0.0)                       # searches only: nothing to add
    windows = censoring_error(knots, x, np.full_like(x, u))
    bound = CENSORING_COVERAGE * u / math.sqrt(3.0)
    assert np.all(windows >= 0) and np.all(windows <= bound * (1 + 1e-9))
    # where the tuples are all windows, a position uniform in them: the full bound
    assert np.max(windows) == pytest.approx(bound, rel=1e-9)
    # an exact tuple beside every window can only lower it
    rng = np.random.default_rng(seed)
    both_x = np.concatenate([x, x + rng.uniform(-1.0, 1.0, x.shape)])
    both_u = np.concatenate([np.full_like(x, u), np.zeros_like(x)])
    assert np.all(censoring_error(knots, both_x, both_u) <= windows * (1 + 1e-9))


def test_the_expected_error_with_confirmed_tuples_holds_what_they_cannot_tell():
    rng = np.random.default_rng(8)
    x = rng.uniform(-200.0, 200.0, 60)
    s = -0.8 * x + rng.normal(0.0, 0.5, x.shape)
    u = np.where(rng.uniform(size=x.shape) < 0.9, 10.0, 0.0)    # 9 of 10 confirmations
    grid = np.linspace(-150.0, 150.0, 31) * -0.8
    for kind in ESTIMATOR_KINDS:
        fn = fit(x, s, kind=kind, x_uncertainty=u, domain=(-240.0, 240.0))
        full = np.asarray(fn.expected_error(grid, 1.5))
        bare = np.asarray(fn.expected_error(grid, 1.5, censoring=False))
        assert np.all(full >= bare) and np.median(full - bare) > 1.0, kind
        # the same tuples, all exact: nothing is added
        exact = fit(x, s, kind=kind, domain=(-240.0, 240.0))
        assert exact.censoring_error is None
        np.testing.assert_array_equal(exact.expected_error(grid, 1.5),
                                      exact.expected_error(grid, 1.5, censoring=False))


@settings(max_examples=60, deadline=None)
@given(st.floats(0.05, 20.0) | st.floats(-20.0, -0.05), st.floats(-15.0, 15.0),
       st.floats(0.0, 5.0), st.floats(1.0, 12.0), st.floats(-240.0, 240.0))
def test_an_offset_at_the_reference_is_read_through_the_function(slope, offset, sigma, tol,
                                                                 x_est):
    """A linear sensor learned from exact tuples: the offset is the inverse of its signal,
    clamped to ± the tolerance, with the spread √3 σ / |slope|; where that spread is no
    narrower than the tolerance window's (tol / √3) nothing is measured."""
    xs = np.array([-200.0, -100.0, 100.0, 200.0])
    fn = fit(xs, slope * xs, kind="pchip", initial_slope=slope)
    got = offset_at_reference(fn, slope * offset, sigma, tolerance=tol, x_est=x_est,
                              lo=-240.0, hi=240.0)
    spread = sigma / abs(slope)
    if spread < tol / np.sqrt(3.0) and abs(offset) > tol + 3.0 * spread + 1e-9:
        assert got.offset is None and got.uncertainty == tol and "beyond" in got.reason
    elif spread < tol / np.sqrt(3.0) and abs(offset) >= tol + 3.0 * spread - 1e-9:
        pass   # at the edge: either answer
    elif spread < tol / np.sqrt(3.0):
        # within ± the tolerance, and the part within the range
        want = min(max(offset, -tol, -240.0 - x_est), tol, 240.0 - x_est)
        assert got.offset == pytest.approx(want, abs=1e-9)
        assert -240.0 <= x_est + got.offset <= 240.0
        assert got.uncertainty == pytest.approx(np.sqrt(3.0) * spread)
        assert got.uncertainty < tol
    else:
        assert got.offset is None and got.uncertainty == tol and "readings" in got.reason


def test_no_offset_is_measured_before_the_function_has_a_slope():
    for xs in ([], [50.0]):
        fn = fit(np.array(xs), -1.5 * np.array(xs), kind="pchip", initial_slope=-1.0)
        got = offset_at_reference(fn, -3.0, 0.5, tolerance=10.0, x_est=0.0, lo=-240.0,
                                  hi=240.0)
        assert got.offset is None and got.uncertainty == 10.0
