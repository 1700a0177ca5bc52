"""A request that came through a proxy is remote: open mode lets a caller on this machine go
without a token, and a reverse proxy on this machine (nginx, an SSH tunnel's web front, a
container port map with a proxy) makes every caller on the network look like one. A request
that carries ``X-Forwarded-For``, ``Forwarded`` or ``X-Real-IP`` needs a token."""

from __future__ import annotations

import httpx
import pytest

from tests.security.conftest import API, UNCONFIRMED, states

PROXIED = [
    {"X-Forwarded-For": "203.0.113.9"},
    {"X-Forwarded-For": "127.0.0.1"},            # even one that claims to be local
    {"X-Forwarded-For": "203.0.113.9, 127.0.0.1"},
    {"Forwarded": "for=203.0.113.9;proto=http;by=127.0.0.1"},
    {"Forwarded": 'for="[::1]"'},
    {"X-Real-IP": "203.0.113.9"},
    {"x-forwarded-for": ""},
]


@pytest.mark.parametrize("headers", PROXIED, ids=lambda h: "-".join(f"{k}={v}" for k, v in h.items()))
def test_a_proxied_request_is_not_the_local_admin(open_client, waiting, headers):
    for method, path, body in [("GET", "/whoami", None), ("GET", "/tokens", None),
                               ("GET", "/mappings", None),
                               ("POST", "/tokens", {"name": "proxied", "role": "admin"}),
                               ("POST", f"/attempts/{waiting.confirmation}/confirm", {}),
                               ("POST", f"/attempts/{waiting.guidance}/confirm", None),
                               ("DELETE", f"/mappings/{waiting.mapping_id}", None)]:
        r = open_client.request(method, API + path, json=body, headers=headers)
        assert r.status_code == 401, (method, path, r.text)
        assert "proxy" in r.json()["detail"]
        assert r.headers["www-authenticate"] == "Bearer"
    # the endpoints that need no token answer, and say a token is needed from there
    assert open_client.get(f"{API}/health", headers=headers).status_code == 200
    info = open_client.get(f"{API}/info", headers=headers).json()
    assert info["tokens_required"] is True
    assert open_client.get(f"{API}/info").json()["tokens_required"] is False
    assert set(states(open_client, waiting).values()) <= set(UNCONFIRMED)
    assert open_client.get(f"{API}/tokens").json() == []


@pytest.mark.parametrize("headers", PROXIED[:1] + PROXIED[3:4] + PROXIED[5:6],
                         ids=["x-forwarded-for", "forwarded", "x-real-ip"])
def test_a_proxied_request_with_a_token_is_its_holder(open_client, waiting, headers):
    token = open_client.post(f"{API}/tokens", json={"name": "cell", "role": "operator"}).json()
    auth = {**headers, "Authorization": f"Bearer {token['token']}"}
    who = open_client.get(f"{API}/whoami", headers=auth).json()
    assert who["role"] == "operator" and who["tokens_required"] is True
    r = open_client.post(f"{API}/attempts/{waiting.confirmation}/confirm", headers=auth, json={})
    assert r.status_code == 200, r.text
    assert r.json()["steps"][-1]["answered_by"] == f"cell (token {token['id']})"
    bad = open_client.get(f"{API}/whoami", headers={**headers, "Authorization": "Bearer cc_nope"})
    assert bad.status_code == 401


def test_the_local_admin_without_proxy_headers(open_client):
    assert open_client.get(f"{API}/whoami").json() == {
        "actor": "local", "role": "admin", "tokens_required": False}


@pytest.mark.parametrize("header", ["X-Forwarded-For", "Forwarded", "X-Real-IP"])
def test_through_uvicorn_too(open_server, header):
    """uvicorn reads X-Forwarded-For from a proxy on 127.0.0.1 (its default); the request is
    still remote for the service."""
    value = "for=203.0.113.9" if header == "Forwarded" else "203.0.113.9"
    with httpx.Client(base_url=open_server.url + API, timeout=10) as c:
        assert c.get("/whoami").status_code == 200
        r = c.post("/tokens", json={"name": "x", "role": "admin"}, headers={header: value})
        assert r.status_code == 401 and "proxy" in r.json()["detail"]
        assert c.get("/whoami", headers={header: value}).status_code == 401
