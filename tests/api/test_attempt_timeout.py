"""Unfinished attempts expire (attempt_timeout_hours) and leave the guidance queue; the queue
comes a page at a time (issue 12, Low)."""

from __future__ import annotations

import time
from datetime import timedelta

from fastapi.testclient import TestClient

from changecal.main import create_app
from changecal.models import utcnow
from tests.api.conftest import API, S_REF, distance_signal, post
from tests.conftest import TABLE2_DISTANCE


def waiting_for_guidance(client, mapping, x: float) -> dict:
    a = post(client, f"/mappings/{mapping['id']}/attempts",
             {"readings": {"sensor1": distance_signal(x)}})
    return post(client, f"/attempts/{a['id']}/check", {"right": False, "guidance": "manual"})


def test_an_attempt_without_a_step_for_the_timeout_is_cancelled(client, distance):
    old = waiting_for_guidance(client, distance, -80.0)
    svc = client.app.state.service
    assert svc.expire_attempts(now=utcnow() + timedelta(hours=11)) == []   # not yet (12 h)
    fresh_at = utcnow() + timedelta(hours=12, minutes=1)
    assert svc.expire_attempts(now=fresh_at) == [old["id"]]
    now = client.get(f"{API}/attempts/{old['id']}").json()
    assert now["state"] == "cancelled" and "timed out" in now["reason"]
    assert client.get(f"{API}/guidance").json() == []
    ev = client.get(f"{API}/mappings/{distance['id']}/events",
                    params={"kind": "attempt.cancelled"}).json()[-1]
    assert ev["actor"] == "changecal" and ev["data"]["timed_out"] is True
    assert client.post(f"{API}/attempts/{old['id']}/confirm", json={}).status_code == 409
    assert svc.expire_attempts(now=fresh_at) == []                         # once


def test_the_service_expires_attempts_by_itself(settings):
    short = settings.model_copy(update={"attempt_timeout_hours": 0.3 / 3600})  # 0.3 s
    with TestClient(create_app(short), raise_server_exceptions=False) as c:
        m = post(c, "/mappings", TABLE2_DISTANCE)
        m = post(c, f"/mappings/{m['id']}/reference",
                 {"position": 100.0, "readings": {"sensor1": S_REF}})
        a = waiting_for_guidance(c, m, -80.0)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if c.get(f"{API}/attempts/{a['id']}").json()["state"] == "cancelled":
                break
            time.sleep(0.1)
        assert c.get(f"{API}/attempts/{a['id']}").json()["state"] == "cancelled"
        assert c.get(f"{API}/guidance").json() == []


def test_the_guidance_queue_pages(client, distance):
    ids = [waiting_for_guidance(client, distance, x)["id"] for x in (-80.0, -60.0, 70.0)]
    page = client.get(f"{API}/guidance", params={"limit": 2}).json()
    assert [p["attempt_id"] for p in page] == ids[:2]
    rest = client.get(f"{API}/guidance", params={"limit": 2, "offset": 2}).json()
    assert [p["attempt_id"] for p in rest] == ids[2:]
    r = client.get(f"{API}/guidance", params={"limit": 0})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "query.limit"
