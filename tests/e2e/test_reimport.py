"""Re-importing rows that are stored already says so (issue 13, point 8: "All 5 rows are fine"
for an export read back in)."""

from __future__ import annotations

from tests.e2e.cell import table2

CSV = """x,s,note
-200,62.5,datasheet 10 cm
-100,31.0,datasheet 20 cm
"""


def test_rows_stored_already_are_marked_before_the_import(ui, post) -> None:
    page = ui.page
    d, _ = table2(post)
    post(f"/mappings/{d['id']}/tuples/import",
         {"tuples": [{"x": -200.0, "s": 62.5, "note": "datasheet 10 cm"}]})
    ui.open(f"mappings/{d['id']}/data")
    page.get_by_test_id("import-text").fill(CSV)
    page.get_by_test_id("import-check").click()
    preview = page.get_by_test_id("import-preview")
    preview.get_by_text("All 2 rows are fine, and 1 of them is stored already").wait_for()
    assert "One row has the x and s" in page.get_by_test_id("import-already-stored").inner_text()
    rows = preview.locator("[data-import-row]")
    assert "stored already" in rows.nth(0).inner_text()
    assert "stored already" not in rows.nth(1).inner_text()
