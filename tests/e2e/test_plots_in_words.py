"""Plots a screen reader can read (issue 13, points 7 and 8): each chart is named and described
in words, its numbers are a table under it, the time slider says which moment it shows, and the
success plot stays readable after hundreds of executions (rates per block, not two bands)."""

from __future__ import annotations

import math

from tests.e2e.cell import attempt, table2
from tests.e2e.conftest import wait_js

FUNCTION = "Change function: signal change (counts) for each displacement x (mm)"
CORRECTION = "Correction: the move (mm) the robot is told for each signal change (counts)"


def described(chart) -> str:
    """The words a screen reader reads for ``chart`` (its aria-describedby)."""
    return chart.evaluate("el => document.getElementById(el.getAttribute('aria-describedby')).textContent")


def _learn(post, mapping_id: int, n: int) -> None:
    for i in range(n):
        attempt(post, mapping_id, 180.0 * math.sin(1.7 * i + 0.3))


def test_the_function_plots_are_described_and_offered_as_tables(ui, post, api):
    d, _ = table2(post)
    _learn(post, d["id"], 8)
    ui.open(f"mappings/{d['id']}/function")
    page = ui.page
    plot = page.get_by_role("img", name=FUNCTION)
    plot.wait_for()
    words = described(plot)
    fn = api.get(f"/mappings/{d['id']}/function").json()
    assert f"{fn['tuples_used']} learned points in use" in words
    assert "From x = −240 mm to +240 mm" in words, words

    table = page.get_by_test_id("function-table")
    table.locator("summary").click()
    rows = table.locator("tbody tr")
    assert rows.count() == 11
    assert rows.first.locator("td").first.inner_text() == "−240 mm"
    assert rows.last.locator("td").first.inner_text() == "+240 mm"

    assert "the robot does not move" in described(page.get_by_role("img", name=CORRECTION))
    page.get_by_test_id("inverse-table").locator("summary").click()
    rows = page.get_by_test_id("inverse-table").locator("tbody tr")
    assert rows.count() == 11
    for row in rows.all():
        signal, move, error = row.locator("td").all_inner_texts()
        inside = abs(float(signal.replace("−", "-"))) <= fn["noise_band"]
        assert (move == "no move") == inside, (signal, move)
        assert move == "no move" or move.endswith(" mm")
        assert error.endswith(" mm") and not error.startswith(("+", "−"))


def test_the_time_slider_says_the_moment_it_shows(ui, post):
    d, _ = table2(post)
    _learn(post, d["id"], 6)
    ui.open(f"mappings/{d['id']}/function")
    slider = ui.page.get_by_role("slider", name="Moment shown")
    assert slider.get_attribute("aria-valuetext") == "now"
    slider.focus()
    for _ in range(400):  # keys, as a keyboard user moves it: back to before the last points
        ui.page.keyboard.press("ArrowLeft")
    text = wait_js(ui.page, "() => { const v = document.querySelector('[data-testid=time-slider]')"
                            ".getAttribute('aria-valuetext'); return v !== 'now' && v; }")
    assert "today " in text and "learned point" in text, text
    assert "1000" not in text


def test_after_hundreds_of_executions_the_success_plot_shows_blocks(ui, post, api):
    d, _ = table2(post)
    _learn(post, d["id"], 230)
    ui.open(f"mappings/{d['id']}/history")
    plot = ui.page.get_by_test_id("success-plot")
    plot.wait_for()
    assert plot.get_attribute("data-block") == "3"  # ceil(230 / 100)
    assert "each dot is the share of successes in a block of 3 executions" in \
        ui.page.get_by_test_id("success-blocks").inner_text()
    ui.page.get_by_test_id("success-table").locator("summary").click()
    rows = ui.page.get_by_test_id("success-table").locator("tbody tr")
    assert rows.count() == 77  # 76 blocks of 3 and one of 2
    assert rows.first.locator("td").first.inner_text() == "1–3"
    stats = api.get(f"/mappings/{d['id']}/stats").json()
    text = described(ui.page.get_by_role("img", name="Attempts right first time, per execution"))
    assert text.startswith(f"230 executions: {round(stats['overall_rate'] * 100)} % overall")


def test_a_short_history_keeps_a_dot_per_execution(ui, post):
    d, _ = table2(post)
    _learn(post, d["id"], 12)
    ui.open(f"mappings/{d['id']}/history")
    plot = ui.page.get_by_test_id("success-plot")
    plot.wait_for()
    assert plot.get_attribute("data-block") == "1"
    assert ui.page.get_by_test_id("success-blocks").count() == 0
    ui.page.get_by_test_id("success-table").locator("summary").click()
    assert ui.page.get_by_test_id("success-table").locator("tbody tr").count() == 12
