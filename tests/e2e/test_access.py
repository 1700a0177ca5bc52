"""Sign-in where the service requires tokens; a viewer sees everything and changes nothing.
And the layout on a tablet."""

from __future__ import annotations

import httpx

from tests.conftest import LiveServer
from tests.e2e.cell import P_REF, attempt, corrective_loop, distance_signal, table2
from tests.e2e.conftest import TABLET, Browser, wait_js

# Every control that is enabled must be marked as navigation (data-nav): anything else could
# change something. Write controls are marked data-write.
ENABLED_UNMARKED = """() => [...document.querySelectorAll('button, input, select, textarea')]
    .filter(e => !e.disabled && !e.closest('[data-nav]') && !e.hasAttribute('data-nav'))
    .map(e => e.outerHTML.slice(0, 120))"""
WRITE_CONTROLS = """() => [...document.querySelectorAll('[data-write]')]
    .map(e => ({html: e.outerHTML.slice(0, 100), disabled: e.disabled}))"""



def populate(base: str, token: str) -> tuple[dict, dict]:
    """Some of everything: both mappings, attempts, a loop, a seed, a discarded tuple, a pending step."""
    with httpx.Client(base_url=f"{base}/api/v1", timeout=10,
                      headers={"Authorization": f"Bearer {token}"}) as c:
        def post(path: str, body: dict | None = None) -> dict:
            r = c.post(path, json=body or {})
            assert r.status_code in (200, 201), r.text
            return r.json()

        d, r = table2(post)
        for x in (-120.0, 45.0, 160.0):
            attempt(post, d["id"], x)
        corrective_loop(post, r["id"], 6.0)
        seed = post(f"/mappings/{d['id']}/tuples", {"x": -200.0, "s": 60.0, "note": "datasheet"})
        post(f"/tuples/{seed['id']}/discard", {"reason": "wrong datasheet"})
        c.patch(f"/mappings/{d['id']}", json={"check_by": "person"}).raise_for_status()
        post(f"/mappings/{d['id']}/attempts", {"readings": {"sensor1": distance_signal(80.0)}})
        return d, r


PAGES = [  # route, what shows that it has loaded, whether it has write controls
    ("mappings", "mappings-table", True),
    ("mappings/{d}/function", "function-tab", True),
    ("mappings/{d}/history", "timeline", False),
    ("mappings/{d}/data", "data-tab", True),
    ("mappings/{d}/reference", "reference-step", True),
    ("mappings/{d}/settings", "mapping-editor", True),
    ("mappings/{r}/function", "function-tab", True),
    ("mappings/{r}/settings", "mapping-editor", True),
    ("mappings/new", "mapping-editor", True),
    ("guidance", "pending-steps", True),
]


def test_a_viewer_sees_everything_and_changes_nothing(browser, secured, request) -> None:
    server, tokens = secured
    d, r = populate(server.url, tokens["operator"])
    ui = Browser(browser, server.url, request.node.name)
    page = ui.page
    try:
        ui.open()
        page.get_by_test_id("signin").wait_for()
        ui.shot("01-sign-in")
        page.get_by_label("API token").fill("cc_not-a-token")
        page.get_by_role("button", name="Sign in").click()
        page.get_by_text("This token is not known to the service").wait_for()
        page.get_by_label("API token").fill(tokens["viewer"])
        page.get_by_role("button", name="Sign in").click()
        page.get_by_test_id("viewer-banner").wait_for()
        assert "viewer" in page.get_by_test_id("role").inner_text()
        page.locator(".live.live").wait_for()  # the event stream carries the token too

        for route, ready, has_writes in PAGES:
            ui.open(route.format(d=d["id"], r=r["id"]))
            page.get_by_test_id(ready).wait_for()
            page.wait_for_timeout(200)
            if "/function" in route:  # everything is visible: the points, the plots
                page.get_by_test_id("function-plot").wait_for()
                assert int(page.get_by_test_id("function-tab").get_attribute("data-active")) >= 1
            if route == "guidance":
                assert page.locator("[data-step]").count() == 1
            writes = page.evaluate(WRITE_CONTROLS)
            assert not has_writes or writes, f"{route}: no write controls found"
            assert all(w["disabled"] for w in writes), (route, [w for w in writes if not w["disabled"]])
            assert page.evaluate(ENABLED_UNMARKED) == [], route
            ui.shot(f"02-viewer-{route.replace('/', '-').format(d='distance', r='rotation')}")

        # The token survives a reload; signing out forgets it.
        page.reload()
        page.get_by_test_id("viewer-banner").wait_for()
        page.get_by_test_id("signout").click()
        page.get_by_test_id("signin").wait_for()
        assert page.evaluate("localStorage.getItem('changecal.token')") is None
        page.reload()
        page.get_by_test_id("signin").wait_for()

        # An operator may change things: the same controls are enabled.
        page.get_by_label("API token").fill(tokens["operator"])
        page.get_by_role("button", name="Sign in").click()
        ui.open(f"mappings/{d['id']}/function")
        page.get_by_test_id("function-tab").wait_for()
        assert not page.get_by_role("button", name="Discard").first.is_disabled()
        assert page.get_by_test_id("viewer-banner").count() == 0
    finally:
        ui.close()
    assert not ui.errors, ui.errors


def test_works_on_a_tablet(browser, app_server, post, request) -> None:
    d, r = table2(post, check_by="person")
    for x in (-150.0, -40.0, 70.0, 190.0):
        a = post(f"/mappings/{d['id']}/attempts", {"readings": {"sensor1": distance_signal(x)}})
        post(f"/attempts/{a['id']}/check", {"right": False, "guidance": "manual"})
        post(f"/attempts/{a['id']}/confirm")
        post(f"/attempts/{a['id']}/position", {"position": P_REF + x})
    corrective_loop(post, r["id"], -8.0)
    post(f"/mappings/{d['id']}/attempts", {"readings": {"sensor1": distance_signal(20.0)}})
    ui = Browser(browser, app_server.url, request.node.name, viewport=TABLET)
    page = ui.page
    try:
        routes = [("mappings", "mappings-table"), (f"mappings/{d['id']}/function", "function-plot"),
                  (f"mappings/{d['id']}/history", "success-plot"), ("guidance", "pending-steps"),
                  (f"mappings/{r['id']}/settings", "mapping-editor")]
        for route, ready in routes:
            ui.open(route)
            page.get_by_test_id(ready).wait_for()
            page.wait_for_timeout(250)
            # nothing sticks out sideways (the page does not scroll horizontally)
            assert page.evaluate("document.documentElement.scrollWidth <= window.innerWidth + 1"), route
            ui.shot(route.replace("/", "-"))
    finally:
        ui.close()
    assert not ui.errors, ui.errors


def test_the_link_to_the_3d_view(browser, app_settings, request) -> None:
    """Where the service says the simulated cell's view runs; `?view=` overrides it."""
    with LiveServer(app_settings.model_copy(update={"view_url": "http://127.0.0.1:8089"})) as server:
        ui = Browser(browser, server.url, request.node.name)
        try:
            ui.open()
            link = ui.page.get_by_test_id("view-link")
            wait_js(
                ui.page, "() => document.querySelector('[data-testid=view-link]')?.href === 'http://127.0.0.1:8089/'")
            assert link.get_attribute("target") == "_blank"
            ui.page.goto(f"{server.url}/?view=http://127.0.0.1:9/#/mappings")
            wait_js(
                ui.page, "() => document.querySelector('[data-testid=view-link]')?.href === 'http://127.0.0.1:9/'")
            link.get_by_text("(not running)").wait_for()  # nothing answers there
            ui.shot("01-view-link", full_page=False)
        finally:
            ui.close()
