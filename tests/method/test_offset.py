"""Offset tracking (pure): the gated scalar Kalman filter of a sensor channel's offset, tracked
from reference readings. Properties: a constant offset without bias, a step followed within
a bounded number of readings, a spike moving it by less than a bound, a warm-up ramp with a
bounded lag."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from changecal.method.offset import (
    OffsetConfig,
    OffsetTracker,
    bounded,
    capped,
    observation,
    pose_variance,
    predict,
    steady_state,
    track,
    update,
)

PROPS = settings(max_examples=40, deadline=None, derandomize=True, database=None)
sigmas = st.floats(min_value=0.05, max_value=5.0)
offsets = st.floats(min_value=-100.0, max_value=100.0)
seeds = st.integers(min_value=0, max_value=2**31 - 1)
modes = st.sampled_from(["huber", "reject"])


def _config(sigma: float, mode: str = "huber", **kw) -> OffsetConfig:
    # a random walk of about a tenth of the reading noise per reading
    return OffsetConfig(process_var=kw.pop("q", (0.1 * sigma) ** 2), per="reading",
                        initial_var=kw.pop("p0", (3.0 * sigma) ** 2), mode=mode, **kw)


# ----------------------------------------------------------------------------- array functions


def test_predict_grows_the_variance_only() -> None:
    o, p = predict(np.array([1.0, -2.0]), np.array([0.5, 0.1]), np.array([2.0, 0.0]), 0.25)
    assert o.tolist() == [1.0, -2.0] and p.tolist() == pytest.approx([1.0, 0.1])
    _, capped_p = predict(0.0, 0.5, 1e9, 1.0, max_var=4.0)
    assert float(capped_p) == 4.0
    _, neg = predict(0.0, 0.5, -3.0, 1.0)         # time never runs backwards
    assert float(neg) == 0.5


def test_observation_is_the_combined_reading_minus_the_baseline() -> None:
    y, r = observation([510, 512, 511, 600, 509], 500.0, sigma=2.0, pose_var=0.5)
    assert y == pytest.approx(np.mean([510, 511, 512]) - 500.0)   # the extremes are trimmed
    assert r == pytest.approx(4.0 / 5 + 0.5)
    assert observation(503.0, 500.0) == (3.0, 1e-12)
    with pytest.raises(ValueError):
        observation([1.0], 0.0, sigma=-1.0)


def test_update_inside_the_gate_is_the_kalman_update() -> None:
    u = update(0.0, 1.0, 1.0, 1.0, gate=3.0)
    assert float(u.offset) == pytest.approx(0.5) and float(u.variance) == pytest.approx(0.5)
    assert float(u.weight) == 1.0 and not bool(u.outlier)


def test_update_of_an_outlier_moves_by_the_gate_bound() -> None:
    p, r, gate = 0.4, 0.6, 3.0
    u = update(0.0, p, 50.0, r, gate=gate, mode="huber")
    assert bool(u.outlier)
    assert float(u.offset) == pytest.approx(gate * p / math.sqrt(p + r))
    rej = update(0.0, p, 50.0, r, gate=gate, mode="reject")
    assert float(rej.offset) == 0.0 and float(rej.variance) == p


def test_update_broadcasts() -> None:
    u = update(np.zeros(3), 1.0, np.array([0.5, 1.0, 100.0]), np.array([1.0, 1.0, 1.0]))
    assert u.offset.shape == (3,) and u.outlier.tolist() == [False, False, True]


def test_steady_state_matches_the_recursion() -> None:
    q, r = 0.01, 1.0
    prior, k = steady_state(q, r)
    p = 10.0
    for _ in range(2000):
        p = p + q
        kk = p / (p + r)
        p = (1 - kk) * p
    assert p + q == pytest.approx(prior) and kk == pytest.approx(k)


def test_capped() -> None:
    assert capped(0.0, 2.0, 3.0) == (2.0, False)
    assert capped(0.0, 8.0, 3.0) == (3.0, True)
    assert capped(1.0, -8.0, 3.0) == (-2.0, True)
    with pytest.raises(ValueError):
        capped(0.0, 1.0, 0.0)


def test_bounded_examples() -> None:
    assert bounded(0.0, 2.0, decided=0.0, limit=3.0) == (2.0, False)
    assert bounded(2.0, 8.0, decided=0.0, limit=3.0) == (3.0, True)     # the bound, not +3
    assert bounded(3.0, 8.0, decided=0.0, limit=3.0) == (3.0, True)     # stays: a person decides
    assert bounded(3.0, 8.0, decided=6.0, limit=3.0) == (6.0, True)     # from what was decided
    assert bounded(40.0, 45.0, decided=0.0, limit=3.0) == (40.0, True)  # never further out
    assert bounded(40.0, 20.0, decided=0.0, limit=3.0) == (37.0, True)  # back, by one step
    with pytest.raises(ValueError):
        bounded(0.0, 1.0, decided=0.0, limit=math.inf)


@PROPS
@given(applied=offsets, target=offsets, decided=offsets,
       limit=st.floats(min_value=0.01, max_value=50.0))
def test_bounded_never_leaves_its_bounds(applied, target, decided, limit) -> None:
    new, held = bounded(applied, target, decided=decided, limit=limit)
    eps = 1e-9 * (1 + abs(applied) + abs(target) + abs(decided))
    assert min(applied, target) - eps <= new <= max(applied, target) + eps   # towards target
    assert abs(new - applied) <= limit + eps                                  # one step
    # within decided ± limit, or no further from it than it was
    assert (abs(new - decided) <= limit + eps
            or abs(new - decided) <= abs(applied - decided) + eps)
    assert held == (new != target)
    if abs(target - applied) <= limit - eps and abs(target - decided) <= limit - eps:
        assert new == target and not held


def test_config_refuses_nonsense() -> None:
    for bad in (dict(process_var=-1), dict(initial_var=0), dict(gate=0), dict(step_after=1),
                dict(per="hour"), dict(mode="median")):
        with pytest.raises(ValueError):
            OffsetConfig(**bad)


# ----------------------------------------------------------------------------- the tracker


def test_tracker_round_trips_through_a_dict() -> None:
    cfg = _config(1.0)
    tr = OffsetTracker.start(cfg, t=10.0)
    tr, _ = tr.step(5.0, 1.0, cfg, t=11.0)
    tr, _ = tr.step(50.0, 1.0, cfg, t=12.0)     # an outlier: a run of one
    again = OffsetTracker.from_dict(tr.to_dict())
    assert again == tr
    assert OffsetTracker.from_dict(None) == OffsetTracker()
    import json

    assert OffsetTracker.from_dict(json.loads(json.dumps(tr.to_dict()))) == tr


def test_per_second_grows_with_the_time_between_readings() -> None:
    cfg = OffsetConfig(process_var=0.01, per="second", initial_var=0.1)
    tr = OffsetTracker.start(cfg, t=0.0)
    assert tr.predicted(cfg, 100.0).variance == pytest.approx(0.1 + 1.0)
    per_reading = OffsetConfig(process_var=0.01, per="reading", initial_var=0.1)
    tr2, _ = OffsetTracker.start(per_reading).step(0.0, 1.0, per_reading)
    assert tr2.predicted(per_reading, 1e6).variance == pytest.approx(tr2.variance + 0.01)


def test_a_step_is_taken_from_outliers_that_agree() -> None:
    cfg = _config(1.0)
    tr = OffsetTracker.start(cfg)
    for _ in range(20):
        tr, _ = tr.step(0.0, 1.0, cfg)
    tr, r1 = tr.step(5.0, 1.0, cfg)          # an outlier, then a much larger one: no step yet
    tr, r2 = tr.step(30.0, 1.0, cfg)
    assert r1.outlier and r2.outlier and not r2.step
    tr, r3 = tr.step(30.5, 1.0, cfg)          # two that agree: the step, at their mean
    assert r3.step and tr.offset == pytest.approx(30.25)


def test_a_shift_inside_the_gate_is_a_step_after_a_few_readings() -> None:
    """Innovations of 2 σ every time never leave the gate, but their sum does: a step."""
    cfg = _config(1.0)
    tr = OffsetTracker.start(cfg)
    for _ in range(200):
        tr, _ = tr.step(0.0, 1.0, cfg)
    prior = tr.predicted(cfg)
    shift = 2.0 * math.sqrt(prior.variance + 1.0)
    steps = []
    for _ in range(6):
        tr, r = tr.step(shift, 1.0, cfg)
        steps.append(r.step)
    assert any(steps) and tr.offset == pytest.approx(shift, rel=0.1)


def test_reset_keeps_the_counters() -> None:
    cfg = _config(1.0)
    tr = OffsetTracker.start(cfg)
    for y in (40.0, 41.0):
        tr, _ = tr.step(y, 1.0, cfg)
    assert tr.steps == 1 and tr.offset == pytest.approx(40.5)
    back = tr.reset(cfg, offset=0.0)
    assert back.offset == 0.0 and back.variance == cfg.initial_var and back.steps == 1


@PROPS
@given(offsets, sigmas, seeds, modes)
def test_a_constant_offset_is_tracked_without_bias(offset, sigma, seed, mode) -> None:
    rng = np.random.default_rng(seed)
    cfg = _config(sigma, mode)
    ys = offset + rng.normal(0.0, sigma, 300)
    out = track(ys, sigma ** 2, cfg)
    prior, k = steady_state(cfg.process_var, sigma ** 2)
    # the steady-state estimate has variance (1 − K) P⁻; the error of the last one is one
    # draw of it (a generous 6 σ: the property holds for every generated case)
    sd = math.sqrt((1 - k) * prior)
    assert abs(out["offset"][-1] - offset) <= 6.0 * sd + 1e-9


def test_the_mean_error_over_many_runs_is_zero() -> None:
    rng = np.random.default_rng(7)
    sigma, offset = 1.5, 12.0
    cfg = _config(sigma)
    finals = [track(offset + rng.normal(0, sigma, 150), sigma ** 2, cfg)["offset"][-1]
              for _ in range(300)]
    prior, k = steady_state(cfg.process_var, sigma ** 2)
    se = math.sqrt((1 - k) * prior / 300)
    assert abs(np.mean(finals) - offset) <= 4.0 * se


@PROPS
@given(sigmas, st.floats(min_value=8.0, max_value=200.0), st.sampled_from([1, -1]), seeds,
       modes, st.integers(min_value=2, max_value=4))
def test_a_step_is_followed_within_step_after_readings(sigma, size_sigmas, sign, seed, mode,
                                                       after) -> None:
    rng = np.random.default_rng(seed)
    cfg = _config(sigma, mode, step_after=after)
    before = rng.normal(0.0, sigma, 60)
    step = sign * size_sigmas * sigma
    after_ys = step + rng.normal(0.0, sigma, 20)
    out = track(np.concatenate([before, after_ys]), sigma ** 2, cfg)
    # at most `after` readings of the new level, and then it is there (within the noise of
    # the mean of `after` readings, at 6 σ)
    i = 60 + after - 1
    assert out["step"][60:i + 1].any()
    assert abs(out["offset"][i] - step) <= 6.0 * sigma / math.sqrt(after)
    assert abs(out["offset"][-1] - step) <= 6.0 * sigma


@PROPS
@given(sigmas, st.floats(min_value=-1e4, max_value=1e4), seeds, modes)
def test_a_single_spike_moves_it_by_less_than_the_gate_bound(sigma, spike, seed, mode) -> None:
    rng = np.random.default_rng(seed)
    cfg = _config(sigma, mode)
    state = OffsetTracker.start(cfg)
    for y in rng.normal(0.0, sigma, 80):
        state, _ = state.step(float(y), sigma ** 2, cfg)
    prior = state.predicted(cfg)
    after, res = state.step(spike, sigma ** 2, cfg)
    bound = cfg.gate * math.sqrt(prior.variance)     # Huber: gate · P / √(P + R) ≤ gate · √P
    assert abs(after.offset - state.offset) <= bound + 1e-9
    if res.outlier and mode == "reject":
        assert after.offset == state.offset
    assert not res.step                             # one spike is no step
    # and the readings after it bring it back (by the filter, or by a step back to them)
    for y in rng.normal(0.0, sigma, 10):
        after, _ = after.step(float(y), sigma ** 2, cfg)
    assert abs(after.offset) <= bound + 6.0 * sigma


@PROPS
@given(sigmas, st.floats(min_value=0.0, max_value=2.0), st.sampled_from([1, -1]), seeds)
def test_a_warm_up_ramp_is_followed_with_a_bounded_lag(sigma, rate_sigmas, sign, seed) -> None:
    """A ramp of ``rate`` per reading (up to two σ per reading, far faster than a warm-up):
    inside the gate the Kalman lag is ``rate (1 − K) / K``; a faster ramp leaves the gate and
    is caught up by steps. Either way the lag stays below the larger of the two, plus noise."""
    rng = np.random.default_rng(seed)
    cfg = _config(sigma)
    rate = sign * rate_sigmas * sigma
    n = 200
    truth = rate * np.arange(n)
    out = track(truth + rng.normal(0.0, sigma, n), sigma ** 2, cfg)
    prior, k = steady_state(cfg.process_var, sigma ** 2)
    kalman_lag = abs(rate) * (1 - k) / k
    gate_lag = cfg.gate * math.sqrt(prior + sigma ** 2) + cfg.step_after * abs(rate)
    bound = min(kalman_lag, gate_lag) + 6.0 * sigma
    lag = np.abs(out["offset"][50:] - truth[50:])
    assert lag.max() <= bound, (lag.max(), kalman_lag, gate_lag)


def test_a_warm_up_like_exponential_is_followed() -> None:
    """The sim's warm-up shape (12 counts, time constant 600 s), read every 11 s with σ 0.5:
    the tracked offset stays within a count of it after the first minutes."""
    rng = np.random.default_rng(3)
    t = np.arange(0, 1300, 11.0)
    truth = 12.0 * (1 - np.exp(-t / 600.0))
    cfg = OffsetConfig(process_var=0.02, per="second", initial_var=1.0)
    out = track(truth + rng.normal(0, 0.5, t.size), 0.25, cfg, times=t)
    assert np.abs(out["offset"][10:] - truth[10:]).max() < 1.0


def test_pose_variance_is_a_uniform_pose_through_the_slope() -> None:
    # ±10 task units at a slope of -2 signal units per task unit: (2 · 10)² / 3
    assert pose_variance(-2.0, 10.0) == pytest.approx(400.0 / 3.0)
    assert pose_variance(5.0, 0.0) == 0.0


@given(st.lists(st.floats(min_value=0.0, max_value=1e5), min_size=2, max_size=30), sigmas, seeds)
@PROPS
def test_time_never_goes_back_and_an_earlier_reading_adds_no_walk(times, sigma, seed):
    """Readings stamped by clocks that disagree: the state's time is the latest seen, and a
    reading dated before it is used as if taken then (the variance grows by nothing)."""
    cfg = OffsetConfig(process_var=sigma**2 / 120.0, per="second", initial_var=sigma**2)
    rng = np.random.default_rng(seed)
    tr = OffsetTracker.start(cfg)
    latest = None
    for t in times:
        before = tr
        tr, res = tr.step(float(rng.normal(0.0, sigma)), sigma**2, cfg, t=t)
        if latest is not None and t <= latest:
            assert res.prior_var == pytest.approx(before.variance)
        latest = t if latest is None else max(latest, t)
        assert tr.t == latest
    assert tr.reset(cfg, t=min(times)).t == latest


@given(sigmas, st.floats(min_value=0.2, max_value=2.0), st.sampled_from([1, -1]), seeds)
@PROPS
def test_a_trend_follows_a_ramp_that_the_level_alone_lags(sigma, per_minute, sign, seed):
    """A warm-up: the offset rises by ``per_minute`` σ a minute, read every 10 s. After 60
    readings the level-only filter lags it by about rate / gain; with a rate it does not."""
    rate = sign * per_minute * sigma / 60.0
    level = OffsetConfig(process_var=sigma**2 / 120.0, initial_var=sigma**2)
    trend = replace(level, rate_sigma=sigma / 60.0, rate_time=600.0)
    rng = np.random.default_rng(seed)
    a, b = OffsetTracker.start(level, t=0.0), OffsetTracker.start(trend, t=0.0)
    lag_a, lag_b, rates = [], [], []
    for i in range(1, 121):
        t = 10.0 * i
        y = rate * t + float(rng.normal(0.0, sigma))
        a, _ = a.step(y, sigma**2, level, t=t)
        b, _ = b.step(y, sigma**2, trend, t=t)
        if i > 60:
            lag_a.append(rate * t - a.offset)
            lag_b.append(rate * t - b.offset)
            rates.append(b.rate)
    assert abs(np.mean(lag_b)) < 0.5 * abs(np.mean(lag_a)) + 0.2 * sigma
    assert np.sign(np.mean(rates)) == sign


@given(sigmas, seeds)
@PROPS
def test_without_a_rate_the_tracker_is_the_level_filter(sigma, seed):
    cfg = OffsetConfig(process_var=sigma**2 / 120.0, initial_var=sigma**2)
    rng = np.random.default_rng(seed)
    tr = OffsetTracker.start(cfg, t=0.0)
    ys = rng.normal(0.0, sigma, 30)
    o, p = 0.0, sigma**2
    for i, y in enumerate(ys, start=1):
        tr, res = tr.step(float(y), sigma**2, cfg, t=10.0 * i)
        assert tr.rate == 0.0 and tr.cov == 0.0
        # the scalar recursion of predict() and update(), where no step was found
        _, p = predict(o, p, 10.0, cfg.process_var, cfg.max_var)
        u = update(o, p, float(y), sigma**2, gate=cfg.gate, mode=cfg.mode)
        o, p = (res.offset, res.variance) if res.step else (float(u.offset), float(u.variance))
        assert tr.offset == pytest.approx(o) and tr.variance == pytest.approx(p)


@given(st.floats(min_value=-1.0, max_value=1.0), st.floats(min_value=1e3, max_value=1e7))
@PROPS
def test_a_long_gap_extrapolates_the_rate_by_at_most_its_time(rate, gap):
    """A warm-up's rate decays: after a night the level has moved by at most rate · τ."""
    cfg = OffsetConfig(process_var=1e-3, initial_var=1.0, rate_sigma=0.01, rate_time=600.0,
                       max_var=100.0)
    tr = replace(OffsetTracker.start(cfg, t=0.0), rate=rate)
    later = tr.predicted(cfg, t=gap)
    assert abs(later.offset) <= abs(rate) * 600.0 + 1e-9
    assert abs(later.rate) <= abs(rate)
    assert later.variance <= cfg.max_var and later.rate_var <= cfg.rate_sigma**2 + 1e-12
