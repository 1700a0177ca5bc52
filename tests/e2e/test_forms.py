"""The forms speak the integrator's language (issue 13): the mistakes a newcomer makes, made on
purpose in the browser. Every problem shows at once by its field, in the form's own words, the
first gets the focus, a fixed field clears as it is typed; a problem the service finds (a name in
use) is shown the same way. Then the force-sensor mapping of the issue (channel `force`, newtons,
noise 0.3 N, 0-15 mm, the motion alters the signal) is created and its pages say "N"."""

from __future__ import annotations

import shutil
from pathlib import Path

from tests.e2e.conftest import wait_js

# the screenshots of the form with the mistakes shown, for a person to look at
LOOK_AT = Path("/tmp")


def field(page, name: str):
    return page.locator(f'[data-field="{name}"]').locator("input, select, textarea").first


def error(page, name: str):
    return page.locator(f'[data-error-for="{name}"]')


def shown_errors(page) -> dict[str, str]:
    return page.evaluate("""() => Object.fromEntries([...document.querySelectorAll('[data-error-for]')]
        .map(e => [e.dataset.errorFor, e.innerText]))""")


def focused_field(page) -> str | None:
    return page.evaluate("""() => document.activeElement?.closest('[data-field]')?.dataset.field
        ?? document.activeElement?.name ?? null""")


def test_the_issues_mistakes_then_a_force_sensor_mapping(ui, post, api) -> None:
    page = ui.page
    post("/mappings", {"name": "Distance", "coordinate": "translation_x", "signal": "sensor1",
                       "noise_band": 5.0, "motion_alters_signal": False, "range_lo": -240.0,
                       "range_hi": 240.0})
    ui.open("mappings/new")
    page.get_by_test_id("mapping-editor").wait_for()
    assert field(page, "signal_unit").input_value() == "counts"  # the default, shown

    # The mistakes: no name, `2 x force`, the range upside down, a tolerance larger than it,
    # and the motion question left open.
    field(page, "coordinate").select_option("translation_z")
    field(page, "signal").fill("2 x force")
    field(page, "signal_unit").fill("N")
    field(page, "noise_band").fill("0.3")
    field(page, "range_lo").fill("15")
    field(page, "range_hi").fill("0")
    field(page, "tolerance").fill("20")
    assert set(shown_errors(page)) == {"signal", "range_hi"}, \
        "before the form is submitted, only the fields that were left show their problems"
    page.get_by_role("button", name="Create mapping").click()
    page.get_by_test_id("form-summary").wait_for()

    errors = shown_errors(page)
    assert set(errors) == {"name", "signal", "motion_alters_signal", "range_hi", "tolerance"}, errors
    assert errors["name"] == "Give the mapping a name"
    assert errors["signal"].startswith("'x' is not an operator: between 2 and force write +, - "
                                       "or * (e.g. 2*force) (column 3).")
    assert "A signal is a sum of channels with optional factors, e.g. sensor1 - sensor2 or " \
           "0.5*sensor1 + 2" in errors["signal"]
    assert page.get_by_test_id("signal-caret").inner_text() == "2 x force\n  ^"
    assert errors["motion_alters_signal"] == "Choose whether the robot's motion alters the signal"
    assert errors["range_hi"] == ("The upper end of the range (0 mm) must be above the lower end "
                                  "(15 mm)")
    assert errors["tolerance"] == "The tolerance (±20 mm) must be at most the range's span (15 mm)"
    for words in ("range_hi", "range_lo", "Field required", "Dictionary", "position"):
        assert words not in " ".join(errors.values()), words
    assert page.locator(".field.has-error").count() == 5
    assert "5 values need a change" in page.get_by_test_id("form-summary").inner_text()
    assert focused_field(page) == "name", "the first problem has the focus"
    assert api.get("/mappings").json()[1:] == [], "nothing was sent"

    # Screenshots of the form with the mistakes shown, wide and narrow.
    for width in (1440, 390):
        page.set_viewport_size({"width": width, "height": 900})
        page.wait_for_timeout(200)
        shot = ui.shot(f"mistakes-{width}")
        shutil.copy(shot, LOOK_AT / f"changecal-form-mistakes-{width}.png")
        overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
        assert overflow <= 0, f"{overflow} px wider than the {width} px window"
    page.set_viewport_size({"width": 1280, "height": 800})

    # Another mistake in the signal: a function. The message follows as you type.
    field(page, "signal").fill("abs(force)")
    wait_js(page, "document.querySelector('[data-error-for=signal]')?.innerText.includes('Functions')")
    assert error(page, "signal").inner_text().startswith(
        "Functions such as abs(…) are not available: only channels, numbers, +, - and *")
    assert page.get_by_test_id("signal-caret").inner_text() == "abs(force)\n^^^^"
    # ... and a signal of numbers alone names no channel.
    field(page, "signal").fill("2")
    wait_js(page, "document.querySelector('[data-error-for=signal]')?.innerText"
                  ".startsWith('Name at least one channel')")
    # Each problem clears as its field is fixed, the others stay.
    field(page, "signal").fill("force")
    error(page, "signal").wait_for(state="detached")
    assert set(shown_errors(page)) == {"name", "motion_alters_signal", "range_hi", "tolerance"}
    field(page, "name").fill("Peg depth")
    error(page, "name").wait_for(state="detached")
    field(page, "range_lo").fill("0")  # still wrong: the message follows the value
    wait_js(page, "document.querySelector('[data-error-for=range_hi]')?.innerText"
                  ".endsWith('the lower end (0 mm)')")
    field(page, "range_hi").fill("15")
    error(page, "range_hi").wait_for(state="detached")
    assert error(page, "tolerance").inner_text() == ("The tolerance (±20 mm) must be at most the "
                                                     "range's span (15 mm)")
    field(page, "tolerance").fill("1")
    error(page, "tolerance").wait_for(state="detached")
    page.locator('input[name="motion_alters_signal"][value="yes"]').check()
    error(page, "motion_alters_signal").wait_for(state="detached")
    assert shown_errors(page) == {}

    # A problem only the service knows (the name is in use) is shown the same way, by its field.
    field(page, "name").fill("Distance")
    page.get_by_role("button", name="Create mapping").click()
    error(page, "name").wait_for()
    assert error(page, "name").inner_text() == "A mapping named 'Distance' exists already"
    assert "see the message by the field" in page.get_by_test_id("form-summary").inner_text()
    assert focused_field(page) == "name"
    field(page, "name").fill("Peg depth")
    error(page, "name").wait_for(state="detached")  # cleared when the field changes

    page.get_by_role("button", name="Create mapping").click()
    page.get_by_test_id("reference-step").wait_for()
    (peg,) = [m for m in api.get("/mappings").json() if m["name"] == "Peg depth"]
    assert (peg["signal"], peg["signal_unit"], peg["noise_band"], peg["coordinate"]) == \
        ("force", "N", 0.3, "translation_z")
    assert (peg["range_lo"], peg["range_hi"], peg["tolerance"], peg["motion_alters_signal"]) == \
        (0.0, 15.0, 1.0, True)

    # The reference form: both problems at once, the first focused, then recorded in newtons.
    step = page.get_by_test_id("reference-step")
    assert "(N)" in step.locator('[data-field="readings.force"]').inner_text()
    page.get_by_test_id("record-reference").click()
    assert set(shown_errors(page)) == {"readings.force", "position"}
    assert shown_errors(page)["readings.force"].startswith("Give the reading of force (N)")
    assert focused_field(page) == "readings.force"
    field(page, "readings.force").fill("2.5")
    error(page, "readings.force").wait_for(state="detached")
    field(page, "position").fill("0")
    page.get_by_test_id("record-reference").click()
    done = page.get_by_test_id("reference-done")
    done.wait_for()
    assert "reference signal 2.5 N" in done.inner_text()

    # The pages of the mapping say N wherever a signal or the noise band is shown.
    ui.open(f"mappings/{peg['id']}/function")
    band = page.get_by_test_id("noise-band-stat")
    band.wait_for()
    assert "±0.3 N" in band.inner_text()
    assert "noise band ±0.3 N" in page.get_by_test_id("mapping-page").inner_text()  # the header
    assert "0.1 N," in page.get_by_test_id("noise-sigma").inner_text()  # not measured: band / 3
    ui.shot("function-in-newtons")
    ui.open(f"mappings/{peg['id']}/data")
    page.get_by_test_id("data-tab").wait_for()
    assert "signals in N relative to the reference" in page.get_by_test_id("data-tab").inner_text()
    page.get_by_test_id("import-text").fill("x,s\n5,1.2\n")
    page.get_by_test_id("import-check").click()
    preview = page.get_by_test_id("import-preview")
    preview.get_by_text("Stored: s (N)").wait_for()
    ui.open(f"mappings/{peg['id']}/settings")
    page.get_by_test_id("mapping-editor").wait_for()
    assert field(page, "signal_unit").input_value() == "N"
    assert "Noise band (N)" in page.locator('[data-field="noise_band"]').inner_text()
    assert page.locator("[data-error-for]").count() == 0, "a stored mapping shows no problem"
