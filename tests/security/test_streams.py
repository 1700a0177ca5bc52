"""Event streams (issue 12): a revoked token's open stream ends, streams are capped per
credential and in total, one poller serves every stream, and the API tokens' events (names and
roles) reach admins only — in the stream and in the event lists."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import httpx
import pytest

from changecal.config import Settings
from tests.conftest import TABLE2_DISTANCE, LiveServer, make_tokens, ok

API = "/api/v1"


class Reader:
    """An event stream read in a thread: the events, the comments, and whether it ended."""

    def __init__(self, url: str, headers: dict[str, str] | None = None) -> None:
        self.url, self.headers = url, headers or {}
        self.events: list[dict] = []
        self.comments: list[str] = []
        self.status: int | None = None
        self.ended = threading.Event()
        self.connected = threading.Event()
        self.stop = threading.Event()
        self.client = httpx.Client(timeout=httpx.Timeout(10.0, read=30.0))
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def close(self) -> None:
        """Stop reading and drop the connection (the server sees the disconnect)."""
        self.stop.set()
        self.thread.join(5)  # the next heartbeat wakes the reader
        self.client.close()

    def _run(self) -> None:
        try:
            with self.client.stream("GET", self.url, headers=self.headers) as r:
                self.status = r.status_code
                self.connected.set()
                if r.status_code != 200:
                    return
                current: dict = {}
                for line in r.iter_lines():
                    if self.stop.is_set():
                        return
                    if line.startswith(":"):
                        self.comments.append(line[1:].strip())
                    elif line.startswith("event: "):
                        current["event"] = line[7:]
                    elif line.startswith("data: "):
                        current["data"] = json.loads(line[6:])
                    elif line == "" and current:
                        self.events.append(current)
                        current = {}
        except httpx.HTTPError:
            if not self.stop.is_set():
                raise
        finally:
            self.connected.set()
            self.ended.set()

    def wait_for(self, predicate, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.05)
        return False


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@contextmanager
def server(settings: Settings, **update) -> Iterator[tuple[LiveServer, dict[str, str]]]:
    # heartbeats every 0.2 s: a reader told to stop sees a line soon, and the server a disconnect
    settings = settings.model_copy(update={"auth": "required", "sse_heartbeat_seconds": 0.2,
                                           **update})
    tokens = make_tokens(settings, ("viewer", "controller", "admin"))
    with LiveServer(settings) as live:
        yield live, tokens


def hub_of(live: LiveServer):
    hubs = list(live.server.config.app.state.event_hubs.values())
    assert len(hubs) == 1
    return hubs[0]


def test_a_revoked_tokens_open_stream_ends_and_cannot_reconnect(default_settings):
    with server(default_settings) as (live, tokens):
        viewer = Reader(f"{live.url}{API}/events/stream", bearer(tokens["viewer"]))
        admin = Reader(f"{live.url}{API}/events/stream", bearer(tokens["admin"]))
        assert viewer.connected.wait(10) and viewer.status == 200
        assert admin.connected.wait(10) and admin.status == 200
        with httpx.Client(base_url=live.url + API, headers=bearer(tokens["admin"])) as c:
            listed = ok(c.get("/tokens"))
            viewer_id = next(t["id"] for t in listed if t["role"] == "viewer")
            ok(c.delete(f"/tokens/{viewer_id}"))
            assert viewer.ended.wait(10), "the revoked token's stream stays open"
            assert any("revoked" in line for line in viewer.comments)
            # what is written after the revocation reaches the admin's stream, not the viewer's
            ok(c.post("/mappings", json=TABLE2_DISTANCE))
            assert admin.wait_for(lambda: any(e["event"] == "mapping.created"
                                              for e in admin.events))
            assert not any(e["event"] == "mapping.created" for e in viewer.events)
            assert not admin.ended.is_set()
        again = httpx.get(f"{live.url}{API}/events/stream", headers=bearer(tokens["viewer"]))
        assert again.status_code == 401
        admin.close()


def test_streams_are_capped_per_credential_and_in_total(default_settings):
    with server(default_settings, sse_max_streams_per_credential=2, sse_max_streams=3) \
            as (live, tokens):
        url = f"{live.url}{API}/events/stream"
        first = [Reader(url, bearer(tokens["viewer"])) for _ in range(2)]
        assert all(r.connected.wait(10) and r.status == 200 for r in first)
        r = httpx.get(url, headers=bearer(tokens["viewer"]))
        assert r.status_code == 429 and r.headers["Retry-After"]
        assert r.json()["errors"][0]["field"] == "stream"
        assert "2 event streams" in r.json()["detail"]
        # another credential still gets one, up to the total
        other = Reader(url, bearer(tokens["controller"]))
        assert other.connected.wait(10) and other.status == 200
        r = httpx.get(url, headers=bearer(tokens["admin"]))
        assert r.status_code == 429 and "the service has 3" in r.json()["detail"]
        # a stream that closes frees its place
        hub = hub_of(live)
        first[0].close()
        assert first[0].ended.wait(10)
        assert Reader.wait_for(first[0], lambda: hub.streams == 2)
        again = Reader(url, bearer(tokens["viewer"]))
        assert again.connected.wait(10) and again.status == 200
        for rd in (first[1], other, again):
            rd.close()


def test_one_poller_serves_every_stream(default_settings):
    """Twenty open streams cost one read of the event log per poll, not twenty."""
    with server(default_settings, sse_poll_seconds=0.1) as (live, tokens):
        url = f"{live.url}{API}/events/stream"
        readers = [Reader(url, bearer(tokens["viewer"])) for _ in range(12)] + \
                  [Reader(url, bearer(tokens["controller"])) for _ in range(8)]
        assert all(r.connected.wait(10) and r.status == 200 for r in readers)
        hub = hub_of(live)
        assert Reader.wait_for(readers[0], lambda: hub.streams == 20)
        before, t0 = hub.polls, time.monotonic()
        time.sleep(2.0)
        polls, elapsed = hub.polls - before, time.monotonic() - t0
        assert polls <= elapsed / 0.1 + 3, polls     # one poller at 10 Hz, not 20 of them
        assert polls >= 5                            # and it does poll (other processes' writes)
        with httpx.Client(base_url=live.url + API, headers=bearer(tokens["admin"])) as c:
            m = ok(c.post("/mappings", json=TABLE2_DISTANCE))
        for r in readers:
            assert r.wait_for(lambda r=r: any(e["event"] == "mapping.created" for e in r.events))
            assert [e["data"]["mapping_id"] for e in r.events
                    if e["event"] == "mapping.created"] == [m["id"]]
            r.close()


@pytest.mark.parametrize("role", ["viewer", "controller"])
def test_token_events_reach_admins_only(default_settings, role):
    with server(default_settings) as (live, tokens):
        url = f"{live.url}{API}/events/stream?after=0"
        low = Reader(url, bearer(tokens[role]))
        admin = Reader(url, bearer(tokens["admin"]))
        with httpx.Client(base_url=live.url + API, headers=bearer(tokens["admin"])) as c:
            made = ok(c.post("/tokens", json={"name": "line 3 PLC", "role": "controller"}))
            ok(c.post("/mappings", json=TABLE2_DISTANCE))
            assert admin.wait_for(lambda: [e["event"] for e in admin.events][-1:]
                                  == ["mapping.created"])
            assert low.wait_for(lambda: [e["event"] for e in low.events][-1:]
                                == ["mapping.created"])
            assert any(e["event"] == "token.created" and e["data"]["data"]["name"] ==
                       "line 3 PLC" for e in admin.events)
            assert not any(e["event"].startswith("token.") for e in low.events)
            with httpx.Client(base_url=live.url + API, headers=bearer(tokens[role])) as lc:
                for path in ("/events", "/events?kind=token.created"):
                    kinds = [e["kind"] for e in ok(lc.get(path))]
                    assert not any(k.startswith("token.") for k in kinds), path
                    assert "line 3 PLC" not in json.dumps(ok(lc.get(path)))
            assert "token.created" in [e["kind"] for e in ok(c.get("/events"))]
            assert made["name"] == "line 3 PLC"
        low.close()
        admin.close()
