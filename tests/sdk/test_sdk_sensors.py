"""The SDK with a cell's sensors: reference readings, the offsets on every answer, the
sensors' list, reset and undo, against a live service."""

from __future__ import annotations

import pytest

from changecal.sdk import NotFoundError, ValidationError
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION

S_REF = 400.0


def test_reference_readings_reach_every_mapping_of_the_cell(cc):
    d = cc.create_mapping(**TABLE2_DISTANCE, cell="cell-3")
    rot = cc.create_mapping(**TABLE2_ROTATION, cell="cell-3")
    other = cc.create_mapping(**{**TABLE2_DISTANCE, "name": "Elsewhere"}, cell="cell-4")
    assert (d.cell, other.cell) == ("cell-3", "cell-4")
    cc.record_reference(d, 0.0, {"sensor1": S_REF})
    cc.record_reference(rot, 0.0, {"sensor1": S_REF, "sensor2": 380.0})
    cc.record_reference(other, 0.0, {"sensor1": S_REF})
    for _ in range(8):   # 3 counts at once: one outlier (bounded), then followed
        (s1,) = cc.reference_readings("cell-3", {"sensor1": [S_REF + 3.0] * 9}, mapping="Distance",
                                      x_uncertainty=1.0, note="rod held at p_ref")
    assert s1.channel == "sensor1" and s1.offset == pytest.approx(3.0, abs=0.3), s1.history
    assert s1.history[0].kind == "reading" and sorted(s1.mappings) == sorted([d.id, rot.id])
    est = cc.get_correction(d, {"sensor1": S_REF + s1.offset})
    assert est.offsets == {"sensor1": pytest.approx(s1.offset)} and est.s == pytest.approx(0.0)
    att = cc.attempt(d, {"sensor1": S_REF + s1.offset})
    assert att.offsets == {"sensor1": pytest.approx(s1.offset)}
    assert att.info.reference_id == est.reference_id
    with cc.corrective_loop(rot, {"sensor1": S_REF + s1.offset, "sensor2": 380.0}) as loop:
        assert loop.info.offsets == {"sensor1": pytest.approx(s1.offset)}
        assert loop.info.status == "aligned"
    assert cc.get_correction(other, {"sensor1": S_REF}).offsets == {}
    (listed,) = cc.sensors("cell-3", history=2)
    assert listed.offset == s1.offset and len(listed.history) == 2
    reset = cc.reset_sensor("cell-3", "sensor1", reason="new sensor")
    assert reset.offset == 0.0
    back = cc.undo_sensor_reset("cell-3", "sensor1")
    assert back.offset == pytest.approx(s1.offset)
    assert cc.sensors("cell-4") == []


def test_errors_name_the_field(cc):
    d = cc.create_mapping(**TABLE2_DISTANCE, cell="cell-5")
    with pytest.raises(ValidationError) as exc:
        cc.reference_readings("cell-5", {"sensor1": 1.0}, mapping=d)   # no reference yet
    assert exc.value.fields == ("mapping",)
    with pytest.raises(NotFoundError):
        cc.sensors("no-such-cell")
