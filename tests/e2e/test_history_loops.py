"""The history of a Case 2 mapping tells a loop that needed no move from one that aligned with a
single motion (issue 13, point 8)."""

from __future__ import annotations

from tests.api.conftest import rotation_signal
from tests.conftest import TABLE2_ROTATION
from tests.e2e.conftest import wait_js


def test_a_loop_aligned_without_a_move_is_not_called_a_single_motion(ui, post):
    m = post("/mappings", TABLE2_ROTATION)
    post(f"/mappings/{m['id']}/reference",
         {"position": 0.0, "readings": {"sensor1": 300.0, "sensor2": 300.0}})
    lp = post(f"/mappings/{m['id']}/loops",
              {"readings": {"sensor1": 300.0 + rotation_signal(0.05), "sensor2": 300.0}})
    assert lp["status"] == "aligned" and lp["moves"] == 0
    ui.open(f"mappings/{m['id']}/history")
    item = ui.page.locator(f"[data-loop='{lp['id']}']")
    wait_js(ui.page, f"() => document.querySelector(\"[data-loop='{lp['id']}']\")")
    assert "no move needed" in item.inner_text()
    assert "single motion" not in item.inner_text()
    assert "today " in item.inner_text()     # a time always comes with its day
