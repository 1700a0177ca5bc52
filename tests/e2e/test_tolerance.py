"""The task tolerance (set or derived) in the mapping form, the estimator's choice and its
cross-validated error on the mapping's page, the measured noise and the readings advice, and
confirmed estimates drawn with their uncertainty (x ± tolerance) beside exact points.

Against the real service; screenshots to a temporary directory (docs/screenshots/ with
CHANGECAL_DOC_SHOTS=1, see test_drift.DOC_SHOTS).
"""

from __future__ import annotations

import re

from tests.conftest import TABLE2_DISTANCE
from tests.e2e.cell import P_REF, S_REF, distance_signal
from tests.e2e.conftest import wait_js
from tests.e2e.test_configure import field
from tests.e2e.test_drift import doc_shot


def test_tolerance_field_derived_then_set(ui, api) -> None:
    page = ui.page
    ui.open("mappings/new")
    page.get_by_test_id("mapping-editor").wait_for()
    page.get_by_role("button", name="Distance").click()

    # Left empty, the tolerance is derived (2 x noise band / slope within 1-10 % of the span).
    hint = page.get_by_test_id("tolerance-source")
    assert hint.get_attribute("data-source") == "derived"
    assert hint.inner_text() == "Derived from the noise band: ±10 mm — set it to fix it."
    assert "vacuum cup forgives" in page.locator('[data-field="tolerance"]').inner_text()
    assert field(page, "tolerance").get_attribute("placeholder") == "derived: 10"
    # The preview follows the form: a wider band derives a wider tolerance.
    field(page, "noise_band").fill("8")
    assert "±16 mm" in hint.inner_text()
    field(page, "noise_band").fill("5")

    # The estimator offers "chosen from the data" first, and it is the default.
    page.get_by_text("6 · How ChangeCal estimates").click()
    select = field(page, "estimator")
    options = select.locator("option")
    values = options.evaluate_all("os => os.map(o => o.value)")
    assert values == ["auto", "smooth", "rational", "pchip", "linear"]
    assert "recommended" in options.first.inner_text()
    assert select.input_value() == "auto"
    assert "smooth spline, PCHIP, linear or sensor-shaped curve, by cross-validated error" in \
        page.get_by_test_id("estimator-help").inner_text()
    page.locator('[data-field="tolerance"]').evaluate("el => el.scrollIntoView({block: 'center'})")
    doc_shot(page.locator('[data-field="tolerance"]'), "tolerance-derived.png")
    doc_shot(page.locator('[data-field="estimator"]'), "estimator-auto.png")

    page.get_by_role("button", name="Create mapping").click()
    page.get_by_test_id("reference-step").wait_for()
    (m,) = api.get("/mappings").json()
    assert (m["tolerance"], m["tolerance_source"], m["estimator"]) == (10.0, "derived", "auto")

    # Settings: still derived (the field empty), the service's own value shown.
    ui.open(f"mappings/{m['id']}/settings")
    page.get_by_test_id("mapping-editor").wait_for()
    assert field(page, "tolerance").input_value() == ""
    assert page.get_by_test_id("tolerance-source").inner_text() == \
        "Derived from the noise band: ±10 mm — set it to fix it."

    # More than the range's span is refused, by the field.
    field(page, "tolerance").fill("500")
    page.get_by_role("button", name="Save changes").click()
    error = page.locator('[data-error-for="tolerance"]')
    error.wait_for()
    assert "range's span" in error.inner_text()

    # Set it: stored as set, shown as set.
    field(page, "tolerance").fill("8")
    page.get_by_role("button", name="Save changes").click()
    page.get_by_text("Saved: tolerance.").wait_for()
    m = api.get(f"/mappings/{m['id']}").json()
    assert (m["tolerance"], m["tolerance_source"]) == (8.0, "set")
    hint = page.get_by_test_id("tolerance-source")
    wait_js(page, "() => document.querySelector('[data-testid=tolerance-source]')"
                  ".textContent.startsWith('Set: ±8 mm')")
    assert hint.get_attribute("data-source") == "set"
    tolerance = page.locator('[data-field="tolerance"]')
    tolerance.evaluate("el => el.scrollIntoView({block: 'center'})")  # clear of the sticky top bar
    doc_shot(tolerance, "tolerance-set.png")


def test_estimator_choice_noise_advice_and_uncertain_tuples(ui, api, post) -> None:
    m = post("/mappings", TABLE2_DISTANCE)
    mid = m["id"]
    # The reference from five readings with a spread: the noise of one reading is measured.
    post(f"/mappings/{mid}/reference",
         {"position": P_REF, "readings": {"sensor1": [S_REF - 8, S_REF - 4, S_REF, S_REF + 4, S_REF + 8]}})
    xs = [-200, 150, -120, 90, -60, 40, -20, 180, -160, 120, -90, 60, -30, 20, 200, -180, 140, -140,
          100, -100, 70, -70, 30, -40, 160]
    for x in xs:
        a = post(f"/mappings/{mid}/attempts", {"readings": {"sensor1": distance_signal(x)}})
        if abs(a["x_est"] - x) < 8.0:
            post(f"/attempts/{a['id']}/check", {"right": True})
        else:
            post(f"/attempts/{a['id']}/check", {"right": False, "guidance": "search"})
            post(f"/attempts/{a['id']}/position", {"position": P_REF + x})
    # One right guess whose remaining offset the controller measured: learned exactly.
    a = post(f"/mappings/{mid}/attempts", {"readings": {"sensor1": distance_signal(-5.0)}})
    assert abs(a["x_est"] + 5.0) < 8.0, a
    post(f"/attempts/{a['id']}/check", {"right": True, "measured_offset": round(-5.0 - a["x_est"], 3)})
    # The last estimate: one reading, where the measured noise asks for more.
    last = post(f"/mappings/{mid}/attempts", {"readings": {"sensor1": distance_signal(110.0)}})
    assert last["advice"], last
    assert last["readings_used"] == 1 and last["readings_advised"] > 1

    fn = api.get(f"/mappings/{mid}/function").json()
    mapping = api.get(f"/mappings/{mid}").json()
    tuples = api.get(f"/mappings/{mid}/tuples").json()
    assert fn["estimator"] == "auto" and fn["cv_error"] is not None and fn["candidates"], fn
    assert mapping["noise_sigma_source"] == "reference"
    censored = [t for t in tuples if t["x_uncertainty"] > 0]
    exact = [t for t in tuples if t["x_uncertainty"] == 0]
    assert censored and exact
    assert {t["source"] for t in censored} == {"confirmed_estimate"}
    measured = [t for t in exact if t["source"] == "confirmed_estimate"]
    assert len(measured) == 1

    page = ui.page
    ui.open(f"mappings/{mid}")
    card = page.get_by_test_id("fit-quality")
    card.wait_for()
    names = {"smooth": "smooth spline", "pchip": "PCHIP", "linear": "linear",
             "rational": "sensor-shaped curve"}

    def pm(v: float) -> str:
        """As the app writes an error: 1 decimal from 10, 2 from 1, else 3, no trailing zeros."""
        digits = 1 if abs(v) >= 10 else 2 if abs(v) >= 1 else 3
        return "±" + f"{v:.{digits}f}".rstrip("0").rstrip(".")

    # Which estimator the function uses now, its cross-validated error against the tolerance.
    assert card.get_attribute("data-kind") == fn["kind"]
    summary = page.get_by_test_id("fit-summary").inner_text()
    assert summary.lower().startswith(names[fn["kind"]].lower()), summary
    assert f"cross-validated error {pm(fn['cv_error'])} mm (tolerance ±10 mm, derived)" in summary, summary
    # Every candidate's error, the one used marked.
    rows = page.get_by_test_id("fit-candidates").locator("tbody tr")
    assert rows.count() == len(fn["candidates"])
    shown = {rows.nth(i).get_attribute("data-candidate"): rows.nth(i).locator("td").nth(1).inner_text()
             for i in range(rows.count())}
    assert shown == {k: f"{pm(v)} mm" for k, v in fn["candidates"].items()}
    assert "used" in page.locator(f'[data-candidate="{fn["kind"]}"]').inner_text()
    # The measured noise and where it comes from; the last estimate's readings advice.
    sigma = page.get_by_test_id("noise-sigma")
    assert sigma.get_attribute("data-source") == "reference"
    assert "measured from the reference's readings" in sigma.inner_text()
    assert re.search(r"σ = \d", sigma.inner_text())
    advice = page.get_by_test_id("readings-advice")
    assert advice.get_attribute("data-advised") == str(last["readings_advised"])
    assert page.get_by_test_id("advice-text").inner_text() == last["advice"]
    doc_shot(card, "estimator-choice.png")

    # The plot: a right guess as a bar x ± tolerance, exact points without one; a legend for both.
    plot = page.get_by_test_id("function-plot")
    plot.scroll_into_view_if_needed()
    page.wait_for_timeout(200)
    t = max(censored, key=lambda t: abs(t["x"]))
    bar = plot.evaluate("(el, id) => el.tupleBar(id)", t["id"])
    centre = plot.evaluate("(el, id) => el.tuplePosition(id)", t["id"])
    assert bar is not None and abs((bar["x0"] + bar["x1"]) / 2 - centre["x"]) < 1.0
    # 20 mm of a 480 mm range (+12 % padding) on a plot several hundred pixels wide
    span_px = plot.evaluate("(el) => el.querySelector('.u-over').getBoundingClientRect().width")
    assert abs((bar["x1"] - bar["x0"]) - span_px * 20 / (480 * 1.12)) < 2.0, (bar, span_px)
    for e in exact[:3] + measured:
        assert plot.evaluate("(el, id) => el.tupleBar(id)", e["id"]) is None
    assert "exact x" in page.get_by_test_id("legend-exact").inner_text()
    legend = page.get_by_test_id("legend-uncertain").inner_text()
    assert "x ± uncertainty (right first time: ±10 mm)" in legend
    # Hovering the uncertain point says what its bar means.
    page.mouse.move(centre["x"], centre["y"])
    tip = page.get_by_test_id("tuple-tip")
    tip.wait_for()
    assert "within ±10 mm of x" in page.get_by_test_id("tip-uncertainty").inner_text()
    doc_shot(page.locator(".plots .card").first, "tuples-uncertainty-plot.png")
    page.mouse.move(0, 0)

    # The table: the uncertainty column.
    table = page.get_by_test_id("tuples-active")
    assert "Uncertainty" in table.locator("thead").inner_text()
    assert table.locator(f'tr[data-tuple="{t["id"]}"] [data-col="uncertainty"]').inner_text() == "±10 mm"
    for e in exact[:3] + measured:
        assert table.locator(f'tr[data-tuple="{e["id"]}"] [data-col="uncertainty"]').inner_text() == "exact"
    table.scroll_into_view_if_needed()
    doc_shot(table, "tuples-uncertainty-table.png")
