"""A long guidance queue (issue 12, Low): the Guidance page loads the oldest page of steps, not
all of them, and says how many wait in all."""

from __future__ import annotations

from tests.api.conftest import S_REF, distance_signal
from tests.conftest import TABLE2_DISTANCE
from tests.e2e.conftest import wait_js


def test_the_guidance_page_shows_the_oldest_page_and_says_how_many_wait(ui, post):
    m = post("/mappings", TABLE2_DISTANCE)
    post(f"/mappings/{m['id']}/reference", {"position": 100.0, "readings": {"sensor1": S_REF}})
    for k in range(103):
        a = post(f"/mappings/{m['id']}/attempts",
                 {"readings": {"sensor1": distance_signal(-80.0 + k % 40)}})
        post(f"/attempts/{a['id']}/check", {"right": False, "guidance": "manual"})
    ui.open("guidance")
    wait_js(ui.page, "() => document.querySelectorAll('[data-testid=pending-steps] > li').length")
    assert ui.page.locator("[data-testid=pending-steps] > li").count() == 100
    more = ui.page.get_by_test_id("more-steps")
    assert more.is_visible()
    assert "The oldest 100 of 103 steps" in ui.page.locator(".notice", has=more).inner_text()
