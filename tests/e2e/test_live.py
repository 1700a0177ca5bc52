"""Live: the change function updates from the event stream while the cell works (no reload);
a guidance step answered in the browser while the controller polls; discard and restore."""

from __future__ import annotations

import threading
import time

import httpx

from tests.e2e.cell import P_REF, attempt, corrective_loop, distance_signal, table2
from tests.e2e.conftest import wait_js


def wait_attr(page, testid: str, attr: str, value: str, timeout: float = 15_000) -> None:
    wait_js(page,
        "([id, attr, value]) => document.querySelector(`[data-testid=${id}]`)?.dataset[attr] === value",
        arg=[testid, attr, value], timeout=timeout)


def test_plot_updates_live_from_attempts_and_a_corrective_loop(ui, post, api) -> None:
    page = ui.page
    d, r = table2(post)
    ui.open(f"mappings/{d['id']}")
    wait_attr(page, "function-tab", "active", "0")
    page.locator(".live.live").wait_for()  # subscribed to the event stream
    page.evaluate("window.__sameDocument = true")
    ui.shot("01-distance-before")

    # The controller works (plain HTTP); the plot follows without a reload.
    results = [attempt(post, d["id"], x) for x in (40.0, -90.0, 150.0, 15.0)]
    wait_attr(page, "function-tab", "active", "4")
    assert page.evaluate("window.__sameDocument") is True
    assert page.get_by_test_id("tuples-active").locator("tbody tr").count() == 4
    sources = {t["source"] for t in api.get(f"/mappings/{d['id']}/tuples").json()}
    assert sources & {"search", "confirmed_estimate"}

    # Hover a tuple: where it came from.
    tuple_id = api.get(f"/mappings/{d['id']}/tuples").json()[1]["id"]
    page.get_by_test_id("function-plot").scroll_into_view_if_needed()  # the mouse hovers what is on screen
    pos = page.eval_on_selector('[data-testid="function-plot"]', f"el => el.tuplePosition({tuple_id})")
    page.mouse.move(pos["x"], pos["y"])
    tip = page.get_by_test_id("tuple-tip")
    tip.wait_for()
    assert f"Tuple #{tuple_id}" in tip.inner_text()
    assert f"attempt #{results[1]['number']}" in tip.inner_text()
    ui.shot("02-distance-live-with-provenance", full_page=False)

    # The history: the attempts with their outcomes, and the success plot (Figure 8).
    page.get_by_role("tab", name="History & success").click()
    timeline = page.get_by_test_id("timeline")
    timeline.wait_for()
    assert timeline.locator("li.tl-item[data-attempt]").count() == 4
    page.get_by_test_id("success-plot").wait_for()
    assert page.get_by_test_id("executions").inner_text().startswith("Executions\n4")
    attempt(post, d["id"], -30.0)  # one more, while the history is open
    wait_js(page,
        "document.querySelectorAll('[data-testid=timeline] li.tl-item[data-attempt]').length === 5")
    ui.shot("03-distance-history")

    # Rotation: a corrective loop, live.
    ui.open(f"mappings/{r['id']}")
    wait_attr(page, "function-tab", "active", "0")
    loop = corrective_loop(post, r["id"], 7.5)
    assert loop["status"] == "aligned" and loop["tuples_learned"] >= 1
    wait_attr(page, "function-tab", "active", str(loop["tuples_learned"]))
    second = corrective_loop(post, r["id"], -6.0)
    total = loop["tuples_learned"] + second["tuples_learned"]
    wait_attr(page, "function-tab", "active", str(total))
    wait_attr(page, "function-tab", "tuplesUsed", str(total))
    ui.shot("04-rotation-live")

    # The time slider: the function as it stood before the loops.
    slider = page.get_by_test_id("time-slider")
    slider.focus()
    slider.press("Home")
    wait_attr(page, "function-tab", "live", "no")
    wait_attr(page, "function-tab", "tuplesUsed", "0")
    page.get_by_test_id("at-label").wait_for()
    ui.shot("05-rotation-as-it-stood")
    page.get_by_role("button", name="Back to now").click()
    wait_attr(page, "function-tab", "tuplesUsed", str(total))

    page.get_by_role("tab", name="History & success").click()
    page.get_by_test_id("timeline").locator("li.tl-item").nth(1).wait_for()
    page.get_by_test_id("timeline").locator("li.tl-item summary").first.click()  # the steps of a loop
    ui.shot("06-rotation-history")


class Controller(threading.Thread):
    """The robot controller of one attempt: it polls the service until a person has answered,
    reports the robot's position when a person has guided it there, and records every state."""

    def __init__(self, base: str, mapping_id: int, x: float, *, check: dict | None = None) -> None:
        super().__init__(daemon=True)
        self.base, self.mapping_id, self.x, self.check = base, mapping_id, x, check
        self.seen: list[str] = []
        self.failure: BaseException | None = None

    def run(self) -> None:
        try:
            with httpx.Client(base_url=f"{self.base}/api/v1", timeout=10) as c:
                a = c.post(f"/mappings/{self.mapping_id}/attempts",
                           json={"readings": {"sensor1": distance_signal(self.x)}}).json()
                state = a["state"]
                if self.check is not None:  # checked by a sensor on the robot
                    state = c.post(f"/attempts/{a['id']}/check", json=self.check).json()["state"]
                    self.seen.append(state)
                deadline = time.monotonic() + 60
                while state not in ("learned", "rejected", "cancelled") and time.monotonic() < deadline:
                    if state == "awaiting_position" or (state == "awaiting_guidance" and self.check):
                        # guided by a person, or found by the robot's search: report where
                        state = c.post(f"/attempts/{a['id']}/position",
                                       json={"position": P_REF + self.x}).json()["state"]
                        self.seen.append(state)
                        continue
                    time.sleep(0.2)
                    new = c.get(f"/attempts/{a['id']}").json()["state"]
                    if new != state:
                        self.seen.append(new)
                        state = new
        except BaseException as exc:  # noqa: BLE001
            self.failure = exc


def test_answer_guidance_steps_while_the_controller_polls(ui, post, api, app_server) -> None:
    page = ui.page
    d, _ = table2(post, check_by="person")
    ui.open("guidance")
    page.get_by_test_id("no-steps").wait_for()
    ui.open("mappings")  # the integrator looks at something else meanwhile
    page.get_by_test_id("mappings-table").wait_for()
    page.locator(".live.live").wait_for()

    robot = Controller(app_server.url, d["id"], 60.0)
    robot.start()

    # Visible and audible: a notice, a beep, a badge in the menu.
    notice = page.get_by_test_id("step-notice")
    notice.wait_for()
    assert ("Distance: The robot is at the estimated position. Is the gripper over the part?"
            in notice.inner_text())
    assert int(page.evaluate("document.body.dataset.beeps ?? '0'")) >= 1
    assert page.get_by_test_id("pending-count").inner_text() == "1"
    ui.shot("01-a-step-arrives", full_page=False)
    notice.get_by_role("button", name="Open Guidance").click()

    check = page.locator('[data-kind="check"]')
    check.wait_for()
    assert "Is the gripper over the part?" in check.get_by_test_id("instruction").inner_text()
    check.locator('[data-answer="no"]').click()
    page.get_by_test_id("after-answer").first.wait_for()
    assert "guide the robot onto the part by hand" in page.get_by_test_id("after-answer").first.inner_text()

    guide = page.locator('[data-kind="guide"]')
    guide.wait_for()
    instruction = guide.get_by_test_id("instruction").inner_text()
    assert instruction == "Jog the robot onto the part, then press Confirm."
    ui.shot("02-guide-by-hand")
    guide.locator('[data-answer="confirm"]').click()
    page.get_by_test_id("no-steps").wait_for()
    robot.join(timeout=20)
    assert robot.failure is None, robot.failure
    # The controller saw each answer, reported the guided position, and the point was learned.
    assert robot.seen == ["awaiting_guidance", "awaiting_position", "learned"]
    page.get_by_test_id("attempt-now").first.wait_for()
    assert "Learned: the part was at +60 mm" in page.get_by_test_id("attempt-now").first.inner_text()
    ui.shot("03-guided-and-learned")

    # A position found by the robot's own search, to be confirmed by a person: rejected here.
    api.patch(f"/mappings/{d['id']}",
              json={"check_by": "sensor", "confirm_positions": True}).raise_for_status()
    robot = Controller(app_server.url, d["id"], -45.0, check={"right": False, "guidance": "search"})
    robot.start()
    confirm = page.locator('[data-kind="confirm"]')
    confirm.wait_for()
    confirm.get_by_text("The robot found the part −45 mm from the reference").wait_for()
    ui.shot("04-confirm-a-found-position")
    confirm.locator('[data-answer="reject"]').click()
    page.get_by_test_id("no-steps").wait_for()
    assert "Rejected: nothing is learned" in page.get_by_test_id("after-answer").first.inner_text()
    robot.join(timeout=20)
    assert robot.failure is None, robot.failure
    assert robot.seen == ["awaiting_guidance", "awaiting_confirmation", "rejected"]
    ui.shot("05-answered")

    tuples = api.get(f"/mappings/{d['id']}/tuples").json()
    assert [(t["source"], t["x"]) for t in tuples] == [("manual_guidance", 60.0)]


def test_discard_and_restore_a_tuple_changes_the_curve_at_once(ui, post, api) -> None:
    page = ui.page
    d, _ = table2(post)
    seeds = [{"x": x, "s": distance_signal(x) - distance_signal(0), "note": "datasheet"}
             for x in (-200.0, -120.0, -50.0, 60.0, 140.0, 210.0)]
    seeds.append({"x": 100.0, "s": 60.0, "note": "misread"})  # an outlier of the wrong sign
    ok = post(f"/mappings/{d['id']}/tuples/import", {"tuples": seeds})
    outlier = ok["tuples"][-1]["id"]

    ui.open(f"mappings/{d['id']}")
    wait_attr(page, "function-tab", "active", "7")
    error_before = page.get_by_test_id("expected-error").inner_text()
    before = api.get(f"/mappings/{d['id']}/function", params={"points": 50}).json()

    row = page.locator(f'[data-testid="tuples-active"] [data-tuple="{outlier}"]')
    row.get_by_role("button", name="Discard").click()
    wait_attr(page, "function-tab", "active", "6")
    wait_attr(page, "function-tab", "discarded", "1")
    wait_attr(page, "function-tab", "tuplesUsed", "6")
    page.get_by_test_id("tuples-discarded").locator(f'[data-tuple="{outlier}"]').wait_for()
    assert f"Discarded tuple #{outlier}" in page.get_by_test_id("tuple-changed").inner_text()
    after = api.get(f"/mappings/{d['id']}/function", params={"points": 50}).json()
    assert after["tuples_used"] == 6 and after["curve"]["s"] != before["curve"]["s"]
    wait_js(page,
        "before => document.querySelector('[data-testid=expected-error]').innerText !== before",
        arg=error_before)
    ui.shot("01-outlier-discarded")

    row = page.get_by_test_id("tuples-discarded").locator(f'[data-tuple="{outlier}"]')
    row.get_by_role("button", name="Restore").click()
    wait_attr(page, "function-tab", "active", "7")
    wait_attr(page, "function-tab", "discarded", "0")
    restored = api.get(f"/mappings/{d['id']}/function", params={"points": 50}).json()
    assert restored["curve"]["s"] == before["curve"]["s"]
    ui.shot("02-outlier-restored")
