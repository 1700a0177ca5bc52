"""Connections (issue 12, Low): a client that trickles a request's head is cut off after
``header_timeout_seconds``, also on a kept-alive connection; open connections are capped
(``max_connections``: a 503 beyond); event streams and ordinary requests are unaffected."""

from __future__ import annotations

import socket
import time

import httpx

from tests.conftest import LiveServer

API = "/api/v1"


def connect(live: LiveServer) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", live.port), timeout=5)
    s.settimeout(0.05)
    return s


def closed_by_server(s: socket.socket) -> bool:
    try:
        return s.recv(65536) == b""
    except TimeoutError:
        return False
    except ConnectionError:
        return True


def trickle_until_closed(s: socket.socket, data: bytes, within: float) -> float | None:
    """Send ``data`` a byte at a time every 0.1 s; the seconds until the server closed, or None."""
    t0 = time.monotonic()
    for byte in data:
        if time.monotonic() - t0 > within:
            return None
        try:
            s.sendall(bytes([byte]))
        except OSError:
            return time.monotonic() - t0
        if closed_by_server(s):
            return time.monotonic() - t0
        time.sleep(0.1)
    return None


HEAD = b"GET /api/v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Padding: " + b"a" * 200 + b"\r\n\r\n"


def test_a_trickled_head_is_cut_off(default_settings):
    settings = default_settings.model_copy(update={"header_timeout_seconds": 0.5})
    with LiveServer(settings) as live:
        s = connect(live)
        took = trickle_until_closed(s, HEAD, within=5.0)
        assert took is not None and took < 2.0, took
        s.close()
        # a request that sends its head at once is answered as before
        assert httpx.get(f"{live.url}{API}/health").status_code == 200


def test_the_next_head_on_a_kept_alive_connection_has_a_deadline_too(default_settings):
    settings = default_settings.model_copy(update={"header_timeout_seconds": 0.5})
    with LiveServer(settings) as live:
        s = connect(live)
        s.sendall(HEAD)
        time.sleep(0.2)
        s.settimeout(2)
        assert s.recv(65536).startswith(b"HTTP/1.1 200")
        s.settimeout(0.05)
        took = trickle_until_closed(s, HEAD, within=5.0)
        assert took is not None and took < 2.0, took
        s.close()


def test_an_event_stream_outlives_the_head_deadline(default_settings):
    settings = default_settings.model_copy(update={"header_timeout_seconds": 0.3,
                                                   "sse_heartbeat_seconds": 0.2})
    with LiveServer(settings) as live:
        lines = 0
        t0 = time.monotonic()
        with httpx.Client(timeout=5) as c, c.stream("GET", f"{live.url}{API}/events/stream") as r:
            assert r.status_code == 200
            for line in r.iter_lines():
                lines += line.startswith(": heartbeat")
                if time.monotonic() - t0 > 1.5:
                    break
        assert lines >= 3


def test_connections_are_capped(default_settings):
    settings = default_settings.model_copy(update={"max_connections": 4,
                                                   "header_timeout_seconds": 30})
    with LiveServer(settings) as live:
        idle = [connect(live) for _ in range(4)]
        time.sleep(0.2)
        r = httpx.get(f"{live.url}{API}/health")
        assert r.status_code == 503
        for s in idle:
            s.close()
        time.sleep(0.3)
        assert httpx.get(f"{live.url}{API}/health").status_code == 200
