"""A real browser: a page from another origin (another port of this machine) that fires a
``no-cors`` fetch and an auto-submitted form at ``POST /attempts/{id}/confirm`` of an open
service, as the issue's probe did (it confirmed both attempts). Both reach the service and are
refused; both attempts still wait for a person."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest

from changecal.localserver import free_port
from tests.conftest import LiveServer
from tests.security.conftest import API, UNCONFIRMED, make_waiting, states

PAGE = """<!doctype html><html><head><title>cute cats</title></head><body>
<h1>Cute cats</h1>
<iframe name="sink" style="display:none"></iframe>
<form id="f" method="POST" action="{service}/attempts/{form_id}/confirm" target="sink">
  <input type="hidden" name="confirm" value="yes">
</form>
<script>
  fetch("{service}/attempts/{fetch_id}/confirm", {{method: "POST", mode: "no-cors"}})
    .then(() => {{ window.fetched = "answered"; }}, () => {{ window.fetched = "failed"; }});
  document.querySelector("iframe").addEventListener("load", () => {{ window.submitted = true; }});
  document.getElementById("f").submit();
</script></body></html>"""


@pytest.fixture
def attacker_site(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    """A tiny http.server on another port: another origin of this machine."""
    port = free_port()
    server = ThreadingHTTPServer(("127.0.0.1", port),
                                 partial(SimpleHTTPRequestHandler, directory=str(tmp_path)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{port}", tmp_path
    finally:
        server.shutdown()
        server.server_close()


class Recorder:
    """The headers of every confirm request that reaches the service (outside its guards)."""

    def __init__(self, app) -> None:
        self.app = app
        self.seen: list[dict[str, str]] = []

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] == "http" and scope["path"].endswith("/confirm"):
            self.seen.append({k.decode(): v.decode() for k, v in scope["headers"]})
        await self.app(scope, receive, send)


@pytest.fixture
def recorded_server(default_settings) -> Iterator[tuple[LiveServer, Recorder]]:
    server = LiveServer(default_settings)
    recorder = Recorder(server.server.config.app)
    server.server.config.app = recorder
    with server:
        yield server, recorder


def visit(browser, url: str) -> list[tuple[str, int]]:
    """Open ``url`` in a fresh context of the session's chromium; (attempt id, status) of every
    confirm request it made."""
    context = browser.new_context()
    try:
        page = context.new_page()
        page.set_default_timeout(15_000)
        responses = []
        page.on("response", lambda r: responses.append(r) if "/confirm" in r.url else None)
        page.goto(url)
        page.wait_for_function("window.fetched && window.submitted")
        page.wait_for_timeout(200)
        return sorted((r.url.rsplit("/", 2)[-2], r.status) for r in responses)
    finally:
        context.close()


def test_a_page_from_another_origin_confirms_nothing(browser, recorded_server, attacker_site):
    open_server, recorder = recorded_server
    site, root = attacker_site
    with httpx.Client(base_url=open_server.url, timeout=10) as api:
        waiting = make_waiting(api)
        service = open_server.url + API
        (root / "index.html").write_text(PAGE.format(service=service, form_id=waiting.guidance,
                                                     fetch_id=waiting.confirmation))
        answers = visit(browser, site + "/index.html")
        # both requests reached the service, from the other origin, and were refused
        assert answers == sorted((str(i), 403) for i in waiting.ids), answers
        assert [(h["origin"], h["sec-fetch-site"]) for h in recorder.seen] == [
            (site, "same-site")] * 2
        assert {h["sec-fetch-mode"] for h in recorder.seen} == {"no-cors", "navigate"}
        assert states(api, waiting) == {waiting.confirmation: "awaiting_confirmation",
                                        waiting.guidance: "awaiting_guidance"}
        assert set(states(api, waiting).values()) <= set(UNCONFIRMED)
        assert len(api.get(f"{API}/guidance").json()) == 2
