"""Sensor 1's tracked offset in the 3D view (sim/view.py, issue 11): the pure helpers that turn
execution records and the service's sensor JSON into the plot and its line, and one view
against a live service."""

from __future__ import annotations

import math
import time
from datetime import UTC, datetime, timedelta

import numpy as np

from changecal.sdk import Sensor
from sim.controller import ExecutionRecord
from sim.fake_cell import FakeCell
from sim.view import (
    OFFSET_WINDOW,
    SENSOR_HISTORY,
    STEP_EPS,
    CellView,
    OffsetSample,
    RealRunner,
    SensorFeed,
    applied_per_execution,
    offset_markdown,
    offset_plot_data,
    samples_from_records,
    signed,
)
from tests.conftest import free_port

T0 = datetime(2026, 1, 5, 12, 0, 0, tzinfo=UTC)


def at(n: float) -> datetime:
    """Execution n ends at T0 + n s."""
    return T0 + timedelta(seconds=n)


def sensor_json(*, offset: float, estimate: float, sigma: float, needs_operator: bool,
                history: list[dict] | None = None) -> dict:
    """What GET /cells/{cell}/sensors lists for one sensor (newest update first)."""
    return {"id": 1, "cell": "cell-x", "channel": "sensor1", "baseline": 190.0,
            "offset": offset, "estimate": estimate, "sigma": sigma,
            "pending": estimate - offset, "decided_offset": 0.0, "max_step": 4.5,
            "needs_operator": needs_operator, "readings": 3, "mappings": [1, 2],
            "history": history or [], "unknown_future_field": True}


def update(i: int, when: datetime, before: float, applied: float, kind: str = "reading",
           estimate: float | None = None) -> dict:
    return {"id": i, "at": when.isoformat(), "kind": kind, "estimate": applied
            if estimate is None else estimate, "estimate_sigma": 0.4,
            "applied_before": before, "applied": applied}


def feed_of(*sensors: dict, fetched: datetime, cell: str = "cell-x") -> SensorFeed:
    return SensorFeed(cell=cell, sensors=[Sensor.from_json(s) for s in sensors],
                      fetched_at=fetched)


def column_at(data: tuple[np.ndarray, ...], col: int, x: float) -> float:
    (i,) = np.flatnonzero(np.isclose(data[0], x, rtol=0, atol=1e-9))
    return float(data[col][i])


# ---------------------------------------------------------------------------- the series


def test_a_step_in_the_drift_shows_in_the_series() -> None:
    drift = [0.0, 0.0, 0.0, 8.2, 8.2, 8.2]
    samples = [OffsetSample(n=i + 1, drift=d, ended=at(i + 1)) for i, d in enumerate(drift)]
    data, (x_lo, x_hi), (y_lo, y_hi) = offset_plot_data(samples, None)
    xs, applied, true = data
    assert len(data) == 3 and all(len(a) == len(xs) for a in data)
    assert np.all(np.diff(xs) > 0), "uPlot needs ascending x"
    assert [column_at(data, 2, n) for n in (3, 4)] == [0.0, 8.2]
    assert np.isnan(applied).all(), "no service: the applied offset is not drawn"
    assert x_lo <= 1 and x_hi >= 6 and y_lo < 0 < 8.2 < y_hi


def test_the_applied_offset_is_a_step_line() -> None:
    samples = [OffsetSample(n=n, drift=0.0 if n < 3 else 8.0) for n in range(1, 7)]
    data, _, _ = offset_plot_data(samples, [0.0, 0.0, 4.5, 8.0, 8.0, 8.0])
    xs, applied, true = data
    # where it changes, the value before holds until just before the execution
    assert column_at(data, 1, 3 - STEP_EPS) == 0.0 and column_at(data, 1, 3) == 4.5
    assert column_at(data, 1, 4 - STEP_EPS) == 4.5 and column_at(data, 1, 4) == 8.0
    assert not np.any(np.isclose(xs, 5 - STEP_EPS)), "no step point where nothing changed"
    assert math.isnan(column_at(data, 2, 3 - STEP_EPS)), "the drift has no step points"
    assert np.all(np.diff(xs) > 0)


def test_the_plot_shows_the_newest_executions_only() -> None:
    samples = [OffsetSample(n=n, drift=0.01 * n) for n in range(1, OFFSET_WINDOW + 51)]
    data, (x_lo, x_hi), _ = offset_plot_data(samples, None)
    assert data[0][0] == 51 and data[0][-1] == OFFSET_WINDOW + 50
    assert x_lo == 50 and x_hi == OFFSET_WINDOW + 51


def test_before_the_first_execution_the_plot_is_empty_with_a_range() -> None:
    data, (x_lo, x_hi), (y_lo, y_hi) = offset_plot_data([], [])
    assert len(data[0]) >= 2 and np.isnan(data[1]).all() and np.isnan(data[2]).all()
    assert x_lo < x_hi and y_lo < 0 < y_hi


# ---------------------------------------------------------------------------- applied offset


def drift_step_run() -> list[OffsetSample]:
    """Six executions: a search at 3 (the step seen, 4.5 applied: the bound), the operator
    applies the rest before 4 (the controller's record of 4 does not see it)."""
    return [OffsetSample(n=n, drift=0.0 if n < 3 else 8.0,
                         answered=4.5 if n == 3 else math.nan, ended=at(n))
            for n in range(1, 7)]


def drift_step_sensor() -> dict:
    return sensor_json(offset=8.0, estimate=8.1, sigma=0.4, needs_operator=False, history=[
        update(3, at(3.5), 4.5, 8.0, kind="applied", estimate=8.1),   # operator, before 4
        update(2, at(2.8), 0.1, 4.5, estimate=8.1),                   # the step, at 3
        update(1, at(0.8), 0.0, 0.1),                                 # a search at 1
    ])


def test_applied_follows_the_history_between_reference_moments() -> None:
    samples = drift_step_run()
    known: dict[int, float] = {}
    got = applied_per_execution(samples, feed_of(drift_step_sensor(), fetched=at(6.2)), known)
    assert got == [0.1, 0.1, 4.5, 8.0, 8.0, 8.0]
    assert known == dict(enumerate(got, start=1)), "every execution read is final"
    # the records alone miss the operator's decision
    assert applied_per_execution(samples, None) == [0.0, 0.0, 4.5, 4.5, 4.5, 4.5]


def test_executions_after_the_read_are_provisional() -> None:
    samples = drift_step_run()
    known: dict[int, float] = {}
    then = sensor_json(offset=4.5, estimate=8.1, sigma=0.4, needs_operator=True,
                       history=drift_step_sensor()["history"][1:])
    got = applied_per_execution(samples, feed_of(then, fetched=at(3.2)), known)
    assert got == [0.1, 0.1, 4.5, 4.5, 4.5, 4.5]
    assert set(known) == {1, 2, 3}
    # the next read settles them; what was final stays, even once it left the history
    later = sensor_json(offset=8.0, estimate=8.1, sigma=0.4, needs_operator=False,
                        history=[update(3, at(3.5), 4.5, 8.0, kind="applied")])
    assert applied_per_execution(samples, feed_of(later, fetched=at(6.5)), known)[:4] == \
        [0.1, 0.1, 4.5, 8.0]


def test_a_truncated_history_does_not_invent_zeros() -> None:
    samples = [OffsetSample(n=1, answered=2.0, ended=at(1)), OffsetSample(n=2, ended=at(2)),
               OffsetSample(n=3, ended=at(3))]
    full = [update(100 - i, at(2.5) + timedelta(milliseconds=i), 3.0, 3.0)
            for i in range(SENSOR_HISTORY)]
    s = sensor_json(offset=3.0, estimate=3.0, sigma=0.3, needs_operator=False, history=full)
    got = applied_per_execution(samples, feed_of(s, fetched=at(4)))
    assert got == [2.0, 2.0, 3.0], "before the oldest update: the record's own answer"
    # the history reaches back to the sensor's first update: before it, nothing was applied
    short = sensor_json(offset=3.0, estimate=3.0, sigma=0.3, needs_operator=False,
                        history=[update(1, at(2.5), 0.0, 3.0)])
    assert applied_per_execution(samples, feed_of(short, fetched=at(4))) == [0.0, 0.0, 3.0]


def test_a_cell_without_tracked_sensors_applies_nothing() -> None:
    samples = [OffsetSample(n=n, drift=0.0, ended=at(n)) for n in (1, 2)]
    feed = SensorFeed(cell="cell-x", sensors=[], fetched_at=at(3))
    assert applied_per_execution(samples, feed) == [0.0, 0.0]


def test_times_without_a_zone_are_utc() -> None:
    samples = [OffsetSample(n=1, ended=at(1).replace(tzinfo=None)), OffsetSample(n=2, ended=at(2))]
    naive = dict(update(1, at(1.5), 0.0, 2.0), at=at(1.5).replace(tzinfo=None).isoformat())
    s = sensor_json(offset=2.0, estimate=2.0, sigma=0.3, needs_operator=False, history=[naive])
    assert applied_per_execution(samples, feed_of(s, fetched=at(3))) == [0.0, 2.0]


def test_samples_from_the_controllers_records() -> None:
    recs = [ExecutionRecord(n=1, sensor1_drift=0.0, sensor1_offset=0.3, at=at(1).isoformat()),
            ExecutionRecord(n=2, sensor1_drift=8.2, at=at(2).isoformat())]
    s1, s2 = samples_from_records(recs)
    assert (s1.n, s1.drift, s1.answered, s1.ended) == (1, 0.0, 0.3, at(1))
    assert s2.drift == 8.2 and math.isnan(s2.answered) and s2.ended == at(2)


# ---------------------------------------------------------------------------- the line


def test_the_line_says_it_waits_for_an_operator_exactly_when_it_does() -> None:
    waiting = sensor_json(offset=4.5, estimate=8.1, sigma=0.4, needs_operator=True)
    line = offset_markdown(feed_of(waiting, fetched=T0), 8.19, service=True)
    assert line.startswith("sensor1: applied +4.5 counts, estimate +8.1 ± 0.4, "
                           "waits for an operator")
    assert "true drift +8.2" in line
    followed = sensor_json(offset=8.0, estimate=8.1, sigma=0.4, needs_operator=False)
    line = offset_markdown(feed_of(followed, fetched=T0), 8.19, service=True)
    assert line.startswith("sensor1: applied +8.0 counts, estimate +8.1 ± 0.4, follows by itself")
    assert "waits for an operator" not in line
    assert "-0.0" not in offset_markdown(
        feed_of(sensor_json(offset=-0.04, estimate=-0.01, sigma=0.2, needs_operator=False),
                fetched=T0), -0.02, service=True)


def test_the_line_without_a_service_or_a_sensor() -> None:
    assert offset_markdown(None, 8.19, service=False) == \
        "sensor1: true drift +8.2 counts (no service: no tracked offset)"
    assert "not read yet" in offset_markdown(None, None, service=True)
    none = SensorFeed(cell="cell-x", sensors=[], fetched_at=T0)
    assert "not tracked yet" in offset_markdown(none, 0.0, service=True)


# ---------------------------------------------------------------------------- the view


def wait_until(cond, timeout: float = 10.0) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return bool(cond())


def test_the_fake_cell_shows_its_drift_only() -> None:
    cell = FakeCell(None, seed=1, speed=20.0, running=True)
    cell.set_scenario("sensor drift")
    view = CellView(cell, url=None, port=free_port(), hz=50.0).start()
    try:
        assert wait_until(lambda: np.isfinite(view.gui.offsets.data[2]).sum() >= 2, timeout=30)
        xs, applied, true = view.gui.offsets.data
        assert list(xs[:2]) == [1.0, 2.0] and np.isnan(applied).all() and true[1] > true[0] > 0
        assert "no service" in view.gui.offset_text.content
    finally:
        view.stop()
        cell.close()


def test_the_view_plots_the_offsets_the_service_applies(live_server) -> None:  # noqa: ANN001
    from changecal.sdk import ChangeCal
    from sim.runner import CellRunner

    n = 8
    runner = RealRunner(CellRunner(live_server.url, "paper", realtime=False, seed=3))
    view = CellView(runner, url=live_server.url, port=free_port(), poll_seconds=0.2).start()
    try:
        runner.run(n)
        assert wait_until(lambda: len(runner.inner.records) >= n and not runner.running,
                          timeout=120), runner.inner.error
        with ChangeCal(live_server.url) as cc:
            (sensor,) = cc.sensors("default")
        assert sensor.readings > 0, "the searches' reference moments were posted"
        assert wait_until(lambda: view.gui.offset_text.content.startswith(
            f"sensor1: applied {signed(sensor.offset)} counts")
            and view.gui.offsets.data[1][-1] == sensor.offset, timeout=20), \
            (view.gui.offset_text.content, view.gui.offsets.data)
        xs, applied, true = view.gui.offsets.data
        at_n = np.isclose(xs, np.round(xs))
        assert list(xs[at_n]) == [float(i) for i in range(1, n + 1)]
        assert np.isfinite(applied).all() and np.isfinite(true[at_n]).all()
        assert applied[-1] == sensor.offset, "after the last execution: what is applied now"
        assert np.allclose(true[at_n], 0.0), "the paper's cell does not drift"
    finally:
        view.stop()
        runner.close()
