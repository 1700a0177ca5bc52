"""Drift in the browser: the warning on the mapping's page and the badge in the list, the
function before the drift beside the current one, dismissing (an operator may, a viewer may
not), the drift history and events, and the drift policy in the form.

The cell is the real service over HTTP: 25 attempts with a GP2D12-like sensor, then the sensor
is knocked (+12 counts) for 8 more, like tests/api/test_drift.py.
"""

from __future__ import annotations

import os
import random
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.conftest import TABLE2_DISTANCE
from tests.e2e.cell import P_REF, S_REF, OperatorClient, distance_signal
from tests.e2e.conftest import ROOT, Browser
from tests.e2e.test_access import ENABLED_UNMARKED, WRITE_CONTROLS

# Screenshots go to docs/screenshots/ only when asked (CHANGECAL_DOC_SHOTS=1), so that a test
# run never changes tracked files; otherwise to a temporary directory.
DOC_SHOTS = (ROOT / "docs" / "screenshots" if os.environ.get("CHANGECAL_DOC_SHOTS") == "1"
             else Path(tempfile.gettempdir()) / "changecal-shots")
TOLERANCE = 5.0  # mm: the grasp holds when the estimate is this close



class Cell(OperatorClient):
    """The robot controller and the integrator's scripts: plain HTTP with an operator token."""

    def distance(self, name: str, **config) -> dict:
        m = self.post("/mappings", {**TABLE2_DISTANCE, "name": name, **config})
        return self.post(f"/mappings/{m['id']}/reference",
                         {"position": P_REF, "readings": {"sensor1": S_REF}})

    def attempt(self, mapping_id: int, x: float, offset: float, rng: random.Random) -> dict:
        """Estimate, move, check by the second sensor; search when wrong."""
        a = self.post(f"/mappings/{mapping_id}/attempts",
                      {"readings": {"sensor1": distance_signal(x) + offset + rng.gauss(0.0, 0.5)}})
        if abs(a["x_est"] - x) <= TOLERANCE:
            return self.post(f"/attempts/{a['id']}/check", {"right": True})
        self.post(f"/attempts/{a['id']}/check", {"right": False, "guidance": "search"})
        return self.post(f"/attempts/{a['id']}/position", {"position": P_REF + x})

    def learn(self, mapping_id: int, n: int, *, offset: float = 0.0, seed: int = 0) -> None:
        rng = random.Random(seed)
        for _ in range(n):
            self.attempt(mapping_id, rng.uniform(-200, 200), offset, rng)

    def drifted(self, name: str, *, after: int = 0) -> dict:
        """A Distance mapping: 25 good attempts, 8 with the sensor +12 off, `after` more like that."""
        m = self.distance(name)
        self.learn(m["id"], 25)
        self.learn(m["id"], 8 + after, offset=12.0, seed=1)
        return self.get(f"/mappings/{m['id']}")

    def close(self) -> None:
        self.client.close()


@pytest.fixture
def cell(secured) -> Iterator[Cell]:
    server, tokens = secured
    c = Cell(server.url, tokens["operator"])
    yield c
    c.close()


@pytest.fixture
def signed_in(browser, secured, request) -> Iterator[Callable[[str], Browser]]:
    """Browsers signed in with a role's token (stored as the sign-in page stores it)."""
    server, tokens = secured
    opened: list[Browser] = []

    def open_as(role: str) -> Browser:
        ui = Browser(browser, server.url, f"{request.node.name}-{role}")
        ui.context.add_init_script(f"localStorage.setItem('changecal.token', '{tokens[role]}')")
        opened.append(ui)
        return ui

    yield open_as
    for ui in opened:
        ui.close()
    assert not [e for ui in opened for e in ui.errors], [ui.errors for ui in opened]


def doc_shot(target, name: str) -> Path:
    """A screenshot of a page or of one element (for the documentation: see DOC_SHOTS)."""
    DOC_SHOTS.mkdir(parents=True, exist_ok=True)
    path = DOC_SHOTS / name
    target.screenshot(path=str(path))
    return path


def test_drift_warning_plot_dismiss_and_history(cell, signed_in) -> None:
    m = cell.drifted("Distance")
    ep = m["drift"]
    assert ep is not None, "the sensor was knocked by +12 counts: the service should have seen it"
    assert ep["status"] == "open" and ep["unit"] == "mm"

    # A viewer sees the warning and may not dismiss it; every enabled control is navigation.
    viewer = signed_in("viewer")
    page = viewer.page
    viewer.open(f"mappings/{m['id']}")
    banner = page.get_by_test_id("drift-banner")
    banner.wait_for()
    assert page.get_by_test_id("drift-dismiss").is_disabled()
    assert "operator" in (page.get_by_test_id("drift-dismiss").get_attribute("title") or "")
    writes = page.evaluate(WRITE_CONTROLS)
    assert writes and all(w["disabled"] for w in writes), writes
    assert page.evaluate(ENABLED_UNMARKED) == []
    viewer.shot("01-viewer-sees-the-warning", full_page=False)

    # The operator: the badge in the list leads to the mapping.
    op = signed_in("operator")
    page = op.page
    op.open()
    row = page.locator(f'[data-mapping-row="{m["name"]}"]')
    badge = row.get_by_test_id("drift-badge")
    badge.wait_for()
    assert "drift" in badge.inner_text() and "mm" in badge.inner_text()
    assert "Drift detected" in (badge.get_attribute("title") or "")
    op.shot("02-list-badge", full_page=False)
    badge.click()

    # The warning: what, when, how large (task and signal units), what was done.
    banner = page.get_by_test_id("drift-banner")
    banner.wait_for()
    assert banner.get_attribute("data-episode") == str(ep["id"])
    assert ep["message"] in page.get_by_test_id("drift-message").inner_text()
    size_x = page.get_by_test_id("drift-size-x").inner_text()
    size_s = page.get_by_test_id("drift-size-s").inner_text()
    assert "mm" in size_x and f"{abs(ep['offset_x']):.1f}" in size_x, size_x
    assert f"{abs(ep['offset_s']):.1f}" in size_s, size_s
    actions = page.get_by_test_id("drift-actions").locator("li")
    assert actions.count() == len(ep["actions"])
    assert "Re-referenced" in actions.first.inner_text()

    # The plot: the function before the drift, dashed, with a legend.
    page.get_by_test_id("before-legend").wait_for()
    assert "before the drift" in page.get_by_test_id("before-legend").inner_text()
    assert "Where points were learned" in page.get_by_test_id("drift-compare").inner_text()
    page.wait_for_timeout(300)
    page.evaluate("window.scrollTo(0, 0)")
    doc_shot(page, "drift-warning.png")
    plot_card = page.locator("section.card", has=page.get_by_test_id("function-plot"))
    plot_card.scroll_into_view_if_needed()
    page.mouse.move(*_plot_point(page, 0.62))  # the readout compares now and before
    page.get_by_text("before the drift:").wait_for()
    doc_shot(plot_card, "drift-plot.png")

    # The points it affected: learned since the drift began, or re-learned because of it.
    page.get_by_test_id("drift-affected-link").click()
    page.get_by_test_id("drift-filter").wait_for()
    tuples = cell.get(f"/mappings/{m['id']}/tuples", limit=1000)
    since = ep["since_tuple_id"]
    affected_active = [t for t in tuples if t["active"] and t["id"] >= since]
    assert page.get_by_test_id("tuples-active").locator("tbody tr").count() == len(affected_active)
    assert page.get_by_test_id("tuples-discarded").locator("tbody tr").count() >= 1
    page.get_by_role("button", name="Show all points").click()
    page.get_by_test_id("drift-filter").wait_for(state="detached")

    # Dismissing, with a reason: the warning goes, the badge goes, the episode stays in the history.
    page.get_by_test_id("drift-dismiss").click()
    page.get_by_test_id("drift-reason").fill("sensor bracket tightened, reference checked")
    op.shot("03-dismiss-form", full_page=False)
    page.get_by_test_id("drift-dismiss-confirm").click()
    page.get_by_test_id("drift-dismissed").wait_for()
    assert page.get_by_test_id("drift-banner").count() == 0
    episode = cell.get(f"/mappings/{m['id']}/drift")[0]
    assert episode["status"] == "dismissed"
    assert episode["resolution"] == "sensor bracket tightened, reference checked"
    assert cell.get(f"/mappings/{m['id']}")["drift"] is None

    page.get_by_role("tab", name="History & success").click()
    history = page.get_by_test_id("drift-history")
    history.locator(f'tr[data-episode="{ep["id"]}"][data-status="dismissed"]').wait_for()
    assert "sensor bracket tightened" in history.inner_text()
    timeline = page.get_by_test_id("timeline")
    timeline.locator('[data-event="drift.dismissed"]').wait_for()
    assert "sensor bracket tightened" in timeline.locator('[data-event="drift.dismissed"]').inner_text()
    detected = timeline.locator('[data-event="drift.detected"]').inner_text()
    assert "Drift detected" in detected and "mm" in detected
    assert timeline.locator('[data-event="reference.recorded"]').count() == 2  # recorded, re-referenced
    op.shot("04-history-dismissed")

    op.open()
    page.get_by_test_id("mappings-table").wait_for()
    page.wait_for_timeout(300)
    assert row.get_by_test_id("drift-badge").count() == 0


def _plot_point(page, fraction: float) -> tuple[float, float]:
    box = page.locator('[data-testid="function-plot"] .u-over').bounding_box()
    assert box
    return box["x"] + box["width"] * fraction, box["y"] + box["height"] * 0.5


def test_a_resolved_episode_is_in_the_drift_history(cell, signed_in) -> None:
    """The sensor stays off by +12: after re-referencing the estimates agree again, and the
    episode resolves by itself; the list shows no badge, the history says how it ended."""
    m = cell.drifted("Resolves", after=14)
    episodes = cell.get(f"/mappings/{m['id']}/drift")
    assert episodes and episodes[0]["status"] == "resolved", episodes
    assert m["drift"] is None
    ui = signed_in("viewer")
    page = ui.page
    ui.open(f"mappings/{m['id']}/history")
    row = page.get_by_test_id("drift-history").locator(f'tr[data-episode="{episodes[0]["id"]}"]')
    row.wait_for()
    assert row.get_attribute("data-status") == "resolved"
    assert "resolved" in row.inner_text()
    page.get_by_test_id("timeline").locator('[data-event="drift.resolved"]').wait_for()
    assert page.get_by_test_id("drift-banner").count() == 0
    # the most recent episode's "before" curve is still drawn
    page.get_by_role("tab", name="Change function").click()
    page.get_by_test_id("before-legend").wait_for()
    ui.shot("01-resolved-history-and-plot")
    ui.open()
    page.get_by_test_id("mappings-table").wait_for()
    assert page.get_by_test_id("drift-badge").count() == 0


def field(page, name: str):
    return page.locator(f'[data-field="{name}"]').locator("input, select").first


def test_the_drift_policy_in_the_form(cell, signed_in) -> None:
    ui = signed_in("operator")
    page = ui.page
    ui.open("mappings/new")
    page.get_by_test_id("mapping-editor").wait_for()
    page.get_by_role("button", name="Distance", exact=True).click()
    policy = field(page, "drift_policy")
    assert policy.input_value() == "auto"
    values = page.eval_on_selector('[data-field="drift_policy"] select',
                                   "s => [...s.options].map(o => o.value)")
    assert values == ["auto", "none", "window", "forgetting"]
    help_ = page.locator('[data-field="drift_policy"] .field-help')
    assert "records the reference again" in help_.inner_text()
    for hidden in ("drift_window", "drift_window_age_s", "drift_half_life"):
        assert page.locator(f'[data-field="{hidden}"]').count() == 0

    policy.select_option("forgetting")
    assert "half as much" in help_.inner_text()
    page.locator('[data-field="drift_half_life"]').wait_for()
    assert page.locator('[data-field="drift_window"]').count() == 0

    policy.select_option("window")
    assert "newest" in help_.inner_text()
    assert page.locator('[data-field="drift_half_life"]').count() == 0
    field(page, "drift_window").fill("1")  # refused as typed, in the form's words, by the field
    page.get_by_role("button", name="Create mapping").click()
    error = page.locator('[data-error-for="drift_window"]')
    error.wait_for()
    assert "The newest points used must be at least 2" in error.inner_text()
    error.scroll_into_view_if_needed()
    ui.shot("01-refused-window", full_page=False)
    field(page, "drift_window").fill("40")
    field(page, "drift_window_age_s").fill("3600")
    page.get_by_role("button", name="Create mapping").click()
    page.get_by_test_id("reference-step").wait_for()
    created = next(x for x in cell.get("/mappings") if x["name"] == "Distance")
    assert (created["drift_policy"], created["drift_window"],
            created["drift_window_age_s"]) == ("window", 40, 3600)

    # Editing: forgetting, with a half-life; only what changed is sent.
    ui.open(f"mappings/{created['id']}/settings")
    policy = field(page, "drift_policy")
    policy.wait_for()
    assert policy.input_value() == "window"
    assert field(page, "drift_window").input_value() == "40"
    policy.select_option("forgetting")
    field(page, "drift_half_life").fill("12")
    page.get_by_role("button", name="Save changes").click()
    page.get_by_text("Saved: drift policy, drift half life").wait_for()
    now = cell.get(f"/mappings/{created['id']}")
    assert (now["drift_policy"], now["drift_half_life"], now["drift_window"]) == ("forgetting", 12, 40)
    page.locator('[data-testid="drift-settings"]').scroll_into_view_if_needed()
    ui.shot("02-forgetting-saved", full_page=False)
