"""Issue 15's 2-D rod scenario in the live cell (sim/rod2d_controller.py): the Distance attempt
as in the paper, then one 2-D mapping (x, θ) from (sensor1, sensor2) aligns the gripped rod
through the service's n-D corrective loop, over the SDK, against a live service."""

from __future__ import annotations

import numpy as np
import pytest

from changecal.sdk import ChangeCal
from sim.cell import Cell
from sim.controller import DEFAULT_CONTROLLER, Controller, MappingNames
from sim.rod2d_controller import (
    X_RANGE_MM,
    X_TOLERANCE_MM,
    Rod2dBrain,
    Rod2dController,
    nd_name,
)
from sim.runner import CellRunner
from sim.scenarios import get_scenario

EXECUTIONS = 60
WINDOW = 20


def test_the_scenario_is_registered_and_the_paper_is_not_changed() -> None:
    sc = get_scenario("rod-2d")
    assert sc.alignment == "2d" and sc.tag == "rod-2d"
    assert sc.mapping_names.distance == "Distance/rod-2d"
    assert nd_name(sc.mapping_names) == "Alignment/rod-2d"
    assert nd_name(MappingNames()) == "Alignment"
    for name in ("paper", "drift-step", "manual", "more-noise"):
        assert get_scenario(name).alignment == "1d"


def test_the_runner_builds_the_2d_controller_for_the_scenario(live_server) -> None:  # noqa: ANN001
    runner = CellRunner(live_server.url, "rod-2d", realtime=False, seed=1)
    try:
        assert isinstance(runner.controller, Rod2dController)
        runner.set_scenario("paper")
        runner._take()
        assert type(runner.controller) is Controller
    finally:
        runner.stop()


def test_one_2d_mapping_aligns_offset_and_turn_in_one_motion_after_learning(live_server) -> None:  # noqa: ANN001
    names = get_scenario("rod-2d").mapping_names
    cell = Cell(get_scenario("rod-2d").cell, seed=4)
    with ChangeCal(live_server.url) as cc:
        brain = Rod2dBrain(cc, names)
        ctl = Rod2dController(cell, brain, DEFAULT_CONTROLLER)
        recs = ctl.run(EXECUTIONS)
        assert not any(r.errors for r in recs[-WINDOW:]), [r.errors for r in recs[-WINDOW:]]
        al = ctl.alignments
        assert len(al) == EXECUTIONS and all(a.finished for a in al)
        last = al[-WINDOW:]
        motions = np.array([a.moves for a in last], float)
        one = np.mean([a.aligned and a.moves <= 1 for a in last])
        print(f"\n2-D rod, live: motions per alignment over the last {WINDOW}: "
              f"{motions.mean():.2f} (first {WINDOW}: "
              f"{np.mean([a.moves for a in al[:WINDOW]]):.2f}); aligned in one motion "
              f"{one:.2f}; |θ| left max {max(abs(a.end[1]) for a in last):.2f}°, "
              f"|x| left max {max(abs(a.end[0]) for a in last):.2f} mm")
        assert all(a.aligned for a in last)
        assert one >= 0.8, [a.moves for a in last]
        assert motions.mean() < np.mean([a.moves for a in al[:WINDOW]])
        # the rod started off-centre and turned, and ends square: θ within the tolerance,
        # x within what the cup forgives
        assert max(abs(a.start[1]) for a in al) > 5.0
        assert max(abs(a.start[0]) for a in al) > 1.0
        assert all(abs(a.end[1]) <= DEFAULT_CONTROLLER.rotation_tolerance for a in last)
        assert np.mean([abs(a.end[0]) <= X_TOLERANCE_MM for a in last]) >= 0.9

        nd = cc.nd_mapping(nd_name(names))
        assert nd.reference is not None and nd.reference["pose"] == [0.0, 0.0]
        assert [c["name"] for c in nd.coordinates] == ["x", "theta"]
        assert [s["expression"] for s in nd.signals] == ["sensor1", "sensor2"]
        tuples = cc.nd_tuples(nd)
        assert tuples and {t["source"] for t in tuples} == {"corrective_loop"}
        assert len(tuples) == sum(a.tuples_learned for a in al)
        lo = np.array([c["range_lo"] for c in nd.coordinates])
        hi = np.array([c["range_hi"] for c in nd.coordinates])
        assert lo[0] == -X_RANGE_MM and hi[0] == X_RANGE_MM
        xs = np.array([t["x"] for t in tuples])
        assert np.all((xs >= lo) & (xs <= hi)), "every tuple inside the mapping's box"
        # the Distance attempt stays the paper's: one tuple per execution, no Rotation mapping
        dist = cc.mapping(names.distance)
        assert len(cc.tuples(dist)) == EXECUTIONS
        assert names.rotation not in {m.name for m in cc.mappings()}
        # the setup again (a restarted cell) reuses the mapping and its reference
        brain2 = Rod2dBrain(cc, names)
        Rod2dController(Cell(seed=9), brain2, DEFAULT_CONTROLLER).setup()
        assert brain2.nd_id == nd.id
        assert cc.nd_mapping(nd.id).reference == nd.reference


@pytest.mark.parametrize("rerecord", [True])
def test_a_rerecorded_setup_records_the_nd_reference_again(live_server, rerecord) -> None:  # noqa: ANN001
    names = MappingNames.tagged("rr")
    with ChangeCal(live_server.url) as cc:
        Rod2dController(Cell(seed=1), Rod2dBrain(cc, names), DEFAULT_CONTROLLER).setup()
        before = cc.nd_mapping(nd_name(names)).reference
        Rod2dController(Cell(seed=2), Rod2dBrain(cc, names), DEFAULT_CONTROLLER).setup(
            rerecord=rerecord)
        after = cc.nd_mapping(nd_name(names)).reference
        assert after["recorded_at"] != before["recorded_at"]
