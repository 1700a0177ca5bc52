"""Mappings: create, validate every parameter, update (versioned), soft delete, reference."""

from __future__ import annotations

import pytest

from tests.api.conftest import API, post
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION


def test_create_the_papers_two_mappings(client):
    d = post(client, "/mappings", TABLE2_DISTANCE)
    r = post(client, "/mappings", TABLE2_ROTATION)
    assert d["case"] == "estimate" and d["unit"] == "mm" and d["channels"] == ["sensor1"]
    assert r["case"] == "corrective_loop" and r["unit"] == "deg"
    assert r["channels"] == ["sensor1", "sensor2"] and r["signal"] == "sensor1 - sensor2"
    names = [m["name"] for m in client.get(f"{API}/mappings").json()]
    assert names == ["Distance", "Rotation"]
    assert client.get(f"{API}/mappings/{d['id']}").json()["noise_band"] == 5.0


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"noise_band": 0}, "noise_band"),
        ({"noise_band": -1}, "noise_band"),
        ({"noise_band": "5"}, "noise_band"),
        ({"noise_band": True}, "noise_band"),
        ({"range_lo": 10.0, "range_hi": -10.0}, "range_hi"),
        ({"range_lo": 5.0, "range_hi": 5.0}, "range_hi"),
        ({"range_lo": 10.0, "range_hi": 20.0}, "range_lo"),
        ({"signal": ""}, "signal"),
        ({"signal": "sensor1 * sensor2"}, "signal"),
        ({"signal": "__import__('os')"}, "signal"),
        ({"signal": "42"}, "signal"),
        ({"coordinate": "sideways"}, "coordinate"),
        ({"motion_alters_signal": "no"}, "motion_alters_signal"),
        ({"initial_slope": 0}, "initial_slope"),
        ({"estimator": "spline9"}, "estimator"),
        ({"max_loop_steps": 0}, "max_loop_steps"),
        ({"name": ""}, "name"),
        ({"name": "a\x00b"}, "name"),
        ({"name": "x" * 201}, "name"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_invalid_parameters_are_422_naming_the_field(client, change, field):
    r = client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, **change})
    assert r.status_code == 422, r.text
    body = r.json()
    assert field in {e["field"] for e in body["errors"]}, body
    assert client.get(f"{API}/mappings").json() == []


@pytest.mark.parametrize("literal", [b"NaN", b"Infinity", b"-Infinity", b"1e999"])
def test_non_finite_numbers_in_raw_json_are_rejected(client, literal):
    body = (b'{"name": "D", "coordinate": "translation_x", "signal": "sensor1", '
            b'"motion_alters_signal": false, "range_lo": -1, "range_hi": 1, "noise_band": '
            + literal + b"}")
    r = client.post(f"{API}/mappings", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert "noise_band" in {e["field"] for e in r.json()["errors"]}


def test_duplicate_name_is_409(client):
    post(client, "/mappings", TABLE2_DISTANCE)
    r = client.post(f"{API}/mappings", json=TABLE2_DISTANCE)
    assert r.status_code == 409 and r.json()["errors"][0]["field"] == "name"


def test_update_is_versioned_and_validated(client):
    m = post(client, "/mappings", TABLE2_DISTANCE)
    r = client.patch(f"{API}/mappings/{m['id']}", json={"range_lo": 300.0})
    assert r.status_code == 422
    r = client.patch(f"{API}/mappings/{m['id']}", json={"noise_band": 7.5, "estimator": "linear"})
    assert r.status_code == 200 and r.json()["noise_band"] == 7.5
    assert r.json()["revision"] > m["revision"]
    events = client.get(f"{API}/mappings/{m['id']}/events").json()
    assert [e["kind"] for e in events] == ["mapping.created", "mapping.updated"]
    assert events[1]["data"]["changes"]["noise_band"] == {"from": 5.0, "to": 7.5}
    r = client.patch(f"{API}/mappings/{m['id']}", json={"noise_band": None})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "noise_band"  # null


def test_soft_delete_keeps_history(client):
    m = post(client, "/mappings", TABLE2_DISTANCE)
    assert client.delete(f"{API}/mappings/{m['id']}").status_code == 200
    r = client.get(f"{API}/mappings/{m['id']}")
    assert r.status_code == 410 and r.json()["errors"][0]["field"] == "mapping_id"
    assert r.json()["deleted_at"] and "was deleted" in r.json()["detail"]
    assert client.get(f"{API}/mappings").json() == []
    deleted = client.get(f"{API}/mappings", params={"include_deleted": True}).json()
    assert deleted[0]["deleted_at"] is not None
    assert client.get(f"{API}/mappings/{m['id']}/events").status_code == 200
    post(client, "/mappings", TABLE2_DISTANCE)  # the name is free again


def test_reference_history_and_signal(client):
    m = post(client, "/mappings", TABLE2_ROTATION)
    first = post(client, f"/mappings/{m['id']}/reference",
                 {"position": 0.0, "readings": {"sensor1": 310.0, "sensor2": 300.0}})
    assert first["reference"]["s_ref"] == 10.0
    post(client, f"/mappings/{m['id']}/reference",
         {"position": 1.5, "readings": {"sensor1": 300.0, "sensor2": 305.0}})
    refs = client.get(f"{API}/mappings/{m['id']}/references").json()
    assert [(r["position"], r["s_ref"]) for r in refs] == [(0.0, 10.0), (1.5, -5.0)]
    r = client.post(f"{API}/mappings/{m['id']}/reference",
                    json={"position": 0.0, "readings": {"sensor1": 300.0}})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "readings.sensor2"


def test_unknown_ids_are_404(client):
    for path in ["/mappings/999", "/attempts/999", "/loops/999", "/mappings/999/tuples",
                 "/mappings/999/function", "/mappings/999/stats"]:
        r = client.get(API + path)
        assert r.status_code == 404, path
        assert r.json()["detail"]
    assert client.post(f"{API}/tuples/999/discard", json={}).status_code == 404


def test_latest_readings_for_recording_the_reference(client):
    m = post(client, "/mappings", TABLE2_ROTATION)
    assert client.get(f"{API}/mappings/{m['id']}/readings/latest").status_code == 404
    # before any reference: the loop is refused, but the readings are kept for recording it
    r = client.post(f"{API}/mappings/{m['id']}/loops",
                    json={"readings": {"sensor1": 301.0, "sensor2": 299.0}})
    assert r.status_code == 409
    first = client.get(f"{API}/mappings/{m['id']}/readings/latest").json()
    assert first["readings"] == {"sensor1": 301.0, "sensor2": 299.0}
    post(client, f"/mappings/{m['id']}/reference",
         {"position": 0.0, "readings": {"sensor1": 300.0, "sensor2": 300.0}})
    post(client, f"/mappings/{m['id']}/loops", {"readings": {"sensor1": 340.0, "sensor2": 310.0}})
    latest = client.get(f"{API}/mappings/{m['id']}/readings/latest").json()
    assert latest["readings"] == {"sensor1": 340.0, "sensor2": 310.0}
    assert latest["source"] == "corrective_loop"


def test_the_function_warns_when_the_noise_band_covers_too_much_of_the_signal(client):
    # Rotation as the issue found it: about ±20 counts over ±10°, a ±10-count band
    flat = post(client, "/mappings", {**TABLE2_ROTATION, "initial_slope": 2.0})
    fn = client.get(f"{API}/mappings/{flat['id']}/function").json()
    assert fn["signal_span"] == pytest.approx(40.0)
    assert fn["noise_band_share"] == pytest.approx(0.5)
    lo, hi = fn["no_change"]
    assert lo == pytest.approx(-5.0) and hi == pytest.approx(5.0)
    assert "covers 50% of the signal's span" in fn["warning"]
    assert "-5 to +5 deg" in fn["warning"]
    # narrowed to 3 counts the same signal is fine, and says nothing
    r = client.patch(f"{API}/mappings/{flat['id']}", json={"noise_band": 3.0})
    assert r.status_code == 200, r.text
    fn = client.get(f"{API}/mappings/{flat['id']}/function").json()
    assert fn["noise_band_share"] == pytest.approx(0.15) and fn["warning"] is None
    steep = post(client, "/mappings", TABLE2_DISTANCE)
    fn = client.get(f"{API}/mappings/{steep['id']}/function").json()
    assert fn["warning"] is None and fn["noise_band_share"] < 1 / 3


def test_expected_error_never_exceeds_the_range_span(client):
    # a force sensor on a 0-15 mm peg, the initial guess far off: a reading of 30 N is clamped
    m = post(client, "/mappings", {"name": "Peg", "coordinate": "translation_z",
                                   "signal": "force", "noise_band": 0.9,
                                   "motion_alters_signal": False, "range_lo": 0.0,
                                   "range_hi": 15.0, "initial_slope": 0.05})
    post(client, f"/mappings/{m['id']}/reference", {"position": 0.0, "readings": {"force": 0.0}})
    est = post(client, f"/mappings/{m['id']}/estimate", {"readings": {"force": 30.0}})
    assert est["clamped"] and est["x_est"] == 15.0
    assert 0 < est["expected_error"] <= 15.0
    fn = client.get(f"{API}/mappings/{m['id']}/function").json()
    assert fn["expected_error"]["x"] and max(fn["expected_error"]["x"]) <= 15.0
