"""The browser app's mappings of several coordinates (issue 15): one created through the form (a
refusal of the service shown by the field it names, nothing stored), listed with its shape, and
its page on the peg-in-hole cell (sim/peghole.py's coupled contact model: Fx and Fy both feel x
and y): tuples seeded through the API, corrective loops run through the SDK, then the slices,
the plane with its contours, tuples and a loop's path, the expected error per coordinate, the
loops and the tuples; every plot named and described in words, no serious axe violation, and
nothing sticks out sideways at 390 px. No mock: the live service on its own database."""

from __future__ import annotations

import numpy as np
import pytest

from changecal.sdk import ChangeCal
from sim import peghole
from tests.e2e.conftest import Browser, wait_js
from tests.e2e.test_accessibility import axe_source, report, violations  # noqa: F401
from tests.e2e.test_small_screens import OVERFLOW

BOX = 5.0


def raw(readings: np.ndarray) -> dict:
    return {"fx": readings[:, 0].tolist(), "fy": readings[:, 1].tolist()}


def peg_body(rng: np.random.Generator, name: str = "Peg") -> dict:
    ref = peghole.PegAtHole.at_reference(0.0, 0.0).readings(16, rng)
    return dict(
        name=name, task_frame="fixture",
        coordinates=[dict(name="x", unit="mm", range_lo=-BOX, range_hi=BOX, tolerance=0.5),
                     dict(name="y", unit="mm", range_lo=-BOX, range_hi=BOX, tolerance=0.5)],
        signals=[dict(name="Fx", expression="fx", unit="N", noise_band=0.12),
                 dict(name="Fy", expression="fy", unit="N", noise_band=0.12)],
        reference=dict(pose=[0.0, 0.0], readings=raw(ref)))


@pytest.fixture
def peg(post, app_server) -> dict:
    """A peg mapping: a corrective loop run by the SDK from the first guess alone (several
    moves), six searched tuples posted through the API, then two more loops on the estimate."""
    rng = np.random.default_rng(7)
    m = post("/nd-mappings", peg_body(rng))

    def run(cc: ChangeCal, start: tuple[float, float]) -> None:
        hole = peghole.PegAtHole.at_reference(*start)
        with cc.nd_corrective_loop(m["id"], raw(hole.readings(9, rng))) as loop:
            for move in loop:
                hole.correct(move)
                loop.observe(raw(hole.readings(9, rng)))
        assert loop.result.aligned, loop.result
        assert np.all(np.abs(hole.offset) <= peghole.TOLERANCE_MM)

    with ChangeCal(app_server.url, timeout=10.0) as cc:
        run(cc, (3.2, -2.4))
        seeds = [(-3.5, -2.0), (2.5, -3.0), (3.0, 2.5), (-2.0, 3.5), (0.8, -0.6), (-1.2, 1.0)]
        post(f"/nd-mappings/{m['id']}/tuples", {"tuples": [
            {"x": list(x), "readings": raw(peghole.PegAtHole.at_reference(*x).readings(9, rng)),
             "source": "search"} for x in seeds]})
        run(cc, (-2.6, -3.1))
        run(cc, (2.2, 3.4))
    return m


def described(el) -> str:
    return el.evaluate("el => document.getElementById(el.getAttribute('aria-describedby'))"
                       ".textContent")


def error_for(page, field: str):
    return page.locator(f'[data-error-for="{field}"]')


def test_create_through_the_form_a_refusal_by_its_field(ui, api, axe_source):  # noqa: F811
    page = ui.page
    ui.open("mappings")
    page.get_by_test_id("nd-mappings").wait_for()
    assert "None yet" in page.get_by_test_id("nd-mappings").inner_text()
    page.get_by_test_id("new-nd-mapping").click()
    form = page.get_by_test_id("nd-mapping-editor")
    form.wait_for()
    page.get_by_role("button", name="Peg in hole").click()
    # coordinate 2's tolerance wider than its range: the service refuses it, by that field
    tol = page.get_by_role("group", name="Coordinate 2").get_by_label("Tolerance")
    tol.fill("12")
    page.get_by_test_id("create-nd-mapping").click()
    err = error_for(page, "coordinates.1.tolerance")
    err.wait_for()
    assert "at most the range span 10" in err.inner_text(), err.inner_text()
    assert tol.get_attribute("aria-invalid") == "true"
    assert "one value needs a change" in page.get_by_test_id("form-summary").inner_text()
    ui.shot("refused-tolerance")
    found = violations(page, axe_source)
    assert not found, report({"nd-mappings/new": found})
    assert api.get("/nd-mappings").json() == []   # nothing stored

    # a first guess that cannot tell x from y: refused as the first guess, said where it is
    tol.fill("0.5")
    page.get_by_label("Give a first guess").check()
    for (i, j), v in {(0, 1): "2", (1, 0): "2", (1, 1): "4"}.items():
        page.locator(f'[data-field="initial_jacobian.{i}.{j}"] input').fill(v)
    page.get_by_test_id("create-nd-mapping").click()
    err = error_for(page, "initial_jacobian")
    err.wait_for()
    assert err.inner_text(), err.inner_text()
    ui.shot("refused-jacobian")
    assert api.get("/nd-mappings").json() == []

    page.get_by_label("Give a first guess").uncheck()
    page.get_by_test_id("create-nd-mapping").click()
    page.get_by_test_id("nd-mapping-page").wait_for()
    [m] = api.get("/nd-mappings").json()
    assert (m["name"], m["n"], m["m"]) == ("Peg", 2, 2)
    assert [c["tolerance"] for c in m["coordinates"]] == [0.5, 0.5]
    assert [s["expression"] for s in m["signals"]] == ["fx", "fy"]
    assert page.get_by_test_id("nd-shape").inner_text() == "2 coordinates from 2 signals"
    assert page.get_by_test_id("nd-reference").inner_text() == "No reference yet"
    ui.shot("created")

    # the reference, through its form: a reading left out is named by its channel
    ref = page.get_by_test_id("nd-reference-form")
    ref.get_by_label("Reading of fx").fill("0.05")
    ref.get_by_test_id("record-nd-reference").click()
    err = error_for(page, "readings.fy")
    err.wait_for()
    assert "valid number" in err.inner_text(), err.inner_text()
    assert api.get(f"/nd-mappings/{m['id']}").json()["reference"] is None
    ref.get_by_label("Reading of fy").fill("-0.02")
    ref.get_by_test_id("record-nd-reference").click()
    page.get_by_test_id("nd-reference-again").wait_for()
    got = api.get(f"/nd-mappings/{m['id']}").json()["reference"]
    assert got["pose"] == [0.0, 0.0] and got["s_ref"] == [0.05, -0.02], got
    assert "p_ref 0 mm, 0 mm" in page.get_by_test_id("nd-reference").inner_text()

    ui.open("mappings")
    row = page.locator('[data-nd-mapping-row="Peg"]')
    row.wait_for()
    assert "2 coordinates from 2 signals" in row.inner_text()
    assert "x −5 mm … +5 mm · y −5 mm … +5 mm from fx, fy" in row.inner_text()
    ui.shot("listed")


def test_the_page_shows_slices_plane_errors_loops_and_tuples(ui, api, peg, axe_source):  # noqa: F811
    page = ui.page
    mid = peg["id"]
    fn = api.get(f"/nd-mappings/{mid}/function", params={"points": 41, "grid": 25}).json()
    loops = api.get(f"/nd-mappings/{mid}/loops").json()
    tuples = api.get(f"/nd-mappings/{mid}/tuples").json()
    assert fn["fit"]["method"] in ("rbf", "lwlr") and len(loops) == 3

    ui.open(f"nd-mappings/{mid}")
    page.get_by_test_id("nd-mapping-page").wait_for()
    page.get_by_test_id("nd-plane").wait_for()
    assert page.get_by_test_id("nd-shape").inner_text() == "2 coordinates from 2 signals"

    # the slices: one per coordinate, each named and described in words, numbers as a table
    for name, other in (("x", "y"), ("y", "x")):
        chart = page.get_by_role("img", name=f"Slice along {name}:")
        words = described(chart)
        assert words.startswith(f"Along {name} from −5 mm to +5 mm ({other} at the reference)"), words
        assert "Fx goes from" in words and "Fy goes from" in words, words
        assert f"The expected error of {name} is ±" in words, words
        table = page.get_by_test_id(f"nd-slice-table-{name}")
        table.locator("summary").click()
        assert table.locator("tbody tr").count() == 11

    # the expected error per coordinate, against its tolerance
    for name in ("x", "y"):
        stat = page.get_by_test_id(f"nd-error-{name}").inner_text()
        assert f"Expected error of {name} at the reference" in stat and "tolerance ±0.5 mm" in stat, stat
    assert str(fn["fit"]["tuples_used"]) in page.get_by_test_id("nd-tuples-used").inner_text()

    # the plane: contours of both signals, every tuple, the newest loop's path
    plane = page.get_by_role("img", name="The plane of x and y", exact=False)
    for signal in ("Fx", "Fy"):
        assert page.locator(f'[data-testid=nd-contours] [data-signal="{signal}"] path').count() >= 3
    assert page.locator("[data-testid=nd-plane-tuples] circle").count() == len(
        [t for t in fn["tuples"] if t["active"]]) == len(tuples)
    newest = max(loops, key=lambda lp: lp["number"])
    path = page.get_by_test_id("nd-loop-path")
    assert path.get_attribute("data-loop") == str(newest["id"])
    assert path.locator("[data-step]").count() == len(newest["steps"])
    words = described(plane)
    assert f"{len(tuples)} tuples (" in words and "corrective loop" in words, words
    assert f"Corrective loop #{newest['number']} (aligned): {len(newest['steps'])} readings" in words, words
    ui.shot("page")

    # the loops, newest first; another loop's path and steps on demand
    rows = page.get_by_test_id("nd-loops").locator("tbody tr[data-loop-row]")
    assert rows.count() == 3
    assert rows.first.get_attribute("data-loop-row") == str(newest["number"])
    first = min(loops, key=lambda lp: lp["number"])
    row = page.locator(f'tr[data-loop-row="{first["number"]}"]')
    assert "aligned" in row.inner_text()
    row.get_by_role("button", name="Show its path").click()
    wait_js(page, "id => document.querySelector('[data-testid=nd-loop-path]')"
                  "?.getAttribute('data-loop') === String(id)", first["id"])
    steps = page.get_by_test_id("nd-loop-steps")
    assert steps.locator("tbody tr").count() == len(first["steps"])
    assert path.locator("[data-step]").count() == len(first["steps"])
    assert f"Loop #{first['number']}, step by step" in steps.inner_text()

    # the tuples: the searched ones and those the loops learned
    table = page.get_by_test_id("nd-tuples-table")
    assert table.locator("tbody tr").count() == len(tuples)
    text = table.inner_text()
    assert "Search" in text and "Corrective loop" in text
    page.get_by_test_id("nd-plane").scroll_into_view_if_needed()
    ui.shot("plane", full_page=False)

    found = violations(page, axe_source)
    assert not found, report({f"nd-mappings/{mid}": found})

    # live: a tuple posted by the controller appears without a reload
    rng = np.random.default_rng(11)
    ok = api.post(f"/nd-mappings/{mid}/tuples", json={"tuples": [
        {"x": [1.5, -1.5], "readings": raw(peghole.PegAtHole.at_reference(1.5, -1.5)
                                           .readings(9, rng)), "source": "manual_guidance"}]})
    assert ok.status_code == 201, ok.text
    wait_js(page, "n => document.querySelectorAll('[data-testid=nd-tuples-table] tbody tr')"
                  ".length === n", len(tuples) + 1)
    assert page.locator("[data-testid=nd-plane-tuples] circle").count() == len(tuples) + 1


@pytest.mark.parametrize("width", (390, 768))
def test_the_page_and_form_on_small_screens(browser, app_server, peg, request, width):
    ui = Browser(browser, app_server.url, request.node.name,
                 viewport={"width": width, "height": 900})
    try:
        for route, ready in ((f"nd-mappings/{peg['id']}", "nd-plane"),
                             ("nd-mappings/new", "nd-mapping-editor"),
                             ("mappings", "nd-mappings-table")):
            ui.open(route)
            ui.page.get_by_test_id(ready).wait_for()
            ui.page.wait_for_timeout(300)
            assert not ui.page.evaluate(OVERFLOW), (route, ui.page.evaluate(OVERFLOW))
            ui.shot(route.replace("/", "-"))
    finally:
        ui.close()
    assert not ui.errors, ui.errors
