"""Cross-site writes: a page from another origin, opened in a browser on the same machine,
confirmed attempts (a person's safeguard) through the body-less ``POST /attempts/{id}/confirm``
with a ``no-cors`` fetch and an auto-submitted form. A write (any method but GET, HEAD, OPTIONS)
whose ``Sec-Fetch-Site`` is ``cross-site`` or ``same-site``, or whose ``Origin`` is neither the
service's own nor a configured CORS origin, is a 403 in every mode; requests without those
headers (controllers, curl, the SDK) and the service's own pages go through."""

from __future__ import annotations

import pytest

from tests.conftest import TABLE2_DISTANCE
from tests.security.conftest import API, OWN, UNCONFIRMED, client_for, make_waiting, states

FORM = {"Content-Type": "application/x-www-form-urlencoded"}
NO_CORS = {"Content-Type": "text/plain;charset=UTF-8", "Sec-Fetch-Mode": "no-cors",
           "Sec-Fetch-Dest": "empty"}
# (headers, the header the refusal names, body): what a browser sends from another origin
CROSS_SITE = [
    ({"Origin": "http://attacker.example"}, "Origin", None),
    ({"Origin": "http://attacker.example", "Sec-Fetch-Site": "cross-site", **NO_CORS},
     "Sec-Fetch-Site", ""),
    ({"Origin": "http://127.0.0.1:9000", "Sec-Fetch-Site": "same-site", **NO_CORS},
     "Sec-Fetch-Site", ""),
    ({"Origin": "http://127.0.0.1:9000", **FORM}, "Origin", "x=1"),
    ({"Origin": "http://localhost:8000", "Sec-Fetch-Site": "cross-site", **FORM},
     "Sec-Fetch-Site", "x=1"),
    ({"Origin": "https://127.0.0.1:8000", **FORM}, "Origin", "x=1"),  # another scheme
    ({"Origin": "null", **FORM}, "Origin", "x=1"),                    # sandboxed frame, file://
    ({"Sec-Fetch-Site": "cross-site", **FORM}, "Sec-Fetch-Site", "x=1"),
    ({"Sec-Fetch-Site": "same-site"}, "Sec-Fetch-Site", None),
]


def _ids(case):
    headers, field, _ = case
    return f"{field}-{headers.get('Origin', '')}-{headers.get('Sec-Fetch-Site', '')}"


@pytest.mark.parametrize("case", CROSS_SITE, ids=[_ids(c) for c in CROSS_SITE])
def test_cross_site_confirm_is_refused_and_confirms_nothing(open_client, waiting, case):
    headers, field, body = case
    for attempt_id in waiting.ids:
        r = open_client.post(f"{API}/attempts/{attempt_id}/confirm", headers=headers,
                             content=body)
        assert r.status_code == 403, r.text
        assert r.headers["content-type"] == "application/json"
        assert r.json()["errors"] == [{"field": field, "message": r.json()["detail"]}]
        assert "another" in r.json()["detail"] and "cors_origins" in r.json()["detail"]
    assert set(states(open_client, waiting).values()) <= set(UNCONFIRMED)


@pytest.mark.parametrize("method,path,body", [
    ("POST", "/tokens", {"name": "evil", "role": "admin"}),
    ("POST", "/mappings", {"name": "evil"}),
    ("PATCH", "/mappings/{m}", {"name": "evil"}),
    ("DELETE", "/mappings/{m}", None),
    ("POST", "/attempts/{a}/reject", {"reason": "evil"}),
    ("PUT", "/mappings/{m}", {"name": "evil"}),
])
def test_every_write_method_is_guarded(open_client, waiting, method, path, body):
    url = API + path.format(m=waiting.mapping_id, a=waiting.confirmation)
    r = open_client.request(method, url, json=body,
                            headers={"Origin": "http://attacker.example",
                                     "Sec-Fetch-Site": "cross-site"})
    assert r.status_code == 403, r.text
    assert open_client.get(f"{API}/tokens").json() == []
    assert open_client.get(f"{API}/mappings/{waiting.mapping_id}").json()["name"] == "Distance"


@pytest.mark.parametrize("headers", [
    {},                                                     # curl, httpx, the SDK, a controller
    {"Origin": OWN, "Sec-Fetch-Site": "same-origin"},       # the browser app
    {"Origin": OWN},
    {"Origin": "http://127.0.0.1:8000/", "Sec-Fetch-Site": "same-origin"},
    {"Sec-Fetch-Site": "same-origin"},
    {"Sec-Fetch-Site": "none"},                             # typed into the address bar
], ids=["no-headers", "own-page", "own-origin", "own-origin-slash", "same-origin", "none"])
def test_writes_from_the_own_origin_and_without_browser_headers_go_through(
        open_client, waiting, headers):
    r = open_client.post(f"{API}/attempts/{waiting.confirmation}/confirm", headers=headers,
                         json={})
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "learned"


def test_reads_from_another_site_are_left_to_cors(open_client, waiting):
    """A cross-origin page may send a GET; without CORS headers the browser does not let it
    read the answer. Reads change nothing, so they are not refused here."""
    r = open_client.get(f"{API}/attempts/{waiting.confirmation}",
                        headers={"Origin": "http://attacker.example", "Sec-Fetch-Site": "cross-site"})
    assert r.status_code == 200
    assert "access-control-allow-origin" not in r.headers


def test_a_configured_cors_origin_may_write(default_settings):
    s = default_settings.model_copy(update={"cors_origins": ["http://dashboard.example:3000"]})
    with client_for(s) as c:
        waiting = make_waiting(c)
        allowed = {"Origin": "http://dashboard.example:3000", "Sec-Fetch-Site": "cross-site"}
        r = c.post(f"{API}/attempts/{waiting.confirmation}/confirm", headers=allowed, json={})
        assert r.status_code == 200, r.text
        assert r.headers["access-control-allow-origin"] == "http://dashboard.example:3000"
        # another origin is still refused, and the preflight of the allowed one still answered
        r = c.post(f"{API}/attempts/{waiting.guidance}/confirm", json={},
                   headers={"Origin": "http://dashboard.example:3001", "Sec-Fetch-Site": "cross-site"})
        assert r.status_code == 403
        pre = c.options(f"{API}/attempts/{waiting.guidance}/confirm",
                        headers={"Origin": "http://dashboard.example:3000",
                                 "Access-Control-Request-Method": "POST"})
        assert pre.status_code == 200
        assert states(c, waiting)[waiting.guidance] == "awaiting_guidance"


@pytest.mark.parametrize("role", ["operator", "admin"])
def test_cross_site_writes_are_refused_when_tokens_are_required_too(secured_client, role):
    """In every mode: a page that somehow holds a token (or rides on one) is still refused."""
    c, tokens = secured_client
    auth = {"Authorization": f"Bearer {tokens[role]}"}
    for headers in ({"Origin": "http://attacker.example"}, {"Sec-Fetch-Site": "same-site"},
                    {"Origin": "http://attacker.example", "Sec-Fetch-Site": "cross-site"}):
        r = c.post(f"{API}/mappings", json=TABLE2_DISTANCE, headers={**auth, **headers})
        assert r.status_code == 403, r.text
    assert c.get(f"{API}/mappings", headers=auth).json() == []
    r = c.post(f"{API}/mappings", json=TABLE2_DISTANCE,
               headers={**auth, "Origin": OWN, "Sec-Fetch-Site": "same-origin"})
    assert r.status_code == 201, r.text
