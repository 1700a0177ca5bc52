"""Live 3D view of ChangeCal's simulated robot cell

The paper's experiment (Deiterding & Henrich, §5) in the browser: a rod arrives on the conveyor
belt and stops at the light barrier, two GP2D12 distance sensors measure it (their beams are
drawn as long as the measured distance, coloured by the reading), the gripper tries the
estimated position, searches the belt when the grasp fails, carries the rod to the reference,
aligns it with the corrective loop and drops it into the box.

The side panels show, live, each mapping's change function as the ChangeCal service knows it
(its tuples by source, the current estimate) against the true curve of the simulated sensor,
sensor 1's tracked offset over the executions (what the service applies against the cell's true
drift), the success counters, and the controls of the cell (start/pause, speed, run N
executions, new rod, scenario). For a 2-D scenario (``rod-2d``) :mod:`sim.view_nd` adds the
offset and turn at the cup and, in place of the Rotation plot, the loop's path in the (x, θ)
plane and slices of the learned 2-D function.

Run::

    python -m sim.view --url http://127.0.0.1:8000 --port 8080

then open http://127.0.0.1:8080. The cell talks to the service only through the Python SDK; the
view reads the service for the plots (polling the mappings' revisions about once a second,
and the cell's sensors in the same round) and the cell for the scene (``snapshot()`` at
25 Hz). Units: the cell works in mm and degrees, viser in metres.

``--fake`` (or ``--url ''``) shows ``sim.fake_cell.FakeCell`` instead, a scripted stand-in
for developing the view; ``--scenario`` picks one of ``sim.scenarios``.
"""

from __future__ import annotations

import argparse
import bisect
import math
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import viser
import viser.transforms as tf
import viser.uplot

from sim.snapshot import CellSnapshot, Counters, Pose

if TYPE_CHECKING:
    from changecal.sdk import Sensor, SensorUpdate
    from sim.view_nd import NdGuiHandles, NdLive, NdView

MM = 1e-3  # viser works in metres

SOURCES: tuple[tuple[str, str, str], ...] = (  # (source, legend label, colour)
    ("search", "search", "#d62728"),
    ("confirmed_estimate", "confirmed", "#2ca02c"),
    ("manual_guidance", "manual", "#9467bd"),
    ("corrective_loop", "loop", "#ff7f0e"),
    ("seed", "seed", "#8c564b"),
)

STEEL = (176, 182, 192)
BELT = (52, 56, 64)
FRAME = (150, 156, 166)
GRIPPER = (235, 130, 35)
PAD_IDLE = (70, 70, 78)
PAD_HOLDING = (40, 200, 90)
SEARCH = (255, 170, 0)
BIN = (60, 110, 170)
GANTRY = (120, 128, 140)


class ViewRunner(Protocol):
    """What the view drives. :class:`RealRunner` adapts the simulated cell's
    ``sim.runner.CellRunner`` to it; ``sim.fake_cell.FakeCell`` offers it directly.
    A runner may also offer ``sensor1_track()`` (see :meth:`RealRunner.sensor1_track`) for the
    offset plot."""

    scenarios: Sequence[str]

    def snapshot(self) -> CellSnapshot: ...
    def start(self) -> None: ...
    def pause(self) -> None: ...
    @property
    def running(self) -> bool: ...
    @property
    def speed(self) -> float: ...
    @speed.setter
    def speed(self, value: float) -> None: ...
    def run(self, n: int) -> None: ...
    def new_rod(self) -> None: ...
    @property
    def scenario(self) -> str: ...
    def set_scenario(self, name: str) -> None: ...
    def mapping_names(self) -> dict[str, str]: ...  # {"distance": …, "rotation": …}
    def true_curve(self, key: str, x: np.ndarray) -> np.ndarray | None: ...
    def close(self) -> None: ...


class RealRunner:
    """The simulated cell (``sim.runner.CellRunner``) as the view drives it.

    Start runs executions continuously, Pause freezes the simulated clock (mid-motion), Run N
    queues N executions and stops after them, New rod queues one more execution. A scenario
    is applied by the cell between executions."""

    def __init__(self, runner: Any) -> None:
        from sim.scenarios import scenario_names

        self.inner = runner
        self.scenarios = tuple(scenario_names())
        self._scenario = runner.scenario.name

    def snapshot(self) -> CellSnapshot:
        return self.inner.snapshot()

    def start(self) -> None:
        self.inner.continuous = True
        self.inner.resume()
        self.inner.start()

    def pause(self) -> None:
        self.inner.pause()

    @property
    def running(self) -> bool:
        r = self.inner
        if r.paused or r.error:
            return False
        return bool(r.continuous or r.queued > 0 or r.snapshot().phase != "idle")

    @property
    def speed(self) -> float:
        return self.inner.speed

    @speed.setter
    def speed(self, value: float) -> None:
        self.inner.speed = value

    def run(self, n: int) -> None:
        self.inner.continuous = False
        self.inner.run(n)
        self.inner.resume()
        self.inner.start()

    def new_rod(self) -> None:
        self.inner.new_rod()
        self.inner.resume()
        self.inner.start()

    @property
    def scenario(self) -> str:
        return self._scenario

    def set_scenario(self, name: str) -> None:
        self.inner.set_scenario(name)
        self._scenario = name

    @property
    def pending_scenario(self) -> str | None:
        """A scenario chosen that the cell has not applied yet (it waits for the execution
        under way, which may wait for a person)."""
        return self.inner.pending_scenario

    def mapping_names(self) -> dict[str, str]:
        names = self.inner.mapping_names
        return {"distance": names.distance, "rotation": names.rotation}

    def true_curve(self, key: str, x: np.ndarray) -> np.ndarray | None:
        cell = self.inner.cell
        if key == "distance":
            return cell.true_distance_function(x, cell.t)
        if key == "rotation":
            return cell.true_rotation_function(x, cell.t)
        return None

    def nd_live(self) -> NdLive | None:
        """The 2-D alignment (scenario ``rod-2d``): the mapping's name, the alignment under way
        and the finished ones, the simulation's truth; None for a 1-D scenario (not part of
        :class:`ViewRunner`, like :meth:`sensor1_track`)."""
        from sim.view_nd import live_from

        ctl = self.inner.controller
        view = getattr(ctl, "alignment_view", None)
        if not callable(view):
            return None
        current, history = view()
        return live_from(ctl.brain.nd_name, current, history)

    def nd_true(self, coordinate: int, x: np.ndarray) -> np.ndarray | None:
        """(2, len(x)): sensor 1 and 2 relative to the reference, noise-free, for the gripped
        rod displaced along ``coordinate`` (0: x in mm, 1: θ in degrees), the other at 0."""
        from sim.rod2d import true_counts

        cfg = self.inner.cell.config
        ref = true_counts(0.0, 0.0, cfg)
        pose = (lambda v: (v, 0.0)) if coordinate == 0 else (lambda v: (0.0, v))
        return np.array([true_counts(*pose(float(v)), cfg) - ref
                         for v in np.asarray(x, float)]).T.reshape(2, -1)

    def sensor1_track(self) -> tuple[str, list[OffsetSample]]:
        """The service's name of the cell and sensor 1 after each execution of the current
        scenario (not part of :class:`ViewRunner`: a runner without it, like the fake cell,
        has its drift sampled by the view, see :func:`fake_sensor1_drift`)."""
        inner = self.inner
        return inner.mapping_names.cell, samples_from_records(inner.records)

    def close(self) -> None:
        self.inner.stop()


@dataclass(frozen=True)
class PlotSpec:
    """One change-function plot: which of the runner's mappings, its labels, default range."""

    key: str  # "distance" | "rotation": the runner names the mapping (per scenario)
    x_label: str
    lo: float
    hi: float


PLOTS = (
    PlotSpec("distance", "x: translation (mm)", -240.0, 240.0),
    PlotSpec("rotation", "θ: rotation about z (°)", -10.0, 10.0),
)


# ---------------------------------------------------------------------------- geometry


def m(*v_mm: float) -> np.ndarray:
    """mm → m."""
    return np.array(v_mm, dtype=float) * MM


def yaw_wxyz(yaw_deg: float) -> np.ndarray:
    return tf.SO3.from_z_radians(math.radians(yaw_deg)).wxyz


def rod_wxyz(yaw_deg: float) -> np.ndarray:
    """A viser cylinder stands along +z; the rod lies along +y, then yaws about z."""
    return (tf.SO3.from_z_radians(math.radians(yaw_deg)) @ tf.SO3.from_x_radians(-math.pi / 2)).wxyz


def rod_center_z(pose: Pose, radius: float) -> float:
    """The rod's axis height in mm (never below the belt surface)."""
    return max(pose.z, radius)


def reading_color(raw: float, lo: float = 80.0, hi: float = 320.0) -> tuple[int, int, int]:
    """Beam colour by ADC reading: blue (low voltage, far) → yellow → red (high, near)."""
    u = min(1.0, max(0.0, (raw - lo) / (hi - lo)))
    stops = ((50, 120, 255), (250, 205, 40), (230, 45, 35))
    a, b, t = (stops[0], stops[1], u * 2) if u < 0.5 else (stops[1], stops[2], u * 2 - 1)
    return tuple(int(round(x + (y - x) * t)) for x, y in zip(a, b, strict=True))  # type: ignore


def belt_span(snap: CellSnapshot) -> tuple[float, float]:
    """The belt's y extent (mm): it carries the rod in along +y to its stop at the reference."""
    y1 = max(snap.reference.y + 0.3 * snap.belt_length_mm,
             snap.light_barrier_y + 100.0, snap.reference.y + snap.rod_length_mm / 2 + 50.0)
    return y1 - snap.belt_length_mm, y1


@dataclass
class SceneHandles:
    rod: viser.CylinderHandle
    gripper: viser.FrameHandle
    pad: viser.CylinderHandle
    stem: viser.CylinderHandle
    beam: viser.FrameHandle
    barrier: viser.LineSegmentsHandle
    beams: list[viser.LineSegmentsHandle]
    sensor_labels: list[viser.LabelHandle]
    search_points: viser.PointCloudHandle
    search_lines: viser.LineSegmentsHandle
    gantry_height_mm: float


def build_scene(server: viser.ViserServer, snap: CellSnapshot) -> SceneHandles:
    """The cell's geometry from its first snapshot: static parts once, handles for the rest."""
    scene = server.scene
    scene.set_up_direction("+z")
    w, r = snap.belt_width_mm, snap.rod_radius_mm
    y0, y1 = belt_span(snap)
    belt_h = 80.0
    floor_z = -belt_h
    scene.add_grid("/floor", width=4.0, height=4.0, cell_size=0.1, section_size=0.5,
                   position=m(200.0, (y0 + y1) / 2, floor_z - 1.0), plane_color=(238, 239, 242),
                   plane_opacity=1.0, cell_color=(215, 217, 222), section_color=(190, 193, 200),
                   shadow_opacity=0.25)

    # The conveyor: rubber belt between two aluminium side frames, rollers at the ends.
    yc, ln = (y0 + y1) / 2, y1 - y0
    scene.add_box("/belt/surface", BELT, dimensions=m(w, ln, 20.0), position=m(0, yc, -10.0))
    for side in (-1, 1):
        scene.add_box(f"/belt/frame{side}", FRAME, dimensions=m(30.0, ln, belt_h),
                      position=m(side * (w / 2 + 15.0), yc, -belt_h / 2 + 5.0))
    for y in (y0, y1):
        scene.add_cylinder(f"/belt/roller{int(y)}", radius=0.03, height=w * MM, color=FRAME,
                           wxyz=tf.SO3.from_y_radians(math.pi / 2).wxyz,
                           position=m(0.0, y, -30.0))

    # The light barrier: emitter and receiver posts either side of the belt, a red beam.
    by = snap.light_barrier_y
    for side, name in ((-1, "emitter"), (1, "receiver")):
        scene.add_box(f"/barrier/{name}", (30, 30, 36), dimensions=m(30.0, 30.0, 120.0),
                      position=m(side * (w / 2 + 50.0), by, 40.0))
    barrier = scene.add_line_segments(
        "/barrier/beam", np.array([[m(-w / 2 - 35.0, by, r), m(w / 2 + 35.0, by, r)]]),
        (255, 40, 40), thickness=0.003)
    scene.add_label("/barrier/label", "light barrier", position=m(w / 2 + 50.0, by, 120.0),
                    font_screen_scale=1.0, anchor="bottom-center")

    # The drop-off box: an open bin on a stand.
    bx, bz = snap.box, snap.box.z
    bw, bl, bh, t = 420.0, snap.rod_length_mm + 200.0, 200.0, 10.0
    scene.add_frame("/box", show_axes=False, position=m(bx.x, bx.y, bz),
                    wxyz=yaw_wxyz(bx.yaw_deg))
    scene.add_box("/box/bottom", BIN, dimensions=m(bw, bl, t), position=m(0, 0, t / 2))
    for sx in (-1, 1):
        scene.add_box(f"/box/wall_x{sx}", BIN, dimensions=m(t, bl, bh),
                      position=m(sx * (bw - t) / 2, 0, bh / 2))
        scene.add_box(f"/box/wall_y{sx}", BIN, dimensions=m(bw, t, bh),
                      position=m(0, sx * (bl - t) / 2, bh / 2))
    if bz > floor_z:
        scene.add_box("/box/stand", FRAME, dimensions=m(bw - 40, bl - 40, bz - floor_z),
                      position=m(0, 0, -(bz - floor_z) / 2))
    scene.add_label("/box/label", "drop-off box", position=m(0, -bl / 2, bh + 30.0),
                    font_screen_scale=1.0, anchor="bottom-center")

    # The reference pose: a faint ghost of the rod where the robot expects it.
    ref = snap.reference
    scene.add_cylinder("/reference", radius=r * MM, height=snap.rod_length_mm * MM,
                       color=(90, 160, 255), opacity=0.28, cast_shadow=False,
                       receive_shadow=False, wxyz=rod_wxyz(ref.yaw_deg),
                       position=m(ref.x, ref.y, rod_center_z(ref, r)))
    scene.add_label("/reference_label", "reference",
                    position=m(ref.x - 60.0, ref.y - snap.rod_length_mm / 2, r),
                    font_screen_scale=0.9, anchor="center-right")

    # The sensors: GP2D12 bodies on small posts, beams and readings updated live.
    beams, labels = [], []
    for s in snap.sensors:
        o = np.array(s.origin, dtype=float)
        d = np.array(s.direction, dtype=float)
        yaw = math.atan2(d[1], d[0])
        scene.add_box(f"/sensors/{s.name}/body", (28, 30, 38), dimensions=m(14.0, 40.0, 18.0),
                      position=o * MM - d * 0.007, wxyz=tf.SO3.from_z_radians(yaw).wxyz)
        post_h = o[2] - floor_z
        scene.add_box(f"/sensors/{s.name}/post", FRAME, dimensions=m(12.0, 12.0, post_h),
                      position=m(o[0] - 20.0 * d[0], o[1], floor_z + post_h / 2 - 9.0))
        beams.append(scene.add_line_segments(
            f"/sensors/{s.name}/beam", np.array([[o * MM, (o + d * s.distance_mm) * MM]]),
            reading_color(s.raw), thickness=0.007))
        # the label grows from the sensor towards the belt (into the scene), not outwards,
        # where the docked plots panel would clip it
        labels.append(scene.add_label(
            f"/sensors/{s.name}/label", s.name, position=o * MM + np.array([0.02, 0.0, 0.05]),
            font_screen_scale=1.05, anchor="bottom-left"))

    # The rod and the gripper (a Cartesian robot: vacuum cup, body, z-axis stem, gantry).
    rod = scene.add_cylinder("/rod", radius=r * MM, height=snap.rod_length_mm * MM, color=STEEL,
                             radial_segments=24, wxyz=rod_wxyz(snap.rod.yaw_deg),
                             position=m(snap.rod.x, snap.rod.y, rod_center_z(snap.rod, r)))
    g = snap.gripper
    gantry_h = 800.0
    gripper = scene.add_frame("/gripper", show_axes=False, position=m(g.x, g.y, g.z),
                              wxyz=yaw_wxyz(g.yaw_deg))
    pad = scene.add_cylinder("/gripper/pad", radius=0.022, height=0.012, color=PAD_IDLE,
                             position=(0.0, 0.0, 0.006))
    scene.add_box("/gripper/body", GRIPPER, dimensions=m(60.0, 140.0, 50.0),
                  position=m(0.0, 0.0, 12.0 + 25.0))
    stem = scene.add_cylinder("/stem", radius=0.016, height=1.0, color=FRAME,
                              position=m(g.x, g.y, (g.z + gantry_h) / 2))
    # The gantry: a bridge across belt and box that travels along y on two floor rails.
    gx0, gx1 = -w / 2 - 380.0, snap.box.x + 320.0
    for x in (gx0, gx1):
        scene.add_box(f"/rails/{int(x)}", FRAME, dimensions=m(50.0, y1 - y0, 20.0),
                      position=m(x, (y0 + y1) / 2, floor_z + 10.0))
    beam = scene.add_frame("/gantry", show_axes=False, position=m(0.0, g.y, 0.0))
    scene.add_box("/gantry/bridge", GANTRY, dimensions=m(gx1 - gx0 + 45.0, 60.0, 60.0),
                  position=m((gx0 + gx1) / 2, 0.0, gantry_h + 30.0))
    for x in (gx0, gx1):
        post_h = gantry_h + 60.0 - (floor_z + 20.0)
        scene.add_box(f"/gantry/post{int(x)}", GANTRY, dimensions=m(45.0, 60.0, post_h),
                      position=m(x, 0.0, floor_z + 20.0 + post_h / 2))

    search_points = scene.add_point_cloud("/search/probes", np.zeros((1, 3)), SEARCH,
                                          point_size=0.012, point_shape="circle", visible=False)
    search_lines = scene.add_line_segments("/search/path", np.zeros((1, 2, 3)), SEARCH,
                                           thickness=0.003, visible=False)
    h = SceneHandles(rod=rod, gripper=gripper, pad=pad, stem=stem, beam=beam, barrier=barrier,
                     beams=beams, sensor_labels=labels, search_points=search_points,
                     search_lines=search_lines,
                     gantry_height_mm=gantry_h)
    update_scene(h, snap)
    return h


def update_scene(h: SceneHandles, snap: CellSnapshot) -> None:
    """Move everything that moves to where the snapshot says (call inside server.atomic())."""
    r = snap.rod_radius_mm
    h.rod.position = m(snap.rod.x, snap.rod.y, rod_center_z(snap.rod, r))
    h.rod.wxyz = rod_wxyz(snap.rod.yaw_deg)
    g = snap.gripper
    h.gripper.position = m(g.x, g.y, g.z)
    h.gripper.wxyz = yaw_wxyz(g.yaw_deg)
    h.pad.color = PAD_HOLDING if snap.gripper_holding else PAD_IDLE
    top = g.z + 62.0
    length = max(h.gantry_height_mm - top, 1.0)
    h.stem.position = m(g.x, g.y, top + length / 2)
    h.stem.scale = (1.0, 1.0, length * MM)
    h.beam.position = m(0.0, g.y, 0.0)

    # The barrier is interrupted while the rod's front end is in it.
    front = snap.rod.y + snap.rod_length_mm / 2 * math.cos(math.radians(snap.rod.yaw_deg))
    cut = snap.rod_state == "on_belt" and abs(front - snap.light_barrier_y) < 40.0
    h.barrier.colors = np.array((255, 40, 40) if cut else (140, 60, 60), dtype=np.uint8)

    for beam, label, s in zip(h.beams, h.sensor_labels, snap.sensors, strict=False):
        o = np.array(s.origin, dtype=float)
        d = np.array(s.direction, dtype=float)
        beam.points = np.array([[o * MM, (o + d * s.distance_mm) * MM]], dtype=np.float32)
        beam.colors = np.array(reading_color(s.raw), dtype=np.uint8)
        label.text = f"{s.name}: {s.raw:.0f} counts · {s.distance_mm:.0f} mm"

    pts = np.array(snap.search_path, dtype=float).reshape(-1, 3) * MM
    if len(pts):
        h.search_points.points = pts.astype(np.float16)
        h.search_points.visible = True
    else:
        h.search_points.visible = False
    if len(pts) >= 2:
        h.search_lines.points = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
        h.search_lines.visible = True
    else:
        h.search_lines.visible = False


# ---------------------------------------------------------------------------- plots


@dataclass
class PlotInput:
    """What one plot is drawn from: the service's function and tuples, and the true curve."""

    lo: float
    hi: float
    curve_x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    curve_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tuples: Sequence[tuple[float, float, str]] = ()  # (x, s, source), active ones
    unit: str = ""
    signal_unit: str = ""  # the mapping's signal_unit, as the service says it ("" unread)


def signal_axis(signal_unit: str) -> viser.uplot.Axis:
    """The y axis of a change-function plot: the signal in the mapping's ``signal_unit`` (read
    from the service), or without a unit until the service has been read."""
    return viser.uplot.Axis(label=f"s: signal ({signal_unit})" if signal_unit else "s: signal")


def plot_series(spec: PlotSpec) -> tuple[viser.uplot.Series, ...]:
    """x, true curve, estimate, then one dots-only series per tuple source.

    uPlot cannot draw scatter series from Python (``paths`` is a JS callback), so a tuple
    series is a line with an invisible dash and visible points; its values are NaN except at
    its own tuples. With explicit scales NaN is harmless (uPlot's auto-range would break)."""
    dots = []
    for _, label, colour in SOURCES:
        dots.append(viser.uplot.Series(
            label=label, stroke=colour, width=2, dash=(0.0, 1e6),
            points=viser.uplot.Series_Points(show=True, size=7, width=1, stroke=colour,
                                             fill=colour)))
    return (
        viser.uplot.Series(label=spec.x_label),
        viser.uplot.Series(label="true", stroke="#7a7a7a", width=2, dash=(6.0, 4.0),
                           points=viser.uplot.Series_Points(show=False)),
        viser.uplot.Series(label="estimate", stroke="#1f6fd1", width=2.5,
                           points=viser.uplot.Series_Points(show=False)),
        *dots,
    )


def plot_data(inp: PlotInput, true_fn: Callable[[np.ndarray], np.ndarray | None] | None
              ) -> tuple[tuple[np.ndarray, ...], tuple[float, float]]:
    """uPlot's aligned data (x, true, estimate, one column per source) and a y range."""
    curve_x = np.asarray(inp.curve_x, dtype=float)
    grid = curve_x if len(curve_x) else np.linspace(inp.lo, inp.hi, 161)
    tx = np.array([t[0] for t in inp.tuples], dtype=float)
    ts = np.array([t[1] for t in inp.tuples], dtype=float)
    src = [t[2] for t in inp.tuples]
    xs = np.concatenate([grid, tx])
    kind = np.concatenate([np.full(len(grid), -1), np.arange(len(tx))])
    order = np.argsort(xs, kind="stable")
    xs, kind = xs[order], kind[order]

    if len(curve_x):
        est = np.interp(xs, curve_x, np.asarray(inp.curve_s, dtype=float))
    else:
        est = np.full(len(xs), np.nan)
    true = true_fn(xs) if true_fn is not None else None
    true = np.full(len(xs), np.nan) if true is None else np.asarray(true, dtype=float)

    cols = []
    for source, _, _ in SOURCES:
        col = np.full(len(xs), np.nan)
        for row in np.flatnonzero(kind >= 0):
            if src[kind[row]] == source:
                col[row] = ts[kind[row]]
        cols.append(col)

    inside = (xs >= inp.lo) & (xs <= inp.hi)  # the y range fits what is visible
    values = np.concatenate([est[inside], true[inside], ts[(tx >= inp.lo) & (tx <= inp.hi)]])
    values = values[np.isfinite(values)]
    if len(values):
        lo, hi = float(values.min()), float(values.max())
    else:
        lo, hi = -1.0, 1.0
    pad = max((hi - lo) * 0.08, 1.0)
    return (xs, true, est, *cols), (math.floor(lo - pad), math.ceil(hi + pad))


def plot_title(mapping: str) -> str:
    return f"{mapping}: s = f(x)"


def plot_scales(x_range: tuple[float, float], y_range: tuple[float, float]
                ) -> dict[str, viser.uplot.Scale]:
    return {"x": viser.uplot.Scale(time=False, auto=False, range=x_range),
            "y": viser.uplot.Scale(auto=False, range=y_range)}


# ---------------------------------------------------------------------------- sensor offsets

SENSOR_CHANNEL = "sensor1"  # the one sensor with reference moments in the simulated cell
SENSOR_HISTORY = 50  # updates of the sensor fetched per poll (the service's default)
OFFSET_WINDOW = 200  # executions the offset plot shows, the newest
STEP_EPS = 1e-3  # a step of the applied offset is drawn from n - STEP_EPS to n
APPLIED_COLOUR = "#1f6fd1"  # the service's side, as the estimate in the change-function plots
DRIFT_COLOUR = "#7a7a7a"  # the simulation's truth, as the true curves


@dataclass(frozen=True)
class OffsetSample:
    """Sensor 1 after one execution, as the cell recorded it (counts)."""

    n: int
    drift: float = math.nan  # the cell's true drift of sensor 1 then
    answered: float = math.nan  # the offset the service answered at its reference moment
    ended: datetime | None = None  # when the execution ended (this process's clock, UTC)


@dataclass(frozen=True)
class SensorFeed:
    """One read of the cell's sensors: ``sensors`` None when the read failed."""

    cell: str
    sensors: Sequence[Sensor] | None
    fetched_at: datetime  # just before the request was sent (this process's clock)


def utc(dt: datetime) -> datetime:
    """A naive time is taken as UTC (what the service and the controller write)."""
    return dt if dt.tzinfo is not None else dt.replace(tzinfo=UTC)


def samples_from_records(records: Sequence[Any]) -> list[OffsetSample]:
    """``sim.controller.ExecutionRecord``s → samples. ``sensor1_offset`` is only set at a
    reference moment (after a search or a guided grasp), ``sensor1_drift`` at the alignment."""
    out = []
    for r in records:
        try:
            ended = utc(datetime.fromisoformat(r.at)) if r.at else None
        except ValueError:
            ended = None
        out.append(OffsetSample(n=int(r.n), drift=float(r.sensor1_drift),
                                answered=float(r.sensor1_offset), ended=ended))
    return out


def find_sensor(sensors: Sequence[Sensor] | None, channel: str = SENSOR_CHANNEL
                ) -> Sensor | None:
    return next((s for s in sensors or () if s.channel == channel), None)


def applied_per_execution(samples: Sequence[OffsetSample], feed: SensorFeed | None,
                          known: dict[int, float] | None = None,
                          channel: str = SENSOR_CHANNEL) -> list[float]:
    """The offset the service applied to ``channel`` after each execution.

    The executions' own answers miss every change between reference moments (an operator who
    applies a waiting offset before the next execution, a reset), so an execution that ended
    before the sensors were read takes the sensor's history: the newest update that is not
    later than its end (0 before the sensor's first update, when the history reaches back to
    it). Those values are final and kept in ``known`` (the history holds only the newest
    ``SENSOR_HISTORY`` updates). An execution the history cannot place takes ``known``, else
    its own answer, else the value before it (0 before the first). The service's clock and
    this process's are taken to agree (``make run``: one machine)."""
    known = {} if known is None else known
    sensor = find_sensor(feed.sensors, channel) if feed is not None else None
    updates: list[SensorUpdate] = []
    complete = False
    if feed is not None and feed.sensors is not None:
        updates = sorted((u for u in (sensor.history if sensor else ()) if u.at is not None),
                         key=lambda u: (utc(u.at), u.id))
        complete = sensor is None or len(sensor.history) < SENSOR_HISTORY
    times = [utc(u.at) for u in updates if u.at is not None]
    out: list[float] = []
    prev = 0.0
    for smp in samples:
        value = known.get(smp.n)
        if (value is None and feed is not None and feed.sensors is not None
                and smp.ended is not None and utc(smp.ended) <= utc(feed.fetched_at)):
            i = bisect.bisect_right(times, utc(smp.ended))
            if i > 0:
                value = float(updates[i - 1].applied)
            elif complete:
                value = float(updates[0].applied_before) if updates else 0.0
            if value is not None:
                known[smp.n] = value
        if value is None:
            value = smp.answered if math.isfinite(smp.answered) else prev
        out.append(value)
        prev = value
    return out


def offset_series() -> tuple[viser.uplot.Series, ...]:
    """x (execution), the applied offset (a step line), the true drift (dashed)."""
    return (
        viser.uplot.Series(label="execution"),
        viser.uplot.Series(label="applied by ChangeCal", stroke=APPLIED_COLOUR, width=2.5,
                           points=viser.uplot.Series_Points(show=False)),
        viser.uplot.Series(label="true drift", stroke=DRIFT_COLOUR, width=2, dash=(6.0, 4.0),
                           spanGaps=True, points=viser.uplot.Series_Points(show=False)),
    )


def offset_plot_data(samples: Sequence[OffsetSample], applied: Sequence[float] | None
                     ) -> tuple[tuple[np.ndarray, ...], tuple[float, float], tuple[float, float]]:
    """uPlot's aligned data (execution, applied, true drift), the x and the y range, over the
    newest ``OFFSET_WINDOW`` executions. ``applied`` (one per sample) None: not known (no
    service), not drawn.

    uPlot cannot draw a step line from Python (``paths`` is a JS callback), so where the
    applied offset changes at execution n the data hold a point at n - ``STEP_EPS`` with the
    value before; the drift is NaN there (``spanGaps`` joins it across)."""
    if applied is not None and len(applied) != len(samples):
        raise ValueError("one applied offset per sample")
    first = max(0, len(samples) - OFFSET_WINDOW)
    samples = list(samples)[first:]
    values = list(applied)[first:] if applied is not None else [math.nan] * len(samples)
    xs: list[float] = []
    ys: list[float] = []
    ds: list[float] = []
    prev: float | None = None
    for smp, a in zip(samples, values, strict=True):
        if prev is not None and math.isfinite(a) and a != prev:
            xs.append(smp.n - STEP_EPS)
            ys.append(prev)
            ds.append(math.nan)
        xs.append(float(smp.n))
        ys.append(a)
        ds.append(smp.drift)
        prev = a
    if samples:
        x_lo = float(samples[0].n - 1)
        x_hi = float(max(samples[-1].n + 1, x_lo + 20))
    else:
        x_lo, x_hi = 0.0, 20.0
    if not xs:  # uPlot wants some x; nothing is drawn against the explicit ranges
        xs, ys, ds = [x_lo, x_hi], [math.nan, math.nan], [math.nan, math.nan]
    finite = [v for v in (*ys, *ds) if math.isfinite(v)] + [0.0]
    lo, hi = min(finite), max(finite)
    pad = max((hi - lo) * 0.1, 1.0)
    data = (np.array(xs, dtype=float), np.array(ys, dtype=float), np.array(ds, dtype=float))
    return data, (x_lo, x_hi), (math.floor(lo - pad), math.ceil(hi + pad))


def signed(v: float) -> str:
    """+4.5, -0.3, +0.0 (never -0.0)."""
    v = round(v, 1)
    return f"{v + 0.0:+.1f}"


def offset_markdown(feed: SensorFeed | None, drift: float | None, *, service: bool,
                    channel: str = SENSOR_CHANNEL) -> str:
    """One line under the offset plot: what the service applies to ``channel`` and estimates,
    whether it waits for an operator, and the cell's true drift."""
    true = (f" · true drift {signed(drift)}" if drift is not None and math.isfinite(drift)
            else "")
    if not service:
        d = signed(drift) if drift is not None and math.isfinite(drift) else "–"
        return f"{channel}: true drift {d} counts (no service: no tracked offset)"
    if feed is None or feed.sensors is None:
        return f"{channel}: the service's offsets are not read yet{true}"
    s = find_sensor(feed.sensors, channel)
    if s is None:
        return f"{channel}: not tracked yet (no reference readings), applied +0.0 counts{true}"
    how = "waits for an operator" if s.needs_operator else "follows by itself"
    return (f"{channel}: applied {signed(s.offset)} counts, estimate {signed(s.estimate)} "
            f"± {s.sigma:.1f}, {how}{true}")


def fake_sensor1_drift(runner: Any) -> float | None:
    """The fake cell's sensor-1 drift (counts), which it keeps to itself (``_s.drift``; it
    has no execution records): the view samples it at the end of each execution."""
    drift = getattr(getattr(runner, "_s", None), "drift", None)
    return float(drift) if isinstance(drift, int | float) else None


class ServiceFeed:
    """Polls the service for the mappings' functions and tuples, only when they changed.

    One GET of the mapping list a second; a mapping whose revision moved gets its function
    and tuples fetched again (the revision is bumped with every change that affects ``f_est``).
    ``names()`` says which mapping each plot shows now (it changes with the scenario).
    With ``on_sensors``, one GET of the Distance mapping's cell's sensors a round as well (a
    sensor's reading does not always bump a revision), passed on as a :class:`SensorFeed`.
    """

    def __init__(self, url: str, names: Callable[[], dict[str, str]],
                 on_change: Callable[[str, str, PlotInput], None],
                 on_status: Callable[[str], None], interval: float = 1.0, *,
                 on_sensors: Callable[[SensorFeed], None] | None = None) -> None:
        from changecal.sdk import ChangeCal

        self.url = url
        self._cc = ChangeCal(url, timeout=3.0, retries=0)
        self._names = names
        self._on_change = on_change
        self._on_status = on_status
        self._on_sensors = on_sensors
        self._interval = interval
        self._seen: dict[str, tuple[str, int]] = {}  # key -> (mapping name, revision)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="service-feed", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self._cc.close()

    def poll(self) -> None:
        """One round: list the mappings, refetch those whose revision changed, read the
        Distance mapping's cell's sensors."""
        mappings = {mp.name: mp for mp in self._cc.mappings()}
        found = []
        names = self._names()
        for key, name in names.items():
            mp = mappings.get(name)
            if mp is None:
                continue
            found.append(f"{name}: {mp.active_tuples} tuples")
            if self._seen.get(key) == (name, mp.revision):
                continue
            fn = self._cc.change_function(mp.id, points=200)
            tuples = self._cc.tuples(mp.id, active=True)
            self._on_change(key, name, PlotInput(
                lo=mp.range_lo, hi=mp.range_hi, curve_x=np.array(fn.curve.x),
                curve_s=np.array(fn.curve.s), unit=mp.unit, signal_unit=mp.signal_unit,
                tuples=[(t.x, t.s, t.source) for t in tuples]))
            self._seen[key] = (name, mp.revision)
        distance = mappings.get(names.get("distance", ""))
        if self._on_sensors is not None and distance is not None:
            self._on_sensors(self._read_sensors(distance.cell))
        if found:
            self._on_status(f"Service {self.url}: " + ", ".join(found) + ".")
        else:
            self._on_status(f"Service {self.url}: waiting for the cell to create its mappings.")

    def _read_sensors(self, cell: str) -> SensorFeed:
        """The cell's sensors (none for a 404: the service knows no such cell, or has no
        sensors route); ``sensors`` None when the read failed otherwise."""
        from changecal.sdk import ChangeCalError

        fetched = datetime.now(UTC)
        try:
            sensors: Sequence[Sensor] | None = self._cc.sensors(cell, history=SENSOR_HISTORY)
        except ChangeCalError as exc:
            sensors = [] if exc.status == 404 else None
        return SensorFeed(cell=cell, sensors=sensors, fetched_at=fetched)

    def _loop(self) -> None:
        from changecal.sdk import ChangeCalError

        while not self._stop.is_set():
            try:
                self.poll()
            except ChangeCalError as exc:
                self._seen.clear()
                self._on_status(f"Service {self.url} unreachable ({exc.detail}); retrying.")
            except Exception as exc:  # never let the feed die
                self._on_status(f"Reading the service failed: {type(exc).__name__}: {exc}")
            self._stop.wait(self._interval)


# ---------------------------------------------------------------------------- GUI


def pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def counters_markdown(c: Counters) -> str:
    n = c.executions
    overall = c.grasps_without_search / n if n else None
    aligned = c.aligned_in_one_motion / n if n else None
    return "\n".join([
        "| | all | last 20 |",
        "|:--|--:|--:|",
        f"| Executions | {n} | |",
        f"| Grasps without search | {c.grasps_without_search} ({pct(overall)}) "
        f"| {pct(c.last20_grasp_rate)} |",
        f"| Aligned in one motion | {c.aligned_in_one_motion} ({pct(aligned)}) "
        f"| {pct(c.last20_aligned_rate)} |",
        f"| Searches | {c.searches} | |",
    ])


def status_markdown(snap: CellSnapshot, running: bool, speed: float,
                    pending_scenario: str | None = None) -> str:
    """The Status folder: execution, phase and clock; what the cell waits for; a scenario
    that was chosen and starts only after the execution under way."""
    state = "running" if running else "paused"
    if snap.phase == "guidance":
        holding = " · **waits for a person** (Guidance page of the app)"
    else:
        holding = " · holding the rod" if snap.gripper_holding else ""
    head = (f"**Execution {snap.execution}** · phase **{snap.phase}**{holding}  \n"
            f"t = {snap.t:.1f} s simulated · {state} at ×{speed:g}")
    text = head + (f"\n\n{snap.message}" if snap.message else "")
    if pending_scenario:
        after = ("after this execution, once a person has answered its guidance step"
                 if snap.phase == "guidance" else
                 "after this execution" if snap.phase != "idle" else "with the next execution")
        text += (f"\n\n**Scenario {pending_scenario}** starts {after}; the counters then "
                 "start again at 0 for its mappings.")
    return text


@dataclass
class GuiHandles:
    play: viser.GuiButtonHandle
    speed: viser.GuiSliderHandle
    run_n: viser.GuiNumberHandle
    run: viser.GuiButtonHandle
    new_rod: viser.GuiButtonHandle
    scenario: viser.GuiDropdownHandle
    status: viser.GuiMarkdownHandle
    counters: viser.GuiMarkdownHandle
    service: viser.GuiMarkdownHandle
    plots: dict[str, viser.GuiUplotHandle]
    offsets: viser.GuiUplotHandle
    offset_text: viser.GuiMarkdownHandle
    nd: NdGuiHandles | None = None  # the 2-D mapping's folder (sim.view_nd), hidden for 1-D


def build_offset_plot(gui: viser.GuiApi, service: bool
                      ) -> tuple[viser.GuiUplotHandle, viser.GuiMarkdownHandle]:
    """Sensor 1's tracked offset over the executions (empty until the first one ends) and
    the line under it."""
    data, x_range, y_range = offset_plot_data([], [] if service else None)
    # small: it shares the control panel; the folder's label is its title
    plot = gui.add_uplot(
        data, offset_series(), scales=plot_scales(x_range, y_range),
        axes=(viser.uplot.Axis(label="execution", size=24, labelSize=18, labelGap=0,
                               ticks=viser.uplot.Axis_Ticks(size=4)),
              viser.uplot.Axis(label="counts", size=34, labelSize=18, labelGap=0, space=18,
                               ticks=viser.uplot.Axis_Ticks(size=4))),
        legend=viser.uplot.Legend(show=True, live=False), height=125,
        padding=(12, 14, 0, 0))
    text = gui.add_markdown(offset_markdown(None, None, service=service))
    return plot, text


def build_gui(server: viser.ViserServer, runner: ViewRunner, plots: Sequence[PlotSpec],
              service: bool = True) -> GuiHandles:
    """The control panel (right) and the change-function panel (left), callbacks wired;
    ``service``: the view reads a service (otherwise the offset plot shows the drift only)."""
    gui = server.gui
    gui.configure_theme(control_width="large", show_share_button=False,
                        brand_color=(31, 111, 209))
    gui.add_markdown("### ChangeCal · simulated cell\nThe paper's rod pick-up (§5), learning its "
                     "sensors' change functions online. Beams: as long as the measured "
                     "distance, coloured by the reading (blue low, red high). Orange dots: "
                     "the probes of a search.")
    with gui.add_folder("Status"):
        status = gui.add_markdown("Waiting for the first snapshot…")
    with gui.add_folder("Controls"):
        play = gui.add_button("Pause" if runner.running else "Start",
                              icon=viser.Icon.PLAYER_PAUSE if runner.running
                              else viser.Icon.PLAYER_PLAY)
        speed = gui.add_slider("Speed (× real time)", min=1, max=20, step=1,
                               initial_value=int(min(20, max(1, round(runner.speed)))),
                               marks=((1, "×1"), (5, "×5"), (10, "×10"), (20, "×20")))
        run_n = gui.add_number("Executions", initial_value=20, min=1, max=1000, step=1)
        run = gui.add_button("Run N executions", icon=viser.Icon.PLAYER_TRACK_NEXT)
        new_rod = gui.add_button("New rod", icon=viser.Icon.REFRESH)
        scenario = gui.add_dropdown("Scenario", tuple(runner.scenarios),
                                    initial_value=runner.scenario)
    with gui.add_folder("Success"):
        counters = gui.add_markdown(counters_markdown(Counters()))
    with gui.add_folder(f"Tracked offset of {SENSOR_CHANNEL}"):
        offsets, offset_text = build_offset_plot(gui, service)

    panel = gui.add_panel()
    uplots: dict[str, viser.GuiUplotHandle] = {}
    with panel.add_tab("Change functions", viser.Icon.CHART_DOTS):
        gui.add_markdown("Tuples by source, the service's estimate `f_est` and the sensor's "
                         "true curve; s is relative to the reference reading.")
        for spec in plots:
            data, y_range = plot_data(PlotInput(spec.lo, spec.hi),
                                      lambda x, k=spec.key: runner.true_curve(k, x))
            uplots[spec.key] = gui.add_uplot(
                data, plot_series(spec), title=plot_title(runner.mapping_names()[spec.key]),
                scales=plot_scales((spec.lo, spec.hi), y_range),
                axes=(viser.uplot.Axis(label=spec.x_label),
                      signal_axis("" if service else "counts")),  # the fake cell: raw ADC
                legend=viser.uplot.Legend(show=True, live=False), aspect=1.35)
        from sim.view_nd import build_nd_gui

        nd = build_nd_gui(gui)  # shown in place of the Rotation plot for a 2-D scenario
        service_text = gui.add_markdown("Service: not read yet.")
    panel.dock_left()
    panel.set_width(400)
    gui.main_panel.dock_right()
    gui.main_panel.set_width(370)

    def sync_play() -> None:
        play.label = "Pause" if runner.running else "Start"
        play.icon = viser.Icon.PLAYER_PAUSE if runner.running else viser.Icon.PLAYER_PLAY

    @play.on_click
    def _(_: viser.GuiEvent) -> None:
        if runner.running:
            runner.pause()
        else:
            runner.start()
        sync_play()

    @speed.on_update
    def _(_: viser.GuiEvent) -> None:
        runner.speed = float(speed.value)

    @run.on_click
    def _(_: viser.GuiEvent) -> None:
        runner.run(int(run_n.value))
        sync_play()

    @new_rod.on_click
    def _(_: viser.GuiEvent) -> None:
        runner.new_rod()

    @scenario.on_update
    def _(_: viser.GuiEvent) -> None:
        runner.set_scenario(scenario.value)

    return GuiHandles(play=play, speed=speed, run_n=run_n, run=run, new_rod=new_rod,
                      scenario=scenario, status=status, counters=counters, service=service_text,
                      plots=uplots, offsets=offsets, offset_text=offset_text, nd=nd)


# ---------------------------------------------------------------------------- the app


class CellView:
    """One viser server showing one cell; any number of browsers may watch it.

    ``start()`` builds the scene and starts two threads: the scene loop (``snapshot()`` at
    ``hz``) and, with a service URL, the service feed for the plots. ``stop()`` ends both
    and the server (the runner is the caller's to close)."""

    def __init__(self, runner: ViewRunner, *, url: str | None, host: str = "127.0.0.1",
                 port: int = 8080, hz: float = 25.0, plots: Sequence[PlotSpec] = PLOTS,
                 poll_seconds: float = 1.0) -> None:
        self.runner = runner
        self.url = url
        self.hz = hz
        self.plots = tuple(plots)
        self.poll_seconds = poll_seconds
        self.nd: NdView | None = None  # the 2-D mapping's scene and plots (sim.view_nd)
        self.server = viser.ViserServer(host=host, port=port, label="ChangeCal cell",
                                        verbose=False)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._scene_loop, name="cell-view", daemon=True)
        self._feed = (ServiceFeed(url, runner.mapping_names, self._on_plot,
                                  self._on_service_status, poll_seconds,
                                  on_sensors=self._on_sensors)
                      if url else None)
        self._plot_lock = threading.Lock()
        self._y_ranges: dict[str, tuple[float, float]] = {}
        self._signal_units: dict[str, str] = {}  # the y axis's unit, per plot
        # sensor 1's offset plot: fed by the scene loop (an execution ended) and the service feed
        self._offset_lock = threading.Lock()
        self._sensors: SensorFeed | None = None
        self._executions = -1  # the counter the offset plot last saw
        self._fake_samples: list[OffsetSample] = []  # a runner without records: sampled here
        self._applied_known: dict[int, float] = {}  # final applied offsets, per execution
        self._applied_cell: str | None = None  # ... of this cell
        self._offset_shown: tuple[Any, ...] | None = None
        self.scene: SceneHandles | None = None
        self.gui: GuiHandles | None = None
        self.frames = 0

    @property
    def port(self) -> int:
        return self.server.get_port()

    def start(self) -> CellView:
        snap = self.runner.snapshot()
        self.gui = build_gui(self.server, self.runner, self.plots, service=self._feed is not None)
        self.scene = build_scene(self.server, snap)
        if self.gui.nd is not None:
            from sim.view_nd import build_nd_view

            hide = [self.gui.plots[k] for k in ("rotation",) if k in self.gui.plots]
            self.nd = build_nd_view(self.server, self.runner, self.gui.nd, snap,
                                    hide_when_2d=hide).start(self.url, self.poll_seconds)
        self.server.initial_camera.position = (-1.05, -1.95, 1.5)
        self.server.initial_camera.look_at = (0.18, 0.15, 0.0)
        self.server.initial_camera.fov = math.radians(55.0)
        if self._feed is None:
            self.gui.service.content = "No service URL given: the plots show the true curves only."
        else:
            self._feed.start()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        if self._feed is not None:
            self._feed.stop()
        if self.nd is not None:
            self.nd.stop()
        self.server.stop()

    def _scene_loop(self) -> None:
        period = 1.0 / self.hz
        assert self.scene is not None and self.gui is not None
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                snap = self.runner.snapshot()
                with self.server.atomic():
                    update_scene(self.scene, snap)
                    if self.nd is not None:
                        self.nd.update(snap)
                    self.gui.status.content = status_markdown(
                        snap, self.runner.running, self.runner.speed,
                        getattr(self.runner, "pending_scenario", None))
                    self.gui.counters.content = counters_markdown(snap.counters)
                    label = "Pause" if self.runner.running else "Start"
                    if self.gui.play.label != label:
                        self.gui.play.label = label
                        self.gui.play.icon = (viser.Icon.PLAYER_PAUSE if self.runner.running
                                              else viser.Icon.PLAYER_PLAY)
                if snap.counters.executions != self._executions:
                    self._on_execution(snap)
                self.frames += 1
            except Exception as exc:  # a bad frame must not kill the view
                print(f"sim.view: frame failed: {type(exc).__name__}: {exc}")
            self._stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def _on_plot(self, key: str, name: str, inp: PlotInput) -> None:
        assert self.gui is not None
        data, y_range = plot_data(inp, lambda x: self.runner.true_curve(key, x))
        with self._plot_lock, self.server.atomic():
            handle = self.gui.plots[key]
            handle.title = plot_title(name)
            handle.data = data
            if inp.signal_unit and self._signal_units.get(key) != inp.signal_unit:
                self._signal_units[key] = inp.signal_unit
                spec = next(p for p in self.plots if p.key == key)
                handle.axes = (viser.uplot.Axis(label=spec.x_label), signal_axis(inp.signal_unit))
            # Keep the y range steady: change it only when the data leave it, or when
            # they shrink to well inside it (an early wild estimate is forgotten).
            old = self._y_ranges.get(key)
            if old is not None and old[0] <= y_range[0] and y_range[1] <= old[1] \
                    and (y_range[1] - y_range[0]) > 0.7 * (old[1] - old[0]):
                y_range = old
            if old != y_range:
                self._y_ranges[key] = y_range
                handle.scales = plot_scales((inp.lo, inp.hi), y_range)

    def _on_service_status(self, text: str) -> None:
        if self.gui is not None:
            self.gui.service.content = text

    def _on_execution(self, snap: CellSnapshot) -> None:
        """An execution ended (or the counters restarted with a new scenario)."""
        n = snap.counters.executions
        self._executions = n
        if not callable(getattr(self.runner, "sensor1_track", None)):
            if self._fake_samples and n <= self._fake_samples[-1].n:
                self._fake_samples.clear()
            drift = fake_sensor1_drift(self.runner)
            if n > 0:
                self._fake_samples.append(OffsetSample(
                    n=n, drift=math.nan if drift is None else drift,
                    ended=datetime.now(UTC)))
        self._refresh_offsets()

    def _on_sensors(self, feed: SensorFeed) -> None:
        self._sensors = feed
        self._refresh_offsets()

    def _refresh_offsets(self) -> None:
        """Redraw sensor 1's offset plot and its line, if anything in them changed."""
        if self.gui is None:
            return
        with self._offset_lock:
            track = getattr(self.runner, "sensor1_track", None)
            cell, samples = track() if callable(track) else (None, list(self._fake_samples))
            feed = self._sensors
            if feed is not None and cell is not None and feed.cell != cell:
                feed = None  # the scenario changed: the feed has not read the new cell yet
            applied = None
            if self._feed is not None and cell is not None:  # records: the service's offsets
                if cell != self._applied_cell:
                    self._applied_known.clear()
                    self._applied_cell = cell
                applied = applied_per_execution(samples, feed, self._applied_known)
            drift = samples[-1].drift if samples else None
            data, x_range, y_range = offset_plot_data(samples, applied)
            text = offset_markdown(feed, drift, service=self._feed is not None)
            key = (tuple(tuple(round(v, 6) if math.isfinite(v) else None for v in a.tolist())
                         for a in data), x_range, y_range, text)
            if key == self._offset_shown:
                return
            with self.server.atomic():
                handle = self.gui.offsets
                handle.data = data
                if self._offset_shown is None or self._offset_shown[1:3] != (x_range, y_range):
                    handle.scales = plot_scales(x_range, y_range)
                self.gui.offset_text.content = text
            self._offset_shown = key


def make_runner(url: str | None, *, fake: bool = False, seed: int = 0, speed: float = 1.0,
                scenario: str = "paper") -> ViewRunner:
    """The simulated cell, running continuously in real time; the scripted fake cell when
    ``fake`` (or when there is no service to talk to: the real cell needs one)."""
    if not fake and url:
        from sim.runner import CellRunner

        runner = RealRunner(CellRunner(url, scenario, realtime=True, speed=speed, seed=seed))
        runner.start()
        return runner
    from sim.fake_cell import FakeCell

    return FakeCell(url, seed=seed, speed=speed, running=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.view", description=__doc__.split("\n")[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000",
                        help="the ChangeCal service (default %(default)s); '' for none")
    parser.add_argument("--host", default="127.0.0.1", help="address to serve the view on")
    parser.add_argument("--port", type=int, default=8080, help="port of the view (default 8080)")
    parser.add_argument("--speed", type=float, default=1.0, help="initial speed, × real time")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the cell")
    parser.add_argument("--scenario", default="paper", help="the cell's scenario (paper, "
                        "drift-warmup, drift-step, more-noise, other-sensor, manual, rod-2d)")
    parser.add_argument("--fake", action="store_true",
                        help="show the scripted fake cell instead of the simulated one")
    args = parser.parse_args(argv)

    url = args.url or None
    runner = make_runner(url, fake=args.fake, seed=args.seed, speed=args.speed,
                         scenario=args.scenario)
    view = CellView(runner, url=url, host=args.host, port=args.port).start()
    print(f"ChangeCal cell view on http://{args.host}:{view.port}  (service: {url or 'none'})")

    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        print("sim.view: shutting down")
        view.stop()
        runner.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
