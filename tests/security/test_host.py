"""DNS rebinding: a page on a name the attacker controls that resolves to 127.0.0.1 is
same-origin to the browser and reaches every route of an open service (token creation
included). The service answers only to the host names it is told (loopback names and the bind
host by default): any other ``Host`` is a 400 that names the header."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from changecal.config import Settings
from tests.security.conftest import API, client_for

REBINDING = [
    "attacker.example",
    "attacker.example:8000",
    "localhost.attacker.example",
    "localhost.attacker.example:8000",
    "127.0.0.1.nip.io:8000",
    "127.0.0.2",                 # loopback, but not a name the service was told
    "0.0.0.0:8000",
    "[::ffff:127.0.0.1]:8000",
    "localhost:8000@attacker.example",
    "localhost:abc",
    "",
]
LOOPBACK = ["localhost", "localhost:8000", "LOCALHOST:8000", "localhost.:8000", "127.0.0.1",
            "127.0.0.1:8000", "[::1]:8000", "[::1]"]
ROUTES = [("GET", f"{API}/mappings", None), ("GET", f"{API}/whoami", None),
          ("POST", f"{API}/tokens", {"name": "rebound", "role": "admin"}),
          ("GET", f"{API}/health", None), ("GET", "/", None), ("GET", "/openapi.json", None)]


@pytest.mark.parametrize("host", REBINDING)
def test_a_host_the_service_was_not_told_is_refused_on_every_route(open_client, host):
    for method, path, body in ROUTES:
        r = open_client.request(method, path, json=body, headers={"Host": host})
        assert r.status_code == 400, (host, method, path, r.text)
        assert r.headers["content-type"] == "application/json"
        assert r.json()["errors"][0]["field"] == "Host"
        assert "allowed_hosts" in r.json()["detail"]
    # nothing was created through the rebound name
    assert open_client.get(f"{API}/tokens").json() == []


@pytest.mark.parametrize("host", LOOPBACK)
def test_loopback_names_are_answered(open_client, host):
    r = open_client.get(f"{API}/whoami", headers={"Host": host})
    assert r.status_code == 200, r.text
    assert r.json()["role"] == "admin"


def test_configured_names_are_answered_and_others_still_refused(default_settings):
    s = default_settings.model_copy(update={"allowed_hosts": ["cell-pc.local", "[2001:db8::7]"]})
    with client_for(s) as c:
        for host in ("cell-pc.local", "CELL-PC.local:8000", "[2001:db8::7]:8000", "localhost:8000"):
            assert c.get(f"{API}/health", headers={"Host": host}).status_code == 200, host
        for host in ("attacker.example", "cell-pc.local.attacker.example", "pc.local"):
            assert c.get(f"{API}/health", headers={"Host": host}).status_code == 400, host


def test_the_default_names_and_the_bind_host():
    assert Settings(host="127.0.0.1").allowed_host_names == {"localhost", "127.0.0.1", "[::1]"}
    assert Settings(host="::1").allowed_host_names == {"localhost", "127.0.0.1", "[::1]"}
    assert Settings(host="127.0.0.5").allowed_host_names == {
        "localhost", "127.0.0.1", "[::1]", "127.0.0.5"}
    assert "192.0.2.7" in Settings(host="192.0.2.7").allowed_host_names
    # bound to every address (tokens are always required there): any name, until some are given
    assert Settings(host="0.0.0.0").allowed_host_names is None
    assert Settings(host="0.0.0.0", allowed_hosts=["cell-pc"]).allowed_host_names == {
        "localhost", "127.0.0.1", "[::1]", "cell-pc"}
    assert Settings(allowed_hosts=["*"]).allowed_host_names is None
    # the suite's own client host is allowed by the suite's settings, not by the default
    assert "testserver" not in Settings().allowed_host_names


@pytest.mark.parametrize("entry", ["http://cell-pc", "cell-pc:8000", "cell pc", "", "a/b",
                                   "[::1]:8000", "user@cell-pc"])
def test_allowed_hosts_are_bare_names(entry):
    with pytest.raises(ValidationError, match="allowed_hosts"):
        Settings(allowed_hosts=[entry])


def test_allowed_hosts_from_the_environment(monkeypatch):
    monkeypatch.setenv("CHANGECAL_ALLOWED_HOSTS", '["Cell-PC.local.", "::1"]')
    assert Settings().allowed_hosts == ["cell-pc.local", "[::1]"]
