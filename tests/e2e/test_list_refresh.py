"""The mappings list follows the cell without reading every mapping on every event (issue 13,
point 8: 11 requests per round): a change of one mapping reads that mapping's row again, and
only it; a new mapping reads the list again."""

from __future__ import annotations

import re

from tests.conftest import TABLE2_DISTANCE
from tests.e2e.conftest import wait_js


def test_a_change_of_one_mapping_reads_only_its_row_again(ui, post):
    ids = [post("/mappings", {**TABLE2_DISTANCE, "name": f"Line {k}"})["id"] for k in range(4)]
    ui.open("mappings")
    page = ui.page
    page.locator("[data-mapping-row='Line 3']").wait_for()
    page.wait_for_timeout(500)   # the live stream connects
    seen: list[str] = []
    page.on("request", lambda r: seen.append(r.url) if "/api/v1/" in r.url else None)

    post(f"/mappings/{ids[1]}/tuples", {"x": 10.0, "s": -5.0})
    cell = page.locator("[data-mapping-row='Line 1'] [data-col=tuples]")
    wait_js(page, "() => document.querySelector(\"[data-mapping-row='Line 1'] [data-col=tuples]\")"
                  ".textContent.trim() === '1'")
    assert cell.inner_text().strip() == "1"
    page.wait_for_timeout(400)
    touched = {int(m.group(1)) for u in seen if (m := re.search(r"/mappings/(\d+)", u))}
    assert touched == {ids[1]}, seen
    assert not any(re.search(r"/api/v1/mappings(\?|$)", u) for u in seen), seen

    post("/mappings", {**TABLE2_DISTANCE, "name": "Line 4"})
    page.locator("[data-mapping-row='Line 4']").wait_for()
