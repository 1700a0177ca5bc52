"""Seed tuples imported from a CSV (preview, every row's errors via dry_run) and the exports."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from tests.e2e.cell import attempt, table2
from tests.e2e.conftest import wait_js

BAD_CSV = """x,s,note
-200,62.5,datasheet 10 cm
300,-80,beyond the range
50,abc,typo
100,-30.5,datasheet 40 cm
"""
GOOD_CSV = """x,s,note
-200,62.5,datasheet 10 cm
-100,31.0,datasheet 20 cm
50,-16.0,datasheet 30 cm
100,-30.5,datasheet 40 cm
"""


def download(page, testid: str) -> Path:
    with page.expect_download() as info:
        page.get_by_test_id(testid).click()
    return Path(info.value.path())


def test_import_seed_tuples_with_row_errors_then_export_csv_and_json(ui, post, api) -> None:
    page = ui.page
    d, _ = table2(post)
    done = [attempt(post, d["id"], x) for x in (-60.0, 30.0, 120.0)]
    ui.open(f"mappings/{d['id']}/data")
    page.get_by_test_id("data-tab").wait_for()

    # A file with two bad rows: the preview names both, and nothing is stored.
    page.get_by_test_id("import-text").fill(BAD_CSV)
    page.get_by_test_id("import-check").click()
    preview = page.get_by_test_id("import-preview")
    preview.wait_for()
    preview.get_by_text("2 of 4 rows need a change").wait_for()
    rows = preview.locator("[data-import-row]")
    assert rows.count() == 4
    assert "lies outside the mapping's range" in rows.nth(1).inner_text()
    assert "“abc” is not a number" in rows.nth(2).inner_text()
    assert "✓" in rows.nth(0).inner_text() and "✓" in rows.nth(3).inner_text()
    assert page.get_by_test_id("import-go").is_disabled()
    ui.shot("01-import-rows-refused")
    assert len(api.get(f"/mappings/{d['id']}/tuples").json()) == 3

    # Fixed: all rows fine, the preview shows what will be stored; import.
    page.get_by_test_id("import-text").fill(GOOD_CSV)
    page.get_by_test_id("import-check").click()
    preview.get_by_text("All 4 rows are fine").wait_for()
    ui.shot("02-import-preview")
    page.get_by_test_id("import-go").click()
    assert "Imported 4 seed points" in page.get_by_test_id("import-result").inner_text()
    tuples = api.get(f"/mappings/{d['id']}/tuples").json()
    seeds = [t for t in tuples if t["source"] == "seed"]
    assert [(t["x"], t["s"], t["note"]) for t in seeds] == [
        (-200.0, 62.5, "datasheet 10 cm"), (-100.0, 31.0, "datasheet 20 cm"),
        (50.0, -16.0, "datasheet 30 cm"), (100.0, -30.5, "datasheet 40 cm")]

    # Export the tuples as CSV: one row per tuple, as the service has them.
    path = download(page, "export-tuples-csv")
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["id"]) for r in rows] == [t["id"] for t in tuples]
    for row, t in zip(rows, tuples, strict=True):
        assert float(row["x"]) == t["x"] and float(row["s"]) == t["s"]
        assert float(row["x_uncertainty"]) == t["x_uncertainty"]
        assert row["source"] == t["source"] and row["unit"] == "mm"
        assert row["active"] == "true"
        assert row["attempt_id"] == (str(t["attempt_id"]) if t["attempt_id"] else "")
    assert {r["attempt_id"] for r in rows if r["attempt_id"]} == {str(a["id"]) for a in done}

    # ... and as JSON, and the history (one row per attempt, with its success).
    data = json.loads(download(page, "export-tuples-json").read_text())
    assert data["mapping"]["name"] == "Distance" and len(data["tuples"]) == 7
    with download(page, "export-history-csv").open(newline="") as fh:
        history = list(csv.DictReader(fh))
    stats = api.get(f"/mappings/{d['id']}/stats").json()
    assert [int(h["id"]) for h in history] == [a["id"] for a in done]
    assert [h["success"] for h in history] == [str(o["success"]).lower() for o in stats["outcomes"]]
    assert all(h["kind"] == "attempt" and h["outcome"] == "learned" for h in history)
    full = json.loads(download(page, "export-history-json").read_text())
    assert len(full["attempts"]) == 3 and full["stats"]["executions"] == 3
    assert any(e["kind"] == "tuple.imported" for e in full["events"])
    ui.shot("03-after-import")

    # The curve uses the seeds at once.
    page.get_by_role("tab", name="Change function").click()
    wait_js(page, "document.querySelector('[data-testid=function-tab]')?.dataset.active === '7'")
    ui.shot("04-function-with-seeds")


# JavaScript's Number() reads all of these as numbers (16, 1, 7, Infinity, 0 for a blank);
# in a CSV file they are typos or another program's notation
NOT_NUMBERS_CSV = """x,s,note
0x10,5,hexadecimal
16,0b1,binary
0o7,5,octal
1e,5,exponent without digits
Infinity,5,infinite
-Infinity,5,infinite
1_000,5,digit separator
 ,5,blank
-3.5,1.2e1,fine
+2,.5,fine
1e2,-4E-1,fine
"""


def test_import_takes_only_plain_decimal_numbers(ui, post, api) -> None:
    page = ui.page
    d, _ = table2(post)
    ui.open(f"mappings/{d['id']}/data")
    page.get_by_test_id("import-text").fill(NOT_NUMBERS_CSV)
    page.get_by_test_id("import-check").click()
    preview = page.get_by_test_id("import-preview")
    preview.get_by_text("8 of 11 rows need a change").wait_for()
    rows = preview.locator("[data-import-row]")
    checks = [rows.nth(i).locator("td").last.inner_text() for i in range(rows.count())]
    expected = ["x: “0x10” is not a number", "s: “0b1” is not a number",
                "x: “0o7” is not a number", "x: “1e” is not a number",
                "x: “Infinity” is not a number", "x: “-Infinity” is not a number",
                "x: “1_000” is not a number", "x: missing"]
    for check, problem in zip(checks, expected, strict=False):
        assert check.startswith(problem), (check, problem)
    assert all("✓" in c for c in checks[8:]), checks
    assert page.get_by_test_id("import-go").is_disabled()
    ui.shot("05-import-not-numbers")

    # the plain decimal ones, alone, are read as written
    fine = "x,s,note\n" + "".join(NOT_NUMBERS_CSV.splitlines(keepends=True)[9:])
    page.get_by_test_id("import-text").fill(fine)
    page.get_by_test_id("import-check").click()
    preview.get_by_text("All 3 rows are fine").wait_for()
    page.get_by_test_id("import-go").click()
    page.get_by_test_id("import-result").wait_for()
    tuples = api.get(f"/mappings/{d['id']}/tuples").json()
    assert [(t["x"], t["s"]) for t in tuples] == [(-3.5, 12.0), (2.0, 0.5), (100.0, -0.4)]
