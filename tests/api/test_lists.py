"""Lists as controller authors use them (issue 12): a mapping by its exact name or cell, paging
on every list, and a query parameter a list does not take is a 422 naming it (it was ignored:
``?name=`` answered every mapping)."""

from __future__ import annotations

import re

import httpx
import pytest
from fastapi.testclient import TestClient

from changecal.main import create_app
from tests.api.conftest import API, post
from tests.conftest import TABLE2_DISTANCE, make_tokens


def mapping(client: TestClient, name: str, **kw) -> dict:
    return post(client, "/mappings", {**TABLE2_DISTANCE, "name": name, **kw})


def names(client: TestClient, **params) -> list[str]:
    r = client.get(f"{API}/mappings", params=params)
    assert r.status_code == 200, r.text
    return [m["name"] for m in r.json()]


def test_lookup_by_exact_name(client):
    mapping(client, "Distance")
    mapping(client, "Distance 2", cell="bench")
    assert names(client, name="Distance") == ["Distance"]
    assert names(client, name="  Distance ") == ["Distance"]   # stripped, as names are stored
    assert names(client, name="Dist") == []                    # exact, not a prefix
    assert names(client, name="distance") == []                # case included


def test_a_deleted_mapping_is_found_by_name_only_when_asked_for(client):
    old = mapping(client, "Distance")
    assert client.delete(f"{API}/mappings/{old['id']}").status_code == 200
    new = mapping(client, "Distance")
    mapping(client, "Other")
    assert [m["id"] for m in client.get(f"{API}/mappings", params={"name": "Distance"}).json()] \
        == [new["id"]]
    both = client.get(f"{API}/mappings", params={"name": "Distance", "include_deleted": True})
    assert [m["id"] for m in both.json()] == [old["id"], new["id"]]


def test_filter_by_cell(client):
    mapping(client, "A", cell="bench")
    mapping(client, "B")
    mapping(client, "C", cell="bench")
    assert names(client, cell="bench") == ["A", "C"]
    assert names(client, cell="default") == ["B"]
    assert names(client, cell="bench", name="C") == ["C"]
    assert names(client, cell="nowhere") == []


def test_mappings_page_by_limit_and_offset(client):
    for i in range(5):
        mapping(client, f"M{i}")
    assert names(client, limit=2) == ["M0", "M1"]
    assert names(client, limit=2, offset=2) == ["M2", "M3"]
    assert names(client, limit=2, offset=4) == ["M4"]
    assert names(client, offset=5) == []
    for bad in ({"limit": 0}, {"limit": 1001}, {"offset": -1}, {"limit": "all"}):
        r = client.get(f"{API}/mappings", params=bad)
        assert r.status_code == 422, r.text
        assert [e["field"] for e in r.json()["errors"]] == [f"query.{next(iter(bad))}"]


def test_the_default_page_is_100_mappings(client):
    for i in range(101):
        mapping(client, f"M{i:03d}")
    assert len(names(client)) == 100
    assert names(client, offset=100) == ["M100"]
    assert len(names(client, limit=1000)) == 101


def test_references_drift_episodes_and_tokens_page(client, distance):
    for position in (101.0, 102.0):
        post(client, f"/mappings/{distance['id']}/reference",
             {"position": position, "readings": {"sensor1": 400.0}})
    refs = client.get(f"{API}/mappings/{distance['id']}/references").json()
    assert [r["position"] for r in refs] == [100.0, 101.0, 102.0]
    page = client.get(f"{API}/mappings/{distance['id']}/references",
                      params={"limit": 1, "offset": 1}).json()
    assert [r["position"] for r in page] == [101.0]
    assert client.get(f"{API}/mappings/{distance['id']}/drift",
                      params={"limit": 5, "offset": 0}).json() == []
    for name in ("t1", "t2", "t3"):
        post(client, "/tokens", {"name": name, "role": "viewer"})
    page = client.get(f"{API}/tokens", params={"limit": 2, "offset": 1}).json()
    assert [t["name"] for t in page] == ["t2", "t3"]
    for path in (f"/mappings/{distance['id']}/references", f"/mappings/{distance['id']}/drift",
                 "/tokens"):
        r = client.get(f"{API}{path}", params={"limit": 1001})
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "query.limit", r.text


def _list_routes(client: TestClient) -> list[tuple[str, list[str]]]:
    """(path, query parameters) of every GET operation that takes query parameters."""
    schema = client.get("/openapi.json").json()
    return [(path, [p["name"] for p in op.get("parameters", []) if p["in"] == "query"])
            for path, item in schema["paths"].items() for method, op in item.items()
            if method == "get" and any(p["in"] == "query" for p in op.get("parameters", []))]


def test_every_list_route_pages(client):
    schema = client.get("/openapi.json").json()
    lists = [(path, [p["name"] for p in op.get("parameters", []) if p["in"] == "query"])
             for path, item in schema["paths"].items() for method, op in item.items()
             if method == "get" and op["responses"]["200"]["content"].get(
                 "application/json", {}).get("schema", {}).get("type") == "array"]
    assert len(lists) >= 10
    # the cell's sensors are bounded by their channels and page their history, the events
    # page by a cursor (after); the guidance steps page with the attempts' expiry
    unpaged = {"/api/v1/cells/{cell}/sensors", "/api/v1/guidance", "/api/v1/events",
               "/api/v1/mappings/{mapping_id}/events"}
    for path, query in lists:
        if path not in unpaged:
            assert {"limit", "offset"} <= set(query), (path, query)


def test_an_unknown_query_parameter_is_a_422_naming_it(client, distance):
    routes = _list_routes(client)
    assert ("/api/v1/mappings", ["include_deleted", "name", "cell", "limit", "offset"]) in routes
    for path, query in routes:
        if path.endswith("/events/stream"):
            continue   # a stream that is taken runs until the client leaves
        url = path.replace("{mapping_id}", str(distance["id"])).replace("{cell}", "default")
        r = client.get(url, params={"nmae": "Distance", query[0]: "1" if query[0] != "name"
                                    else "Distance"})
        assert r.status_code == 422, (path, r.text)
        errors = r.json()["errors"]
        assert [e["field"] for e in errors] == ["query.nmae"], (path, r.text)
        assert query[0] in errors[0]["message"], errors   # it says what the route takes


def test_the_stream_refuses_an_unknown_query_parameter_too(live_server):
    # a real server and a read timeout: a stream that was taken fails the test, not hangs it
    r = httpx.get(f"{live_server.url}{API}/events/stream", params={"mapping": 1}, timeout=5)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "query.mapping", r.text


def test_a_route_without_query_parameters_ignores_a_query_string(client, distance):
    assert client.get(f"{API}/ping", params={"_": "123"}).status_code == 200
    assert client.get(f"{API}/mappings/{distance['id']}", params={"_": "1"}).status_code == 200


@pytest.fixture
def secured(settings):
    s = settings.model_copy(update={"auth": "required"})
    tokens = make_tokens(s, ("viewer", "admin"))
    with TestClient(create_app(s), raise_server_exceptions=False) as c:
        yield c, tokens


def test_who_may_not_call_the_route_hears_that_first(secured):
    client, tokens = secured
    r = client.get(f"{API}/mappings", params={"nmae": "x"})
    assert r.status_code == 401, r.text
    viewer = {"Authorization": f"Bearer {tokens['viewer']}"}
    r = client.get(f"{API}/tokens", params={"bogus": "1"}, headers=viewer)
    assert r.status_code == 403, r.text
    r = client.get(f"{API}/mappings", params={"nmae": "x"}, headers=viewer)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "query.nmae", r.text
    assert re.search("takes .*name", r.json()["detail"]), r.text
