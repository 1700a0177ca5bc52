"""Messages a person reads say each thing once (issue 13, point 8)."""

from __future__ import annotations

from tests.api.conftest import API, distance_signal, post


def test_a_seed_tuple_outside_the_range_is_named_once_in_task_units(client, distance):
    r = client.post(f"{API}/mappings/{distance['id']}/tuples/import",
                    json={"tuples": [{"x": 300.0, "s": -5.0}]})
    assert r.status_code == 422
    err = r.json()["errors"][0]
    assert err["field"] == "tuples.0.x"
    assert err["message"] == "300 mm lies outside the mapping's range, -240 to 240 mm"


def test_a_rejection_without_a_reason_does_not_repeat_who_rejected(client, distance):
    a = post(client, f"/mappings/{distance['id']}/attempts",
             {"readings": {"sensor1": distance_signal(30.0)}})
    post(client, f"/attempts/{a['id']}/check", {"right": False, "guidance": "search"})
    a = post(client, f"/attempts/{a['id']}/reject")
    assert a["state"] == "rejected" and a["reason"] == "no reason given"


def test_a_dry_run_marks_rows_stored_already(client, distance):
    post(client, f"/mappings/{distance['id']}/tuples/import",
         {"tuples": [{"x": 10.0, "s": -5.0}]})
    r = post(client, f"/mappings/{distance['id']}/tuples/import",
             {"tuples": [{"x": 10.0, "s": -5.0}, {"x": 20.0, "s": -9.0}], "dry_run": True})
    assert [p["already_stored"] for p in r["preview"]] == [True, False]
