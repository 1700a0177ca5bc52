"""The 3D view for the 2-D rod scenario (sim/view_nd.py, issue 15): the plane's and the slices'
plot data, the view following the scenario against a live service, and the view rendered in
headless chromium (screenshot ``test-artifacts/view-rod-2d.png``; skips without chromium or
playwright, as tests/sim/test_view.py)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from sim.view import CellView, RealRunner
from sim.view_nd import (
    FIRST_SEGMENT,
    PATH_SEGMENTS,
    NdAlignment,
    NdLive,
    NdPlotInput,
    nd_label,
    plane_plot_data,
    plane_series,
    slice_plot_data,
)
from tests.conftest import free_port
from tests.sim.test_view import (
    ARTIFACTS,
    CHROMIUM_FLAGS,
    SLOW_MS,
    _fraction,
    _near,
    find_chromium,
    wait_until,
)

INP = NdPlotInput(name="Alignment/t", box=((-12.0, 12.0), (-10.0, 10.0)), tolerance=(5.0, 2.0),
                  tuples=((1.0, 2.0), (-3.0, 0.5)))


def test_the_plane_draws_a_path_that_turns_back_in_x_and_the_box() -> None:
    path = ((4.0, -7.0), (-1.0, 0.4), (-1.0, -0.2), (0.3, 0.1))   # back in x, then a pure turn
    live = NdLive("Alignment/t", NdAlignment(5, path, moves=3),
                  (NdAlignment(1, ((8.0, 9.0), (0.5, 0.3)), 1, True, True),))
    data = plane_plot_data(INP, live)
    series = plane_series()
    assert len(data) == len(series) == FIRST_SEGMENT + PATH_SEGMENTS
    xs = data[0]
    assert all(len(a) == len(xs) for a in data) and np.all(np.diff(xs) >= 0)
    # each move is a segment of two points, where the path says
    for i, (a, b) in enumerate(zip(path[:-1], path[1:], strict=True)):
        col = data[FIRST_SEGMENT + i]
        rows = np.flatnonzero(np.isfinite(col))
        assert len(rows) == 2
        assert sorted(zip(xs[rows], col[rows], strict=True)) == sorted([a, b])
    assert np.isnan(data[FIRST_SEGMENT + 3]).all(), "no fourth move"
    # the box: its edges at ±tolerance over its width, nowhere else
    top, low = data[1], data[2]
    inside = (xs >= -5.0) & (xs <= 5.0)
    assert np.all(top[inside] == 2.0) and np.all(low[inside] == -2.0)
    assert np.isnan(top[~inside]).all() and {-5.0, 5.0} <= set(xs[np.isfinite(top)])
    for col, x in ((3, -5.0), (4, 5.0)):   # the vertical edges
        rows = np.flatnonzero(np.isfinite(data[col]))
        assert list(xs[rows]) == [x, x] and sorted(data[col][rows]) == [-2.0, 2.0]
    # tuples, the start and the end of the finished alignment, the vertices and now
    assert np.count_nonzero(np.isfinite(data[5])) == 2
    assert (np.nanmax(data[6]), np.nanmax(data[7])) == (9.0, 0.3)
    assert np.count_nonzero(np.isfinite(data[8])) == 4
    now = np.flatnonzero(np.isfinite(data[9]))
    assert len(now) == 1 and (xs[now[0]], data[9][now[0]]) == (0.3, 0.1)


def test_the_plane_before_anything_and_a_long_path() -> None:
    data = plane_plot_data(NdPlotInput(), None)
    assert len(data[0]) == 8 and np.isnan(data[FIRST_SEGMENT]).all()
    long = tuple((float(i), float(-i)) for i in range(PATH_SEGMENTS + 5))
    data = plane_plot_data(INP, NdLive("a", NdAlignment(1, long, moves=len(long) - 1)))
    assert all(np.count_nonzero(np.isfinite(c)) == 2 for c in data[FIRST_SEGMENT:]), \
        "the newest moves"


def test_the_slices_take_the_services_nulls_as_gaps() -> None:
    xs = np.linspace(-12, 12, 5)
    inp = NdPlotInput(slices=((xs, (np.array([3.0, 1.0, 0.0, np.nan, -3.0]), -0.5 * xs)),))
    data, (lo, hi) = slice_plot_data(inp, 0, lambda i, x: np.vstack([-0.28 * x, -0.28 * x]))
    assert len(data) == 5 and np.isnan(data[1][3]) and lo < -3 < 6 < hi
    data, _ = slice_plot_data(inp, 1, None)   # no slice for θ yet, no truth
    assert len(data[0]) == 41 and np.isnan(data[1]).all()
    assert "after move 2" in nd_label(1.0, -2.0, NdAlignment(1, ((0, 0),), moves=2))
    assert "aligned" in nd_label(0.0, 0.0, NdAlignment(1, ((0, 0),), 1, True, True))


def test_make_runner_starts_the_2d_scenario_as_make_run_does(live_server) -> None:  # noqa: ANN001
    from sim.view import make_runner

    runner = make_runner(live_server.url, scenario="rod-2d", speed=60.0)
    try:
        assert runner.scenario == "rod-2d" and "rod-2d" in runner.scenarios
        live = runner.nd_live()
        assert live is not None and live.mapping == "Alignment/rod-2d"
        true = runner.nd_true(1, np.array([-5.0, 0.0, 5.0]))
        assert true.shape == (2, 3) and true[:, 1] == pytest.approx([0.0, 0.0])
        assert true[1, 2] > 5.0 > abs(true[0, 2]), "a turn moves sensor 2, hardly sensor 1"
        assert wait_until(lambda: runner.snapshot().counters.executions >= 1, timeout=60)
    finally:
        runner.close()


def _rod2d_view(url: str, **kw: object) -> tuple[RealRunner, CellView]:
    from sim.runner import CellRunner

    runner = RealRunner(CellRunner(url, "rod-2d", realtime=True, speed=kw.pop("speed", 60.0),
                                   seed=2))
    view = CellView(runner, url=url, port=free_port(), hz=30.0, poll_seconds=0.3).start()
    return runner, view


def test_the_view_shows_the_2d_scenario_and_follows_its_loops(live_server) -> None:  # noqa: ANN001
    runner, view = _rod2d_view(live_server.url)
    try:
        assert view.nd is not None and view.gui is not None and view.gui.nd is not None
        assert wait_until(lambda: view.nd._shown, timeout=10)
        assert view.gui.nd.folder.visible and not view.gui.plots["rotation"].visible
        labels: set[str] = set()

        def watch() -> bool:
            if view.scene is not None and view.nd.scene.label.visible:
                labels.add(view.nd.scene.label.text)
            return runner.snapshot().counters.executions >= 6

        runner.run(6)
        assert wait_until(watch, timeout=120, step=0.01)
        assert any("x " in t and "θ" in t for t in labels), labels
        live = runner.nd_live()
        assert live is not None and live.mapping == "Alignment/rod-2d" and len(live.history) == 6
        assert wait_until(lambda: "Alignment/rod-2d: " in view.gui.nd.status.content
                          and "tuples" in view.gui.nd.status.content, timeout=20)
        assert wait_until(lambda: view.nd.inp.revision >= 0 and len(view.nd.inp.tuples) > 0,
                          timeout=20)
        data = view.gui.nd.plane.data
        assert np.isfinite(data[7]).sum() == 6, "where the six alignments ended"
        assert np.isfinite(data[9]).sum() == 1 and np.isfinite(data[5]).sum() > 0
        sl = view.gui.nd.slices[0].data
        assert np.isfinite(sl[1]).any() and np.isfinite(sl[3]).all()
        # back to a 1-D scenario: the Rotation plot returns, the 2-D folder goes
        runner.set_scenario("paper")
        runner.run(1)
        assert wait_until(lambda: not view.nd._shown, timeout=60)
        assert view.gui.plots["rotation"].visible and not view.gui.nd.folder.visible
    finally:
        view.stop()
        runner.close()


def test_the_2d_view_renders_in_headless_chromium(live_server, tmp_path) -> None:  # noqa: ANN001
    chromium = find_chromium()
    if chromium is None:
        pytest.skip("no chromium found (apt-get install chromium, or set $CHROMIUM)")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="pip install playwright (uses the system chromium)")
    from PIL import Image

    from changecal.sdk import ChangeCal
    from sim.cell import Cell
    from sim.controller import DEFAULT_CONTROLLER, MappingNames
    from sim.rod2d_controller import Rod2dBrain, Rod2dController

    url = live_server.url
    with ChangeCal(url) as cc:   # learning first (batch mode), so the plots have tuples
        Rod2dController(Cell(seed=11), Rod2dBrain(cc, MappingNames.tagged("rod-2d")),
                        DEFAULT_CONTROLLER).run(15)
    runner, view = _rod2d_view(url, speed=1.0)
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "view-rod-2d.png"
    try:
        with sync_api.sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(
                str(tmp_path / "chromium-profile"), executable_path=chromium, headless=True,
                args=CHROMIUM_FLAGS, viewport={"width": 1600, "height": 1000})
            try:
                page = ctx.pages[0] if ctx.pages else ctx.new_page()
                page.goto(f"http://127.0.0.1:{view.port}/")
                page.get_by_text("Grasps without search").wait_for(timeout=SLOW_MS)
                page.wait_for_function(
                    "() => /Alignment\\/rod-2d: \\d+ tuples/.test(document.body.innerText)",
                    timeout=SLOW_MS)
                page.evaluate("""() => {
                    for (const n of document.querySelectorAll('.mantine-Notification-root'))
                        if (n.innerText.includes('Software WebGL'))
                            n.querySelector('button')?.click(); }""")
                # freeze the cell during the 2-D loop, after its first move when it makes one
                runner.run(3)

                def mid_loop() -> bool:
                    live = runner.nd_live()
                    cur = live.current if live else None
                    return bool(runner.snapshot().phase == "aligning" and view.nd._shown
                                and view.nd.scene.label.visible and cur is not None
                                and not cur.finished and cur.moves >= 1)

                assert wait_until(mid_loop, timeout=180, step=0.01)
                runner.pause()
                # the folder: scrolled into view in the left panel
                page.get_by_text("2-D alignment (x, θ)").scroll_into_view_if_needed()
                page.wait_for_timeout(1500)
                canvases = page.evaluate("""() => [...document.querySelectorAll('canvas')]
                    .map(c => { const r = c.getBoundingClientRect();
                                return [r.x, r.y, r.width, r.height,
                                        c.parentElement.className || ''] })""")
                scene = max(canvases, key=lambda c: c[2] * c[3])

                def grab() -> np.ndarray:
                    page.screenshot(path=str(shot))
                    return np.asarray(Image.open(shot).convert("RGB"))

                def scene_px(img: np.ndarray) -> np.ndarray:
                    x, y, w, h = (int(v) for v in scene[:4])
                    return img[y + h // 8: y + h * 7 // 8, x + w // 8: x + w * 7 // 8]

                deadline = time.monotonic() + 30
                img = grab()
                while time.monotonic() < deadline and not (
                        scene_px(img).std() >= 30
                        and _fraction(scene_px(img), scene_px(img).max(axis=-1) < 110) > 0.03):
                    page.wait_for_timeout(500)
                    img = grab()
                text = page.inner_text("body")
                label = view.nd.scene.label.text
                plane = next(c for c in canvases if c[1] > 0 and c[0] < scene[0]
                             and c[2] * c[3] > 150 * 150 and c[1] > 380)
                # and the two slices of the learned function, further down the panel
                page.get_by_text("s1 estimate").first.scroll_into_view_if_needed()
                page.wait_for_timeout(1000)
                page.screenshot(path=str(ARTIFACTS / "view-rod-2d-slices.png"))
            finally:
                ctx.close()
    finally:
        view.stop()
        runner.close()

    px = scene_px(img)
    assert px.std() > 30, f"the 3D scene looks blank; see {shot}"
    assert _near(px, (225, 30, 200), tol=40).sum() > 20, f"no offset bar in the scene; see {shot}"
    assert label.startswith("2-D loop, after move") and "θ" in label, label
    x, y, w, h = (int(v) for v in plane[:4])
    region = img[y: y + h, x: x + w]
    for rgb in ((44, 160, 44), (31, 111, 209), (255, 127, 14)):  # box, path, tuples
        assert _near(region, rgb, tol=30).sum() > 20, f"the plane lacks {rgb}; see {shot}"
    for text_label in ("2-D alignment (x, θ)", "the loop's path in (x, θ)", "Green box",
                       "Distance/rod-2d: s = f(x)", "2-D corrective move"):
        assert text_label in text, f"{text_label!r} missing from the page; see {shot}"
    assert "Rotation/rod-2d: s = f(x)" not in text
