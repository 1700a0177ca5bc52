"""Tuples: import seeds, list and filter, discard and restore, the function at any time."""

from __future__ import annotations

import time
from datetime import UTC, datetime

import pytest

from tests.api.conftest import API, S_REF, distance_signal, post

SEEDS = [(-200.0, -60.0), (-100.0, -35.0), (50.0, 20.0), (150.0, 50.0)]


def seed(client, mapping, pairs=SEEDS):
    return post(client, f"/mappings/{mapping['id']}/tuples/import",
                {"tuples": [{"x": x, "s": s, "note": "datasheet"} for x, s in pairs]})


def test_import_and_list(client, distance):
    out = seed(client, distance)
    assert out["imported"] == 4 and {t["source"] for t in out["tuples"]} == {"seed"}
    listed = client.get(f"{API}/mappings/{distance['id']}/tuples").json()
    assert [(t["x"], t["s"]) for t in listed] == SEEDS
    assert client.get(f"{API}/mappings/{distance['id']}/tuples",
                      params={"source": "search"}).json() == []
    r = client.get(f"{API}/mappings/{distance['id']}/tuples", params={"source": "nonsense"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "query.source"


def test_import_is_all_or_nothing_with_errors_per_row(client, distance):
    body = {"tuples": [{"x": 1.0, "s": 2.0}, {"x": 999.0, "s": 1.0}, {"x": 3.0}]}
    r = client.post(f"{API}/mappings/{distance['id']}/tuples/import", json=body)
    assert r.status_code == 422
    assert [e["field"] for e in r.json()["errors"]] == ["tuples.1.x", "tuples.2.s"]
    assert client.get(f"{API}/mappings/{distance['id']}/tuples").json() == []
    r = client.post(f"{API}/mappings/{distance['id']}/tuples/import",
                    json={"tuples": [{"x": 1.0, "s": "2"}]})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "tuples.0.s"


def test_dry_run_writes_nothing(client, distance):
    out = post(client, f"/mappings/{distance['id']}/tuples/import",
               {"tuples": [{"x": 10.0, "s": 4.0}], "dry_run": True})
    assert out["dry_run"] and out["imported"] == 0 and out["tuples"] == []
    assert out["preview"] == [{"x": 10.0, "s": 4.0, "x_uncertainty": 0.0, "note": "",
                              "already_stored": False}]
    assert client.get(f"{API}/mappings/{distance['id']}/tuples").json() == []


def test_add_by_hand_from_raw_readings(client, distance):
    t = post(client, f"/mappings/{distance['id']}/tuples",
              {"x": 80.0, "readings": {"sensor1": distance_signal(80.0)}})
    assert t["s"] == pytest.approx(distance_signal(80.0) - S_REF) and t["source"] == "seed"


def test_discard_and_restore_change_the_function(client, distance):
    seed(client, distance)
    tuples = client.get(f"{API}/mappings/{distance['id']}/tuples").json()
    before = client.get(f"{API}/mappings/{distance['id']}/function").json()
    t = post(client, f"/tuples/{tuples[3]['id']}/discard", {"reason": "bumped sensor"})
    assert t["active"] is False and t["discard_reason"] == "bumped sensor"
    assert client.post(f"{API}/tuples/{t['id']}/discard", json={}).status_code == 409
    after = client.get(f"{API}/mappings/{distance['id']}/function").json()
    assert after["tuples_used"] == 3 and after["knots"] != before["knots"]
    active = client.get(f"{API}/mappings/{distance['id']}/tuples", params={"active": True}).json()
    assert len(active) == 3
    post(client, f"/tuples/{t['id']}/restore")
    again = client.get(f"{API}/mappings/{distance['id']}/function").json()
    assert again["knots"] == before["knots"]


def test_function_as_it_stood_at_any_time(client, distance):
    post(client, f"/mappings/{distance['id']}/tuples", {"x": 100.0, "s": 40.0})
    time.sleep(0.02)
    t1 = datetime.now(UTC)
    time.sleep(0.02)
    later = post(client, f"/mappings/{distance['id']}/tuples", {"x": -100.0, "s": -30.0})
    post(client, f"/tuples/{later['id']}/discard")
    then = client.get(f"{API}/mappings/{distance['id']}/function",
                      params={"at": t1.isoformat()}).json()
    assert then["tuples_used"] == 1 and then["knots"]["x"] == [0.0, 100.0]
    now = client.get(f"{API}/mappings/{distance['id']}/function").json()
    assert now["tuples_used"] == 1
    # just after the second tuple was added (and before its discard) both were active
    added = client.get(f"{API}/mappings/{distance['id']}/events",
                       params={"kind": "tuple.imported"}).json()[-1]
    mid = client.get(f"{API}/mappings/{distance['id']}/function",
                     params={"at": added["at"]}).json()
    assert mid["tuples_used"] == 2
    r = client.get(f"{API}/mappings/{distance['id']}/function",
                   params={"at": "2000-01-01T00:00:00Z"})
    assert r.status_code == 404


def test_function_curve_is_monotone_and_finite(client, distance):
    seed(client, distance, [(-100.0, 20.0), (-50.0, 25.0), (50.0, -10.0), (60.0, 5.0)])
    f = client.get(f"{API}/mappings/{distance['id']}/function", params={"points": 50}).json()
    xs = f["inverse"]["x"]
    assert len(xs) == 50 and all(-240.0 <= x <= 240.0 for x in xs)
    assert all(b <= a for a, b in zip(xs, xs[1:], strict=False)) or all(
        b >= a for a, b in zip(xs, xs[1:], strict=False))
