"""The function tab warns when a mapping's noise band covers more than a third of its signal's
span over the range (issue 11: a ±10-count band on a ±20-count rotation signal let a rod 8° off
count as aligned), and says nothing when the signal is steep enough."""

from __future__ import annotations

from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION


def test_a_flat_signal_is_warned_about_and_a_narrower_band_clears_it(ui, post, api) -> None:
    r = post("/mappings", {**TABLE2_ROTATION, "initial_slope": 2.0})
    ui.open(f"mappings/{r['id']}")
    page = ui.page
    warning = page.get_by_test_id("band-warning")
    warning.wait_for()
    text = warning.inner_text()
    assert "covers 50% of the signal's span" in text
    assert "-5 to +5 deg" in text
    assert "50 % of the signal's span" in page.get_by_test_id("noise-band-stat").inner_text()
    ui.shot("flat-rotation")

    assert api.patch(f"/mappings/{r['id']}", json={"noise_band": 3.0}).status_code == 200
    page.reload()
    page.get_by_test_id("function-tab").wait_for()
    assert "15 % of the signal's span" in page.get_by_test_id("noise-band-stat").inner_text()
    assert page.get_by_test_id("band-warning").count() == 0

    d = post("/mappings", TABLE2_DISTANCE)
    ui.open(f"mappings/{d['id']}")
    page.get_by_test_id("function-tab").wait_for()
    assert page.get_by_test_id("noise-band-stat").is_visible()
    assert page.get_by_test_id("band-warning").count() == 0
    assert not ui.errors, ui.errors
