"""Input errors that named the wrong thing or none (issue 12): a date-time without a time zone
(a 500), invalid JSON (its field was a character offset), and bodies of only optional fields
that had to be sent as ``{}``."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from tests.api.conftest import API, distance_signal, post

NAIVE = "2026-01-01T00:00"


def _date_time_params(client: TestClient) -> list[tuple[str, str, str]]:
    """(method, path, name) of every query parameter and body field that takes a date-time."""
    schema = client.get("/openapi.json").json()

    def is_date_time(s: dict) -> bool:
        return s.get("format") == "date-time" or any(is_date_time(x) for x in s.get("anyOf", []))

    found = []
    for path, item in schema["paths"].items():
        for method, op in item.items():
            for p in op.get("parameters", []):
                if is_date_time(p.get("schema", {})):
                    found.append((method, path, p["name"]))
            body = op.get("requestBody", {}).get("content", {}).get("application/json", {})
            ref = body.get("schema", {}).get("$ref", "")
            model = schema["components"]["schemas"].get(ref.rsplit("/", 1)[-1], {})
            for name, prop in model.get("properties", {}).items():
                if is_date_time(prop):
                    found.append((method, path, f"body.{name}"))
    return found


def test_the_date_time_inputs_are_the_tuples_window_the_function_time_and_measured_at(client):
    assert sorted(_date_time_params(client)) == [
        ("get", "/api/v1/mappings/{mapping_id}/function", "at"),
        ("get", "/api/v1/mappings/{mapping_id}/tuples", "since"),
        ("get", "/api/v1/mappings/{mapping_id}/tuples", "until"),
        ("post", "/api/v1/cells/{cell}/reference-readings", "body.measured_at"),
    ]


# a body that is valid apart from the date-time, per operation that takes one in its body
BODIES = {"/api/v1/cells/{cell}/reference-readings": {"readings": {"sensor1": 400.0}}}


def _send(client, method: str, path: str, url: str, name: str, value: str):
    """The request with the date-time input ``name`` (``body.<field>`` or a query parameter)."""
    if name.startswith("body."):
        return client.request(method, url, json={**BODIES[path], name.removeprefix("body."): value})
    return client.request(method, url, params={name: value})


def test_every_date_time_without_a_zone_is_a_422_naming_it(client, distance):
    params = _date_time_params(client)
    assert params
    for method, path, name in params:
        url = path.replace("{mapping_id}", str(distance["id"])).replace("{cell}", distance["cell"])
        field = name.removeprefix("body.") if name.startswith("body.") else f"query.{name}"
        r = _send(client, method, path, url, name, NAIVE)
        assert r.status_code == 422, (path, name, r.text)
        errors = r.json()["errors"]
        assert [e["field"] for e in errors] == [field], r.text
        assert "time zone" in errors[0]["message"], r.text
        # the same moment with a zone is taken
        for zoned in (NAIVE + "Z", NAIVE + "+00:00", "2026-01-01T01:00:00.5+01:00"):
            r = _send(client, method, path, url, name, zoned)
            assert r.status_code in (200, 404), (path, name, zoned, r.text)  # 404: did not exist


def test_the_tuples_window_with_zones_filters(client, distance):
    post(client, f"/mappings/{distance['id']}/tuples", {"x": 10.0, "s": -20.0})
    url = f"{API}/mappings/{distance['id']}/tuples"
    assert len(client.get(url, params={"since": "2000-01-01T00:00:00Z"}).json()) == 1
    assert client.get(url, params={"until": "2000-01-01T00:00:00+02:00"}).json() == []


def test_a_plus_sent_unencoded_in_a_query_string_is_explained(client, distance):
    r = client.get(f"{API}/mappings/{distance['id']}/tuples?since=2026-01-01T00:00+02:00")
    assert r.status_code == 422, r.text
    err = r.json()["errors"][0]
    assert err["field"] == "query.since" and "%2B" in err["message"], r.text
    r = client.get(f"{API}/mappings/{distance['id']}/tuples?since=2026-01-01T00:00%2B02:00")
    assert r.status_code == 200, r.text


@pytest.mark.parametrize(("body", "line", "column"), [
    (b'{"name": "x",\n "noise_band": }', 2, 16),
    (b'{"name": "x",', 1, 14),
    (b'{"name": "x"} trailing', 1, 15),
    ('{"name": "é", oops}'.encode(), 1, 15),
])
def test_invalid_json_names_the_body_and_says_where(client, body, line, column):
    r = client.post(f"{API}/mappings", content=body, headers={"Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    errors = r.json()["errors"]
    assert [e["field"] for e in errors] == ["body"], r.text
    message = errors[0]["message"]
    assert f"line {line}, column {column}" in message, message
    assert message.startswith("not valid JSON: "), message
    assert not any(re.fullmatch(r"\d+", e["field"]) for e in errors)


def _optional_body_operations(client: TestClient) -> list[tuple[str, str]]:
    """(method, path) of every operation whose body has no required field."""
    schema = client.get("/openapi.json").json()
    out = []
    for path, item in schema["paths"].items():
        for method, op in item.items():
            body = op.get("requestBody")
            if not body:
                continue
            ref = body["content"]["application/json"]["schema"]["$ref"].rsplit("/", 1)[-1]
            if not schema["components"]["schemas"][ref].get("required"):
                assert not body.get("required"), (method, path)
                out.append((method.upper(), path))
    return out


def test_bodies_of_only_optional_fields_may_be_left_out(client):
    ops = _optional_body_operations(client)
    assert ("POST", "/api/v1/attempts/{attempt_id}/cancel") in ops
    assert ("POST", "/api/v1/loops/{loop_id}/abort") in ops
    assert len(ops) >= 9, ops
    for method, path in ops:
        url = re.sub(r"\{cell\}", "no-such-cell", path)
        url = re.sub(r"\{channel\}", "sensor1", url)
        url = re.sub(r"\{[a-z_]+\}", "999999", url)
        r = client.request(method, url)    # no body, no Content-Type
        # the route ran and looked for the id: the body was not what it refused
        assert r.status_code == 404, (method, path, r.text)


def test_cancel_and_abort_without_a_body(client, distance, rotation):
    attempt = post(client, f"/mappings/{distance['id']}/attempts",
                   {"readings": {"sensor1": distance_signal(20.0)}})
    r = client.post(f"{API}/attempts/{attempt['id']}/cancel")
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "cancelled"
    loop = post(client, f"/mappings/{rotation['id']}/loops",
                {"readings": {"sensor1": 330.0, "sensor2": 300.0}})
    r = client.post(f"{API}/loops/{loop['id']}/abort")
    assert r.status_code == 200, r.text
    assert r.json()["status"] == "aborted"
    # a reason still may be given, and an empty body is no body
    loop = post(client, f"/mappings/{rotation['id']}/loops",
                {"readings": {"sensor1": 330.0, "sensor2": 300.0}})
    r = client.post(f"{API}/loops/{loop['id']}/abort", content=b"",
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 200, r.text
    # but null, or a field the body does not have, is refused
    r = client.post(f"{API}/attempts/{attempt['id']}/cancel", content=b"null",
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body", r.text
    r = client.post(f"{API}/loops/{loop['id']}/abort", json={"why": "x"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "why", r.text
