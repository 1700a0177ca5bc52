"""Security headers on every response (issue 12, Low): a Content-Security-Policy with
``frame-ancestors 'none'`` (no page of another site can frame the app and trick a click on it),
``X-Content-Type-Options: nosniff`` and ``Referrer-Policy: same-origin``; the API answers with
the strictest policy, the browser app may run its own files only, and the pages the service writes
itself (``/docs``, the placeholder at ``/``) may run exactly their own inline script or style,
allowed by its hash. The event stream still streams through the middleware.

That the browser app and ``/docs`` work in a real browser under these policies is in
``test_browser_app.py``."""

from __future__ import annotations

import base64
import hashlib
import re
import threading
from pathlib import Path

import httpx
import pytest

from changecal.config import Settings
from tests.conftest import TABLE2_DISTANCE, LiveServer, ok
from tests.security.conftest import API, client_for

DIST = Path(__file__).resolve().parents[2] / "frontend" / "dist"

# (method, path, extra headers, body, the status the request is answered with)
REQUESTS = [
    ("GET", f"{API}/ping", {}, None, 200),
    ("GET", f"{API}/mappings", {}, None, 200),
    ("GET", f"{API}/mappings/999999", {}, None, 404),
    ("POST", f"{API}/mappings", {}, {"name": ""}, 422),
    ("DELETE", f"{API}/ping", {}, None, 405),
    ("GET", "/openapi.json", {}, None, 200),
    ("GET", "/docs", {}, None, 200),
    ("GET", "/docs-assets/swagger-ui.css", {}, None, 200),
    ("GET", "/docs-assets/no-such-file.js", {}, None, 404),
    ("GET", "/", {}, None, 200),
    # the guards' refusals too: a foreign Host, a cross-site write, a body over the cap
    ("GET", f"{API}/mappings", {"Host": "attacker.example"}, None, 400),
    ("POST", f"{API}/mappings", {"Origin": "http://attacker.example"}, {}, 403),
    ("POST", f"{API}/mappings", {"Content-Length": str(10**9)}, None, 413),
]


def policy(header: str) -> dict[str, list[str]]:
    """A Content-Security-Policy as directive → its sources (one directive once)."""
    out: dict[str, list[str]] = {}
    for part in header.split(";"):
        name, *sources = part.split()
        assert name not in out, f"{name} twice in {header!r}"
        out[name] = sources
    return out


def sha256_source(text: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode()).digest()).decode() + "'"


def inline(tag: str, html: str) -> list[str]:
    """The text of every inline ``<tag>`` element (a script with ``src`` is not inline)."""
    return [m.group(2) for m in re.finditer(rf"<{tag}(\s[^>]*)?>(.*?)</{tag}>", html, re.S)
            if not re.search(r"\ssrc=", m.group(1) or "")]


def assert_common(r: httpx.Response) -> dict[str, list[str]]:
    assert r.headers.get("x-content-type-options") == "nosniff", r.headers
    assert r.headers.get("referrer-policy") == "same-origin", r.headers
    csp = policy(r.headers["content-security-policy"])
    assert csp["frame-ancestors"] == ["'none'"], csp
    for sources in csp.values():
        assert "'unsafe-inline'" not in sources and "'unsafe-eval'" not in sources, csp
        assert "*" not in sources, csp
    return csp


@pytest.mark.parametrize("method,path,headers,body,status", REQUESTS,
                         ids=[f"{m} {p} {s}" for m, p, _, _, s in REQUESTS])
def test_every_response_carries_the_headers(open_client, method, path, headers, body, status):
    r = open_client.request(method, path, headers=headers, json=body)
    assert r.status_code == status, r.text
    csp = assert_common(r)
    if path.startswith("/api/") or path == "/openapi.json":
        # data, never a page: nothing may load, run or frame it
        assert csp["default-src"] == ["'none'"], csp


def test_the_api_documentation_page_may_run_exactly_its_own_inline_script(open_client):
    r = open_client.get("/docs")
    scripts = inline("script", r.text)
    assert len(scripts) == 1 and "SwaggerUIBundle(" in scripts[0]  # the page's one inline script
    csp = assert_common(r)
    assert csp["script-src"] == ["'self'", sha256_source(scripts[0])], csp
    assert csp["default-src"] == ["'self'"] and csp["object-src"] == ["'none'"], csp
    assert csp["connect-src"] == ["'self'"], csp  # Swagger UI asks this service only


def test_the_placeholder_page_may_use_exactly_its_own_inline_style(open_client):
    r = open_client.get("/")
    assert "The browser app is not built" in r.text
    styles = inline("style", r.text)
    assert len(styles) == 1
    csp = assert_common(r)
    assert csp["style-src"] == ["'self'", sha256_source(styles[0])], csp
    assert csp["script-src"] == ["'self'"], csp


def test_the_browser_app_runs_only_its_own_files(default_settings: Settings):
    if not (DIST / "index.html").is_file():
        pytest.skip("frontend/dist is not built: run `npm run build` in frontend/ (make does)")
    with client_for(default_settings.model_copy(update={"frontend_dir": DIST})) as c:
        for path in ("/", "/index.html"):
            r = c.get(path)
            assert r.status_code == 200 and '<div id="root">' in r.text
            # the built app has no inline script or style to allow
            assert inline("script", r.text) == [] and inline("style", r.text) == []
            csp = assert_common(r)
            assert csp["default-src"] == ["'self'"], csp
            assert csp["script-src"] == ["'self'"], csp
            assert csp["style-src"] == ["'self'"], csp
            assert csp["object-src"] == ["'none'"] and csp["base-uri"] == ["'none'"], csp
        asset = re.search(r'src="\./(assets/[^"]+\.js)"', c.get("/").text).group(1)
        r = c.get(f"/{asset}")
        assert r.status_code == 200 and "javascript" in r.headers["content-type"]
        assert_common(r)


def test_a_cors_preflight_answered_by_the_cors_middleware_carries_them(default_settings):
    s = default_settings.model_copy(update={"cors_origins": ["http://hmi.example:3000"]})
    with client_for(s) as c:
        r = c.options(f"{API}/mappings", headers={"Origin": "http://hmi.example:3000",
                                                   "Access-Control-Request-Method": "POST"})
        assert r.status_code == 200
        assert r.headers["access-control-allow-origin"] == "http://hmi.example:3000"
        assert policy(r.headers["content-security-policy"])["default-src"] == ["'none'"]
        assert_common(r)


def test_the_event_stream_still_streams_and_carries_the_headers(open_server: LiveServer):
    """An event written after the stream opened arrives while the stream stays open: the
    middleware does not buffer the answer."""
    url = f"{open_server.url}{API}/events/stream"
    seen: list[str] = []
    opened = threading.Event()
    arrived = threading.Event()
    headers: dict[str, str] = {}

    def read() -> None:
        with httpx.Client(timeout=httpx.Timeout(10.0, read=10.0)) as c, c.stream("GET", url) as r:
            headers.update(r.headers)
            opened.set()
            for line in r.iter_lines():
                seen.append(line)
                if line == "event: mapping.created":
                    arrived.set()
                    return

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    assert opened.wait(10), "the stream did not open"
    assert headers["content-type"].startswith("text/event-stream")
    assert headers["cache-control"] == "no-cache"  # the route's own header is kept
    assert headers["x-content-type-options"] == "nosniff"
    assert policy(headers["content-security-policy"])["frame-ancestors"] == ["'none'"]
    with httpx.Client(base_url=open_server.url + API, timeout=10) as c:
        ok(c.post("/mappings", json=TABLE2_DISTANCE))
    assert arrived.wait(10), f"the event did not arrive while the stream was open: {seen}"
    reader.join(5)
