"""Screens of any mapping speak of that mapping, not of the demo (issue 13, point 6): the
reference step does not ask for "the rod at the light barrier", and the import's example file
lies inside the mapping's range, in its signal's unit."""

from __future__ import annotations

FORCE = {"name": "Peg depth", "coordinate": "translation_z", "signal": "force", "signal_unit": "N",
         "noise_band": 0.3, "motion_alters_signal": True, "range_lo": 0.0, "range_hi": 15.0,
         "description": "how far the peg is pushed into the hole"}


def test_a_force_mapping_is_explained_in_its_own_words(ui, post):
    m = post("/mappings", FORCE)
    ui.open(f"mappings/{m['id']}/reference")
    step = ui.page.get_by_test_id("reference-step")
    text = step.inner_text()
    assert "light barrier" not in text and "rod" not in text
    assert "no translation along z (how far the peg is pushed into the hole)" in text

    ui.open(f"mappings/{m['id']}/data")
    ui.page.get_by_test_id("data-tab").wait_for()
    ui.page.get_by_text("Example file").click()
    lines = ui.page.get_by_test_id("example-seed-file").inner_text().strip().splitlines()
    assert lines[0] == "x,s,note" and len(lines) == 5
    xs = [float(line.split(",")[0]) for line in lines[1:]]
    ss = [float(line.split(",")[1]) for line in lines[1:]]
    assert all(0.0 <= x <= 15.0 for x in xs) and xs == sorted(xs), xs
    assert len(set(ss)) == 4 and all(abs(s) < 100 * FORCE["noise_band"] for s in ss), ss
    ui.shot("data-tab-example")


def test_the_paper_mapping_keeps_an_example_in_its_range(ui, post):
    from tests.e2e.cell import table2

    d, _ = table2(post)
    ui.open(f"mappings/{d['id']}/data")
    ui.page.get_by_text("Example file").click()
    lines = ui.page.get_by_test_id("example-seed-file").inner_text().strip().splitlines()[1:]
    xs = [float(line.split(",")[0]) for line in lines]
    assert min(xs) < 0 < max(xs) and all(-240 <= x <= 240 for x in xs), xs
