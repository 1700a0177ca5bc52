"""The server-sent event stream shows changes as they are written."""

from __future__ import annotations

import json
import threading

import httpx

from tests.api.conftest import API
from tests.conftest import TABLE2_DISTANCE


def read_events(url: str, out: list[dict], stop_after: int, ready: threading.Event) -> None:
    with httpx.Client(timeout=httpx.Timeout(10.0, read=10.0)) as c:
        with c.stream("GET", url) as r:
            assert r.headers["content-type"].startswith("text/event-stream")
            ready.set()
            current: dict = {}
            for line in r.iter_lines():
                if line.startswith("id: "):
                    current["id"] = int(line[4:])
                elif line.startswith("event: "):
                    current["event"] = line[7:]
                elif line.startswith("data: "):
                    current["data"] = json.loads(line[6:])
                elif line == "" and "id" in current:
                    out.append(current)
                    current = {}
                    if len(out) >= stop_after:
                        return


def test_stream_delivers_changes_in_order_and_resumes(live_server):
    got: list[dict] = []
    ready = threading.Event()
    reader = threading.Thread(target=read_events,
                              args=(f"{live_server.url}{API}/events/stream", got, 3, ready))
    reader.start()
    assert ready.wait(10)
    with httpx.Client(base_url=live_server.url + API) as c:
        m = c.post("/mappings", json=TABLE2_DISTANCE).json()
        c.post(f"/mappings/{m['id']}/reference",
               json={"position": 0.0, "readings": {"sensor1": 400.0}})
        c.post(f"/mappings/{m['id']}/tuples", json={"x": 10.0, "s": -5.0})
    reader.join(15)
    assert [e["event"] for e in got] == ["mapping.created", "reference.recorded", "tuple.imported"]
    assert got[0]["data"]["mapping_id"] == m["id"]
    # a client that reconnects with Last-Event-ID gets what it missed
    again: list[dict] = []
    ready2 = threading.Event()
    t = threading.Thread(target=read_events, args=(
        f"{live_server.url}{API}/events/stream?after={got[0]['id']}", again, 2, ready2))
    t.start()
    t.join(15)
    assert [e["id"] for e in again] == [got[1]["id"], got[2]["id"]]


def test_a_stream_of_an_unknown_mapping_is_a_404_before_it_starts(live_server):
    r = httpx.get(f"{live_server.url}{API}/events/stream?mapping_id=999999", timeout=10)
    assert r.status_code == 404
    assert r.headers["content-type"].startswith("application/json")
    assert r.json()["errors"][0]["field"] == "mapping_id"


def test_a_stream_of_one_mapping_sees_only_that_mapping(live_server):
    with httpx.Client(base_url=live_server.url + API) as c:
        a = c.post("/mappings", json=TABLE2_DISTANCE).json()
        b = c.post("/mappings", json={**TABLE2_DISTANCE, "name": "Other"}).json()
    got: list[dict] = []
    ready = threading.Event()
    reader = threading.Thread(target=read_events, args=(
        f"{live_server.url}{API}/events/stream?mapping_id={b['id']}", got, 1, ready))
    reader.start()
    assert ready.wait(10)
    with httpx.Client(base_url=live_server.url + API) as c:
        c.post(f"/mappings/{a['id']}/tuples", json={"x": 10.0, "s": -5.0})
        c.post(f"/mappings/{b['id']}/tuples", json={"x": 20.0, "s": -9.0})
    reader.join(15)
    assert [(e["event"], e["data"]["mapping_id"]) for e in got] == [("tuple.imported", b["id"])]
