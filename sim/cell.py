"""The simulated robot cell of the paper's §5: conveyor, rod, two GP2D12, Cartesian robot, box.

Frame and units (as in :mod:`sim.snapshot`): millimetres, degrees, seconds, the conveyor's
frame. The belt runs along +y, its surface is z = 0. The rod (a steel tube, Ø 40 × 2 mm,
1000 mm long: the paper gives no size; with the sensors 440 mm apart and the pick point at
sensor 1, a 1 m tube gripped at its middle keeps sensor 2 on the rod and the grasp balanced)
lies along y; the belt carries it until its front end breaks the light barrier at
``light_barrier_y``. It arrives displaced across the belt along x and rotated about z.

- **Pick line**: the gripper always picks the rod on the line ``y = pick_y``, and sensor 1
  looks along that line (the paper: "the first sensor supervises the position where the
  robot is supposed to pick up the rod"). The rod's *displacement* ``x`` is where its axis
  crosses the pick line, relative to the reference; its *rotation* is its yaw, about the
  point where it crosses the pick line. So sensor 1 sees the translation alone, and once the
  rod is gripped (rotating about the cup) sensor 1 stays put while sensor 2, 440 mm further
  along y, sees the rotation: the signal ``sensor1 - sensor2``.
- **Reference**: the rod axis on x = 0 at the pick line, yaw 0; sensor 1 then sees the rod's
  surface at ``reference_distance_mm`` = 450 mm. With x in [-240, 240] and yaw in [-10, 10]°
  sensor 1 sees 210–690 mm and sensor 2 (x ± 440·tan 10° = ±78 mm more) 132–768 mm: the
  whole task stays inside the GP2D12's 10–80 cm.
- **Gripper**: one Ø 30 mm bellows vacuum cup, its axis vertical. It seals on the tube while
  the surface under its centre is inclined by at most the bellows' angle compensation
  (about 30°, a usual catalogue value): an offset ``e`` across the axis inclines the surface
  by ``asin(e / R)``, so the grasp holds for ``|e| <= R sin 30° = 10 mm`` (``grasp_tolerance_mm``).
  The cup is round, so the rod's yaw does not matter for the seal: there is no yaw tolerance.
  (The tube weighs 1.9 kg, 18 N; the cup holds about 42 N at -0.6 bar.) The vacuum switch is
  the paper's "force check": :meth:`Cell.probe` tells whether the grasp held.
- **Robot**: Cartesian x, y, z plus yaw of the cup, finite speeds, straight-line moves with
  all axes arriving together.
- **Time**: a :class:`SimClock`. In batch mode every motion advances simulated time at once;
  in real-time mode it advances in small wall-clock steps, scaled by ``speed`` (2.0 = twice
  as fast as the real cell), and can be paused, so that a view polling :meth:`Cell.snapshot`
  at 20–30 Hz sees the robot move.

Thread safety: every method takes the cell's lock; :meth:`Cell.snapshot` copies the state
under the lock and interpolates the motion in progress, so it is cheap (a few µs) and may be
called from any thread while a runner thread executes the program.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from .gp2d12 import GP2D12, GP2D12_CONFIG, SensorConfig, volts
from .snapshot import CellSnapshot, Counters, Pose, SensorView, Vec3

__all__ = [
    "BracketShift",
    "CellConfig",
    "SimClock",
    "CellStopped",
    "Cell",
    "RodPose",
    "ProbeResult",
    "SearchResult",
    "CellEvent",
]

SearchPattern = Literal["outward", "sweep"]
SearchReport = Literal["first", "center"]


@dataclass(frozen=True)
class BracketShift:
    """A geometric change of the fixture: from ``at_s`` on, the bracket of sensor ``sensor``
    (0 = sensor 1, 1 = sensor 2) stands ``setback_mm`` further back along its beam (−x, away
    from the belt; negative: closer to it), e.g. its clamp slipped after a knock.

    Unlike a voltage offset (:class:`sim.gp2d12.Drift`), this changes the change function
    itself: the sensor now reads ``V(d + setback)``, and since the GP2D12's curve is not
    linear, re-referencing (moving ``s_ref`` by the offset at x = 0) leaves a slope error that
    grows with |x|. The robot, the belt and the reference position are not moved.
    """

    setback_mm: float = 0.0
    at_s: float = math.inf
    sensor: int = 0

    def setback(self, which: int, t: float | None) -> float:
        """How far sensor ``which`` stands back at time ``t`` (``None``: before any change)."""
        if which != self.sensor or not self.setback_mm or t is None or t < self.at_s:
            return 0.0
        return self.setback_mm


@dataclass(frozen=True)
class CellConfig:
    """The cell's geometry, sensors, robot and search; defaults are the paper's setup."""

    # rod and belt
    rod_length_mm: float = 1000.0
    rod_radius_mm: float = 20.0
    belt_width_mm: float = 700.0
    belt_length_mm: float = 2000.0
    light_barrier_y: float = 500.0
    belt_speed_mm_s: float = 300.0
    arrival_travel_mm: float = 500.0
    x_range: tuple[float, float] = (-240.0, 240.0)
    yaw_range: tuple[float, float] = (-10.0, 10.0)
    # sensors
    pick_y: float = 0.0
    sensor_spacing_mm: float = 440.0
    reference_distance_mm: float = 450.0
    sensor1: SensorConfig = GP2D12_CONFIG
    sensor2: SensorConfig = GP2D12_CONFIG
    bracket_shift: BracketShift = field(default_factory=BracketShift)
    # robot and gripper
    grasp_tolerance_mm: float = 10.0
    speed_xy_mm_s: float = 500.0
    speed_z_mm_s: float = 250.0
    speed_yaw_deg_s: float = 90.0
    min_move_s: float = 0.05
    travel_clearance_mm: float = 100.0
    probe_clearance_mm: float = 20.0
    vacuum_s: float = 0.3
    release_s: float = 0.2
    home: tuple[float, float, float] = (0.0, 0.0, 300.0)
    box: tuple[float, float, float] = (650.0, 150.0, 0.0)
    # search (the paper's: probe the belt at fixed intervals)
    search_step_mm: float = 10.0
    # a person guiding the robot by hand (manual guidance) places the cup this well (1 sigma)
    hand_sigma_mm: float = 2.0
    hand_guide_s: float = 6.0

    @property
    def rod_axis_z(self) -> float:
        return self.rod_radius_mm

    @property
    def grasp_z(self) -> float:
        """Height of the cup's lip when it sits on the rod's crest."""
        return 2.0 * self.rod_radius_mm

    @property
    def sensor_x(self) -> float:
        """Where the sensors stand: the reference surface is ``reference_distance_mm`` away."""
        return -self.rod_radius_mm - self.reference_distance_mm

    @property
    def sensor_ys(self) -> tuple[float, float]:
        return self.pick_y, self.pick_y + self.sensor_spacing_mm

    def sensor_x_at(self, which: int, t: float | None) -> float:
        """Where sensor ``which`` stands at time ``t`` (its bracket may have shifted)."""
        return self.sensor_x - self.bracket_shift.setback(which, t)


@dataclass(frozen=True)
class RodPose:
    """The rod's axis centre (x, y), yaw about z (0 = along +y), and ``x_pick``/``yaw``, the
    displacement from the reference (where the axis crosses the pick line)."""

    x: float
    y: float
    yaw_deg: float


@dataclass(frozen=True)
class ProbeResult:
    x: float  # absolute x of the cup
    held: bool
    offset_mm: float  # cup centre to rod axis, across the axis


@dataclass(frozen=True)
class SearchResult:
    found: bool
    position: float  # absolute x reported as the rod's position (p_change); nan if not found
    probes: int  # grasp attempts made by the search (the failed estimate not counted)
    path: tuple[float, ...]  # probed x positions, in order
    holding: tuple[float, ...]  # the probes that held


@dataclass(frozen=True)
class CellEvent:
    kind: str  # phase | execution_started | execution_finished | probe | scenario
    t: float
    data: dict = field(default_factory=dict)


class CellStopped(Exception):
    """The clock was stopped: the program in progress must give up."""


class SimClock:
    """Simulated time. Batch: :meth:`advance` jumps. Real time: it sleeps in small wall-clock
    steps (``tick_s``), scaled by ``speed``, honours :meth:`pause`, and raises
    :class:`CellStopped` once :meth:`stop` was called."""

    def __init__(self, *, realtime: bool = False, speed: float = 1.0, tick_s: float = 1 / 60,
                 t0: float = 0.0) -> None:
        self.realtime = realtime
        self._speed = float(speed)
        self.tick_s = tick_s
        self._t = float(t0)
        self._lock = threading.Lock()
        self._running = threading.Event()
        self._running.set()
        self._stopped = threading.Event()

    @property
    def t(self) -> float:
        with self._lock:
            return self._t

    @property
    def speed(self) -> float:
        return self._speed

    @speed.setter
    def speed(self, value: float) -> None:
        if not value > 0:
            raise ValueError("speed must be > 0")
        self._speed = float(value)

    @property
    def paused(self) -> bool:
        return not self._running.is_set()

    def pause(self) -> None:
        self._running.clear()

    def resume(self) -> None:
        self._running.set()

    def stop(self) -> None:
        self._stopped.set()
        self._running.set()

    @property
    def stopped(self) -> bool:
        return self._stopped.is_set()

    def check(self) -> None:
        """Block while paused; raise CellStopped when stopped."""
        while not self._running.wait(0.1):
            pass
        if self._stopped.is_set():
            raise CellStopped("the cell was stopped")

    def advance(self, dt: float) -> None:
        if dt < 0:
            raise ValueError("time runs forward")
        self.check()
        if not self.realtime:
            with self._lock:
                self._t += dt
            return
        left = dt
        while left > 1e-12:
            self.check()
            step = min(left, self.tick_s * self._speed)
            time.sleep(step / self._speed)
            with self._lock:
                self._t += step
            left -= step


@dataclass
class _Motion:
    t0: float
    t1: float
    p0: Pose
    p1: Pose

    def at(self, t: float) -> Pose:
        if t >= self.t1 or self.t1 <= self.t0:
            return self.p1
        if t <= self.t0:
            return self.p0
        u = (t - self.t0) / (self.t1 - self.t0)
        a, b = self.p0, self.p1
        return Pose(a.x + u * (b.x - a.x), a.y + u * (b.y - a.y), a.z + u * (b.z - a.z),
                    a.yaw_deg + u * (b.yaw_deg - a.yaw_deg))


def _compose(g: Pose, rel: tuple[float, float, float, float]) -> Pose:
    """The rod's pose from the gripper's pose and the rod's pose in the gripper's frame."""
    dx, dy, dz, dyaw = rel
    c, s = math.cos(math.radians(g.yaw_deg)), math.sin(math.radians(g.yaw_deg))
    return Pose(g.x + c * dx - s * dy, g.y + s * dx + c * dy, g.z + dz, g.yaw_deg + dyaw)


def _relative(g: Pose, rod: Pose) -> tuple[float, float, float, float]:
    c, s = math.cos(math.radians(g.yaw_deg)), math.sin(math.radians(g.yaw_deg))
    dx, dy = rod.x - g.x, rod.y - g.y
    return (c * dx + s * dy, -s * dx + c * dy, rod.z - g.z, rod.yaw_deg - g.yaw_deg)


class Cell:
    """The cell's physics and robot skills. See the module docstring for the geometry.

    The rod's pose on the belt is drawn from ``rng`` (a seeded :class:`numpy.random.Generator`);
    each sensor has its own generator spawned from it, so runs are reproducible.
    """

    def __init__(self, config: CellConfig | None = None, *, seed: int | None = None,
                 rng: np.random.Generator | None = None, clock: SimClock | None = None) -> None:
        self.config = config or CellConfig()
        self.rng = rng if rng is not None else np.random.default_rng(seed)
        self.clock = clock or SimClock()
        self._lock = threading.RLock()
        self._listeners: list[Callable[[CellEvent], None]] = []
        c = self.config
        s1, s2 = self.rng.spawn(2)
        self.sensors = (GP2D12(c.sensor1, s1, name="sensor1"), GP2D12(c.sensor2, s2, name="sensor2"))
        self._rod = Pose(0.0, self._center_y(0.0), c.rod_axis_z, 0.0)
        self._rod_state = "on_belt"
        self._rod_arrival: tuple[float, float, float] | None = None  # t0, t1, travel
        self._rel: tuple[float, float, float, float] | None = None
        hx, hy, hz = c.home
        self._motion = _Motion(0.0, 0.0, Pose(hx, hy, hz, 0.0), Pose(hx, hy, hz, 0.0))
        self._holding = False
        self._phase = "idle"
        self._message = ""
        self._execution = 0
        self._search_path: list[Vec3] = []
        self._counters = Counters()
        self._history: list[tuple[bool, bool]] = []
        self._searches = 0

    # ------------------------------------------------------------------ listeners, phase

    def add_listener(self, fn: Callable[[CellEvent], None]) -> None:
        """``fn(event)`` is called (in the runner's thread) on phase changes, probes and the
        start and end of every execution. Keep it quick; exceptions are ignored."""
        with self._lock:
            self._listeners.append(fn)

    def remove_listener(self, fn: Callable[[CellEvent], None]) -> None:
        with self._lock:
            if fn in self._listeners:
                self._listeners.remove(fn)

    def _emit(self, kind: str, **data: object) -> None:
        event = CellEvent(kind, self.clock.t, dict(data))
        for fn in list(self._listeners):
            try:
                fn(event)
            except Exception:  # noqa: BLE001 - a listener must not break the program
                pass

    def set_phase(self, phase: str, message: str = "") -> None:
        with self._lock:
            self._phase = phase
            self._message = message
        self._emit("phase", phase=phase, message=message)

    @property
    def t(self) -> float:
        return self.clock.t

    # ------------------------------------------------------------------ geometry

    def _center_y(self, yaw_deg: float) -> float:
        c = self.config
        return c.light_barrier_y - 0.5 * c.rod_length_mm * math.cos(math.radians(yaw_deg))

    def rod_pose_for(self, x: float, yaw_deg: float) -> Pose:
        """The rod's centre pose on the belt when its axis crosses the pick line at
        ``x`` (absolute; the reference is x = 0) with yaw ``yaw_deg``, front at the barrier."""
        c = self.config
        yc = self._center_y(yaw_deg)
        xc = x + (c.pick_y - yc) * math.tan(math.radians(yaw_deg))
        return Pose(xc, yc, c.rod_axis_z, yaw_deg)

    @staticmethod
    def axis_x_at(rod: Pose, y: float) -> float:
        """x of the rod's axis where it crosses the line at ``y``."""
        return rod.x - (y - rod.y) * math.tan(math.radians(rod.yaw_deg))

    def _rod_now(self, t: float | None = None) -> Pose:
        if self._rel is not None:
            return _compose(self._motion.at(self.clock.t if t is None else t), self._rel)
        rod = self._rod
        if self._rod_arrival is not None:
            t0, t1, travel = self._rod_arrival
            now = self.clock.t if t is None else t
            if now < t1:
                u = max(0.0, (now - t0) / (t1 - t0)) if t1 > t0 else 1.0
                rod = replace(rod, y=rod.y - travel * (1.0 - u))
        return rod

    def _beam_distance(self, rod: Pose, y: float, sensor_x: float | None = None) -> float:
        """Distance from a sensor at (sensor_x, y) along +x to the rod's surface (inf: none)."""
        c = self.config
        sensor_x = c.sensor_x if sensor_x is None else sensor_x
        if self._rod_state == "in_box":
            return math.inf
        yaw = math.radians(rod.yaw_deg)
        along = (y - rod.y) / math.cos(yaw)
        if abs(along) > 0.5 * c.rod_length_mm:
            return math.inf
        surface = self.axis_x_at(rod, y) - c.rod_radius_mm / abs(math.cos(yaw))
        return surface - sensor_x

    def distances(self) -> tuple[float, float]:
        """True distances seen by sensor 1 and sensor 2 now (mm; inf when they see nothing)."""
        with self._lock:
            rod = self._rod_now()
            t = self.clock.t
            c = self.config
            return tuple(self._beam_distance(rod, y, c.sensor_x_at(i, t))  # type: ignore[return-value]
                         for i, y in enumerate(c.sensor_ys))

    def setback(self, which: int, t: float | None = None) -> float:
        """How far sensor ``which``'s bracket stands back at ``t`` (default: now), in mm."""
        return self.config.bracket_shift.setback(which, self.clock.t if t is None else t)

    def displacement(self) -> tuple[float, float]:
        """The rod's true displacement from the reference: (x at the pick line, yaw)."""
        with self._lock:
            rod = self._rod_now()
            return self.axis_x_at(rod, self.config.pick_y), rod.yaw_deg

    # ------------------------------------------------------------------ the true change functions

    def true_signal_counts(self, which: int, distance_mm: float | np.ndarray,
                           t: float | None = None) -> np.ndarray:
        """The noise-free reading of sensor ``which`` (0 or 1), in fractional ADC counts (the
        quantizer's expected value), drift of time ``t`` included (``None``: no drift)."""
        sensor = self.sensors[which]
        v = volts(distance_mm, sensor.cfg)
        if t is not None:
            v = v + sensor.offset_v(t)
        return v / sensor.cfg.lsb_v - 0.5

    def true_distance_function(self, x: np.ndarray, t: float | None = None) -> np.ndarray:
        """f_real of the Distance mapping: sensor 1 relative to its true reading at the
        reference at time ``t``, for a rod displaced by x (mm) at the pick line, in counts."""
        d_ref = self.config.reference_distance_mm + self.config.bracket_shift.setback(0, t)
        x = np.asarray(x, dtype=float)
        return (self.true_signal_counts(0, d_ref + x, t)
                - self.true_signal_counts(0, np.asarray(d_ref), t))

    def true_distance_raw(self, x: np.ndarray, t: float | None = None) -> np.ndarray:
        """Sensor 1's noise-free reading (fractional counts) for a rod displaced by x at time
        ``t``, drift and bracket shift included: the change function in raw counts, so that
        functions before and after a drift (and re-referencing) can be compared."""
        d = self.config.reference_distance_mm + self.config.bracket_shift.setback(0, t)
        return self.true_signal_counts(0, d + np.asarray(x, dtype=float), t)

    def true_rotation_function(self, yaw_deg: np.ndarray, t: float | None = None) -> np.ndarray:
        """f_real of the Rotation mapping: (sensor1 - sensor2) relative to the reference for
        the gripped rod at the reference, rotated by ``yaw_deg`` about the cup, in counts."""
        yaw = np.asarray(yaw_deg, dtype=float)
        d1, d2 = self.rotation_distances(yaw, t)
        d1r, d2r = self.rotation_distances(np.asarray(0.0), t)
        s = self.true_signal_counts(0, d1, t) - self.true_signal_counts(1, d2, t)
        s_ref = self.true_signal_counts(0, d1r, t) - self.true_signal_counts(1, d2r, t)
        return s - s_ref

    def rotation_distances(self, yaw_deg: np.ndarray, t: float | None = None
                           ) -> tuple[np.ndarray, np.ndarray]:
        """Distances of sensor 1 and 2 for the rod at the reference, rotated by ``yaw_deg``
        about the point where its axis crosses the pick line (brackets as at ``t``)."""
        c = self.config
        yaw = np.radians(np.asarray(yaw_deg, dtype=float))
        r = c.rod_radius_mm / np.abs(np.cos(yaw))
        d1 = -r - c.sensor_x_at(0, t)
        d2 = -c.sensor_spacing_mm * np.tan(yaw) - r - c.sensor_x_at(1, t)
        return d1, d2

    # ------------------------------------------------------------------ sensors

    def read_sensors(self, n: int = 1, spacing_s: float | None = None) -> list[dict[str, int]]:
        """``n`` readings of both sensors (raw ADC counts), ``spacing_s`` apart (default: one
        measuring cycle, so each comes from a fresh cycle). Simulated time advances."""
        if n < 1:
            raise ValueError("n must be >= 1")
        gap = self.sensors[0].cfg.cycle_s if spacing_s is None else spacing_s
        out = []
        for i in range(n):
            if i:
                self.clock.advance(gap)
            with self._lock:
                t = self.clock.t
                d = self.distances()
                out.append({s.name: s.read(di, t) for s, di in zip(self.sensors, d, strict=True)})
        return out

    # ------------------------------------------------------------------ conveyor

    def place_rod(self, x: float, yaw_deg: float) -> None:
        """Put the rod on the belt at the barrier, displaced by ``x`` at the pick line, rotated
        by ``yaw_deg`` (setup and tests; :meth:`arrive` draws them at random)."""
        with self._lock:
            self._rel = None
            self._holding = False
            self._rod_state = "on_belt"
            self._rod = self.rod_pose_for(x, yaw_deg)
            self._rod_arrival = None
            self._search_path = []

    def arrive(self) -> tuple[float, float]:
        """A new rod arrives on the belt and stops at the light barrier, displaced and rotated at
        random (uniform over the configured ranges). Returns the true (x, yaw)."""
        c = self.config
        with self._lock:
            x = float(self.rng.uniform(*c.x_range))
            yaw = float(self.rng.uniform(*c.yaw_range))
            self._rel = None
            self._holding = False
            self._rod_state = "on_belt"
            self._rod = self.rod_pose_for(x, yaw)
            travel_s = c.arrival_travel_mm / c.belt_speed_mm_s
            t0 = self.clock.t
            self._rod_arrival = (t0, t0 + travel_s, c.arrival_travel_mm)
            self._search_path = []
        self.set_phase("arriving", "a rod arrives on the belt and stops at the light barrier")
        self.clock.advance(travel_s)
        with self._lock:
            self._rod_arrival = None
        return x, yaw

    # ------------------------------------------------------------------ robot

    def gripper(self) -> Pose:
        with self._lock:
            return self._motion.at(self.clock.t)

    def gripper_x(self) -> float:
        """The robot's current x (what a controller reports as ``HERE``)."""
        return self.gripper().x

    @property
    def holding(self) -> bool:
        with self._lock:
            return self._holding

    def move_to(self, x: float | None = None, y: float | None = None, z: float | None = None,
                yaw_deg: float | None = None) -> float:
        """Straight move of the cup (unspecified axes stay); returns the time it took."""
        c = self.config
        with self._lock:
            now = self.clock.t
            p0 = self._motion.at(now)
            p1 = Pose(p0.x if x is None else x, p0.y if y is None else y,
                      p0.z if z is None else z, p0.yaw_deg if yaw_deg is None else yaw_deg)
            dt = max(math.hypot(p1.x - p0.x, p1.y - p0.y) / c.speed_xy_mm_s,
                     abs(p1.z - p0.z) / c.speed_z_mm_s,
                     abs(p1.yaw_deg - p0.yaw_deg) / c.speed_yaw_deg_s)
            if dt > 0:
                dt = max(dt, c.min_move_s)
            self._motion = _Motion(now, now + dt, p0, p1)
        self.clock.advance(dt)
        return dt

    def travel_to(self, x: float, y: float, z: float, yaw_deg: float | None = None) -> None:
        """Lift to a safe height, travel, lower: how the robot crosses the cell."""
        c = self.config
        safe = c.grasp_z + c.travel_clearance_mm
        if self.gripper().z < safe:
            self.move_to(z=safe)
        self.move_to(x=x, y=y, yaw_deg=yaw_deg)
        self.move_to(z=z)

    def _offset(self, x: float, rod: Pose | None = None) -> float:
        rod = rod or self._rod_now()
        c = self.config
        return (x - self.axis_x_at(rod, c.pick_y)) * math.cos(math.radians(rod.yaw_deg))

    def grasp_holds_at(self, x: float) -> bool:
        """Would the cup seal with its centre at absolute ``x`` on the pick line? (No motion.)"""
        with self._lock:
            return abs(self._offset(x)) <= self.config.grasp_tolerance_mm

    def probe(self, x: float, *, keep: bool = True) -> ProbeResult:
        """Lower the cup onto the belt at ``x`` on the pick line, switch the vacuum on and read
        the vacuum switch (the paper's force check). Held and ``keep``: the rod stays gripped;
        otherwise the vacuum goes off and the cup lifts a little."""
        c = self.config
        above = c.grasp_z + c.probe_clearance_mm
        if self.holding:
            raise RuntimeError("probe with a rod in the gripper")
        g = self.gripper()
        if abs(g.y - c.pick_y) > 1e-6 or g.z > above + 1e-6:
            self.travel_to(x, c.pick_y, above, 0.0)
        else:
            self.move_to(x=x, z=above, yaw_deg=0.0)
        self.move_to(z=c.grasp_z)
        self.clock.advance(c.vacuum_s)
        with self._lock:
            rod = self._rod_now()
            offset = self._offset(x, rod)
            held = self._rod_state == "on_belt" and abs(offset) <= c.grasp_tolerance_mm
            if held and keep:
                self._attach(rod)
        self._emit("probe", x=x, held=held, offset=offset)
        if not (held and keep):
            self.clock.advance(c.release_s)
            self.move_to(z=above)
        return ProbeResult(x, held, offset)

    def _attach(self, rod: Pose) -> None:
        g = self._motion.at(self.clock.t)
        # the cup pulls the tube under its centre: the rod keeps its yaw and its offset
        self._rel = _relative(g, rod)
        self._holding = True
        self._rod_state = "gripped"

    def release(self) -> None:
        """Vacuum off: a held rod drops where it is (on the belt, or into the box)."""
        c = self.config
        with self._lock:
            if not self._holding:
                return
            rod = self._rod_now()
            self._rel = None
            self._holding = False
            bx, by, bz = c.box
            in_box = abs(rod.x - bx) < 250 and abs(rod.y - by) < 650
            self._rod_state = "in_box" if in_box else "on_belt"
            self._rod = replace(rod, z=(bz if in_box else 0.0) + c.rod_axis_z)
        self.clock.advance(c.release_s)

    def search(self, start_x: float, *, step: float | None = None,
               pattern: SearchPattern = "outward", report: SearchReport = "first",
               skip_start: bool = True, on_probe: Callable[[ProbeResult], None] | None = None
               ) -> SearchResult:
        """The paper's search: probe the belt at fixed intervals until the grasp holds.

        ``pattern``: ``"outward"`` probes start ± step, ± 2 step, … (nearest first);
        ``"sweep"`` probes the whole range from its low end upwards. ``report``: ``"first"``
        reports the first probe that held (the paper's ``update(Distance, HERE)``);
        ``"center"`` keeps probing in the same direction while the grasp holds and reports
        the centre of the holding probes (a few more probes, an unbiased position). The rod is
        left gripped at the reported position. Absolute x throughout; the range is the
        configured x range around the reference (x = 0).
        """
        c = self.config
        step = c.search_step_mm if step is None else step
        if step <= 0:
            raise ValueError("step must be > 0")
        lo, hi = c.x_range
        lo -= 0.5 * step
        hi += 0.5 * step
        with self._lock:
            self._search_path = []
        tried: dict[float, bool] = {}
        path: list[float] = []

        def try_at(x: float) -> bool:
            x = round(x, 6)
            if x in tried:
                return tried[x]
            res = self.probe(x, keep=False)
            tried[x] = res.held
            path.append(x)
            with self._lock:
                self._search_path.append((x, c.pick_y, c.grasp_z))
            if on_probe is not None:
                on_probe(res)
            return res.held

        if skip_start:
            tried[round(start_x, 6)] = False  # the failed estimate itself
        candidates: list[tuple[float, int]] = []
        if pattern == "outward":
            k = 0 if not skip_start else 1
            while True:
                inside = False
                for sign in ((1,) if k == 0 else (1, -1)):
                    x = start_x + sign * k * step
                    if lo <= x <= hi:
                        candidates.append((x, sign))
                        inside = True
                if not inside and k > 0:
                    break
                k += 1
        elif pattern == "sweep":
            n = int(math.floor((hi - lo) / step))
            candidates = [(lo + 0.5 * step + i * step, 1) for i in range(n)]
        else:
            raise ValueError(f"unknown search pattern {pattern!r}")

        first: tuple[float, int] | None = None
        for x, direction in candidates:
            if try_at(x):
                first = (x, direction)
                break
        if first is None:
            return SearchResult(False, math.nan, len(path), tuple(path), ())
        x0, direction = first
        holding = [x0]
        if report == "center":
            for d in (direction, -direction):
                x = x0 + d * step
                while lo <= x <= hi and try_at(x):
                    holding.append(x)
                    x += d * step
            target = float(np.mean(holding))
        else:
            target = x0
        grip = self.probe(target, keep=True)
        if not grip.held:  # cannot happen for a convex holding interval; be safe
            grip = self.probe(x0, keep=True)
            target = x0
        return SearchResult(True, target, len(path), tuple(path), tuple(sorted(holding)))

    def hand_guide(self) -> float:
        """A person jogs the robot onto the rod by hand (manual guidance) and it grips: the cup
        ends within ``hand_sigma_mm`` (1 σ) of the rod's axis. Returns the robot's x."""
        c = self.config
        with self._lock:
            true_x, _ = self.displacement()
            err = float(np.clip(self.rng.normal(0.0, c.hand_sigma_mm),
                                -0.8 * c.grasp_tolerance_mm, 0.8 * c.grasp_tolerance_mm))
        self.clock.advance(c.hand_guide_s)
        res = self.probe(true_x + err, keep=True)
        return res.x

    def move_rod_to_reference(self) -> None:
        """With the rod gripped: carry it so that the cup is at the reference (x = 0 on the pick
        line) on the belt, the gripper's yaw back at 0."""
        c = self.config
        self.travel_to(0.0, c.pick_y, c.grasp_z, 0.0)

    def rotate_by(self, dyaw_deg: float) -> None:
        """Turn the cup (and a gripped rod, about the cup's axis) by ``dyaw_deg``."""
        g = self.gripper()
        self.move_to(yaw_deg=g.yaw_deg + dyaw_deg)

    def drop_off(self) -> None:
        c = self.config
        bx, by, bz = c.box
        self.travel_to(bx, by, bz + c.grasp_z + 60.0)
        self.release()
        hx, hy, hz = c.home
        self.move_to(z=hz)
        self.move_to(x=hx, y=hy, yaw_deg=0.0)

    # ------------------------------------------------------------------ executions, counters

    def begin_execution(self, n: int | None = None) -> int:
        with self._lock:
            self._execution = self._execution + 1 if n is None else n
            self._search_path = []
            n = self._execution
        self._emit("execution_started", execution=n)
        return n

    def end_execution(self, *, grasp_without_search: bool, aligned_in_one_motion: bool,
                      searched: bool, record: object = None) -> None:
        with self._lock:
            self._history.append((grasp_without_search, aligned_in_one_motion))
            self._searches += int(searched)
            last = self._history[-20:]
            self._counters = Counters(
                executions=len(self._history),
                grasps_without_search=sum(g for g, _ in self._history),
                aligned_in_one_motion=sum(a for _, a in self._history),
                searches=self._searches,
                last20_grasp_rate=sum(g for g, _ in last) / len(last),
                last20_aligned_rate=sum(a for _, a in last) / len(last),
            )
            self._phase = "idle"
        self._emit("execution_finished", execution=self._execution, record=record)

    def reset_counters(self) -> None:
        with self._lock:
            self._history = []
            self._searches = 0
            self._counters = Counters()
            self._execution = 0

    # ------------------------------------------------------------------ snapshot

    def snapshot(self) -> CellSnapshot:
        """What the cell looks like now (thread-safe, cheap): see :mod:`sim.snapshot`.

        ``rod`` is the centre of the rod's axis (yaw 0 = along +y); ``gripper`` the cup's lip;
        ``reference`` the rod's centre pose at the reference; ``box`` the box's floor centre.
        """
        c = self.config
        with self._lock:
            t = self.clock.t
            g = self._motion.at(t)
            rod = self._rod_now(t)
            views = []
            for i, (sensor, y) in enumerate(zip(self.sensors, c.sensor_ys, strict=True)):
                sx = c.sensor_x_at(i, t)
                d = self._beam_distance(rod, y, sx)
                shown = d if math.isfinite(d) else sensor.cfg.range_mm[1]
                views.append(SensorView(sensor.name, (sx, y, c.rod_axis_z),
                                        (1.0, 0.0, 0.0), float(shown), float(sensor.last)))
            ref = self.rod_pose_for(0.0, 0.0)
            bx, by, bz = c.box
            return CellSnapshot(
                t=t, execution=self._execution, phase=self._phase, rod=rod,
                rod_state=self._rod_state, gripper=g, gripper_holding=self._holding,
                sensors=tuple(views), search_path=tuple(self._search_path),
                rod_length_mm=c.rod_length_mm, rod_radius_mm=c.rod_radius_mm,
                belt_width_mm=c.belt_width_mm, belt_length_mm=c.belt_length_mm,
                light_barrier_y=c.light_barrier_y, reference=ref, box=Pose(bx, by, bz, 0.0),
                counters=self._counters, message=self._message,
            )
