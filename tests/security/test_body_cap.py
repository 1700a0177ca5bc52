"""Memory exhaustion without a token: bodies had no size limit and were parsed before the token
was checked (four 66 MB bodies without a token took the server from 168 MiB to 2.1 GiB). A body
above ``max_body_bytes`` is a 413, by its ``Content-Length`` before the app runs and while a
chunked body streams; a write that needs a token and has none (or a wrong one) is a 401 before
a byte of its body is read."""

from __future__ import annotations

import http.client
import json
import random
import select
import socket
from collections.abc import Iterator

import httpx
import pytest

from changecal.config import MIB, Settings
from tests.conftest import LiveServer, ok
from tests.security.conftest import API, client_for

CAP = 1024
BIG = 66 * 1000 * 1000  # the bodies


@pytest.fixture
def small_cap(default_settings: Settings) -> Settings:
    return default_settings.model_copy(update={"max_body_bytes": CAP})


def _json_of(size: int) -> bytes:
    """A JSON body of exactly ``size`` bytes."""
    head, tail = b'{"note": "', b'"}'
    return head + b"x" * (size - len(head) - len(tail)) + tail


@pytest.mark.parametrize("path", ["/mappings", "/mappings/1/tuples/import", "/attempts/1/confirm",
                                  "/tokens", "/mappings/1/estimate", "/no-such-route"])
@pytest.mark.parametrize("size", [CAP + 1, 10 * CAP, 66 * 1000 * 1000 // 64])
def test_a_content_length_over_the_cap_is_413(small_cap, path, size):
    with client_for(small_cap) as c:
        r = c.post(API + path, content=_json_of(size), headers={"Content-Type": "application/json"})
        assert r.status_code == 413, r.text
        assert r.headers["content-type"] == "application/json"
        assert r.json()["errors"][0]["field"] == "body"
        assert f"{CAP} bytes" in r.json()["detail"] and "max_body_bytes" in r.json()["detail"]
        assert c.get(f"{API}/mappings").json() == []


def test_a_body_at_the_cap_is_read(small_cap):
    with client_for(small_cap) as c:
        r = c.post(f"{API}/mappings", content=_json_of(CAP), headers={"Content-Type": "application/json"})
        assert r.status_code == 422 and "larger" not in r.text  # read and judged: not a mapping


def test_no_limit_when_the_cap_is_0(default_settings):
    with client_for(default_settings.model_copy(update={"max_body_bytes": 0})) as c:
        r = c.post(f"{API}/mappings", content=_json_of(8 * MIB), headers={"Content-Type": "application/json"})
        assert r.status_code == 422


def _largest_import(rng: random.Random) -> list[dict]:
    """10 000 tuples (the import's own limit) at full float precision with uncertainty and a
    note: what an import of a measured data set looks like at its largest."""
    return [{"x": rng.uniform(-240, 240), "s": rng.uniform(-500, 500),
             "x_uncertainty": rng.uniform(0, 10),
             "note": "seed from the bench calibration run 2026-03-14, rod B"} for _ in range(10_000)]


def test_the_default_cap_holds_the_largest_import(default_settings):
    assert Settings().max_body_bytes == 4 * MIB
    rng = random.Random(7)
    tuples = _largest_import(rng)
    pretty = json.dumps({"tuples": tuples, "dry_run": True}, indent=2).encode()
    with_readings = json.dumps({"tuples": [
        {"x": t["x"], "readings": {"sensor1": [rng.uniform(0, 1023) for _ in range(4)],
                                   "sensor2": [rng.uniform(0, 1023) for _ in range(4)]}}
        for t in tuples]}).encode()
    assert len(pretty) < Settings().max_body_bytes / 2
    assert len(with_readings) < Settings().max_body_bytes
    with client_for(default_settings) as c:
        m = ok(c.post(f"{API}/mappings", json={"name": "Seeds", "coordinate": "translation_x",
                                               "signal": "sensor1", "noise_band": 5.0,
                                               "motion_alters_signal": False,
                                               "range_lo": -240, "range_hi": 240}))
        r = c.post(f"{API}/mappings/{m['id']}/tuples/import", content=pretty,
                   headers={"Content-Type": "application/json"})
        assert r.status_code == 200, r.text[:300]
        assert r.json()["dry_run"] and len(r.json()["preview"]) == 10_000


# --- a real uvicorn server: chunked bodies, and answers before the body is sent ----------------

def _chunks(total: int, size: int = 256 * 1024) -> Iterator[bytes]:
    sent = 0
    while sent < total:
        n = min(size, total - sent)
        sent += n
        yield b"x" * n


@pytest.mark.parametrize("total", [4 * MIB + 1, 12 * MIB, BIG])
def test_a_chunked_body_over_the_cap_is_413(open_server: LiveServer, total):
    with httpx.Client(base_url=open_server.url + API, timeout=60) as c:
        r = c.post("/mappings/1/tuples/import", content=_chunks(total),
                   headers={"Content-Type": "application/json"})
        assert "content-length" not in r.request.headers  # sent chunked
        assert r.request.headers["transfer-encoding"] == "chunked"
        assert r.status_code == 413, r.text
        assert r.json()["errors"][0]["field"] == "body"
        # the connection is still good for the next request
        assert c.get("/health").status_code == 200
        assert c.get("/mappings").json() == []


def _head(method: str, path: str, headers: dict[str, str]) -> bytes:
    lines = [f"{method} {path} HTTP/1.1", "Host: 127.0.0.1", *(f"{k}: {v}" for k, v in headers.items())]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def _answer(sock: socket.socket, timeout: float = 5.0) -> tuple[int, dict]:
    """The status and JSON body of the response on ``sock``; fails when none comes in time."""
    sock.settimeout(timeout)
    response = http.client.HTTPResponse(sock)
    try:
        response.begin()
        return response.status, json.loads(response.read())
    except TimeoutError:
        pytest.fail(f"no answer within {timeout} s (the server waits for the body)")
    finally:
        response.close()


def _raw(port: int) -> socket.socket:
    return socket.create_connection(("127.0.0.1", port), timeout=5)


@pytest.mark.parametrize("length", [4 * MIB + 1, BIG, 10**12])
def test_an_announced_body_over_the_cap_is_413_before_it_is_sent(open_server: LiveServer, length):
    with _raw(open_server.port) as sock:
        sock.sendall(_head("POST", f"{API}/mappings", {"Content-Type": "application/json",
                                                       "Content-Length": str(length)}))
        status, body = _answer(sock)  # not a byte of the body was sent
    assert status == 413 and body["errors"][0]["field"] == "body"


def test_a_chunked_body_is_cut_off_once_it_passes_the_cap(open_server: LiveServer):
    """The 413 comes while the body is still being sent: the server does not wait for its end."""
    with _raw(open_server.port) as sock:
        sock.sendall(_head("POST", f"{API}/mappings", {"Content-Type": "application/json",
                                                       "Transfer-Encoding": "chunked"}))
        for chunk in _chunks(4 * MIB + 512 * 1024):
            if select.select([sock], [], [], 0)[0]:
                break  # the answer has come: stop sending, as a client reading its socket would
            try:
                sock.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
            except (ConnectionResetError, BrokenPipeError):
                break  # the server answered and closed while the rest was in flight
        status, body = _answer(sock)  # the body has no end yet (no 0-chunk sent)
    assert status == 413 and "max_body_bytes" in body["detail"]


@pytest.mark.parametrize("auth", [None, "Bearer cc_not-a-token", "Bearer {revoked}", "Basic dXNlcjpwdw=="])
@pytest.mark.parametrize("framing", ["content-length", "chunked"])
def test_without_a_valid_token_the_answer_is_401_before_the_body(secured_server, auth, framing):
    server, tokens = secured_server
    if auth == "Bearer {revoked}":
        admin = {"Authorization": f"Bearer {tokens['admin']}"}
        with httpx.Client(base_url=server.url + API, headers=admin) as c:
            made = ok(c.post("/tokens", json={"name": "old", "role": "admin"}))
            ok(c.delete(f"/tokens/{made['id']}"))
        auth = f"Bearer {made['token']}"
    headers = {"Content-Type": "application/json"}
    headers |= {"Content-Length": str(BIG)} if framing == "content-length" else {
        "Transfer-Encoding": "chunked"}
    if auth:
        headers["Authorization"] = auth
    for path in ("/mappings", "/mappings/1/tuples/import", "/attempts/1/confirm", "/tokens"):
        with _raw(server.port) as sock:
            sock.sendall(_head("POST", API + path, headers))  # headers only: no body follows
            status, body = _answer(sock)
        assert status == 401, (path, body)
        assert "token" in body["detail"]


def test_with_a_valid_token_the_cap_holds_too(secured_server):
    server, tokens = secured_server
    headers = {"Content-Type": "application/json", "Content-Length": str(BIG),
               "Authorization": f"Bearer {tokens['operator']}"}
    with _raw(server.port) as sock:
        sock.sendall(_head("POST", f"{API}/mappings", headers))
        status, _ = _answer(sock)
    assert status == 413
    with httpx.Client(base_url=server.url + API, timeout=60,
                      headers={"Authorization": f"Bearer {tokens['operator']}"}) as c:
        r = c.post("/mappings", content=_chunks(12 * MIB), headers={"Content-Type": "application/json"})
        assert r.status_code == 413
        assert c.get("/mappings").json() == []
