"""Tests of the corrective loop (Case 2): convergence, safeguards, unwinding, serialisation."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from changecal.method.errors import TransitionError
from changecal.method.estimator import fit
from changecal.method.loop import (
    LoopConfig,
    LoopState,
    LoopStatus,
    abort,
    moves_used,
    observe,
    start_loop,
)
from changecal.method.unwinding import RESIDUAL_MAX_FRACTION, residual_reach, unwind

PROPS = settings(max_examples=150, deadline=None)
LO, HI = -10.0, 10.0


@st.composite
def scenarios(draw):
    """A monotone smooth f (random family, sign and scale), x* well inside the range, f_est."""
    sign = draw(st.sampled_from([-1.0, 1.0]))
    scale = 10 ** draw(st.floats(min_value=-2, max_value=2))
    a = draw(st.floats(min_value=0.5, max_value=5))
    b = draw(st.floats(min_value=0.1, max_value=1))
    c = draw(st.floats(min_value=0.05, max_value=1))
    if draw(st.booleans()):
        def f(x):
            return sign * scale * (a * math.tanh(b * x) + c * x)
    else:
        def f(x):
            return sign * scale * (c * x + 0.01 * a * x**3)
    band = 1e-3 * abs(f(6.0))
    x_star = draw(st.floats(min_value=-6, max_value=6))
    if draw(st.booleans()):  # the initial line with a wrong slope (magnitude and maybe sign)
        slope0 = (f(1e-6) - f(-1e-6)) / 2e-6
        wrong = 10 ** draw(st.floats(min_value=-1, max_value=1)) * draw(st.sampled_from([-1, 1]))
        estimator = fit([], [], initial_slope=slope0 * wrong)
    else:  # a fit of a few noisy tuples
        magnitudes = st.floats(min_value=0.5, max_value=10)
        xs = draw(st.lists(magnitudes | magnitudes.map(lambda m: -m),
                           min_size=1, max_size=5))
        noise = draw(st.lists(st.floats(min_value=-0.2, max_value=0.2), min_size=5, max_size=5))
        ss = [f(x) + n * abs(f(6.0)) for x, n in zip(xs, noise, strict=False)]
        estimator = fit(np.array(xs), np.array(ss), kind=draw(st.sampled_from(["linear", "pchip"])))
    seed = draw(st.integers(min_value=0, max_value=2**32 - 1))
    return f, x_star, estimator, band, seed


def run(f, x_star, inverse, config, noise=0.0, seed=0):
    """Drive a loop like a controller; return the final state and the moves made."""
    rng = np.random.default_rng(seed)

    def read(c):
        return f(x_star - c) + (rng.uniform(-noise, noise) if noise else 0.0)

    step = start_loop(read(0.0), inverse, config)
    moves = []
    while step.state.status is LoopStatus.RUNNING:
        assert step.move is not None and math.isfinite(step.move) and step.move != 0
        assert config.lo <= step.correction <= config.hi
        moves.append(step.move)
        step = observe(step.state, read(step.correction), inverse, config)
    assert step.move is None and step.correction is None
    return step.state, moves


@PROPS
@given(scenarios())
def test_converges_on_monotone_functions(scenario):
    f, x_star, estimator, band, _ = scenario
    config = LoopConfig(noise_band=band, lo=LO, hi=HI, max_steps=20)
    state, moves = run(f, x_star, estimator.inverse, config)
    assert state.status is LoopStatus.ALIGNED and state.reason == "within_noise_band"
    assert abs(f(x_star - state.correction)) <= band
    assert moves_used(state) == len(moves) <= 12
    assert state.correction == pytest.approx(sum(moves), abs=1e-9)


@PROPS
@given(scenarios(), st.floats(min_value=0.0, max_value=0.9))
def test_noisy_readings_converge_or_give_up_with_a_reason(scenario, noise_fraction):
    f, x_star, estimator, band, seed = scenario
    config = LoopConfig(noise_band=band, lo=LO, hi=HI, max_steps=20)
    state, _ = run(f, x_star, estimator.inverse, config, noise=noise_fraction * band, seed=seed)
    assert state.status in (LoopStatus.ALIGNED, LoopStatus.GAVE_UP)
    assert state.reason is not None and state.message
    assert all(math.isfinite(c) for c in state.corrections)
    assert moves_used(state) <= config.max_steps
    if state.status is LoopStatus.ALIGNED:
        assert abs(f(x_star - state.correction)) <= band * (1 + noise_fraction)


@PROPS
@given(
    st.floats(min_value=0.1, max_value=10) | st.floats(min_value=-10, max_value=-0.1),
    st.floats(min_value=1, max_value=6) | st.floats(min_value=-6, max_value=-1),
    st.floats(min_value=0.2, max_value=0.8) | st.floats(min_value=1.25, max_value=5),
    st.sampled_from([-1.0, 1.0]),
)
def test_unwinding_is_exact_for_a_linear_function(a, x_star, wrong, wrong_sign):
    band = 1e-12 * abs(a * x_star)
    config = LoopConfig(noise_band=band, lo=LO, hi=HI)
    estimator = fit([], [], initial_slope=a * wrong * wrong_sign)
    state, moves = run(lambda x: a * x, x_star, estimator.inverse, config)
    assert state.status is LoopStatus.ALIGNED
    u = unwind(state, config)
    tuples = list(u.tuples)
    assert len(tuples) + len(u.dropped) == len(moves) >= 1
    assert u.root_method == "paper" and u.root == state.correction
    for x, s in tuples:
        assert abs(s - a * x) <= 1e-9 * abs(s) and LO <= x <= HI
    assert tuples[0] == (state.correction, state.readings[0])


def test_unwind_builds_the_stack_tuples():
    config = LoopConfig(noise_band=0.1, lo=LO, hi=HI)
    step = start_loop(4.0, lambda s: s / 2.0, config)  # c1 = 2
    step = observe(step.state, 2.0, lambda s: s / 2.0, config)  # secant: c2 = 4
    assert step.method == "secant" and step.correction == pytest.approx(4.0)
    assert step.move == pytest.approx(2.0)
    step = observe(step.state, 0.05, lambda s: s / 2.0, config)
    assert step.state.status is LoopStatus.ALIGNED
    assert unwind(step.state, config).tuples == ((4.0, 4.0), (2.0, 2.0))
    assert step.state.correction == 4.0


def test_aligned_at_once():
    step = start_loop(0.05, lambda s: s, LoopConfig(noise_band=0.1, lo=LO, hi=HI))
    assert step.move is None and step.state.status is LoopStatus.ALIGNED
    assert step.state.reason == "within_noise_band"
    u = unwind(step.state, LoopConfig(noise_band=0.1, lo=LO, hi=HI))
    assert u.tuples == () and u.root_method == "none" and moves_used(step.state) == 0


def test_equal_readings_use_the_slope_fallback():
    config = LoopConfig(noise_band=0.1, lo=LO, hi=HI)
    step = start_loop(5.0, lambda s: s, config)
    assert step.method == "estimate" and step.move == 5.0
    step = observe(step.state, 5.0, lambda s: s * 0.2, config)
    assert step.method == "slope_fallback" and step.correction == pytest.approx(6.0)


def test_inconsistent_secant_slope_uses_the_slope_fallback():
    config = LoopConfig(noise_band=1.0, lo=LO, hi=HI)
    step = start_loop(5.0, lambda s: s / 5.0, config)  # f_est increasing: g decreasing
    step = observe(step.state, 5.5, lambda s: s / 5.0, config)  # +0.5 is within noise
    assert step.method == "slope_fallback" and step.correction == pytest.approx(2.1)


def test_flat_function_gives_up_with_a_reason():
    config = LoopConfig(noise_band=0.1, lo=LO, hi=HI, max_steps=20)
    state, moves = run(lambda x: 3.0, 0.0, lambda s: s, config)
    assert state.status is LoopStatus.GAVE_UP
    assert state.reason in {"out_of_range", "step_cap", "stalled"}
    assert len(moves) <= config.max_steps and "slope_fallback" in state.methods


def test_target_outside_the_range_gives_up_out_of_range():
    config = LoopConfig(noise_band=0.01, lo=LO, hi=HI)
    state, moves = run(lambda x: 2.0 * x, 15.0, lambda s: s / 2.0, config)
    assert state.status is LoopStatus.GAVE_UP and state.reason == "out_of_range"
    assert max(state.corrections) == HI and "10" in state.message
    assert unwind(state, config).tuples == ()


def test_first_step_clamped_to_zero_gives_up_out_of_range():
    step = start_loop(-3.0, lambda s: s, LoopConfig(noise_band=0.1, lo=0.0, hi=HI))
    assert step.state.status is LoopStatus.GAVE_UP and step.state.reason == "out_of_range"


def test_bracket_and_bisection():
    config = LoopConfig(noise_band=0.01, lo=LO, hi=HI)
    inverse = lambda s: s  # noqa: E731
    step = start_loop(4.0, inverse, config)  # c1 = 4
    step = observe(step.state, -2.0, inverse, config)  # opposite sign: bracket (0, 4)
    assert step.state.bracket == (0.0, 4.0) and step.state.bracket_readings == (4.0, -2.0)
    assert step.method == "secant" and 0 < step.correction < 4
    c2 = step.correction
    # a reading that puts the secant point outside the bracket forces bisection
    step = observe(step.state, -1.9, inverse, config)
    assert step.state.bracket == (0.0, c2)
    assert step.method == "bisection" and step.correction == pytest.approx(c2 / 2)


def test_diverging_readings_give_up():
    config = LoopConfig(noise_band=0.1, lo=-100.0, hi=100.0)
    inverse = lambda s: s  # noqa: E731
    step = start_loop(1.0, inverse, config)
    for reading in (2.0, 3.0):
        step = observe(step.state, reading, inverse, config)
        assert step.state.status is LoopStatus.RUNNING
    step = observe(step.state, 4.0, inverse, config)
    assert step.state.status is LoopStatus.GAVE_UP and step.state.reason == "diverging"


def test_step_cap():
    config = LoopConfig(noise_band=0.01, lo=LO, hi=HI, max_steps=3)
    inverse = lambda s: s  # noqa: E731
    step = start_loop(10.0, inverse, config)
    for reading in (-9.0, 8.0):
        step = observe(step.state, reading, inverse, config)
        assert step.state.status is LoopStatus.RUNNING
    step = observe(step.state, -7.0, inverse, config)
    assert step.state.status is LoopStatus.GAVE_UP and step.state.reason == "step_cap"
    assert moves_used(step.state) == 3


@pytest.mark.parametrize(
    ("inverse", "reason"),
    [(lambda s: 0.0, "stalled"), (lambda s: math.nan, "invalid_estimate")],
)
def test_unusable_estimates_give_up(inverse, reason):
    step = start_loop(2.0, inverse, LoopConfig(noise_band=0.1, lo=LO, hi=HI))
    assert step.state.status is LoopStatus.GAVE_UP and step.state.reason == reason


def test_infinite_estimate_is_clamped():
    step = start_loop(2.0, lambda s: math.inf, LoopConfig(noise_band=0.1, lo=LO, hi=HI))
    assert step.correction == HI and step.method == "clamped"


def test_abort_and_transition_errors():
    config = LoopConfig(noise_band=0.1, lo=LO, hi=HI)
    step = start_loop(2.0, lambda s: s, config)
    aborted = abort(step.state)
    assert aborted.status is LoopStatus.ABORTED and aborted.reason == "aborted_by_controller"
    assert unwind(aborted, config).tuples == () and moves_used(aborted) == 1
    assert LoopState.from_dict(json.loads(json.dumps(aborted.to_dict()))) == aborted
    with pytest.raises(TransitionError) as info:
        observe(aborted, 1.0, lambda s: s, config)
    assert info.value.state == "aborted" and info.value.action == "observe"
    aligned = observe(step.state, 0.0, lambda s: s, config).state
    with pytest.raises(TransitionError, match="cannot observe: the loop is aligned"):
        observe(aligned, 1.0, lambda s: s, config)
    with pytest.raises(TransitionError, match="cannot abort: the loop is aligned"):
        abort(aligned)


def test_bad_input_is_rejected():
    config = LoopConfig(noise_band=0.1, lo=LO, hi=HI)
    with pytest.raises(ValueError):
        start_loop(math.nan, lambda s: s, config)
    step = start_loop(2.0, lambda s: s, config)
    with pytest.raises(ValueError):
        observe(step.state, math.inf, lambda s: s, config)
    for kwargs in ({"noise_band": -1.0}, {"lo": 1.0}, {"hi": -1.0}, {"max_steps": 0},
                   {"noise_band": math.nan}):
        with pytest.raises(ValueError):
            LoopConfig(**{"noise_band": 0.1, "lo": LO, "hi": HI, **kwargs})
    for broken in ({"corrections": [0.0]}, {"status": "paused"}, {"readings": None},
                   {"direction": 0}):
        with pytest.raises(ValueError):
            LoopState.from_dict({**step.state.to_dict(), **broken})
    with pytest.raises(ValueError):
        LoopState.from_dict({"status": "running"})


@PROPS
@given(scenarios(), st.integers(min_value=0, max_value=6))
def test_serialised_state_continues_identically(scenario, split):
    f, x_star, estimator, band, _ = scenario
    config = LoopConfig(noise_band=band, lo=LO, hi=HI)
    inverse = estimator.inverse
    step = start_loop(f(x_star), inverse, config)
    for _ in range(split):
        if step.state.status is not LoopStatus.RUNNING:
            break
        step = observe(step.state, f(x_star - step.correction), inverse, config)
    restored = LoopState.from_dict(json.loads(json.dumps(step.state.to_dict())))
    assert restored == step.state
    original, copy = step.state, restored
    while original.status is LoopStatus.RUNNING:
        reading = f(x_star - original.corrections[-1])
        a, b = observe(original, reading, inverse, config), observe(copy, reading, inverse, config)
        assert (a.move, a.correction, a.method) == (b.move, b.correction, b.method)
        original, copy = a.state, b.state
    assert original == copy


# ------------------------------------------------------------- residual-corrected unwinding


@PROPS
@given(
    st.floats(min_value=0.1, max_value=10) | st.floats(min_value=-10, max_value=-0.1),
    st.floats(min_value=1, max_value=6) | st.floats(min_value=-6, max_value=-1),
    st.floats(min_value=0.05, max_value=0.5),
)
def test_residual_unwinding_recovers_the_true_root_for_a_linear_function(a, x_star, band_fraction):
    """A wide noise band ends the loop off the root; the residual correction removes that
    whenever it is within the band's reach (at most a tenth of the range)."""
    band = band_fraction * abs(a * x_star)
    config = LoopConfig(noise_band=band, lo=LO, hi=HI)
    true = fit([1.0], [a])  # f_est = f: the line s = a·x
    state, moves = run(lambda x: a * x, x_star, true.inverse, config)
    assert state.status is LoopStatus.ALIGNED
    plain, corrected = unwind(state, config), unwind(state, config, true.inverse)
    assert plain.root_method == "paper"
    residual = float(true.inverse(state.readings[-1]))
    reach = min(band / abs(a), RESIDUAL_MAX_FRACTION * (HI - LO))
    if abs(residual) <= reach and LO <= state.correction + residual <= HI:
        assert corrected.root_method == "residual_corrected"
        assert corrected.root == pytest.approx(x_star)
        kept = dict((sp, xp) for xp, sp in plain.tuples)
        for xc, sc in corrected.tuples:
            assert abs(sc - a * xc) <= 1e-9 * max(abs(sc), 1.0)  # exact tuples
            if sc in kept:
                assert xc - kept[sc] == pytest.approx(residual)
    else:
        assert corrected.root_method == "paper" and corrected.tuples == plain.tuples
        assert "reach" in corrected.root_reason or "outside the range" in corrected.root_reason
    assert len(corrected.tuples) + len(corrected.dropped) == len(moves)


def test_residual_unwinding_shifts_every_tuple_by_the_final_residual():
    config = LoopConfig(noise_band=0.1, lo=LO, hi=HI)
    step = start_loop(4.0, lambda s: s / 2.0, config)
    step = observe(step.state, 2.0, lambda s: s / 2.0, config)
    step = observe(step.state, 0.05, lambda s: s / 2.0, config)
    corrected = unwind(step.state, config, lambda s: s / 2.0)
    assert corrected.root_method == "residual_corrected"
    assert np.array(corrected.tuples) == pytest.approx(np.array([(4.025, 4.0), (2.025, 2.0)]))
    nan = unwind(step.state, config, lambda s: math.nan)
    assert nan.root_method == "paper" and "not a number" in nan.root_reason
    assert nan.tuples == unwind(step.state, config).tuples == ((4.0, 4.0), (2.0, 2.0))
    aligned_at_once = start_loop(0.05, lambda s: s / 2.0, config).state
    assert unwind(aligned_at_once, config, lambda s: s / 2.0).tuples == ()


# ------------------------------------------------------------- the range invariant


def test_a_residual_beyond_the_bands_reach_is_not_used():
    """The issue-11 false alarm: a bent-over f_est whose inverse of a reading inside the band
    lies far out (±30° on a ±10° range). The paper's C is used, and the answer says why."""
    config = LoopConfig(noise_band=10.0, lo=LO, hi=HI)
    good = lambda s: s / 20.0  # noqa: E731
    step = start_loop(60.0, good, config)
    step = observe(step.state, 8.0, good, config)
    assert step.state.status is LoopStatus.ALIGNED
    bent = lambda s: 3.0 * s  # noqa: E731  (8 counts -> 24°)
    u = unwind(step.state, config, bent)
    assert u.root_method == "paper" and u.root == u.correction == 3.0
    assert "beyond the noise band's reach" in u.root_reason and u.residual == 24.0
    assert all(LO <= x <= HI for x, _ in u.tuples)
    # within reach but the corrected root would leave the range: C again
    step = start_loop(60.0, lambda s: s / 6.0, config)
    step = observe(step.state, 8.0, lambda s: s / 6.0, config)
    edge = unwind(step.state, config, lambda s: s / 6.0)
    assert step.state.correction == HI and edge.root_method == "paper"
    assert "outside the range" in edge.root_reason


def test_unwound_tuples_outside_the_range_are_dropped_with_the_reason():
    """An overshoot to -8 for a part at +6 unwinds to x = 14 at that step: not stored."""
    config = LoopConfig(noise_band=0.5, lo=LO, hi=HI)
    state = LoopState(corrections=(0.0, -8.0, 6.0), readings=(12.0, 28.0, 0.0),
                      methods=("estimate", "reversed"), status=LoopStatus.ALIGNED,
                      direction=-1, estimate_direction=-1)
    u = unwind(state, config)
    assert u.tuples == ((6.0, 12.0),)
    assert len(u.dropped) == 1 and u.dropped[0].x == 14.0 and u.dropped[0].s == 28.0
    assert "outside the range" in u.dropped[0].reason
    assert "1 dropped" in u.message and u.to_dict()["dropped"][0]["x"] == 14.0


def test_a_residual_against_the_readings_direction_is_not_used():
    config = LoopConfig(noise_band=1.0, lo=LO, hi=HI)
    state = LoopState(corrections=(0.0, 2.0, 4.0), readings=(4.0, 2.0, 0.5),
                      methods=("estimate", "secant"), status=LoopStatus.ALIGNED,
                      direction=-1, estimate_direction=1)
    u = unwind(state, config, lambda s: -s / 2.0)
    assert u.root_method == "paper" and "direction" in u.root_reason


@PROPS
@given(scenarios(), st.floats(min_value=0.0, max_value=0.3),
       st.floats(min_value=0.5, max_value=10), st.floats(min_value=0.5, max_value=10),
       st.sampled_from(["good", "bent", "none"]))
def test_no_unwound_tuple_lies_outside_the_range(scenario, noise_fraction, lo, hi, which):
    """For random functions, estimators, readings and ranges (x* possibly outside), every kept
    tuple lies inside [lo, hi], every dropped one outside it, and the root moved by at most the
    band's reach."""
    f, x_star, estimator, band, seed = scenario
    band = max(band, noise_fraction * abs(f(1.0)))
    config = LoopConfig(noise_band=band, lo=-lo, hi=hi)
    state, moves = run(f, x_star, estimator.inverse, config, noise=band, seed=seed)
    inverse = {"good": estimator.inverse, "bent": lambda s: 50.0 * float(estimator.inverse(s)),
               "none": None}[which]
    u = unwind(state, config, inverse)
    for x, _ in u.tuples:
        assert -lo <= x <= hi
    for d in u.dropped:
        assert not -lo <= d.x <= hi and d.reason
    if state.status is LoopStatus.ALIGNED:
        assert len(u.tuples) + len(u.dropped) == len(moves)
        assert -lo <= u.root <= hi
        assert abs(u.root - state.correction) <= RESIDUAL_MAX_FRACTION * (hi + lo) * (1 + 1e-9)
        if inverse is not None:
            assert abs(u.root - state.correction) <= residual_reach(inverse, config) * (1 + 1e-9)
    else:
        assert u.tuples == () and u.dropped == ()


# ------------------------------------------------------------- wrong-sign initial line


def saturating(x):
    """A Rotation-like signal: about ±25 counts over the whole range, decreasing."""
    return -25.0 * math.tanh(x / 6.0)


def test_a_clamped_step_that_made_s_grow_reverses_the_direction():
    config = LoopConfig(noise_band=10.0, lo=LO, hi=HI)
    wrong = fit([], [], initial_slope=1.0)  # the initial line has the wrong sign
    x_star = 8.0
    step = start_loop(saturating(x_star), wrong.inverse, config)
    assert step.method == "clamped" and step.correction == LO  # the wrong way, to the bound
    s1 = saturating(x_star - LO)
    assert abs(s1) > abs(saturating(x_star)) and abs(s1 - saturating(x_star)) < 2 * 10.0
    step = observe(step.state, s1, wrong.inverse, config)
    assert step.state.status is LoopStatus.RUNNING
    assert step.method == "reversed" and step.correction > 0.0
    assert step.state.direction == -step.state.estimate_direction
    state, _ = run(saturating, x_star, wrong.inverse, config)
    assert state.status is LoopStatus.ALIGNED and "reversed" in state.methods
    # the restored state keeps the flipped direction
    assert LoopState.from_dict(json.loads(json.dumps(state.to_dict()))) == state


@PROPS
@given(st.floats(min_value=2.0, max_value=9.5) | st.floats(min_value=-9.5, max_value=-2.0),
       st.sampled_from([-1.0, 1.0]))
def test_a_wrong_sign_initial_line_still_aligns_a_saturating_signal(x_star, sign):
    config = LoopConfig(noise_band=10.0, lo=LO, hi=HI)
    def f(x):
        return sign * saturating(x)

    wrong = fit([], [], initial_slope=sign * 1.0)  # saturating is decreasing: wrong sign
    state, _ = run(f, x_star, wrong.inverse, config)
    assert state.status is LoopStatus.ALIGNED
    assert abs(f(x_star - state.correction)) <= config.noise_band


def test_reversal_still_gives_up_when_the_other_way_is_exhausted_too():
    """x* lies beyond the range: after reversing, the loop stops at the other bound."""
    config = LoopConfig(noise_band=10.0, lo=LO, hi=HI)
    wrong = fit([], [], initial_slope=1.0)
    state, moves = run(saturating, 25.0, wrong.inverse, config)
    assert state.status is LoopStatus.GAVE_UP and state.reason == "out_of_range"
    assert "reversed" in state.methods and state.corrections[-1] == HI
    assert len(moves) <= 3 and unwind(state, config, wrong.inverse).tuples == ()
