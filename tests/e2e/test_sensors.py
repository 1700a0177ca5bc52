"""Sensors in the browser: the tracked offset of each physical sensor a mapping reads, on the
mapping's page — applied offset, estimate ± σ, the decided offset and the automatic bound, a
sensor that waits for an operator — and an operator's reset with a reason and its undo (a
viewer sees it all and may change nothing).

The controller's side is plain HTTP, like tests/api/test_sensors.py: reference readings of
sensor1 at the reference, then a step of 40 counts, beyond the automatic bound.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from tests.conftest import TABLE2_DISTANCE
from tests.e2e.cell import P_REF, S_REF, OperatorClient
from tests.e2e.conftest import ROOT, Browser, wait_js
from tests.e2e.test_access import ENABLED_UNMARKED, WRITE_CONTROLS

ARTIFACTS = ROOT / "test-artifacts"
CELL = "cell-7"
NINE = 9     # readings per post: one post is nearly exact
STEP = 40.0  # counts: beyond the bound (3 noise bands of 5)
PHONE = {"width": 390, "height": 844}


def sig(v: float) -> str:
    """A signal value as the browser app writes it (format.ts `sig`): "+15.0", "−2.50", "0.00"."""
    text = f"{abs(v):.1f}" if abs(v) >= 10 else f"{abs(v):.2f}"
    if v > 0:
        return f"+{text}"
    return f"−{text}" if v < 0 and text.strip("0.") else text


class Controller(OperatorClient):
    """The robot controller and the integrator's scripts, with an operator token."""

    def sensor(self, channel: str = "sensor1") -> dict:
        return next(s for s in self.get(f"/cells/{CELL}/sensors") if s["channel"] == channel)

    def reference_readings(self, mapping_id: int, value: float) -> dict:
        return self.post(f"/cells/{CELL}/reference-readings",
                         {"readings": {"sensor1": [value] * NINE}, "mapping": mapping_id})


@pytest.fixture
def controller(secured) -> Iterator[Controller]:
    server, tokens = secured
    c = Controller(server.url, tokens["operator"])
    yield c
    c.client.close()


@pytest.fixture
def signed_in(browser, secured, request) -> Iterator[Callable[..., Browser]]:
    server, tokens = secured
    opened: list[Browser] = []

    def open_as(role: str, viewport: dict | None = None) -> Browser:
        ui = Browser(browser, server.url, f"{request.node.name}-{role}", viewport)
        ui.context.add_init_script(f"localStorage.setItem('changecal.token', '{tokens[role]}')")
        opened.append(ui)
        return ui

    yield open_as
    for ui in opened:
        ui.close()
    assert not [e for ui in opened for e in ui.errors], [ui.errors for ui in opened]


def shown(card, testid: str) -> str:
    return card.get_by_test_id(testid).inner_text()


def wait_offset(page, card, offset: float) -> None:
    """Until the card shows `offset` as the applied offset (the page reloads the list)."""
    wait_js(page,
        "([el, v]) => Math.abs(Number(el.dataset.offset) - v) < 1e-6",
        arg=[card.element_handle(), offset])
    assert sig(offset) in shown(card, "sensor-offset")


def test_a_mapping_without_reference_readings_says_how_to_post_them(controller, signed_in) -> None:
    m = controller.post("/mappings", {**TABLE2_DISTANCE, "name": "Quiet", "cell": CELL})
    ui = signed_in("viewer")
    ui.open(f"mappings/{m['id']}/reference")
    empty = ui.page.get_by_test_id("sensors-empty")
    empty.wait_for()
    assert "No reference readings yet for this cell's sensors" in empty.inner_text()
    assert f"/cells/{CELL}/reference-readings" in empty.inner_text()
    # the mapping's page itself shows no sensor panel until a sensor it reads is tracked
    ui.open(f"mappings/{m['id']}")
    ui.page.get_by_test_id("function-tab").wait_for()
    assert ui.page.get_by_test_id("sensors").count() == 0


def test_a_step_beyond_the_bound_waits_then_reset_and_undo(controller, signed_in) -> None:
    m = controller.post("/mappings", {**TABLE2_DISTANCE, "name": "Distance", "cell": CELL})
    controller.post(f"/mappings/{m['id']}/reference",
                    {"position": P_REF, "readings": {"sensor1": S_REF}})
    controller.reference_readings(m["id"], S_REF)
    for _ in range(2):  # two outliers on one side: a step
        controller.reference_readings(m["id"], S_REF + STEP)
    s1 = controller.sensor()
    cap = s1["max_step"]
    assert s1["needs_operator"] and 0 < s1["offset"] <= cap < s1["estimate"], s1
    assert s1["estimate"] == pytest.approx(STEP, abs=0.5)

    # A viewer sees the sensor and may not reset it; every enabled control is navigation.
    viewer = signed_in("viewer")
    page = viewer.page
    viewer.open(f"mappings/{m['id']}")
    card = page.locator('[data-testid="sensor"][data-channel="sensor1"]')
    card.wait_for()
    assert card.get_by_test_id("sensor-waits").is_visible()
    assert card.get_by_test_id("sensor-reset").is_disabled()
    assert "operator" in (card.get_by_test_id("sensor-reset").get_attribute("title") or "")
    writes = page.evaluate(WRITE_CONTROLS)
    assert writes and all(w["disabled"] for w in writes), writes
    assert page.evaluate(ENABLED_UNMARKED) == []

    # The operator: applied offset, estimate ± σ, decided offset and bound, the wait.
    op = signed_in("operator")
    page = op.page
    op.open(f"mappings/{m['id']}")
    card = page.locator('[data-testid="sensor"][data-channel="sensor1"]')
    card.wait_for()
    page.get_by_test_id("drift-banner").wait_for()  # where the operator decides
    assert sig(s1["offset"]) in shown(card, "sensor-offset")
    assert sig(s1["estimate"]) in shown(card, "sensor-estimate")
    assert "±" in shown(card, "sensor-estimate")
    assert sig(s1["decided_offset"]) in shown(card, "sensor-decided")
    assert f"±{sig(cap).lstrip('+')}" in shown(card, "sensor-bound")
    assert "waits for an operator" in shown(card, "sensor-waits")
    assert sig(s1["pending"]) in shown(card, "sensor-waits-text")
    assert "drift warning" in shown(card, "sensor-waits-text")
    assert f"up to ±{sig(cap).lstrip('+')} from the decided offset by itself" in card.inner_text()
    card.get_by_test_id("sensor-plot").locator("canvas").wait_for()
    card.locator("summary", has_text="as a table").click()
    rows = card.get_by_test_id("sensor-history").locator("tbody tr")
    assert rows.count() == len(s1["history"])
    assert "held at the automatic bound" in rows.first.inner_text()
    assert sig(s1["estimate"]) in rows.first.inner_text()
    card.locator("summary", has_text="as a table").click()
    card.scroll_into_view_if_needed()
    page.wait_for_timeout(300)
    page.evaluate("window.scrollTo(0, 0)")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "sensors.png"), full_page=True)
    assert card.get_by_test_id("sensor-undo").is_disabled()  # nothing reset yet

    # Reset with a reason: the offset is 0, nothing waits any more.
    card.get_by_test_id("sensor-reset").click()
    card.get_by_test_id("sensor-reason").fill("bracket re-mounted, sensor checked")
    card.get_by_test_id("sensor-confirm").click()
    card.get_by_test_id("sensor-done").wait_for()
    wait_offset(page, card, 0.0)
    after = controller.sensor()
    assert after["offset"] == 0.0 and after["history"][0]["kind"] == "reset"
    assert "bracket re-mounted" in after["history"][0]["note"]
    assert (card.get_by_test_id("sensor-waits").count() > 0) == after["needs_operator"]
    op.shot("01-reset", full_page=False)

    # Undo: the offset and the wait are back as they were.
    card.get_by_test_id("sensor-undo").click()
    card.get_by_test_id("sensor-reason").fill("wrong sensor")
    card.get_by_test_id("sensor-confirm").click()
    wait_offset(page, card, s1["offset"])
    back = controller.sensor()
    assert back["offset"] == pytest.approx(s1["offset"])
    assert back["estimate"] == pytest.approx(s1["estimate"])
    assert back["history"][0]["kind"] == "undo"
    assert sig(back["estimate"]) in shown(card, "sensor-estimate")
    if back["needs_operator"]:
        card.get_by_test_id("sensor-waits").wait_for()
    assert card.get_by_test_id("sensor-undo").is_disabled()  # the one reset is undone
    op.shot("02-undone", full_page=False)

    # A phone: nothing sticks out sideways.
    phone = signed_in("operator", PHONE)
    phone.open(f"mappings/{m['id']}")
    card = phone.page.locator('[data-testid="sensor"][data-channel="sensor1"]')
    card.wait_for()
    card.get_by_test_id("sensor-plot").locator("canvas").wait_for()
    card.get_by_test_id("sensor-reset").click()
    card.get_by_test_id("sensor-form").wait_for()
    phone.page.wait_for_timeout(300)
    phone.page.evaluate("window.scrollTo(0, 0)")  # the sticky top bar stays on top
    phone.page.screenshot(path=str(ARTIFACTS / "sensors-390.png"), full_page=True)
    overflow = phone.page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
    assert overflow <= 0, f"the page is {overflow} px wider than a 390 px screen"
