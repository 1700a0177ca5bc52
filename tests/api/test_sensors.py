"""Sensors as things: a cell's tracked sensor offsets from reference readings, applied to
every mapping of the cell that reads the channel (and to no other cell's), bounded per update,
visible in every answer and in the history, reset and undone by an operator."""

from __future__ import annotations

import pytest

from tests.api.conftest import API, S_REF, distance_signal, post
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION

NINE = 9   # readings per post: the spread floors at band/10, so one post is nearly exact


def mapping(client, *, cell: str, name: str, ref: dict[str, float], **config) -> dict:
    base = TABLE2_ROTATION if "sensor2" in ref else TABLE2_DISTANCE
    m = post(client, "/mappings", {**base, "name": name, "cell": cell, **config})
    return post(client, f"/mappings/{m['id']}/reference",
                {"position": 0.0, "readings": ref})


def reference_readings(client, cell: str, readings: dict, **body) -> dict:
    return post(client, f"/cells/{cell}/reference-readings", {"readings": readings, **body})


def sensors(client, cell: str) -> dict[str, dict]:
    r = client.get(f"{API}/cells/{cell}/sensors")
    assert r.status_code == 200, r.text
    return {s["channel"]: s for s in r.json()}


def estimate(client, m: dict, value: float) -> dict:
    return post(client, f"/mappings/{m['id']}/estimate", {"readings": {"sensor1": value}})


def test_a_mapping_has_a_cell_default_default(client):
    m = post(client, "/mappings", TABLE2_DISTANCE)
    assert m["cell"] == "default"
    r = client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": "x", "cell": "a/b"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "cell"
    r = client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": "y", "cell": "  "})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "cell"
    assert post(client, "/mappings", {**TABLE2_DISTANCE, "name": "z", "cell": " cell-3 "}
                )["cell"] == "cell-3"


def test_an_offset_reaches_every_mapping_of_the_cell_and_no_other(client):
    a = mapping(client, cell="A", name="Distance A", ref={"sensor1": S_REF})
    a2 = mapping(client, cell="A", name="Double A", ref={"sensor1": S_REF}, signal="2*sensor1",
                 noise_band=10.0)
    rot = mapping(client, cell="A", name="Rotation A", ref={"sensor1": 300.0, "sensor2": 300.0})
    b = mapping(client, cell="B", name="Distance B", ref={"sensor1": S_REF})
    # sensor 1 of cell A reads 4 counts high at the reference pose of Distance A: at once,
    # 8 σ of the reference's noise, so one reading is an outlier, two that agree a step
    first = reference_readings(client, "A", {"sensor1": [S_REF + 4.0] * NINE},
                               mapping=a["id"], note="rod held at p_ref")["sensors"][0]
    assert first["history"][0]["outlier"] and 0.0 < first["offset"] < 4.0
    out = reference_readings(client, "A", {"sensor1": [S_REF + 4.0] * NINE},
                             mapping=a["id"], note="rod held at p_ref")
    (s1,) = out["sensors"]
    assert s1["history"][0]["step"]
    assert (s1["cell"], s1["channel"], s1["baseline"]) == ("A", "sensor1", S_REF)
    assert s1["estimate"] == pytest.approx(4.0, abs=0.5)
    assert s1["offset"] == s1["estimate"] and s1["pending"] == 0.0
    assert sorted(s1["mappings"]) == sorted([a["id"], a2["id"], rot["id"]])
    off = s1["offset"]
    # Distance A: the reading of x = 0 plus the offset is x ≈ 0 again
    e = estimate(client, a, distance_signal(0.0) + off)
    assert e["offsets"] == {"sensor1": pytest.approx(off)} and e["offset_s"] == pytest.approx(off)
    assert e["reference_id"] == a["reference"]["id"]
    assert e["s"] == pytest.approx(0.0, abs=1e-9) and e["s_raw"] == pytest.approx(S_REF + off)
    # the coefficient carries it: 2*sensor1 moves by twice the offset
    assert estimate(client, a2, S_REF)["offset_s"] == pytest.approx(2 * off)
    loop = post(client, f"/mappings/{rot['id']}/loops",
                {"readings": {"sensor1": 300.0 + off, "sensor2": 300.0}})
    assert loop["offsets"] == {"sensor1": pytest.approx(off)}
    assert loop["steps"][0]["reading"] == pytest.approx(0.0, abs=1e-9) and loop["move"] is None
    # cell B: nothing leaks
    eb = estimate(client, b, S_REF + off)
    assert eb["offsets"] == {} and eb["offset_s"] == 0.0 and eb["s"] == pytest.approx(off)
    r = client.get(f"{API}/cells/B/sensors")
    assert r.status_code == 200 and r.json() == []
    # and the history of every reading mapping shows the applied change
    for m in (a, a2, rot):
        ev = client.get(f"{API}/mappings/{m['id']}/events",
                        params={"kind": "sensor.offset_applied"}).json()
        assert len(ev) == 2 and ev[-1]["data"]["offset"] == pytest.approx(off)
    assert client.get(f"{API}/mappings/{b['id']}/events",
                      params={"kind": "sensor.offset_applied"}).json() == []


def test_the_offset_is_relative_to_the_reference(client):
    a = mapping(client, cell="C", name="Distance C", ref={"sensor1": S_REF})
    for _ in range(3):
        reference_readings(client, "C", {"sensor1": [S_REF + 3.0] * NINE}, mapping=a["id"])
    off = sensors(client, "C")["sensor1"]["offset"]
    assert off == pytest.approx(3.0, abs=0.2)
    # recorded again now: the reading includes the offset, and the reference remembers it
    again = post(client, f"/mappings/{a['id']}/reference",
                 {"position": 0.0, "readings": {"sensor1": S_REF + off}})
    assert again["reference"]["offsets"] == {"sensor1": pytest.approx(off)}
    e = estimate(client, a, S_REF + off)
    assert e["offsets"] == {"sensor1": pytest.approx(0.0)} and e["s"] == pytest.approx(0.0)
    # a reference pose of the new reference still has offset `off`: nothing moves
    out = reference_readings(client, "C", {"sensor1": [S_REF + off] * NINE}, mapping=a["id"])
    assert out["sensors"][0]["offset"] == pytest.approx(off, abs=0.05)


def test_attempts_say_the_offsets_they_used(client):
    a = mapping(client, cell="D", name="Distance D", ref={"sensor1": S_REF})
    for _ in range(3):
        reference_readings(client, "D", {"sensor1": [S_REF + 2.0] * NINE}, mapping=a["id"])
    att = post(client, f"/mappings/{a['id']}/attempts",
               {"readings": {"sensor1": distance_signal(40.0) + 2.0}})
    assert set(att["offsets"]) == {"sensor1"} and att["reference_id"] == a["reference"]["id"]
    checked = post(client, f"/attempts/{att['id']}/check", {"right": False})
    assert checked["offsets"] == att["offsets"]
    found = post(client, f"/attempts/{att['id']}/position", {"position": 40.0})
    t = client.get(f"{API}/mappings/{a['id']}/tuples").json()[-1]
    assert found["tuple_id"] == t["id"]
    assert t["s"] == pytest.approx(distance_signal(40.0) - S_REF, abs=0.2)   # offset taken out


def test_a_step_beyond_the_bound_is_applied_up_to_it_and_the_rest_waits(client):
    a = mapping(client, cell="E", name="Distance E", ref={"sensor1": S_REF})
    rot = mapping(client, cell="E", name="Rotation E", ref={"sensor1": 300.0, "sensor2": 300.0})
    reference_readings(client, "E", {"sensor1": [S_REF] * NINE}, mapping=a["id"])
    cap = sensors(client, "E")["sensor1"]["max_step"]
    assert cap == pytest.approx(3 * 5.0)          # 3 bands of Distance (the smallest per unit)
    step = 40.0
    first = reference_readings(client, "E", {"sensor1": [S_REF + step] * NINE},
                               mapping=a["id"])["sensors"][0]
    assert first["history"][0]["outlier"] and not first["history"][0]["step"]
    assert abs(first["offset"]) < cap                    # a spike, perhaps: bounded
    out = reference_readings(client, "E", {"sensor1": [S_REF + step] * NINE},
                             mapping=a["id"])    # two outliers on one side: a step
    s1 = out["sensors"][0]
    assert s1["estimate"] == pytest.approx(step, abs=0.5) and s1["decided_offset"] == 0.0
    assert s1["offset"] == pytest.approx(cap) and s1["history"][0]["capped"]
    assert s1["history"][0]["step"] and s1["needs_operator"]
    for m in (a, rot):
        mm = client.get(f"{API}/mappings/{m['id']}").json()
        assert mm["drift"]["needs_operator"] and mm["drift"]["source"] == "sensor"
        assert mm["drift"]["proposal"]["source"] == "sensor"
        assert mm["drift"]["proposal"]["sensor_offset"] == pytest.approx(step, abs=0.5)
    # readings that confirm the step do not take it further by themselves: a person decides
    for _ in range(3):
        out = reference_readings(client, "E", {"sensor1": [S_REF + step] * NINE},
                                 mapping=a["id"])
        s1 = out["sensors"][0]
        assert s1["offset"] == pytest.approx(cap) and s1["needs_operator"]
        assert s1["history"][0]["capped"]
    assert estimate(client, a, S_REF + step)["offsets"] == {"sensor1": pytest.approx(cap)}
    for m in (a, rot):
        assert client.get(f"{API}/mappings/{m['id']}").json()["drift"]["needs_operator"]
    changes = [e["data"]["change"] for e in client.get(
        f"{API}/mappings/{a['id']}/events", params={"kind": "sensor.offset_applied"}).json()]
    assert max(abs(c) for c in changes) <= cap + 1e-9
    assert sum(changes) == pytest.approx(cap)
    # the sensor settles back within the bound (the bracket moved back): followed, no wait
    for _ in range(2):
        out = reference_readings(client, "E", {"sensor1": [S_REF + 10.0] * NINE},
                                 mapping=a["id"])
    s1 = out["sensors"][0]
    assert s1["offset"] == pytest.approx(10.0, abs=0.5) and not s1["needs_operator"]
    for m in (a, rot):
        assert client.get(f"{API}/mappings/{m['id']}").json()["drift"] is None
        (ep,) = client.get(f"{API}/mappings/{m['id']}/drift").json()
        assert ep["status"] == "resolved" and "came back within" in ep["resolution"]


def test_an_operator_applies_or_dismisses_a_sensor_proposal(client):
    a = mapping(client, cell="F", name="Distance F", ref={"sensor1": S_REF})
    rot = mapping(client, cell="F", name="Rotation F", ref={"sensor1": 300.0, "sensor2": 300.0})
    reference_readings(client, "F", {"sensor1": [S_REF] * NINE}, mapping=a["id"])
    for _ in range(2):
        reference_readings(client, "F", {"sensor1": [S_REF + 40.0] * NINE}, mapping=a["id"])
    ep = client.get(f"{API}/mappings/{rot['id']}").json()["drift"]
    applied = post(client, f"/drift/{ep['id']}/apply", {"reason": "bracket was knocked"})
    assert applied["status"] == "resolved" and not applied["needs_operator"]
    s1 = sensors(client, "F")["sensor1"]
    assert s1["offset"] == pytest.approx(40.0, abs=0.5) and s1["history"][0]["kind"] == "applied"
    assert s1["decided_offset"] == pytest.approx(s1["offset"])   # a person accepted it
    assert client.get(f"{API}/mappings/{a['id']}").json()["drift"] is None   # the sibling too
    # a second knock, dismissed: the tracker goes back to the applied offset
    for _ in range(2):
        reference_readings(client, "F", {"sensor1": [S_REF + 100.0] * NINE}, mapping=a["id"])
    knocked = sensors(client, "F")["sensor1"]
    assert knocked["offset"] == pytest.approx(s1["decided_offset"] + knocked["max_step"])
    ep = client.get(f"{API}/mappings/{a['id']}").json()["drift"]
    post(client, f"/drift/{ep['id']}/dismiss", {"reason": "the rod was not in the cup"})
    s1 = sensors(client, "F")["sensor1"]
    assert s1["estimate"] == pytest.approx(s1["offset"]) and s1["pending"] == 0.0
    assert s1["history"][0]["kind"] == "dismissed"
    assert client.get(f"{API}/mappings/{rot['id']}").json()["drift"] is None


def test_reset_and_undo(client):
    a = mapping(client, cell="G", name="Distance G", ref={"sensor1": S_REF})
    for _ in range(3):
        reference_readings(client, "G", {"sensor1": [S_REF + 6.0] * NINE}, mapping=a["id"])
    before = sensors(client, "G")["sensor1"]
    r = post(client, "/cells/G/sensors/sensor1/reset", {"reason": "new sensor fitted"})
    assert r["offset"] == 0.0 and r["estimate"] == 0.0 and r["history"][0]["kind"] == "reset"
    assert r["decided_offset"] == 0.0
    r = post(client, "/cells/G/sensors/sensor1/reset", {"offset": 4.0, "reason": "measured"})
    assert r["offset"] == r["decided_offset"] == 4.0
    post(client, "/cells/G/sensors/sensor1/reset/undo", {})
    assert estimate(client, a, S_REF)["offsets"] == {"sensor1": 0.0}
    u = post(client, "/cells/G/sensors/sensor1/reset/undo", {})
    assert u["offset"] == pytest.approx(before["offset"])
    assert u["decided_offset"] == before["decided_offset"] == 0.0
    assert u["estimate"] == pytest.approx(before["estimate"])
    assert u["history"][0]["kind"] == "undo"
    assert client.post(f"{API}/cells/G/sensors/sensor1/reset/undo", json={}).status_code == 409
    kinds = [e["kind"] for e in client.get(f"{API}/mappings/{a['id']}/events").json()]
    assert "sensor.reset" in kinds and "sensor.reset_undone" in kinds
    assert client.post(f"{API}/cells/G/sensors/sensor9/reset", json={}).status_code == 404


def test_without_a_mapping_the_first_reading_is_the_baseline(client):
    a = mapping(client, cell="H", name="Distance H", ref={"sensor1": S_REF})
    out = reference_readings(client, "H", {"sensor1": 420.0})
    assert out["sensors"][0]["baseline"] == 420.0 and out["sensors"][0]["offset"] == 0.0
    out = reference_readings(client, "H", {"sensor1": [423.0] * NINE})
    assert 0.0 < out["sensors"][0]["offset"] <= 3.0 + 1e-9
    assert estimate(client, a, S_REF)["offsets"]["sensor1"] == out["sensors"][0]["offset"]


def test_the_pose_term_from_x_uncertainty(client):
    a = mapping(client, cell="P", name="Distance P", ref={"sensor1": S_REF})
    out = reference_readings(client, "P", {"sensor1": [S_REF + 1.0] * NINE}, mapping=a["id"],
                             x_uncertainty=10.0)
    h = out["sensors"][0]["history"][0]
    # the initial line's slope is 1 count/mm: ±10 mm uniform is 100/3 counts² on top
    assert h["variance"] == pytest.approx(0.5 ** 2 / NINE + 100.0 / 3.0)
    out = reference_readings(client, "P", {"sensor1": [S_REF + 1.0] * NINE}, mapping=a["id"],
                             pose_sigma={"sensor1": 2.0})
    assert out["sensors"][0]["history"][0]["variance"] == pytest.approx(0.5 ** 2 / NINE + 4.0)


def test_bad_input_is_a_422_naming_the_field_and_writes_nothing(client):
    a = mapping(client, cell="Q", name="Distance Q", ref={"sensor1": S_REF})
    rot = mapping(client, cell="Q", name="Rotation Q", ref={"sensor1": 300.0, "sensor2": 300.0})
    other = mapping(client, cell="R", name="Distance R", ref={"sensor1": S_REF})

    def bad(body, field, cell="Q"):
        r = client.post(f"{API}/cells/{cell}/reference-readings", json=body)
        assert r.status_code == 422, r.text
        assert r.json()["errors"][0]["field"] == field, r.json()

    bad({"readings": {"bad-name": 1.0}}, "readings.bad-name")
    bad({"readings": {"sensor1": []}}, "readings.sensor1")
    bad({"readings": {"sensor1": "1"}}, "readings.sensor1")
    bad({"readings": {"sensor1": 1.0}, "mapping": 10**9}, "mapping")
    bad({"readings": {"sensor1": 1.0}, "mapping": other["id"]}, "mapping")
    bad({"readings": {"sensor1": 1.0}, "x_uncertainty": 5.0}, "x_uncertainty")
    bad({"readings": {"sensor1": 1.0}, "pose_sigma": {"sensor2": 1.0}}, "pose_sigma.sensor2")
    bad({"readings": {"sensor1": 1.0}, "pose_sigma": {"sensor1": -1.0}}, "pose_sigma.sensor1")
    bad({"readings": {"sensor1": 1.0}, "extra": 1}, "extra")
    bad({"readings": {"sensor1": 1.0}, "measured_at": "2026-12-21T10:00:00"}, "measured_at")
    bad({"readings": {"sensor1": 1.0}, "measured_at": "3026-01-01T00:00:00Z"}, "measured_at")
    # the Rotation mapping reads two channels: its slope does not say how the pose moves one
    bad({"readings": {"sensor1": 300.0}, "mapping": rot["id"], "x_uncertainty": 1.0},
        "x_uncertainty")
    # sensor 3 is not in Distance's reference: refused, and sensor 1 (fine) not written either
    bad({"readings": {"sensor1": S_REF, "sensor3": 5.0}, "mapping": a["id"]},
        "readings.sensor3")
    assert client.get(f"{API}/cells/Q/sensors").json() == []
    assert client.get(f"{API}/cells/nowhere/sensors").status_code == 404
    assert client.get(f"{API}/cells/Q/sensors", params={"history": -1}).status_code == 422


def test_a_mapping_moved_to_another_cell_takes_its_offsets_from_then_on(client):
    a = mapping(client, cell="S", name="Distance S", ref={"sensor1": S_REF})
    b = mapping(client, cell="T", name="Distance T", ref={"sensor1": S_REF})
    for _ in range(3):
        reference_readings(client, "T", {"sensor1": [S_REF + 5.0] * NINE}, mapping=b["id"])
    moved = client.patch(f"{API}/mappings/{a['id']}", json={"cell": "T"}).json()
    assert moved["cell"] == "T" and moved["reference"]["id"] != a["reference"]["id"]
    assert moved["reference"]["s_ref"] == a["reference"]["s_ref"]
    e = estimate(client, a, S_REF)
    assert e["offsets"] == {"sensor1": pytest.approx(0.0)}     # only later changes apply
    reference_readings(client, "T", {"sensor1": [S_REF + 8.0] * NINE}, mapping=b["id"])
    later = estimate(client, a, S_REF)["offsets"]["sensor1"]
    assert later > 0.0


def test_a_waiting_proposal_from_residuals_gives_way_to_the_sensor_that_explains_it(client):
    from tests.api.test_drift import learn, make_distance

    m = make_distance(client, name="Residual D")
    learn(client, m, 40, seed=1)
    learn(client, m, 12, offset=20.0, seed=2)      # 4 bands: more than auto applies itself
    ep = client.get(f"{API}/mappings/{m['id']}").json()["drift"]
    assert ep["needs_operator"] and ep["proposal"]["source"] == "residuals"
    for _ in range(3):
        reference_readings(client, "default", {"sensor1": [S_REF + 20.0] * NINE},
                           mapping=m["id"])
    (after,) = [e for e in client.get(f"{API}/mappings/{m['id']}/drift").json()
                if e["id"] == ep["id"]]
    assert any(a["action"] == "withdrawn" for a in after["actions"])
    # what is left for the operator is the sensor's offset: 4 bands, more than ChangeCal
    # applies by itself (3), so 3 are applied to every mapping that reads it and 1 waits
    assert after["needs_operator"] and after["proposal"]["source"] == "sensor"
    assert after["proposal"]["sensor_offset"] == pytest.approx(20.0, abs=0.5)
    assert sensors(client, "default")["sensor1"]["offset"] == pytest.approx(3 * 5.0)
    # and what is estimated now has the offset taken out
    e = estimate(client, m, distance_signal(50.0) + 20.0)
    assert e["x_est"] == pytest.approx(50.0, abs=8.0)


def test_the_random_walk_runs_on_the_controllers_clock(client):
    """``measured_at``: the same two readings taken 1 s and 2 h apart by the controller's clock
    (a simulated cell sends its simulated time): after 2 h the offset is less certain, so the
    second reading moves it further, whatever the time between the requests."""
    from datetime import UTC, datetime, timedelta

    moved = {}
    start = datetime.now(UTC) - timedelta(days=1)
    for cell, gap in (("T1", 1.0), ("T2", 7200.0)):
        a = mapping(client, cell=cell, name=f"Distance {cell}", ref={"sensor1": S_REF})
        for i, at in enumerate((start, start + timedelta(seconds=gap))):
            out = reference_readings(client, cell, {"sensor1": [S_REF + 4.0 * i] * NINE},
                                     mapping=a["id"], measured_at=at.isoformat())
        moved[cell] = out["sensors"][0]["estimate"]
    assert 0.0 < moved["T1"] < moved["T2"] <= 4.0 + 1e-9, moved
    # a reading dated before the sensor's last update counts as at that update: no walk back
    before = sensors(client, "T2")["sensor1"]["sigma"]
    a2 = client.get(f"{API}/mappings", params={"name": "Distance T2"}).json()[0]
    reference_readings(client, "T2", {"sensor1": [S_REF + 4.0] * NINE}, mapping=a2["id"],
                       measured_at=start.isoformat())
    assert sensors(client, "T2")["sensor1"]["sigma"] <= before
