"""The issue's force-sensor walk-through after the form (issue 13; the form and its mistakes are
in test_forms.py): a peg pushed into a hole, channel `force` in newtons, noise about 0.3 N,
0–15 mm, the motion alters the signal. The integrator records the reference from the
controller's reading, connects the controller with the panel's calls, watches it learn, and
reads the verdict — each step in the browser, with a screenshot a person looks at."""

from __future__ import annotations

import math
import random
import shutil
from pathlib import Path

from tests.e2e.conftest import wait_js

LOOK_AT = Path("/tmp")
PRELOAD = 2.5  # N: the peg rests on the hole's edge at the reference


def force(depth_mm: float, rng: random.Random) -> float:
    """A strain-gauge reading of the peg pushed `depth_mm` in: stiffening, with 0.1 N noise."""
    return PRELOAD + 0.6 * depth_mm + 0.025 * depth_mm**2 + rng.gauss(0.0, 0.1)


def corrective_loop(api, mapping_id: int, depth: float, rng: random.Random) -> dict:
    """The controller's side: readings until the service says aligned (or gives up)."""
    applied = 0.0

    def readings() -> dict:
        return {"readings": {"force": round(force(depth - applied, rng), 3)}}

    lp = api.post(f"/mappings/{mapping_id}/loops", json=readings()).json()
    while lp["move"] is not None:
        applied += lp["move"]
        lp = api.post(f"/loops/{lp['id']}/readings",
                      json={**readings(), "after_move": lp["move_number"]}).json()
    return lp


def test_a_force_sensor_from_reference_to_verdict(ui, api) -> None:
    page = ui.page
    rng = random.Random(13)
    shots: list[Path] = []

    def shot(name: str) -> None:
        shots.append(ui.shot(name))

    m = api.post("/mappings", json={
        "name": "Peg depth", "coordinate": "translation_z", "signal": "force", "signal_unit": "N",
        "noise_band": 0.3, "motion_alters_signal": True, "range_lo": 0.0, "range_hi": 15.0,
        "tolerance": 1.0, "description": "how far the peg is pushed into the hole"}).json()

    # 1. The controller sends one reading at the reference (an estimate: nothing is learned);
    #    the reference step takes it from there.
    r = api.post(f"/mappings/{m['id']}/estimate", json={"readings": {"force": PRELOAD}})
    assert r.status_code == 409  # no reference yet: the answer says to record one
    ui.open(f"mappings/{m['id']}/reference")
    step = page.get_by_test_id("reference-step")
    step.wait_for()
    assert "no translation along z (how far the peg is pushed into the hole)" in step.inner_text()
    page.get_by_test_id("take-readings").click()
    page.get_by_test_id("latest-info").wait_for()
    assert "force" in page.get_by_test_id("latest-info").inner_text() or \
        page.locator('[data-field="readings.force"] input').input_value() == "2.5"
    page.locator('[data-field="position"] input').fill("0")
    shot("01-reference-from-the-controller")
    page.get_by_test_id("record-reference").click()
    page.get_by_test_id("reference-done").wait_for()
    assert "reference signal 2.5 N" in page.get_by_test_id("reference-done").inner_text()

    # 2. The connect panel shows this mapping's calls, and the last reading received.
    ui.open(f"mappings/{m['id']}/function")
    panel = page.get_by_test_id("connect-panel")
    panel.wait_for()
    # a reading has come (the one the reference was taken from): the panel starts folded
    assert "Last reading received: just now (estimate: force = 2.5)" in panel.inner_text()
    assert panel.get_attribute("open") is None
    panel.locator("summary").click()
    assert "channel force" in panel.inner_text().replace("\n", " ")
    shot("02-connect-panel")

    # 3. The controller works: 30 pegs, each a corrective loop. The page follows live.
    loops = [corrective_loop(api, m["id"], rng.uniform(1.0, 14.0), rng) for _ in range(30)]
    assert all(lp["status"] == "aligned" for lp in loops), [lp["status"] for lp in loops]
    wait_js(page, "() => document.querySelector('[data-testid=last-reading]')?.dataset.at")
    wait_js(page, "() => document.querySelector('[data-testid=last-reading]')?.innerText"
                  ".includes('(corrective loop: force = ')")
    wait_js(page, "() => +document.querySelector('[data-testid=function-tab]')?.dataset.active > 20")
    shot("03-function-learned")

    # 4. History and the verdict: in millimetres against the ±1 mm tolerance.
    ui.open(f"mappings/{m['id']}/history")
    page.get_by_test_id("history-tab").wait_for()
    stats = api.get(f"/mappings/{m['id']}/stats").json()
    headline = page.get_by_test_id("verdict-headline").inner_text()
    assert headline == stats["verdict"]["headline"].replace(": ", ": ", 1)
    assert "±1 mm" in headline
    assert page.get_by_test_id("verdict-details").get_attribute("open") is not None, \
        "with executions to judge, the advice is open"
    shot("04-history-and-verdict")
    ui.open("mappings")
    chip = page.locator("[data-mapping-row='Peg depth'] [data-testid=verdict-chip]")
    chip.wait_for()
    assert chip.inner_text() == ("Ready" if stats["verdict"]["ready"] else "Not ready yet")
    shot("05-list")
    for p in shots:
        shutil.copy(p, LOOK_AT / f"changecal-force-{p.name.split('--')[1]}")
    assert math.isfinite(stats["overall_rate"])
