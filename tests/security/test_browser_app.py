"""The browser app and ``/docs`` in a real chromium (issue 12, Low):

- both work under their Content-Security-Policy without a single violation (and the policy is
  enforced: an injected inline script does not run), the app's live updates still stream, and
  its probe of the 3D view still reaches another port;
- a form of the service's own page keeps its ``Origin`` (the Referrer-Policy chosen for it);
- a ``?view=`` link someone sends repoints the 3D-view link for that page load only, unless the
  user presses Keep;
- a note such as ``=HYPERLINK(…)`` is exported to CSV as text a spreadsheet shows, not a formula
  it runs; numbers stay numbers.
"""

from __future__ import annotations

import csv
import re
import threading
from collections.abc import Iterator
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest

from changecal.config import Settings
from changecal.localserver import free_port
from tests.conftest import LiveServer, ok
from tests.e2e import conftest as e2e
from tests.e2e.cell import attempt, table2
from tests.e2e.conftest import wait_js

RECORD_VIOLATIONS = """
window.__csp = [];
document.addEventListener("securitypolicyviolation",
  (e) => window.__csp.push(`${e.violatedDirective} ${e.blockedURI}`));
"""
INJECT = """() => {
  const s = document.createElement("script");
  s.textContent = "window.__injected = true";
  document.head.appendChild(s);
}"""


@pytest.fixture
def app_server(default_settings: Settings) -> Iterator[LiveServer]:
    """The built browser app on a live service with the default rules (loopback names only)."""
    if not (e2e.DIST / "index.html").is_file():
        pytest.skip("frontend/dist is not built: run `npm run build` in frontend/ (make does)")
    with LiveServer(default_settings.model_copy(update={"frontend_dir": e2e.DIST})) as server:
        yield server


@pytest.fixture
def view_site(tmp_path: Path) -> Iterator[str]:
    """Something that answers on another port, as the simulated cell's 3D view does."""
    (tmp_path / "index.html").write_text("<!doctype html><title>3D view</title>")
    port = free_port()
    server = ThreadingHTTPServer(("127.0.0.1", port),
                                 partial(SimpleHTTPRequestHandler, directory=str(tmp_path)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{port}/"
    finally:
        server.shutdown()
        server.server_close()


class Watched:
    """A browser context that records every CSP violation (event and console) and page error."""

    def __init__(self, browser, name: str) -> None:
        self.context = browser.new_context(viewport=e2e.DESKTOP, accept_downloads=True)
        self.context.set_default_timeout(15_000)
        self.context.add_init_script(RECORD_VIOLATIONS)
        self.console: list[str] = []
        self.errors: list[str] = []
        self.name = name
        self.page = self.new_page()

    def new_page(self):
        page = self.context.new_page()
        page.on("console", lambda m: self.console.append(m.text)
                if "Content Security Policy" in m.text else None)
        page.on("pageerror", lambda e: self.errors.append(str(e)))
        return page

    def violations(self, page=None) -> list[str]:
        return [*(page or self.page).evaluate("window.__csp"), *self.console]

    def assert_enforced(self) -> None:
        """An inline script injected into the page does not run, and is reported: the policy is
        in force and this test would see a violation."""
        before = len(self.violations())
        self.page.evaluate(INJECT)
        wait_js(self.page, "window.__csp.length > 0")
        assert self.page.evaluate("window.__injected") is None
        assert len(self.violations()) > before
        self.page.screenshot(path=str(e2e.SCREENSHOTS / f"security-{self.name}.png"))

    def close(self) -> None:
        self.context.close()


@pytest.fixture
def watched(browser, request) -> Iterator[Watched]:
    e2e.SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    w = Watched(browser, request.node.name.removeprefix("test_"))
    yield w
    w.close()
    assert not w.errors, w.errors


def test_the_browser_app_works_under_its_policy(app_server, view_site, watched):
    with httpx.Client(base_url=f"{app_server.url}/api/v1", timeout=10) as api:
        post = lambda path, body=None: ok(api.post(path, json=body or {}))  # noqa: E731
        d, _ = table2(post)
        for x in (-60.0, 30.0, 120.0):
            attempt(post, d["id"], x)
        page = watched.page
        # the 3D view on another port, named by the address: the probe reaches it
        with page.expect_response(view_site) as probe:
            page.goto(f"{app_server.url}/?view={view_site}#/mappings/{d['id']}")
        assert probe.value.status == 200
        page.locator(".live.live").wait_for()  # the event stream is connected
        link = page.get_by_test_id("view-link")
        assert link.get_attribute("href") == view_site
        page.wait_for_timeout(300)
        assert "(not running)" not in link.inner_text()
        wait_js(page, "document.querySelector('[data-testid=function-tab]')?.dataset.active === '3'")
        page.get_by_test_id("function-plot").locator("canvas").first.wait_for()
        # live: a point learned now appears without a reload, through the stream
        attempt(post, d["id"], -150.0)
        wait_js(page, "document.querySelector('[data-testid=function-tab]')?.dataset.active === '4'")
        for tab, ready in (("History & success", "timeline"), ("Import & export", "data-tab")):
            page.get_by_role("tab", name=tab).click()
            page.get_by_test_id(ready).wait_for()
        page.goto(f"{app_server.url}/#/guidance")
        page.wait_for_timeout(300)
        page.goto(f"{app_server.url}/#/new")
        page.wait_for_timeout(300)
        assert watched.violations() == []
        watched.assert_enforced()


def test_the_api_documentation_works_under_its_policy(app_server, watched):
    page = watched.page
    page.goto(f"{app_server.url}/docs")
    ping = page.locator(".opblock", has=page.locator("[data-path='/api/v1/ping']"))
    ping.locator(".opblock-summary").click()
    ping.get_by_role("button", name="Try it out").click()
    ping.get_by_role("button", name="Execute").click()
    status = ping.locator(".live-responses-table tr.response .response-col_status").first
    status.wait_for()
    assert status.inner_text() == "200"
    assert page.locator(".opblock").count() > 20
    assert watched.violations() == []
    watched.assert_enforced()


FORM_POST = """() => {
  const f = Object.assign(document.createElement("form"), {method: "POST", action: "/api/v1/mappings"});
  document.body.appendChild(f);
  setTimeout(() => f.submit());  // after evaluate returns: the post navigates away
}"""


def test_a_form_of_the_services_own_page_keeps_its_origin(app_server, watched):
    """Referrer-Policy same-origin, not no-referrer: under no-referrer chromium sends
    ``Origin: null`` with a form post, and the cross-site check would refuse the service's own
    page (403). Here the post reaches the route, which refuses the empty form as a body (422)."""
    page = watched.page
    page.goto(f"{app_server.url}/#/mappings")
    page.get_by_test_id("mappings-page").wait_for()
    with page.expect_response(f"{app_server.url}/api/v1/mappings") as answer:
        page.evaluate(FORM_POST)
    assert answer.value.request.all_headers()["origin"] == app_server.url
    assert answer.value.status == 422, answer.value.text()


def href(page) -> str | None:
    """Where the 3D-view link points once the page has loaded; None: no link."""
    page.get_by_test_id("mappings-page").wait_for()
    page.wait_for_timeout(300)  # the service's /info has answered
    link = page.get_by_test_id("view-link")
    return link.get_attribute("href") if link.count() else None


def wait_href(page, url: str | None) -> None:
    if url is None:
        assert href(page) is None
    else:
        wait_js(page, "url => document.querySelector('[data-testid=view-link]')?.href === url", url)


def test_without_a_view_address_there_is_no_link_and_no_probe(app_server, watched):
    """A service without a simulated cell (no ``view_url``, no ``?view=``, nothing remembered):
    no 3D-view link, and no page load sends a request anywhere but to the service (each load
    used to probe http://<host>:8080, refused 36 times in a newcomer's session)."""
    page, base = watched.page, app_server.url
    elsewhere: list[str] = []
    page.on("request", lambda r: elsewhere.append(r.url) if not r.url.startswith(base) else None)
    for route in ("mappings", "guidance", "new", "mappings"):
        page.goto(f"{base}/#/{route}")
        page.locator(".topbar").wait_for()
        page.wait_for_timeout(300)
    assert href(page) is None
    assert elsewhere == []


def test_a_view_link_repoints_the_3d_view_for_that_page_load_only(app_server, watched):
    page, base = watched.page, app_server.url
    default = None  # the service has no view_url: no link until one is asked for
    page.goto(f"{base}/#/mappings")
    assert href(page) == default

    # A link someone sent: this page load's link goes there ...
    sent = "http://127.0.0.1:9/"
    page.goto(f"{base}/?view={sent}#/mappings")
    wait_href(page, sent)
    # ... and this browser's setting is untouched: the next visit has the default again
    page.goto(f"{base}/#/mappings")
    assert href(page) == default
    assert page.evaluate("localStorage.getItem('changecal.view')") is None
    assert page.get_by_test_id("view-keep").count() == 0

    # The user chooses to keep one: it holds from then on, without ?view=.
    mine = "http://127.0.0.1:8091/"
    page.goto(f"{base}/?view={mine}#/mappings")
    wait_href(page, mine)
    page.get_by_test_id("view-keep").click()
    page.get_by_test_id("view-keep").wait_for(state="detached")
    page.goto(f"{base}/#/mappings")
    wait_href(page, mine)

    # Another sent link does not change that either; an empty ?view= leaves it out for that
    # page load and forgets it only when the user says so.
    page.goto(f"{base}/?view={sent}#/mappings")
    wait_href(page, sent)
    page.goto(f"{base}/?view=#/mappings")
    wait_href(page, default)
    page.goto(f"{base}/#/mappings")
    wait_href(page, mine)
    page.goto(f"{base}/?view=#/mappings")
    page.get_by_test_id("view-forget").click()
    page.goto(f"{base}/#/mappings")
    assert href(page) == default

    # Not an http(s) address: ignored, and said so.
    page.goto(f"{base}/?view=javascript:alert(document.domain)#/mappings")
    page.get_by_test_id("view-refused").wait_for()
    assert href(page) == default
    assert page.get_by_test_id("view-keep").count() == 0


FORMULAS = ['=HYPERLINK("http://attacker.example/?leak="&A1,"click")', "@SUM(1+1)*cmd|' /C calc'!A0",
            "+1+1", "-1+1", "\t=1+1", "\r=1+1", "\t-1", "=1", "-"]
HARMLESS = ["datasheet 10 cm", "-3.5", "1+1=2", "", "it's 'quoted'"]


def test_csv_export_writes_formulas_as_text_and_numbers_as_numbers(app_server, watched):
    with httpx.Client(base_url=f"{app_server.url}/api/v1", timeout=10) as api:
        post = lambda path, body=None: ok(api.post(path, json=body or {}))  # noqa: E731
        d, _ = table2(post)
        notes = FORMULAS + HARMLESS
        for i, note in enumerate(notes):
            post(f"/mappings/{d['id']}/tuples", {"x": -3.5 - i, "s": 1.25 + i, "note": note})
        tuples = api.get(f"/mappings/{d['id']}/tuples").json()
        assert [t["note"] for t in tuples] == notes  # stored as written
    page = watched.page
    page.goto(f"{app_server.url}/#/mappings/{d['id']}/data")
    with page.expect_download() as info:
        page.get_by_test_id("export-tuples-csv").click()
    with Path(info.value.path()).open(newline="") as fh:
        cells = list(csv.reader(fh))
    rows = [dict(zip(cells[0], r, strict=True)) for r in cells[1:]]
    by_id = {int(r["id"]): r for r in rows}
    for t in tuples:
        row = by_id[t["id"]]
        # numbers are written as numbers, a negative one included
        assert row["x"] == repr(t["x"]).removesuffix(".0") and float(row["x"]) == t["x"]
        assert float(row["s"]) == t["s"]
        if t["note"] in FORMULAS:
            assert row["note"] == "'" + t["note"], row  # a leading ': shown, not run
        else:
            assert row["note"] == t["note"], row
    # no cell of the file starts with what a spreadsheet runs, but for a plain number
    for line in cells:
        for cell in line:
            assert cell[:1] not in ("=", "+", "-", "@", "\t", "\r") or is_number(cell), line


def is_number(cell: str) -> bool:
    return re.fullmatch(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?", cell) is not None
