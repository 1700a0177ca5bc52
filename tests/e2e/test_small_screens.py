"""Every page at 1440, 768 and 390 px (issue 13, point 5): nothing sticks out sideways (the page
does not scroll horizontally; wide tables scroll inside their own box, which says so)."""

from __future__ import annotations

import pytest

from tests.e2e.cell import every_page, every_page_cell
from tests.e2e.conftest import Browser

WIDTHS = (1440, 768, 390)


@pytest.fixture
def cell(post):
    return every_page_cell(post)


OVERFLOW = """() => {
  const w = document.documentElement.clientWidth;
  if (document.documentElement.scrollWidth > w + 1) {
    // the widest element that is not inside a box that scrolls by itself
    const out = [];
    for (const el of document.querySelectorAll('body *')) {
      const r = el.getBoundingClientRect();
      if (r.right <= w + 1 || r.width === 0) continue;
      let p = el.parentElement, inside = false;
      while (p) {
        const s = getComputedStyle(p);
        if (['auto', 'scroll', 'hidden'].includes(s.overflowX)) { inside = true; break; }
        p = p.parentElement;
      }
      const name = `${el.tagName.toLowerCase()}.${el.className}`.slice(0, 80);
      if (!inside) out.push(`${name} ${Math.round(r.right)}px`);
    }
    return out.slice(0, 5).join(' | ') || `page ${document.documentElement.scrollWidth}px`;
  }
  return '';
}"""


@pytest.mark.parametrize("width", WIDTHS)
def test_no_page_sticks_out_sideways(browser, app_server, cell, request, width) -> None:
    d, r = cell
    routes = every_page(d, r)
    ui = Browser(browser, app_server.url, request.node.name,
                 viewport={"width": width, "height": 900})
    page = ui.page
    problems = {}
    try:
        for route, ready in routes:
            ui.open(route)
            page.get_by_test_id(ready).first.wait_for()
            page.wait_for_timeout(300)
            wide = page.evaluate(OVERFLOW)
            if wide:
                problems[route] = wide
            if width == 390:
                ui.shot(route.replace("/", "-"))
    finally:
        ui.close()
    assert not problems, problems
    assert not ui.errors, ui.errors
