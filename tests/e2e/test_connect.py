"""'Connect your controller' (issue 13): the calls the mapping page shows are run as shown, with
curl and with the Python SDK, against the test's live service; the panel then says a reading
arrived. And the verdict on the page."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from changecal.config import Settings
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION, LiveServer, make_tokens, ok
from tests.e2e.conftest import Browser, wait_js

ROOT = Path(__file__).resolve().parents[2]
PLACEHOLDER = "<your controller token>"


def make_pair(base: str, headers: dict[str, str] | None = None) -> tuple[dict, dict]:
    """A Case 1 and a Case 2 mapping in a cell of their own, references recorded."""
    with httpx.Client(base_url=f"{base}/api/v1", timeout=10, headers=headers or {}) as c:
        d = ok(c.post("/mappings", json={**TABLE2_DISTANCE, "name": "Bench distance",
                                         "cell": "bench"}))
        r = ok(c.post("/mappings", json={**TABLE2_ROTATION, "name": "Bench rotation",
                                         "cell": "bench"}))
        d = ok(c.post(f"/mappings/{d['id']}/reference",
                      json={"position": 350.0, "readings": {"sensor1": 412.25}}))
        r = ok(c.post(f"/mappings/{r['id']}/reference",
                      json={"position": 0.0, "readings": {"sensor1": 412.0, "sensor2": 405.5}}))
    return d, r


def panel_steps(page) -> dict[str, str]:
    """The curl blocks of the panel, by step, exactly as the page shows them (opening the
    panel where it starts folded: on a phone's screen)."""
    panel = page.get_by_test_id("connect-panel")
    if panel.get_attribute("open") is None:
        panel.locator("summary").click()
    panel.locator("button[data-lang=curl]").click()
    page.get_by_test_id("curl-steps").wait_for()
    pairs = page.eval_on_selector_all("[data-testid=curl]",
                                      "els => els.map(e => [e.dataset.curlStep, e.textContent])")
    return dict(pairs)


def run_shell(*blocks: str, token: str | None = None) -> list[dict]:
    """Run blocks of the panel in one bash (stopping at the first failing command: curl
    --fail-with-body exits non-zero on any answer that is not 2xx); the JSON answers."""
    script = "\n".join(blocks)
    if token is not None:
        assert PLACEHOLDER in script
        script = script.replace(PLACEHOLDER, token)
    assert "<" not in script.replace("<your", ""), f"an unreplaced placeholder: {script}"
    done = subprocess.run(["bash", "-euo", "pipefail", "-c", script], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, f"exit {done.returncode}\n{script}\n{done.stdout}\n{done.stderr}"
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]


def run_python(page, token: str | None = None) -> str:
    page.get_by_test_id("connect-panel").locator("button[data-lang=python]").click()
    code = page.get_by_test_id("python").text_content()
    assert code.startswith("from changecal.sdk import ChangeCal")
    if token is not None:
        assert PLACEHOLDER in code
        code = code.replace(PLACEHOLDER, token)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT / "backend")})
    assert done.returncode == 0, f"{code}\n{done.stdout}\n{done.stderr}"
    return done.stdout


def last_reading(page) -> str:
    return page.get_by_test_id("last-reading").inner_text()


def open_mapping(ui: Browser, mapping: dict) -> None:
    ui.open(f"mappings/{mapping['id']}")
    ui.page.get_by_test_id("connect-panel").wait_for()
    wait_js(ui.page, "() => !document.querySelector('[data-testid=last-reading]')"
                     ".textContent.includes('…')")


def test_the_case_1_calls_run_as_shown_and_the_panel_sees_the_reading(ui, app_server) -> None:
    d, _ = make_pair(app_server.url)
    page = ui.page
    open_mapping(ui, d)
    panel = page.get_by_test_id("connect-panel")
    assert panel.get_attribute("open") is not None          # open while no reading came
    assert "none yet" in last_reading(page)
    assert page.get_by_test_id("connect-base").inner_text() == app_server.url
    assert page.get_by_test_id("docs-link").get_attribute("href") == f"{app_server.url}/docs"
    steps = panel_steps(page)
    assert list(steps) == ["setup", "estimate", "attempt", "right", "wrong", "reference-check"]
    assert f"API={app_server.url}/api/v1" in steps["setup"]
    assert "TOKEN" not in "".join(steps.values())           # this service needs none
    assert f'"$API/mappings/{d["id"]}/estimate"' in steps["estimate"]
    assert '{"readings": {"sensor1": 412.25}}' in steps["attempt"]   # the reference's reading
    ui.shot("01-panel", full_page=False)

    (est,) = run_shell(steps["setup"], steps["estimate"])
    assert est["mapping_id"] == d["id"] and est["change_detected"] is True   # 3 noise bands off
    assert est["x_est"] != 0 and "readings_advised" in est
    # the panel follows: "last reading received just now"
    wait_js(page, "() => document.querySelector('[data-testid=last-reading]').dataset.at !== ''")
    assert "just now" in last_reading(page) and "sensor1 = " in last_reading(page)

    started, right = run_shell(steps["setup"], steps["attempt"], steps["right"])
    assert started["state"] == "awaiting_check" and right["state"] == "learned"
    answers = run_shell(steps["setup"], steps["attempt"], steps["wrong"])
    assert [a["state"] for a in answers] == ["awaiting_check", "awaiting_guidance", "learned"]
    (check,) = run_shell(steps["setup"], steps["reference-check"])
    assert check["within_noise_band"] is True and check["re_referenced"] is False
    assert check["offset"] == pytest.approx(0.0, abs=1e-9)
    with httpx.Client(base_url=f"{app_server.url}/api/v1") as c:
        attempts = ok(c.get(f"/mappings/{d['id']}/attempts"))
        assert [a["state"] for a in attempts] == ["learned", "learned"]
        # the examples teach only what the mapping knows: no change at the reference
        assert all(abs(t["x"]) <= d["tolerance"] for t in ok(c.get(f"/mappings/{d['id']}/tuples")))

    out = run_python(page)
    assert "Attempt" in out
    with httpx.Client(base_url=f"{app_server.url}/api/v1") as c:
        assert len(ok(c.get(f"/mappings/{d['id']}/attempts"))) == 3
    ui.shot("02-after-the-calls")


def test_the_case_2_calls_run_a_corrective_loop_as_shown(ui, app_server) -> None:
    _, r = make_pair(app_server.url)
    page = ui.page
    open_mapping(ui, r)
    assert "none yet" in last_reading(page)
    steps = panel_steps(page)
    assert list(steps) == ["setup", "estimate", "loop", "loop-readings", "reference-check"]
    assert '"after_move": 1' in steps["loop-readings"]
    assert '"sensor1": 412, "sensor2": 405.5' in steps["loop-readings"]   # both channels

    started, after = run_shell(steps["setup"], steps["loop"], steps["loop-readings"])
    assert started["status"] == "running" and started["move"] is not None
    assert after["status"] == "aligned" and after["move"] is None     # back at the reference
    wait_js(page, "() => document.querySelector('[data-testid=last-reading]').dataset.at !== ''")
    assert "corrective loop" in last_reading(page)
    run_shell(steps["setup"], steps["estimate"])
    (check,) = run_shell(steps["setup"], steps["reference-check"])
    assert check["within_noise_band"] is True and check["re_referenced"] is False

    out = run_python(page)
    assert "aligned" in out
    with httpx.Client(base_url=f"{app_server.url}/api/v1") as c:
        loops = ok(c.get(f"/mappings/{r['id']}/loops"))
        assert [lp["status"] for lp in loops] == ["aligned", "aligned"]
    ui.shot("03-loop")


@pytest.fixture
def secured_controller(app_settings: Settings) -> Iterator[tuple[LiveServer, dict[str, str]]]:
    s = app_settings.model_copy(update={"auth": "required"})
    tokens = make_tokens(s, ("viewer", "operator", "controller"))
    with LiveServer(s) as server:
        yield server, tokens


def test_with_tokens_the_panel_shows_a_placeholder_that_a_controller_token_fills(
        browser, secured_controller, request) -> None:
    server, tokens = secured_controller
    d, r = make_pair(server.url, {"Authorization": f"Bearer {tokens['operator']}"})
    ui = Browser(browser, server.url, request.node.name)
    page = ui.page
    try:
        ui.open()
        page.get_by_label("API token").fill(tokens["viewer"])
        page.get_by_role("button", name="Sign in").click()
        page.get_by_test_id("viewer-banner").wait_for()
        open_mapping(ui, d)
        steps = panel_steps(page)
        text = page.get_by_test_id("connect-panel").inner_text()
        assert all(t not in text for t in tokens.values())           # never a real token
        assert f"TOKEN='{PLACEHOLDER}'" in steps["setup"]
        assert '-H "Authorization: Bearer $TOKEN"' in steps["estimate"]
        # as shown, without a token: refused (curl fails on the 401)
        done = subprocess.run(["bash", "-euo", "pipefail", "-c",
                               steps["setup"] + "\n" + steps["estimate"]],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 22 and "401" in done.stderr, done   # curl: an HTTP error
        (est,) = run_shell(steps["setup"], steps["estimate"], token=tokens["controller"])
        assert est["mapping_id"] == d["id"]
        run_shell(steps["setup"], steps["attempt"], steps["wrong"], token=tokens["controller"])
        wait_js(page, "() => document.querySelector('[data-testid=last-reading]').dataset.at")
        run_python(page, token=tokens["controller"])
        open_mapping(ui, r)
        steps = panel_steps(page)
        run_shell(steps["setup"], steps["loop"], steps["loop-readings"], steps["reference-check"],
                  token=tokens["controller"])
        run_python(page, token=tokens["controller"])
    finally:
        ui.close()
    assert not ui.errors, ui.errors


def test_the_verdict_is_on_the_page_and_in_the_list(ui, app_server) -> None:
    d, r = make_pair(app_server.url)
    page = ui.page
    open_mapping(ui, d)
    verdict = page.get_by_test_id("verdict")
    verdict.wait_for()
    assert verdict.get_attribute("data-ready") == "false"
    assert page.get_by_test_id("verdict-headline").inner_text().startswith(
        "Not ready yet: no executions yet")
    # before the first execution the advice is folded away (the reference and the controller
    # come first); it is one click away
    details = page.get_by_test_id("verdict-details")
    assert details.get_attribute("open") is None
    details.locator("summary").click()
    assert "Run 20 more executions" in page.get_by_test_id("verdict-advice").inner_text()
    # 20 right first time on a well-seeded function: ready, live
    with httpx.Client(base_url=f"{app_server.url}/api/v1") as c:
        import math
        def signal(x: float) -> float:
            return -150.0 * math.tanh(x / 120.0) - 0.1 * x
        ok(c.post(f"/mappings/{d['id']}/tuples/import", json={"tuples": [
            {"x": x, "s": signal(x)} for x in range(-240, 241, 20)]}))
        for i in range(20):
            x = -190.0 + 20 * i
            a = ok(c.post(f"/mappings/{d['id']}/attempts",
                          json={"readings": {"sensor1": 412.25 + signal(x)}}))
            assert abs(a["x_est"] - x) <= d["tolerance"]
            ok(c.post(f"/attempts/{a['id']}/check", json={"right": True}))
    wait_js(page, "() => document.querySelector('[data-testid=verdict]').dataset.ready === 'true'")
    headline = page.get_by_test_id("verdict-headline").inner_text()
    assert headline.startswith("Ready: 20 of the last 20 right first time (within ±10 mm); "
                               "expected error ±")
    ui.shot("04-ready")
    ui.open("mappings")
    page.locator("[data-mapping-row='Bench distance'] [data-testid=verdict-chip]").wait_for()
    assert page.locator("[data-mapping-row='Bench distance'] [data-testid=verdict-chip]"
                        ).inner_text() == "Ready"
    assert page.locator("[data-mapping-row='Bench rotation'] [data-testid=verdict-chip]"
                        ).inner_text() == "Not ready yet"


@pytest.mark.parametrize("width", [1440, 390])
def test_the_page_with_the_panel_and_the_verdict_fits_the_screen(browser, app_server, request,
                                                                 width) -> None:
    d, _ = make_pair(app_server.url)
    ui = Browser(browser, app_server.url, request.node.name,
                 viewport={"width": width, "height": 900})
    page = ui.page
    try:
        open_mapping(ui, d)
        page.get_by_test_id("verdict").wait_for()
        page.get_by_test_id("last-reading").get_by_text("none yet").wait_for()
        # as the page opens (no reading yet: the panel is open on a wide screen, folded on a
        # phone's), the panel and the verdict leave the tabs within reach: less than a screen
        # and a half down (they used to push them two screens down)
        page.wait_for_timeout(200)
        tabs = page.get_by_role("tablist").last.bounding_box()
        assert (page.get_by_test_id("connect-panel").get_attribute("open") is None) == (width < 700)
        panel_steps(page)
        for testid in ("verdict", "connect-panel"):
            box = page.get_by_test_id(testid).bounding_box()
            assert box is not None and box["x"] >= 0 and box["x"] + box["width"] <= width + 0.5
        overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
        path = ui.shot(f"mapping-page-{width}")
        Path(f"/tmp/changecal-connect-verdict-{width}.png").write_bytes(path.read_bytes())
        assert tabs is not None and tabs["y"] < 1.5 * 900, tabs
        assert overflow <= 0, f"{overflow} px wider than the {width} px screen"
    finally:
        ui.close()
    assert not ui.errors, ui.errors
