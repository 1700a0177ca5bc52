"""The live 3D view (sim/view.py): plot data, the service feed, the runner adapter, and the
view rendered in Debian's headless chromium driven by Playwright.

The browser test needs ``pip install playwright`` (the Python package only: it drives the
system's chromium, ``apt-get install chromium``; no browser is ever downloaded) and skips
when either is missing. Its screenshot is written to ``test-artifacts/view.png``.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from collections import Counter
from pathlib import Path

import httpx
import numpy as np
import pytest

from sim.fake_cell import FakeCell
from sim.view import (
    PLOTS,
    SOURCES,
    CellView,
    PlotInput,
    RealRunner,
    ServiceFeed,
    make_runner,
    plot_data,
    reading_color,
    signal_axis,
)
from tests.conftest import free_port

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
GOOD_PHASES = {"estimating", "moving", "checking", "searching", "grasping", "to_reference",
               "aligning"}
CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--disable-gpu",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run",
]


# How long a page of the view may take to show its GUI: generous, because software WebGL on a
# machine busy with other test workers is slow; a view that never shows it still fails.
SLOW_MS = 120_000


def find_chromium() -> str | None:
    """``$CHROMIUM`` or a chromium on PATH (Debian: /usr/bin/chromium)."""
    for candidate in (os.environ.get("CHROMIUM"), "chromium", "chromium-browser",
                      "google-chrome", "/usr/bin/chromium"):
        if candidate and (path := shutil.which(candidate)):
            return path
    return None


def wait_until(cond, timeout: float = 10.0, step: float = 0.05) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step)
    return bool(cond())


# ---------------------------------------------------------------------------- plot data


def test_plot_data_curves_have_no_gaps_and_the_range_is_explicit() -> None:
    x = np.linspace(-240, 240, 200)
    inp = PlotInput(-240.0, 240.0, curve_x=x, curve_s=-0.5 * x,
                    tuples=[(10.0, -4.0, "search"), (-100.0, 55.0, "confirmed_estimate"),
                            (10.0, -6.0, "search"), (500.0, -900.0, "search")])
    data, (lo, hi) = plot_data(inp, lambda xs: -0.45 * xs)
    xs, true, est, *dots = data
    assert len(data) == 3 + len(SOURCES) and all(len(a) == len(xs) for a in data)
    assert np.all(np.diff(xs) >= 0), "uPlot needs ascending x"
    assert np.isfinite(true).all() and np.isfinite(est).all(), "curves must not have NaN gaps"
    by_source = dict(zip([s for s, _, _ in SOURCES], dots, strict=True))
    assert np.count_nonzero(np.isfinite(by_source["search"])) == 3
    assert np.count_nonzero(np.isfinite(by_source["confirmed_estimate"])) == 1
    assert np.count_nonzero(np.isfinite(by_source["corrective_loop"])) == 0
    # the range fits what is visible (x in [lo, hi]), padded; the far tuple does not squash it
    assert lo < -120 < 120 < hi and lo > -200 and math.isfinite(lo) and math.isfinite(hi)


def test_plot_data_before_the_service_knows_the_mapping() -> None:
    data, (lo, hi) = plot_data(PlotInput(-10.0, 10.0), None)
    assert len(data[0]) > 10 and lo < hi
    assert np.isnan(data[2]).all()  # no estimate yet; drawn against the explicit range


def test_beam_colour_runs_from_blue_to_red() -> None:
    far, near = reading_color(80), reading_color(320)
    assert far[2] > far[0] and near[0] > near[2]


# ---------------------------------------------------------------------------- service, runner


def test_service_feed_reads_the_tuples_by_source(live_server) -> None:  # noqa: ANN001
    cell = FakeCell(live_server.url, seed=2)
    try:
        cell.fast_forward(8)
        got: dict[str, tuple[str, PlotInput]] = {}
        status: list[str] = []
        feed = ServiceFeed(live_server.url, cell.mapping_names,
                           lambda key, name, inp: got.__setitem__(key, (name, inp)),
                           status.append)
        feed.poll()
        assert set(got) == {"distance", "rotation"}
        name, dist = got["distance"]
        assert name == "Distance" and len(dist.curve_x) == 200 and dist.lo == -240.0
        sources = Counter(src for _, _, src in dist.tuples)
        assert sum(sources.values()) == 8
        assert set(sources) <= {"search", "confirmed_estimate"}
        assert "Distance: 8 tuples" in status[-1]
        got.clear()
        feed.poll()
        assert got == {}, "nothing changed: nothing is fetched again"
        feed.stop()
    finally:
        cell.close()


def test_service_feed_reads_the_mappings_signal_unit(live_server) -> None:  # noqa: ANN001
    cell = FakeCell(live_server.url, seed=3)
    try:
        cell.fast_forward(2)
        got: dict[str, PlotInput] = {}
        feed = ServiceFeed(live_server.url, cell.mapping_names,
                           lambda key, name, inp: got.__setitem__(key, inp), lambda _: None)
        feed.poll()
        assert got["distance"].signal_unit == "counts"  # the default the cell's mappings have
        distance = httpx.get(f"{live_server.url}/api/v1/mappings",
                             params={"name": "Distance"}).json()[0]
        r = httpx.patch(f"{live_server.url}/api/v1/mappings/{distance['id']}",
                        json={"signal_unit": "V"})
        assert r.status_code == 200, r.text
        got.clear()
        feed.poll()
        assert got["distance"].signal_unit == "V", "a new revision: read again, with its unit"
        assert "rotation" not in got
        feed.stop()
    finally:
        cell.close()


def test_the_plots_axis_says_the_signal_unit_it_was_given() -> None:
    cell = FakeCell(None, seed=1)
    view = CellView(cell, url=None, port=free_port()).start()
    try:
        assert view.gui is not None
        plot = view.gui.plots["distance"]
        assert plot.axes is not None and plot.axes[1]["label"] == "s: signal (counts)"
        view._on_plot("distance", "Distance", PlotInput(-240.0, 240.0, signal_unit="N"))
        assert plot.axes[1]["label"] == "s: signal (N)"
        assert plot.axes[0]["label"] == PLOTS[0].x_label
        assert view.gui.plots["rotation"].axes[1]["label"] == "s: signal (counts)"
        assert signal_axis("")["label"] == "s: signal"
    finally:
        view.stop()
        cell.close()


def test_real_runner_runs_n_executions_then_stops(live_server) -> None:  # noqa: ANN001
    from sim.runner import CellRunner

    runner = RealRunner(CellRunner(live_server.url, "paper", realtime=True, speed=60.0, seed=3))
    try:
        assert not runner.running and "paper" in runner.scenarios
        assert runner.mapping_names() == {"distance": "Distance", "rotation": "Rotation"}
        runner.run(2)
        assert runner.running
        assert wait_until(lambda: runner.snapshot().counters.executions >= 2, timeout=60)
        assert wait_until(lambda: not runner.running, timeout=10)
        assert runner.snapshot().counters.executions == 2
        true = runner.true_curve("distance", np.array([-100.0, 0.0, 100.0]))
        assert true is not None and true[1] == pytest.approx(0.0) and true[0] > 0 > true[2]
    finally:
        runner.close()


def test_the_view_follows_the_fake_cell_without_a_browser() -> None:
    cell = FakeCell(None, seed=1, speed=20.0, running=True)
    view = CellView(cell, url=None, port=free_port(), hz=50.0).start()
    try:
        assert wait_until(lambda: view.frames >= 10, timeout=10)
        assert view.gui is not None and set(view.gui.plots) == {p.key for p in PLOTS}
        assert "Grasps without search" in view.gui.counters.content
        assert wait_until(lambda: "Execution 1" in view.gui.status.content, timeout=10)
    finally:
        view.stop()
        cell.close()


# ---------------------------------------------------------------------------- the browser


def _fraction(px: np.ndarray, mask: np.ndarray) -> float:
    return float(mask.sum()) / max(1, mask.size)


def _near(px: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> np.ndarray:
    return (np.abs(px.astype(int) - np.array(rgb)).max(axis=-1) <= tol)


def test_the_view_renders_in_headless_chromium(live_server, tmp_path) -> None:  # noqa: ANN001
    chromium = find_chromium()
    if chromium is None:
        pytest.skip("no chromium found (apt-get install chromium, or set $CHROMIUM)")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="pip install playwright (uses the system chromium)")
    from PIL import Image

    from changecal.sdk import ChangeCal
    from sim.cell import Cell
    from sim.controller import DEFAULT_CONTROLLER, Controller, ServiceBrain

    url = live_server.url
    # Some history first (batch mode, fast), so the plots have tuples of several sources.
    with ChangeCal(url) as cc:
        ctl = Controller(Cell(seed=11), ServiceBrain(cc), DEFAULT_CONTROLLER)
        ctl.setup()
        ctl.run(12)
    runner = make_runner(url, seed=5, speed=2.0)
    view = CellView(runner, url=url, port=free_port(), poll_seconds=0.3).start()
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "view.png"
    try:
        with sync_api.sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(
                str(tmp_path / "chromium-profile"), executable_path=chromium, headless=True,
                args=CHROMIUM_FLAGS, viewport={"width": 1600, "height": 900})
            try:
                page = ctx.pages[0] if ctx.pages else ctx.new_page()
                page.goto(f"http://127.0.0.1:{view.port}/")
                # The GUI arrived over the websocket (not a blank or "connecting" page) ...
                page.get_by_text("Grasps without search").wait_for(timeout=SLOW_MS)
                # ... and the plots have the service's tuples.
                page.wait_for_function(
                    "() => /Distance: \\d+ tuples/.test(document.body.innerText)",
                    timeout=SLOW_MS)
                # A second browser watches the same cell. The cell waits meanwhile: on a
                # loaded machine (CI, two test workers, software WebGL) the running cell and
                # the first page's scene would starve the second page's first render.
                runner.pause()
                other = ctx.new_page()
                other.goto(f"http://127.0.0.1:{view.port}/")
                other.get_by_text("Aligned in one motion").wait_for(timeout=SLOW_MS)
                other.close()
                page.bring_to_front()
                runner.start()  # continues the cell, as the view's Start button does
                # The software-WebGL notice of swiftshader covers part of the scene: close it.
                page.evaluate("""() => {
                    for (const n of document.querySelectorAll('.mantine-Notification-root'))
                        if (n.innerText.includes('Software WebGL'))
                            n.querySelector('button')?.click(); }""")
                # Freeze the cell while the rod is on the belt or in the gripper, for a
                # screenshot that shows it (the clock pauses mid-motion).
                assert wait_until(lambda: runner.snapshot().phase in GOOD_PHASES, timeout=30)
                runner.pause()
                page.wait_for_timeout(300)
                canvases = page.evaluate("""() => [...document.querySelectorAll('canvas')]
                    .map(c => { const r = c.getBoundingClientRect();
                                return [r.x, r.y, r.width, r.height,
                                        c.parentElement.className || ''] })""")
                scene = max(canvases, key=lambda c: c[2] * c[3])
                plots = [c for c in canvases if "u-" in str(c[4]) or "uplot" in str(c[4])]

                def grab() -> np.ndarray:
                    page.screenshot(path=str(shot))
                    return np.asarray(Image.open(shot).convert("RGB"))

                def scene_px(img: np.ndarray) -> np.ndarray:
                    x, y, w, h = (int(v) for v in scene[:4])
                    return img[y + h // 8: y + h * 7 // 8, x + w // 8: x + w * 7 // 8]

                # Software rendering is slow: wait until the scene is drawn (not plain white,
                # and the belt there: a frame can be grabbed with the gantry drawn and the
                # belt not yet, as CI saw once)
                def drawn(img: np.ndarray) -> bool:
                    px = scene_px(img)
                    return px.std() >= 30 and _fraction(px, px.max(axis=-1) < 110) > 0.03

                deadline = time.monotonic() + 30
                img = grab()
                while time.monotonic() < deadline and not drawn(img):
                    page.wait_for_timeout(500)
                    img = grab()
                text = page.inner_text("body")
            finally:
                ctx.close()
    finally:
        view.stop()
        runner.close()

    px = scene_px(img)
    assert px.std() > 30, f"the 3D scene looks blank (pixel std {px.std():.1f}); see {shot}"
    dark = (px.max(axis=-1) < 110)  # the belt
    blue = (px[..., 2].astype(int) - px[..., 0].astype(int) > 50)  # the drop-off box
    assert _fraction(px, dark) > 0.03, f"no belt in the scene; see {shot}"
    assert _fraction(px, blue) > 0.005, f"no drop-off box in the scene; see {shot}"
    assert len(np.unique(px.reshape(-1, 3), axis=0)) > 200, "the scene has too few colours"

    assert len(plots) >= 2, f"expected two uPlot canvases, found {canvases}"
    for (x, y, w, h, _), colours in zip(plots[:2], [((31, 111, 209), (44, 160, 44)),
                                                    ((31, 111, 209), (255, 127, 14))],
                                        strict=True):
        region = img[int(y): int(y + h), int(x): int(x + w)]
        for rgb in colours:  # the estimate's blue; confirmed green / loop orange dots
            assert _near(region, rgb).sum() > 20, f"plot at {x, y} lacks colour {rgb}; see {shot}"

    for label in ("Grasps without search", "Aligned in one motion", "Run N executions",
                  "Distance: s = f(x)", "Rotation: s = f(x)"):
        assert label in text, f"{label!r} missing from the page"


def test_a_scenario_chosen_during_a_guidance_step_says_what_it_waits_for(live_server) -> None:  # noqa: ANN001
    """Issue 13, point 6: the change waits behind the execution under way, and the status says
    so (and says that the robot waits for a person, not that it holds the rod)."""
    from sim.controller import SimulatedPerson
    from sim.runner import CellRunner
    from sim.view import status_markdown

    inner = CellRunner(live_server.url, "manual", realtime=True, speed=60.0, seed=3)
    runner = RealRunner(inner)
    try:
        runner.run(1)
        assert wait_until(lambda: runner.snapshot().phase == "guidance", timeout=60)
        runner.set_scenario("paper")
        assert runner.pending_scenario == "paper"
        snap = runner.snapshot()
        text = status_markdown(snap, runner.running, runner.speed, runner.pending_scenario)
        assert "waits for a person" in text and "holding the rod" not in text
        assert "Scenario paper** starts after this execution, once a person has answered" in text
        assert "start again at 0" in text
        with SimulatedPerson(live_server.url, list(inner.mapping_ids().values())):
            assert wait_until(lambda: runner.pending_scenario is None, timeout=60)
        assert runner.scenario == "paper"
        assert "Scenario" not in status_markdown(runner.snapshot(), runner.running, runner.speed,
                                                 runner.pending_scenario)
    finally:
        runner.close()
