"""A new mapping with no learned point does not state which way its signal goes (issue 13,
point 8): the first guess is a guess; once a point is learned, the direction is stated."""

from __future__ import annotations

from tests.conftest import TABLE2_DISTANCE
from tests.e2e.conftest import wait_js


def test_the_direction_is_stated_only_once_learned(ui, post):
    m = post("/mappings", TABLE2_DISTANCE)
    post(f"/mappings/{m['id']}/reference", {"position": 100.0, "readings": {"sensor1": 400.0}})
    ui.open(f"mappings/{m['id']}")
    card = ui.page.get_by_test_id("allowed-correction")
    card.wait_for()
    assert "direction not learned yet" in card.inner_text()
    assert "signal rises as the part moves +" not in card.inner_text()
    post(f"/mappings/{m['id']}/tuples", {"x": 50.0, "s": -40.0})
    wait_js(ui.page, "() => document.querySelector('[data-testid=allowed-correction]')"
                     ".textContent.includes('signal falls as the part moves +')")
