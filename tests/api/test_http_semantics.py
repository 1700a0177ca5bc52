"""HTTP semantics the framework leaves to us: a 405 names every method the resource supports in
``Allow`` (RFC 9110 15.5.6), not only those of the first route on the path, and its body is our
error format, with the browser app mounted at "/" or not."""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from changecal.config import Settings
from changecal.main import create_app
from tests.api.conftest import API


def allow(response) -> set[str]:
    return {m.strip() for m in response.headers.get("allow", "").split(",") if m.strip()}


def assert_405(response, allowed: set[str]) -> None:
    assert response.status_code == 405, (response.status_code, response.text)
    assert allow(response) == allowed, response.headers
    assert response.headers["content-type"].startswith("application/json")
    if response.request.method == "HEAD":  # no body, by definition
        return
    body = response.json()
    assert isinstance(body["detail"], str) and body["detail"].strip(), body
    assert isinstance(body["errors"], list), body
    assert all(set(e) == {"field", "message"} for e in body["errors"]), body


@pytest.fixture
def app_client(settings: Settings, tmp_path) -> Iterator[TestClient]:
    """The service with a (tiny) browser app mounted at "/", as `make run` serves it."""
    frontend = tmp_path / "frontend"
    frontend.mkdir()
    (frontend / "index.html").write_text("<!doctype html><title>ChangeCal</title>")
    (frontend / "app.js").write_text("console.log('changecal')")
    with TestClient(create_app(settings.model_copy(update={"frontend_dir": frontend})),
                    raise_server_exceptions=False) as c:
        yield c


CASES = [
    ("DELETE", "/health", {"GET"}),
    ("PUT", "/mappings", {"GET", "POST"}),  # Starlette alone said "Allow: POST"
    ("PUT", "/mappings/1", {"GET", "PATCH", "DELETE"}),  # ... and "Allow: GET" here
    ("POST", "/mappings/1", {"GET", "PATCH", "DELETE"}),
    ("GET", "/attempts/1/check", {"POST"}),
    ("GET", "/mappings/1/tuples/import", {"POST"}),
    ("PATCH", "/mappings/1/tuples", {"GET", "POST"}),
    ("HEAD", "/health", {"GET"}),
    ("OPTIONS", "/ping", {"GET"}),
    ("TRACE", "/ping", {"GET"}),
]


@pytest.mark.parametrize(("method", "path", "allowed"), CASES)
def test_405_lists_every_allowed_method(client: TestClient, method: str, path: str,
                                        allowed: set[str]) -> None:
    assert_405(client.request(method, API + path), allowed)


@pytest.mark.parametrize(("method", "path", "allowed"), CASES)
def test_405_with_the_browser_app_mounted(app_client: TestClient, method: str, path: str,
                                          allowed: set[str]) -> None:
    # The mount at "/" matches any path for any method; a wrong method on an API path is
    # still a 405 (it was a 404 from the static files for GET on a POST-only path).
    assert_405(app_client.request(method, API + path), allowed)


def test_the_browser_apps_files_are_get_and_head(app_client: TestClient) -> None:
    assert app_client.get("/app.js").status_code == 200
    assert_405(app_client.post("/app.js"), {"GET", "HEAD"})
    assert_405(app_client.delete("/"), {"GET", "HEAD"})


def test_405_body_names_the_method_and_what_is_allowed(client: TestClient) -> None:
    r = client.put(API + "/mappings")
    assert_405(r, {"GET", "POST"})
    detail = r.json()["detail"]
    assert "PUT" in detail and "GET, POST" in detail, detail


def test_options_allow_matches_the_schema_for_every_path(client: TestClient) -> None:
    """What schemathesis' ``allow_header_conformance`` checks: on every documented path an
    OPTIONS answers 405 with exactly the documented methods in ``Allow``."""
    paths = client.get("/openapi.json").json()["paths"]
    assert paths
    for template, item in paths.items():
        declared = {m.upper() for m in item if m in {"get", "post", "put", "patch", "delete"}}
        path = re.sub(r"\{[^}]+\}", "1", template)
        assert_405(client.options(path), declared)


def test_a_404_stays_a_404(client: TestClient, app_client: TestClient) -> None:
    for c in (client, app_client):
        r = c.get(API + "/mappings/999999")
        assert r.status_code == 404, r.text
        assert "allow" not in r.headers
    r = client.delete(API + "/no-such-thing")
    assert r.status_code == 404 and r.json()["detail"], r.text
