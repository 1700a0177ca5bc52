"""The SDK with tolerances, several readings per channel, the readings advice and measured
offsets, against a live service."""

from __future__ import annotations

import numpy as np
import pytest

from changecal.sdk import ValidationError
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION

S_REF = 400.0


def test_tolerance_and_noise_on_the_mapping(cc):
    m = cc.create_mapping(**TABLE2_DISTANCE)
    assert (m.tolerance, m.tolerance_source) == (10.0, "derived")
    assert (m.noise_sigma, m.noise_sigma_source) == (pytest.approx(5 / 3), "noise_band")
    m = cc.update_mapping(m, tolerance=4.0)
    assert (m.tolerance, m.tolerance_source) == (4.0, "set")
    rot = cc.create_mapping(**TABLE2_ROTATION, tolerance=2.0)
    assert (rot.tolerance, rot.tolerance_source) == (2.0, "set")


def test_lists_numpy_arrays_and_tuples_of_readings(cc):
    m = cc.create_mapping(**TABLE2_DISTANCE)
    rng = np.random.default_rng(0)
    ref = S_REF + rng.normal(0, 1.5, 16)
    m = cc.record_reference(m, 0.0, {"sensor1": ref})                 # a numpy array
    assert m.reference.readings_used == 16 and m.reference.noise_sigma is not None
    assert m.noise_sigma_source == "reference"
    est = cc.get_correction(m, {"sensor1": (S_REF - 30, S_REF - 31, S_REF - 29)})   # a tuple
    assert est.readings_used == 3 and est.x_est == pytest.approx(-30.0, abs=0.5)
    att = cc.attempt(m, {"sensor1": [S_REF - 30.0] * 5})
    assert att.info.readings_used == 5 and att.readings_advised >= 1
    check = cc.check_reference(m, {"sensor1": list(ref)})
    assert check.readings_used == 16 and check.within_noise_band


def test_a_bad_list_is_a_validation_error_naming_the_channel(cc):
    m = cc.create_mapping(**TABLE2_DISTANCE)
    cc.record_reference(m, 0.0, {"sensor1": S_REF})
    with pytest.raises(ValidationError) as exc:
        cc.attempt(m, {"sensor1": []})
    assert "readings.sensor1" in exc.value.fields
    with pytest.raises(ValidationError) as exc:
        cc.get_correction(m, {"sensor1": [S_REF, "x"]})
    assert "readings.sensor1" in exc.value.fields


def test_the_advice_reaches_the_controller(cc):
    m = cc.create_mapping(**{**TABLE2_DISTANCE, "noise_band": 15.0}, tolerance=10.0)
    cc.record_reference(m, 0.0, {"sensor1": S_REF})
    att = cc.attempt(m, {"sensor1": S_REF + 40.0})
    assert att.readings_advised == 9
    assert att.advice is not None and att.advice.startswith("send 9 readings per channel")
    est = cc.get_correction(m, {"sensor1": S_REF + 40.0})
    assert (est.readings_advised, est.advice, est.tolerance) == (9, att.advice, 10.0)


def test_right_with_a_measured_offset_learns_the_exact_point(cc):
    m = cc.create_mapping(**TABLE2_DISTANCE)
    cc.record_reference(m, 0.0, {"sensor1": S_REF})
    att = cc.attempt(m, {"sensor1": S_REF + 50.0})
    att.right(measured_offset=2.5)
    assert att.learned and att.info.measured_offset == 2.5
    [t] = cc.tuples(m)
    assert t.x == pytest.approx(att.x_est + 2.5) and t.x_uncertainty == 0.0
    att = cc.attempt(m, {"sensor1": S_REF + 80.0})
    att.check(True)
    t2 = cc.tuples(m)[-1]
    assert t2.source == "confirmed_estimate" and t2.x_uncertainty == 10.0
    att = cc.attempt(m, {"sensor1": S_REF + 100.0})
    with pytest.raises(ValidationError) as exc:
        att.right(measured_offset=11.0)
    assert exc.value.fields == ("measured_offset",)
    assert att.refresh().state == "awaiting_check"


def test_seed_tuples_with_an_uncertainty(cc):
    m = cc.create_mapping(**TABLE2_DISTANCE)
    t = cc.add_tuple(m, 20.0, 19.0, x_uncertainty=3.0)
    assert t.x_uncertainty == 3.0
    out = cc.import_tuples(m, [{"x": 40.0, "s": 38.0, "x_uncertainty": 1.0}, (60.0, 57.0)])
    assert [t.x_uncertainty for t in out.tuples] == [1.0, 0.0]
