"""A mapping's settings as a file in the browser app (issue 13): download them, change one value
in the file, upload it, see the difference, apply it, see the change; a file with mistakes
shows every problem by its field and changes nothing.

Against the real service and its routes (GET /mappings/{id}/settings, POST /mappings-file).
"""

from __future__ import annotations

from pathlib import Path

import yaml

from tests.conftest import TABLE2_DISTANCE
from tests.e2e.conftest import wait_js


def test_download_change_upload_see_the_difference_and_apply(ui, api, post, tmp_path: Path
                                                             ) -> None:
    m = post("/mappings", TABLE2_DISTANCE)
    page = ui.page
    ui.open(f"mappings/{m['id']}/settings")
    panel = page.get_by_test_id("settings-file")
    panel.wait_for()

    # Download: the same file as `changecal export --mapping Distance`
    with page.expect_download() as info:
        panel.get_by_role("button", name="Download settings").click()
    download = info.value
    assert download.suggested_filename == "Distance.yaml"
    text = Path(download.path()).read_text(encoding="utf-8")
    assert text == api.get("/mappings-file", params={"mapping": "Distance"}).text
    doc = yaml.safe_load(text)
    assert (doc["changecal"], doc["kind"]) == (1, "mappings")
    assert doc["mappings"][0]["name"] == "Distance"
    assert doc["mappings"][0]["noise_band"] == 5.0

    # Change one value in the file, upload it: the difference, nothing changed yet
    edited = tmp_path / "Distance.yaml"
    edited.write_text(text.replace("noise_band: 5.0\n", "noise_band: 6.5  # new bracket\n"),
                      encoding="utf-8")
    page.get_by_test_id("settings-upload").set_input_files(str(edited))
    diff = page.get_by_test_id("settings-diff")
    diff.wait_for()
    rows = diff.locator("tbody tr")
    assert rows.count() == 1
    assert rows.first.get_attribute("data-field") == "noise_band"
    assert rows.first.locator("td").all_inner_texts() == ["noise_band", "5", "6.5"]
    assert "changes 1 setting of this mapping" in diff.inner_text()
    assert api.get(f"/mappings/{m['id']}").json()["noise_band"] == 5.0
    ui.shot("difference")

    # Apply: the service has it, and the page shows it
    diff.get_by_role("button", name="Apply this change").click()
    page.get_by_test_id("settings-applied").wait_for()
    assert "Applied: noise_band." in page.get_by_test_id("settings-applied").inner_text()
    after = api.get(f"/mappings/{m['id']}").json()
    assert (after["noise_band"], after["revision"]) == (6.5, m["revision"] + 1)
    wait_js(page, "() => document.querySelector('.facts').textContent.includes('±6.5')")
    assert page.get_by_test_id("settings-diff").count() == 0

    # The same file again: nothing to change
    page.get_by_test_id("settings-upload").set_input_files(str(edited))
    page.get_by_test_id("settings-unchanged").wait_for()

    # A file with mistakes: every problem, by its field; nothing changed
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("noise_band: 5.0\n", "noise_band: 0\n")
                   .replace("range_hi: 240.0\n", "range_hi: -300\n")
                   .replace("estimator: auto\n", "estimator: best\n"), encoding="utf-8")
    page.get_by_test_id("settings-upload").set_input_files(str(bad))
    problems = page.get_by_test_id("settings-problems")
    problems.wait_for()
    assert "The file has 3 problems; nothing was changed" in problems.inner_text()
    fields = problems.locator("li").evaluate_all("els => els.map(e => e.dataset.field)")
    assert sorted(fields) == ["estimator", "noise_band", "range_hi"]
    assert "greater than 0" in problems.locator('li[data-field="noise_band"]').inner_text()
    assert "must be greater than range_lo" in \
        problems.locator('li[data-field="range_hi"]').inner_text()
    assert api.get(f"/mappings/{m['id']}").json()["revision"] == after["revision"]
    ui.shot("problems")
