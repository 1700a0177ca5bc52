"""axe-core on every page (issue 13, point 7): no serious or critical violation of WCAG 2.1 A/AA
(colour contrast, heading order, names of controls and table headers included), at a desktop and
a phone width, and on the sign-in page of a service that requires tokens.

axe-core is a dev dependency of the browser app (frontend/node_modules/axe-core, installed by
`npm ci`); it is run in the page through Playwright's debugger channel, which the service's
Content-Security-Policy does not govern, so the page under test is the page as served."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.e2e.cell import every_page, every_page_cell
from tests.e2e.conftest import Browser

AXE = Path(__file__).resolve().parents[2] / "frontend" / "node_modules" / "axe-core" / "axe.min.js"
TAGS = ["wcag2a", "wcag2aa", "wcag21a", "wcag21aa"]
# the rules the issue named whatever their impact (axe calls heading order "moderate" and an
# empty table header "minor"), and every serious or critical one
NAMED = ["heading-order", "empty-table-header", "color-contrast", "aria-valid-attr-value"]
RUN = """async ([tags, named]) => {
  const result = await axe.run(document, {runOnly: {type: 'tag', values: [...tags, 'best-practice']},
                                          resultTypes: ['violations']});
  return result.violations.filter(v => v.impact === 'serious' || v.impact === 'critical'
                                       || named.includes(v.id)).map(v => ({
    id: v.id, impact: v.impact, help: v.help, count: v.nodes.length,
    nodes: v.nodes.slice(0, 3).map(n =>
      `${n.target.join(' ')}: ${n.failureSummary.split('\\n').slice(1, 2).join('')}`),
  }));
}"""


@pytest.fixture(scope="module")
def axe_source() -> str:
    if not AXE.is_file():
        pytest.skip("axe-core is not installed: run `npm ci` in frontend/ (make does)")
    return AXE.read_text()


def violations(page, axe_source: str) -> list[dict]:
    """The serious and critical axe violations of the page as it is now, and those of the
    rules in NAMED."""
    if not page.evaluate("typeof window.axe !== 'undefined'"):
        page.evaluate(axe_source + "\n;0")
    return page.evaluate(RUN, [TAGS, NAMED])


def report(found: dict[str, list[dict]]) -> str:
    """One line per page and rule, with up to three of its elements and what fails there."""
    lines = []
    for route, rules in found.items():
        for v in rules:
            lines.append(f"{route}: {v['id']} ({v['impact']}, {v['count']} elements): {v['help']}")
            lines += [f"    {n}" for n in v["nodes"]]
    return "\n".join(lines)


@pytest.mark.parametrize("width", (1280, 390))
def test_every_page_has_no_serious_violation(browser, app_server, post, axe_source, request, width):
    d, r = every_page_cell(post)
    ui = Browser(browser, app_server.url, request.node.name, viewport={"width": width, "height": 900})
    found = {}
    try:
        for route, ready in every_page(d, r):
            ui.open(route)
            ui.page.get_by_test_id(ready).first.wait_for()
            ui.page.wait_for_timeout(300)
            if v := violations(ui.page, axe_source):
                found[route] = v
    finally:
        ui.close()
    assert not found, report(found)
    assert not ui.errors, ui.errors


def test_the_sign_in_page_has_no_serious_violation(browser, secured, axe_source, request):
    server, _ = secured
    ui = Browser(browser, server.url, request.node.name)
    try:
        ui.open("mappings")
        ui.page.get_by_test_id("signin").wait_for()
        found = violations(ui.page, axe_source)
    finally:
        ui.close()
    assert not found, report({"sign-in": found})
