"""The 3D view's part for a 2-D mapping (issue 15's ``rod-2d`` scenario, :mod:`sim.rod2d_controller`).

While the rod is aligned at the reference, the scene shows what the loop corrects: a label at
the cup with the rod's true offset across the belt and its turn and the move under way, and the
offset itself ×20 as a magenta bar along the pick line (1 mm of offset would not show on a 1 m
rod; the turn shows against the reference's ghost). In the change-function panel, in place of
the Rotation plot:

- **the loop's path in the (x, θ) plane**: the tolerance box (green), the true displacement
  before the first move and after each move of the alignment under way (blue), where the
  last alignments started (grey) and ended (green), and the tuples the service learned
  (orange, from ``GET /nd-mappings/{id}/function``);
- **two slices of the learned function** (``GET …/function``'s ``slices``): sensor 1 and
  sensor 2 relative to the reference against x (θ = 0) and against θ (x = 0), the estimate
  (solid) against the cell's true curves (dashed).

uPlot draws aligned data (one ascending x column), not a path that turns back in x: each move of
the path is its own series (:data:`PATH_SEGMENTS` of them; 2 points each, rows with equal x make
a vertical segment), every other series is NaN except at its own rows, the tolerance box is
four such segments (a band between its edges was tried: uPlot fills it on past the box's
end, to the next row). The runner tells the truth (:class:`NdLive`, see
``sim.view.RealRunner.nd_live``); :class:`NdServiceFeed` polls the service's function when the
mapping's revision moves. Every update is batched in ``server.atomic()``.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser
import viser.uplot

from sim.snapshot import CellSnapshot

MM = 1e-3
#: Moves of one alignment drawn as a path (more are rare: a loop that gave up and a second one).
PATH_SEGMENTS = 8
#: The plane's first path segment series (after x, the box's 4 edges and 5 kinds of dots).
FIRST_SEGMENT = 10
#: Alignments whose start and end are drawn.
RECENT = 20
#: The offset bar's magnification in the scene, and its height above the rod's crest (over
#: the gripper's body).
OFFSET_SCALE = 20.0
BAR_HEIGHT_MM = 110.0
#: The label's height above the bar (m): clear of sensor 2's label from the initial camera.
LABEL_RISE = 0.12

BOX_COLOUR = "#2ca02c"
PATH_COLOUR = "#1f6fd1"
START_COLOUR = "#9a9a9a"
END_COLOUR = "#2ca02c"
TUPLE_COLOUR = "#ff7f0e"
SIGNAL_COLOURS = ("#1f6fd1", "#9467bd")  # sensor 1, sensor 2
OFFSET_RGB = (225, 30, 200)  # magenta: nothing else in the cell is


@dataclass(frozen=True)
class NdAlignment:
    """One alignment as the view draws it: the true (x, θ) before the first move and after
    each move; ``finished`` once the loop has ended."""

    n: int
    path: tuple[tuple[float, float], ...]
    moves: int = 0
    aligned: bool = False
    finished: bool = False


@dataclass(frozen=True)
class NdLive:
    """What the runner knows of the 2-D alignment: the mapping's name, the alignment under
    way (or the last one) and the finished ones, oldest first."""

    mapping: str
    current: NdAlignment | None = None
    history: tuple[NdAlignment, ...] = ()


def live_from(mapping: str, current: Any, history: Sequence[Any]) -> NdLive:
    """``sim.rod2d_controller.Alignment2D``s (duck-typed) → :class:`NdLive`."""

    def one(a: Any) -> NdAlignment:
        return NdAlignment(n=int(a.n), path=tuple((float(x), float(t)) for x, t in a.path),
                           moves=int(a.moves), aligned=bool(a.aligned),
                           finished=bool(a.finished))

    return NdLive(mapping, None if current is None else one(current),
                  tuple(one(a) for a in history))


@dataclass
class NdPlotInput:
    """What the service says of the 2-D mapping: its box and tolerances, the tuples' x (the
    plane), the slices of the learned function, how it is fitted."""

    name: str = ""
    revision: int = -1
    box: tuple[tuple[float, float], tuple[float, float]] = ((-12.0, 12.0), (-10.0, 10.0))
    tolerance: tuple[float, float] = (5.0, 2.0)
    coordinates: tuple[str, str] = ("x", "theta")
    units: tuple[str, str] = ("mm", "deg")
    tuples: tuple[tuple[float, float], ...] = ()
    # per coordinate: (x, [s per signal]) with NaN where the estimate has no inverse
    slices: tuple[tuple[np.ndarray, tuple[np.ndarray, ...]], ...] = ()
    fit: str = ""
    signals: tuple[str, ...] = ("sensor1", "sensor2")


def nd_input_from_function(name: str, mapping: Any, fn: dict[str, Any]) -> NdPlotInput:
    """``GET /nd-mappings/{id}/function`` (and the mapping) → :class:`NdPlotInput`."""
    coords = fn["coordinates"]
    slices = []
    for sl in fn["slices"]:
        xs = np.asarray(sl["x"], dtype=float)
        sig = tuple(np.array([math.nan if v is None else float(v) for v in col], dtype=float)
                    for col in sl["signals"])
        slices.append((xs, sig))
    fit = fn.get("fit") or {}
    how = fit.get("method", "")
    if how and how != "initial":
        how = f"{how}, {fit.get('tuples_used', 0)} tuples"
    elif how:
        how = f"the initial guess ({fit.get('tuples_used', 0)} of {fit.get('tuples_needed', 4)} tuples)"
    return NdPlotInput(
        name=name, revision=int(fn.get("revision", getattr(mapping, "revision", 0))),
        box=tuple((float(c["range_lo"]), float(c["range_hi"])) for c in coords[:2]),  # type: ignore[arg-type]
        tolerance=tuple(float(c["tolerance"]) for c in coords[:2]),  # type: ignore[arg-type]
        coordinates=tuple(c["name"] for c in coords[:2]),  # type: ignore[arg-type]
        units=tuple(c["unit"] for c in coords[:2]),  # type: ignore[arg-type]
        tuples=tuple((float(t["x"][0]), float(t["x"][1])) for t in fn.get("tuples", [])
                     if t.get("active", True)),
        slices=tuple(slices), fit=how,
        signals=tuple(s["expression"] for s in fn.get("signals", [])) or ("sensor1", "sensor2"))


# ---------------------------------------------------------------------------- the plane


def plane_series() -> tuple[viser.uplot.Series, ...]:
    """x, the box's upper, lower, left and right edge, dots (tuples, starts, ends, the path's
    vertices, now), then :data:`PATH_SEGMENTS` line segments. The legend is off (the segments would
    each have an entry): :func:`plane_legend` says it in words."""

    def dots(label: str, colour: str, size: float = 6) -> viser.uplot.Series:
        return viser.uplot.Series(
            label=label, stroke=colour, width=1, dash=(0.0, 1e6),
            points=viser.uplot.Series_Points(show=True, size=size, width=1, stroke=colour,
                                             fill=colour))

    edge = dict(stroke=BOX_COLOUR, width=1.5, points=viser.uplot.Series_Points(show=False))
    return (
        viser.uplot.Series(label="x"),
        viser.uplot.Series(label="tolerance", **edge),  # type: ignore[typeddict-item]
        viser.uplot.Series(label="tolerance lo", **edge),  # type: ignore[typeddict-item]
        viser.uplot.Series(label="tolerance left", **edge),  # type: ignore[typeddict-item]
        viser.uplot.Series(label="tolerance right", **edge),  # type: ignore[typeddict-item]
        dots("learned tuples", TUPLE_COLOUR, 5),
        dots("starts", START_COLOUR, 5),
        dots("ends", END_COLOUR, 5),
        dots("path", PATH_COLOUR, 6),
        dots("now", "#0b3d91", 10),
        *(viser.uplot.Series(label=f"move {i + 1}", stroke=PATH_COLOUR, width=2.5,
                             spanGaps=True, points=viser.uplot.Series_Points(show=False))
          for i in range(PATH_SEGMENTS)),
    )


def plane_legend(inp: NdPlotInput) -> str:
    tx, tt = inp.tolerance
    return (f"Green box: the tolerance (±{tx:g} mm, ±{tt:g}°). Blue: the rod's true (x, θ) at "
            "the reference before the first move and after each move of the alignment under "
            f"way (dark: now). Grey / green dots: where the last {RECENT} alignments started / "
            "ended. Orange: the tuples the service learned.")


def plane_plot_data(inp: NdPlotInput, live: NdLive | None) -> tuple[np.ndarray, ...]:
    """uPlot's aligned data for :func:`plane_series` (the module docstring says how)."""
    (xlo, xhi), _ = inp.box
    tx, tt = inp.tolerance
    rows: list[tuple[float, int, float]] = []  # (x, column, value)
    n_cols = len(plane_series())
    left, right = max(xlo, -tx), min(xhi, tx)
    for x in (left, right):
        rows.append((x, 1, tt))
        rows.append((x, 2, -tt))
    for col, x in ((3, left), (4, right)):
        rows.append((x, col, -tt))
        rows.append((x, col, tt))
    for x, t in inp.tuples:
        rows.append((x, 5, t))
    done = [a for a in (live.history if live else ()) if len(a.path)][-RECENT:]
    for a in done:
        rows.append((a.path[0][0], 6, a.path[0][1]))
        rows.append((a.path[-1][0], 7, a.path[-1][1]))
    cur = live.current if live is not None else None
    if cur is not None and cur.path:
        path = cur.path[-(PATH_SEGMENTS + 1):]
        for x, t in path:
            rows.append((x, 8, t))
        rows.append((path[-1][0], 9, path[-1][1]))
        for i, (a, b) in enumerate(zip(path[:-1], path[1:], strict=True)):
            rows.append((a[0], FIRST_SEGMENT + i, a[1]))
            rows.append((b[0], FIRST_SEGMENT + i, b[1]))
    rows.sort(key=lambda r: r[0])
    xs = np.array([r[0] for r in rows], dtype=float)
    cols = [np.full(len(rows), np.nan) for _ in range(n_cols - 1)]
    for i, (_, c, v) in enumerate(rows):
        cols[c - 1][i] = v
    # the box's upper and lower edges are constant over it: every row inside gets them
    inside = (xs >= left) & (xs <= right)
    cols[0][inside] = tt
    cols[1][inside] = -tt
    return (xs, *cols)


def plane_title(inp: NdPlotInput) -> str:
    return f"{inp.name or 'the 2-D mapping'}: the loop's path in (x, θ)"


# ---------------------------------------------------------------------------- the slices


def slice_series(coordinate: str) -> tuple[viser.uplot.Series, ...]:
    def line(label: str, colour: str, dash: tuple[float, float] | None) -> viser.uplot.Series:
        kw: dict[str, Any] = dict(label=label, stroke=colour, width=2,
                                  points=viser.uplot.Series_Points(show=False))
        if dash is not None:
            kw["dash"] = dash
        return viser.uplot.Series(**kw)

    return (viser.uplot.Series(label=coordinate),
            line("s1 estimate", SIGNAL_COLOURS[0], None),
            line("s2 estimate", SIGNAL_COLOURS[1], None),
            line("s1 true", SIGNAL_COLOURS[0], (5.0, 4.0)),
            line("s2 true", SIGNAL_COLOURS[1], (5.0, 4.0)))


def slice_plot_data(inp: NdPlotInput, coordinate: int,
                    true_fn: Callable[[int, np.ndarray], np.ndarray | None] | None
                    ) -> tuple[tuple[np.ndarray, ...], tuple[float, float]]:
    """uPlot's data (x, s1 and s2 estimated, s1 and s2 true) for the slice along
    ``coordinate`` (the other at the reference), and a y range."""
    lo, hi = inp.box[coordinate]
    if coordinate < len(inp.slices):
        xs, sig = inp.slices[coordinate]
        est = [np.asarray(s, dtype=float) for s in sig[:2]]
    else:
        xs, est = np.linspace(lo, hi, 41), []
    while len(est) < 2:
        est.append(np.full(len(xs), np.nan))
    true = true_fn(coordinate, xs) if true_fn is not None else None
    tr = ([np.full(len(xs), np.nan)] * 2 if true is None
          else [np.asarray(true[0], float), np.asarray(true[1], float)])
    values = np.concatenate([*est, *tr])
    values = values[np.isfinite(values)]
    y0, y1 = (float(values.min()), float(values.max())) if len(values) else (-1.0, 1.0)
    pad = max((y1 - y0) * 0.08, 1.0)
    return (np.asarray(xs, float), *est, *tr), (math.floor(y0 - pad), math.ceil(y1 + pad))


def scales(x_range: tuple[float, float], y_range: tuple[float, float]
           ) -> dict[str, viser.uplot.Scale]:
    return {"x": viser.uplot.Scale(time=False, auto=False, range=x_range),
            "y": viser.uplot.Scale(auto=False, range=y_range)}


# ---------------------------------------------------------------------------- GUI


@dataclass
class NdGuiHandles:
    folder: Any  # viser's GuiFolderHandle
    plane: viser.GuiUplotHandle
    legend: viser.GuiMarkdownHandle
    slices: list[viser.GuiUplotHandle]
    status: viser.GuiMarkdownHandle


SLICE_LABELS = ("x: offset across the belt (mm), θ = 0", "θ: turn about the cup (°), x = 0")


def build_nd_gui(gui: viser.GuiApi, visible: bool = False) -> NdGuiHandles:
    """The 2-D mapping's folder (in the change-function panel): the plane, two slices, a
    status line; hidden until the runner's scenario has a 2-D mapping."""
    inp = NdPlotInput()
    with gui.add_folder("2-D alignment (x, θ) from (sensor1, sensor2)",
                        visible=visible) as folder:
        plane = gui.add_uplot(
            plane_plot_data(inp, None), plane_series(),
            title=plane_title(inp), scales=scales(*inp.box),
            axes=(viser.uplot.Axis(label="x: offset across the belt (mm)"),
                  viser.uplot.Axis(label="θ: turn (°)")),
            legend=viser.uplot.Legend(show=False), aspect=1.25)
        legend = gui.add_markdown(plane_legend(inp))
        slices = []
        for i, label in enumerate(SLICE_LABELS):
            data, y_range = slice_plot_data(inp, i, None)
            slices.append(gui.add_uplot(
                data, slice_series(label), title="s relative to the reference (counts)"
                if i == 0 else None, scales=scales(inp.box[i], y_range),
                axes=(viser.uplot.Axis(label=label), viser.uplot.Axis(label="s (counts)")),
                legend=viser.uplot.Legend(show=i == 0, live=False), height=170))
        status = gui.add_markdown("2-D mapping: not read yet.")
    return NdGuiHandles(folder=folder, plane=plane, legend=legend, slices=slices,
                        status=status)


# ---------------------------------------------------------------------------- the scene


@dataclass
class NdSceneHandles:
    label: viser.LabelHandle
    offset: viser.LineSegmentsHandle
    pick_y: float
    z: float


def build_nd_scene(server: viser.ViserServer, snap: CellSnapshot) -> NdSceneHandles:
    """The label at the cup and the offset bar (×20), hidden until a 2-D alignment runs."""
    pick_y = snap.sensors[0].origin[1] if snap.sensors else snap.reference.y
    z = 2.0 * snap.rod_radius_mm + BAR_HEIGHT_MM
    scene = server.scene
    offset = scene.add_line_segments(
        "/nd/offset", np.zeros((3, 2, 3), dtype=np.float32), OFFSET_RGB, thickness=0.01,
        visible=False)
    label = scene.add_label("/nd/label", "", position=(0.0, pick_y * MM, 0.2),
                            font_screen_scale=1.0, anchor="bottom-right", visible=False)
    return NdSceneHandles(label=label, offset=offset, pick_y=pick_y, z=z)


def displacement(snap: CellSnapshot, pick_y: float) -> tuple[float, float]:
    """The rod's (x, θ) from the snapshot: where its axis crosses the pick line, its yaw."""
    rod = snap.rod
    return rod.x - (pick_y - rod.y) * math.tan(math.radians(rod.yaw_deg)), rod.yaw_deg


def nd_label(x: float, yaw: float, cur: NdAlignment | None) -> str:
    moves = cur.moves if cur is not None else 0
    what = ("aligned" if cur is not None and cur.finished and cur.aligned
            else f"after move {moves}" if moves else "before the first move")
    return f"2-D loop, {what}: x {x:+.1f} mm · θ {yaw:+.1f}° (bar: x ×{OFFSET_SCALE:g})"


def update_nd_scene(h: NdSceneHandles, snap: CellSnapshot, live: NdLive | None) -> None:
    """Show the label and the bar while a 2-D scenario's rod is held at the reference (call
    inside ``server.atomic()``)."""
    show = (live is not None and snap.gripper_holding
            and snap.phase in ("aligning", "to_reference") and abs(snap.gripper.x) < 50.0
            and abs(snap.gripper.y - h.pick_y) < 1.0)
    if not show:
        if h.label.visible:
            h.label.visible = False
            h.offset.visible = False
        return
    x, yaw = displacement(snap, h.pick_y)
    a = np.array([0.0, h.pick_y, h.z]) * MM
    b = np.array([OFFSET_SCALE * x, h.pick_y, h.z]) * MM
    tick = np.array([0.0, 0.0, 12.0]) * MM   # the reference (x = 0) and the rod, as ticks
    h.offset.points = np.array([[a, b], [a - tick, a + tick], [b - tick, b + tick]],
                               dtype=np.float32)
    h.label.text = nd_label(x, yaw, live.current if live is not None else None)
    # beside the bar's end towards the sensors (the drop-off box's label is on the other side)
    h.label.position = (float(min(a[0], b[0]) - 0.03), float(a[1]), float(a[2] + LABEL_RISE))
    if not h.label.visible:
        h.label.visible = True
        h.offset.visible = True


# ---------------------------------------------------------------------------- the feed


class NdServiceFeed:
    """Polls the service for the 2-D mapping named by ``name()`` (None: the scenario has
    none): its function (slices, tuples, fit) whenever its revision moves."""

    def __init__(self, url: str, name: Callable[[], str | None],
                 on_change: Callable[[NdPlotInput], None], on_status: Callable[[str], None],
                 interval: float = 1.0) -> None:
        from changecal.sdk import ChangeCal

        self.url = url
        self._cc = ChangeCal(url, timeout=3.0, retries=0)
        self._name = name
        self._on_change = on_change
        self._on_status = on_status
        self._interval = interval
        self._seen: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="nd-feed", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self._cc.close()

    def poll(self) -> None:
        name = self._name()
        if name is None:
            return
        found = next((mp for mp in self._cc.nd_mappings() if mp.name == name), None)
        if found is None:
            self._on_status(f"{name}: waiting for the cell to create it.")
            return
        if self._seen != (name, found.revision):
            fn = self._cc.nd_function(found.id, points=41, grid=3)
            inp = nd_input_from_function(name, found, fn)
            self._on_change(inp)
            self._seen = (name, found.revision)
            self._on_status(f"{name}: {found.active_tuples} tuples, fit {inp.fit}.")

    def _loop(self) -> None:
        from changecal.sdk import ChangeCalError

        while not self._stop.is_set():
            try:
                self.poll()
            except ChangeCalError as exc:
                self._seen = None
                self._on_status(f"Service {self.url} unreachable ({exc.detail}); retrying.")
            except Exception as exc:  # never let the feed die
                self._on_status(f"Reading the 2-D mapping failed: {type(exc).__name__}: {exc}")
            self._stop.wait(self._interval)


# ---------------------------------------------------------------------------- together


@dataclass
class NdView:
    """The 2-D part of one :class:`sim.view.CellView`: scene, GUI, feed. ``update(snap)``
    from the scene loop (inside its ``server.atomic()``)."""

    server: viser.ViserServer
    runner: Any
    gui: NdGuiHandles
    scene: NdSceneHandles
    hide_when_2d: Sequence[Any] = ()  # GUI handles the 2-D scenario replaces (Rotation's plot)
    inp: NdPlotInput = field(default_factory=NdPlotInput)
    feed: NdServiceFeed | None = None
    _shown: bool = False
    _key: tuple[Any, ...] | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def live(self) -> NdLive | None:
        fn = getattr(self.runner, "nd_live", None)
        return fn() if callable(fn) else None

    def true_slice(self, coordinate: int, xs: np.ndarray) -> np.ndarray | None:
        fn = getattr(self.runner, "nd_true", None)
        return fn(coordinate, xs) if callable(fn) else None

    def name(self) -> str | None:
        live = self.live()
        return None if live is None else live.mapping

    def start(self, url: str | None, poll_seconds: float = 1.0) -> NdView:
        if url:
            self.feed = NdServiceFeed(url, self.name, self.on_function, self.on_status,
                                      poll_seconds)
            self.feed.start()
        return self

    def stop(self) -> None:
        if self.feed is not None:
            self.feed.stop()

    def on_status(self, text: str) -> None:
        self.gui.status.content = text

    def on_function(self, inp: NdPlotInput) -> None:
        """The service's function changed: the slices, and the plane's tuples next frame."""
        with self._lock, self.server.atomic():
            self.inp = inp
            for i, handle in enumerate(self.gui.slices):
                data, y_range = slice_plot_data(inp, i, self.true_slice)
                handle.data = data
                handle.scales = scales(inp.box[i], y_range)
            self.gui.plane.title = plane_title(inp)
            self.gui.plane.scales = scales(*inp.box)
            self.gui.legend.content = plane_legend(inp)
            self._key = None

    def update(self, snap: CellSnapshot) -> None:
        """One frame (inside the scene loop's ``server.atomic()``): the scene's label and bar,
        the folder shown for a 2-D scenario only, the plane when the path moved."""
        live = self.live()
        update_nd_scene(self.scene, snap, live)
        shown = live is not None
        if shown != self._shown:
            self._shown = shown
            self.gui.folder.visible = shown
            for h in self.hide_when_2d:
                h.visible = not shown
            if shown:   # the true curves are the runner's: draw them before the service answers
                self.on_function(self.inp)
        if not shown:
            return
        cur = live.current if live is not None else None
        key = (live.mapping if live else None, len(live.history) if live else 0,
               None if cur is None else (cur.n, len(cur.path), cur.finished), self.inp.revision)
        with self._lock:
            if key == self._key:
                return
            self._key = key
            self.gui.plane.data = plane_plot_data(self.inp, live)


def build_nd_view(server: viser.ViserServer, runner: Any, gui: NdGuiHandles,
                  snap: CellSnapshot, hide_when_2d: Sequence[Any] = ()) -> NdView:
    return NdView(server=server, runner=runner, gui=gui, scene=build_nd_scene(server, snap),
                  hide_when_2d=tuple(hide_when_2d))
