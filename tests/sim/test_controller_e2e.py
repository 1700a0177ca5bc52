"""End to end: pickupRod() against a live ChangeCal service on a random port, via the SDK."""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest

from changecal.sdk import ChangeCal
from sim.cell import Cell
from sim.controller import (
    DEFAULT_CONTROLLER,
    PAPER_CONTROLLER,
    Controller,
    MappingNames,
    ServiceBrain,
    SimulatedPerson,
)
from sim.runner import CellRunner
from sim.scenarios import get_scenario


def config_range_ok(x: float) -> bool:
    """Inside the Rotation mapping's range (the cell's yaw range, ±10°)."""
    return -10.0 <= x <= 10.0


@pytest.mark.parametrize("config", [DEFAULT_CONTROLLER, PAPER_CONTROLLER], ids=["ours", "paper"])
def test_controller_learns(live_server, config) -> None:
    n = 40
    names = MappingNames.tagged("e2e")
    cell = Cell(seed=5)
    with ChangeCal(live_server.url) as cc:
        ctl = Controller(cell, ServiceBrain(cc, names), config)
        recs = ctl.run(n)
        grasp = np.array([r.grasp_without_search for r in recs], float)
        # it learned: the bisecting line fails at first, later grasps succeed more often
        assert not recs[0].grasp_without_search
        assert grasp[-20:].mean() >= grasp[:10].mean() + 0.2
        assert grasp[-20:].mean() >= (0.85 if config is DEFAULT_CONTROLLER else 0.6)
        # every later loop ends aligned (within the noise band)
        assert all(r.aligned for r in recs[-20:])
        assert np.mean([r.aligned_in_one_motion for r in recs[-20:]]) >= 0.9

        dist, rot = cc.mapping(names.distance), cc.mapping(names.rotation)
        assert dist.estimator == rot.estimator == config.estimator
        assert dist.reference is not None and rot.reference is not None
        # the tuples carry the right sources
        d_tuples = cc.tuples(dist)
        assert len(d_tuples) == n  # one per execution: confirmed estimate or search
        by_source = {t.source for t in d_tuples}
        assert by_source == {"search", "confirmed_estimate"}
        assert sum(t.source == "search" for t in d_tuples) == int(n - grasp.sum())
        searched = [r for r in recs if not r.grasp_without_search]
        found = sorted(t.x for t in d_tuples if t.source == "search")
        assert found == pytest.approx(sorted(r.found_position for r in searched))
        r_tuples = cc.tuples(rot)
        assert r_tuples and {t.source for t in r_tuples} == {"corrective_loop"}
        # one tuple per move of an aligned loop, less those the unwinding dropped (outside the
        # range: never stored), which the service's statistics count
        raw = httpx.get(f"{live_server.url}/api/v1/mappings/{rot.id}/stats").json()
        dropped = sum(o["tuples_dropped"] for o in raw["outcomes"])
        moves = sum(r.rotation_moves for r in recs if r.aligned and not r.errors)
        assert len(r_tuples) == moves - dropped
        assert all(config_range_ok(t.x) for t in r_tuples)
        # the service's own statistics agree with the controller's records
        stats = cc.stats(dist)
        assert stats.executions == n and stats.successes == int(grasp.sum())
        rstats = cc.stats(rot)
        assert rstats.successes == sum(r.aligned_in_one_motion for r in recs if not r.errors)


def test_a_controller_that_measures_the_offset_at_the_reference(live_server) -> None:
    """With ``measure_offset`` a right guess is confirmed once the rod is held at p_ref, with
    sensor 1's readings there: its tuple sits at x_est + the measured offset, within a window
    narrower than the tolerance that holds the part's true position."""
    from dataclasses import replace
    names = MappingNames.tagged("measured")
    cell = Cell(seed=6)
    config = replace(DEFAULT_CONTROLLER, measure_offset=True)
    with ChangeCal(live_server.url) as cc:
        recs = Controller(cell, ServiceBrain(cc, names), config).run(40)
        dist = cc.mapping(names.distance)
        tol = dist.tolerance
        confirmed = {t.attempt_id: t for t in cc.tuples(dist) if t.source == "confirmed_estimate"}
        atts = {a.id: a for a in cc.attempts(dist, limit=100)}
    measured = [(atts[i], t) for i, t in confirmed.items() if atts[i].measured_offset is not None]
    assert len(confirmed) >= 20 and len(measured) >= 0.8 * len(confirmed)
    for att, t in measured:
        assert t.x == pytest.approx(att.x_est + att.measured_offset)
        assert 0 < t.x_uncertainty < tol
    # the part's true position lies inside the narrower window (nearly always: ±√3 σ)
    x_true = {round(r.x_est, 6): r.x_true for r in recs if r.grasp_without_search}
    inside = [abs(x_true[round(a.x_est, 6)] - t.x) <= t.x_uncertainty for a, t in measured]
    assert np.mean(inside) >= 0.9


def test_manual_guidance_waits_for_the_person(live_server) -> None:
    sc = get_scenario("manual")
    cell = Cell(sc.cell, seed=1)
    with ChangeCal(live_server.url) as cc:
        ctl = Controller(cell, ServiceBrain(cc, sc.mapping_names), sc.controller)
        ctl.setup()
        with SimulatedPerson(live_server.url, [sc.mapping_names.distance],
                             ready=lambda: cell.holding) as person:
            recs = ctl.run(6)
        manual = [r for r in recs if not r.grasp_without_search]
        assert manual and all(r.guidance == "manual" for r in manual)
        assert person.confirmed >= len(manual)
        tuples = cc.tuples(sc.mapping_names.distance)
        assert sum(t.source == "manual_guidance" for t in tuples) == len(manual)
        assert all(a.state == "learned" for a in cc.attempts(sc.mapping_names.distance))
        # the person placed the cup within a few mm of the rod's axis
        for r in manual:
            assert abs(r.found_position - r.x_true) < 0.8 * cell.config.grasp_tolerance_mm


def test_runner_in_real_time(live_server) -> None:
    runner = CellRunner(live_server.url, scenario="paper", realtime=True, speed=200.0, seed=3,
                        tag_prefix="runner")
    phases: set[str] = set()  # every phase change, from the cell's listener (no sampling race)
    runner.add_listener(lambda ev: phases.add(ev.data["phase"]) if ev.kind == "phase" else None)
    try:
        runner.start()
        runner.run(2)
        deadline = time.monotonic() + 30
        while len(runner.records) < 2 and time.monotonic() < deadline:
            runner.snapshot()  # a view's reads, concurrent with the runner
            time.sleep(0.01)
        assert len(runner.records) == 2, runner.error
        assert phases >= {"arriving", "aligning"}
        assert runner.snapshot().counters.executions == 2
        ids = runner.mapping_ids()
        assert set(ids) == {"distance", "rotation"}
        assert runner.mapping_names == MappingNames("Distance/runner", "Rotation/runner")
        runner.pause()
        assert runner.paused
        runner.resume()
        runner.set_scenario("other-sensor")
        runner.new_rod()
        deadline = time.monotonic() + 30
        while runner.mapping_names.distance != "Distance/runner/other-sensor" or len(runner.records) < 1:
            assert time.monotonic() < deadline, runner.error
            time.sleep(0.02)
        assert runner.error is None
    finally:
        runner.stop()
