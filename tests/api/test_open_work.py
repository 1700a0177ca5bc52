"""What a running corrective loop or an open attempt started with must hold until it ends: a
change of the mapping's signal or cell, or its deletion, ends them with a reason (issue 12)."""

from __future__ import annotations

import pytest

from tests.api.conftest import API, distance_signal, post, rotation_signal


def loop_readings(angle_left: float) -> dict:
    return {"readings": {"sensor1": 300.0 + rotation_signal(angle_left), "sensor2": 300.0}}


def test_a_signal_change_ends_a_running_loop_with_a_reason(client, rotation):
    loop = post(client, f"/mappings/{rotation['id']}/loops", loop_readings(8.0))
    assert loop["status"] == "running"
    r = client.patch(f"{API}/mappings/{rotation['id']}", json={"signal": "sensor2 - sensor1"})
    assert r.status_code == 200, r.text
    now = client.get(f"{API}/loops/{loop['id']}").json()
    assert now["status"] == "aborted" and now["reason"] == "signal_changed"
    assert "signal" in now["message"] and now["move"] is None
    # the robot's next reading is refused: no step mixes the new signal with the old s_ref
    r = client.post(f"{API}/loops/{loop['id']}/readings",
                    json={**loop_readings(8.0 - loop["move"]), "after_move": 1})
    assert r.status_code == 409 and "signal_changed" in r.json()["detail"]
    assert client.get(f"{API}/mappings/{rotation['id']}/tuples").json() == []
    ev = client.get(f"{API}/mappings/{rotation['id']}/events",
                    params={"kind": "mapping.updated"}).json()[-1]
    assert ev["data"]["loops_ended"] == [loop["id"]]


def test_a_change_that_leaves_the_signal_keeps_the_loop(client, rotation):
    loop = post(client, f"/mappings/{rotation['id']}/loops", loop_readings(8.0))
    post_ok = client.patch(f"{API}/mappings/{rotation['id']}", json={"description": "cup 2"})
    assert post_ok.status_code == 200
    r = client.patch(f"{API}/mappings/{rotation['id']}", json={"signal": "sensor1 - sensor2"})
    assert r.status_code == 200          # the same text: nothing changed
    assert client.get(f"{API}/loops/{loop['id']}").json()["status"] == "running"


def test_a_signal_change_cancels_open_attempts_and_their_guidance(client, distance):
    a = post(client, f"/mappings/{distance['id']}/attempts",
             {"readings": {"sensor1": distance_signal(-80.0)}})
    a = post(client, f"/attempts/{a['id']}/check", {"right": False, "guidance": "manual"})
    assert [p["attempt_id"] for p in client.get(f"{API}/guidance").json()] == [a["id"]]
    r = client.patch(f"{API}/mappings/{distance['id']}", json={"signal": "2 * sensor1"})
    assert r.status_code == 200, r.text
    now = client.get(f"{API}/attempts/{a['id']}").json()
    assert now["state"] == "cancelled" and "signal" in now["reason"]
    assert client.get(f"{API}/guidance").json() == []
    assert now["steps"][0]["status"] == "cancelled"
    r = client.post(f"{API}/attempts/{a['id']}/position", json={"position": 20.0})
    assert r.status_code == 409
    assert client.get(f"{API}/mappings/{distance['id']}/tuples").json() == []


def test_deleting_a_mapping_ends_its_loops_and_attempts_and_reads_say_410(client, rotation,
                                                                         distance):
    loop = post(client, f"/mappings/{rotation['id']}/loops", loop_readings(8.0))
    a = post(client, f"/mappings/{distance['id']}/attempts",
             {"readings": {"sensor1": distance_signal(-80.0)}})
    a = post(client, f"/attempts/{a['id']}/check", {"right": False, "guidance": "manual"})
    other = post(client, f"/mappings/{distance['id']}/attempts",
                 {"readings": {"sensor1": distance_signal(30.0)}})
    assert client.delete(f"{API}/mappings/{distance['id']}").status_code == 200
    # the deleted mapping's attempts ended and left the guidance queue; the other mapping's
    # loop runs on
    assert client.get(f"{API}/guidance").json() == []
    for att in (a, other):
        now = client.get(f"{API}/attempts/{att['id']}").json()
        assert now["state"] == "cancelled" and "deleted" in now["reason"]
    assert client.get(f"{API}/loops/{loop['id']}").json()["status"] == "running"
    r = client.post(f"{API}/attempts/{other['id']}/check", json={"right": True})
    assert r.status_code == 409
    # reads and writes of the mapping say it is gone, and since when
    for method, path, body in [
        ("GET", "", None), ("PATCH", "", {"description": "x"}),
        ("POST", "/estimate", {"readings": {"sensor1": 400.0}}),
        ("POST", "/attempts", {"readings": {"sensor1": 400.0}}),
        ("POST", "/reference", {"position": 100.0, "readings": {"sensor1": 400.0}}),
        ("DELETE", "", None),
    ]:
        r = client.request(method, f"{API}/mappings/{distance['id']}{path}", json=body)
        assert r.status_code == 410, (method, path, r.text)
        assert r.json()["deleted_at"] and r.json()["errors"][0]["field"] == "mapping_id"
    # its history stays readable
    assert client.get(f"{API}/mappings/{distance['id']}/attempts").status_code == 200
    ev = client.get(f"{API}/mappings/{distance['id']}/events",
                    params={"kind": "mapping.deleted"}).json()[-1]
    assert sorted(ev["data"]["attempts_cancelled"]) == sorted([a["id"], other["id"]])


def test_deleting_a_mapping_ends_its_running_loop(client, rotation):
    loop = post(client, f"/mappings/{rotation['id']}/loops", loop_readings(8.0))
    assert client.delete(f"{API}/mappings/{rotation['id']}").status_code == 200
    now = client.get(f"{API}/loops/{loop['id']}").json()
    assert now["status"] == "aborted" and now["reason"] == "mapping_deleted"
    r = client.post(f"{API}/loops/{loop['id']}/readings",
                    json={**loop_readings(8.0 - loop["move"]), "after_move": 1})
    assert r.status_code == 409
    assert client.get(f"{API}/mappings/{rotation['id']}/tuples").json() == []


def test_a_new_reference_does_not_change_a_running_loops_signal(client, rotation):
    """A loop pins the reference it started with: recording another (s_ref 12 counts away) while
    it runs changes nothing of its steps; the loop's tuples stay relative to its reference."""
    loop = post(client, f"/mappings/{rotation['id']}/loops", loop_readings(8.0))
    body = {**loop_readings(8.0 - loop["move"]), "after_move": 1}
    post(client, f"/mappings/{rotation['id']}/reference",
         {"position": 0.0, "readings": {"sensor1": 312.0, "sensor2": 300.0}})
    step = post(client, f"/loops/{loop['id']}/readings", body)
    assert step["status"] in ("running", "aligned")
    # relative to the loop's own s_ref (0), not to the new one (12): 12 counts would show
    assert step["steps"][-1]["reading"] == pytest.approx(rotation_signal(8.0 - loop["move"]),
                                                         abs=1e-9)
    assert step["reference_id"] == loop["reference_id"] != client.get(
        f"{API}/mappings/{rotation['id']}").json()["reference"]["id"]
