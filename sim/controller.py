"""The robot program of the paper's §5, ``pickupRod()``, talking to ChangeCal only via the SDK.

::

    PROGRAM pickupRod() {
      offset_est = getCorrection(Distance);  MOVE offset_est;
      IF (grasp did not hold) THEN  searchRod();  update(Distance, HERE);
      graspRod();  MOVE p_ref;
      DO  rotation_est = getCorrection(Rotation);  MOVE rotation_est;  WHILE (not aligned)
      MOVE p_dropoff;  releaseRod();
    }

:class:`Controller` runs it on a :class:`~sim.cell.Cell` with a *brain* that answers the two
``getCorrection`` calls: :class:`ServiceBrain` (the ChangeCal service over HTTP, through
:mod:`changecal.sdk`) or :class:`OracleBrain` (knows the true sensor model: the ceiling).
:class:`sim.runner.CellRunner` wraps cell, controller and a thread for the live view. The configuration
(:class:`ControllerConfig`, :class:`MappingNames`) is :mod:`sim.controller_config`, which
:mod:`sim.scenarios` imports too; the runner gets a scenario from a name through
:func:`sim.scenarios.get_scenario` (or the ``scenarios`` it is given).

Conventions. Distance: ``x`` is where the rod's axis crosses the pick line, relative to the
reference (x = 0); the robot goes to ``p_est = p_ref + x_est``. Rotation: ``x`` is the rod's
yaw relative to the reference; a corrective move ``Δ`` takes ``Δ`` out of the rod, i.e. the
cup turns by ``-Δ``, so that after the cumulative correction ``c`` the rod is at ``x* - c``
as the corrective loop assumes (paper §4.1).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np

from changecal.method import readings as mr
from changecal.sdk import ChangeCal, ChangeCalError, LoopResult

from .cell import Cell, CellStopped
from .controller_config import DEFAULT_CONTROLLER, PAPER_CONTROLLER, ControllerConfig, MappingNames
from .gp2d12 import distance_from_counts

__all__ = [
    "MappingNames",
    "ControllerConfig",
    "PAPER_CONTROLLER",
    "DEFAULT_CONTROLLER",
    "ExecutionRecord",
    "Controller",
    "ServiceBrain",
    "OracleBrain",
    "SimulatedPerson",
    "combined",
]

#: The paper's mapping names, ``Distance`` and ``Rotation`` in the cell ``default``.
PAPER_NAMES = MappingNames()


@dataclass
class ExecutionRecord:
    """One execution of ``pickupRod()``: what happened and how well."""

    n: int
    x_true: float = math.nan
    yaw_true: float = math.nan
    sensor1: float = math.nan
    x_est: float = math.nan
    p_est: float = math.nan
    clamped: bool = False
    grasp_without_search: bool = False
    guidance: str | None = None
    probes: int = 0
    found_position: float | None = None
    rotation_moves: int = 0
    rotation_loops: int = 0
    aligned: bool = False
    aligned_in_one_motion: bool = False
    loop_reason: str | None = None
    residual_yaw: float = math.nan
    sensor1_offset: float = math.nan     # the offset applied to sensor 1 after this execution
    sensor1_drift: float = math.nan      # sensor 1's true drift then (counts)
    operator_decisions: int = 0          # proposals the simulated operator applied before it
    t_start: float = 0.0
    t_end: float = 0.0
    wall_s: float = 0.0
    at: str = ""
    errors: list[str] = field(default_factory=list)

    @property
    def estimate_error(self) -> float:
        return self.x_est - self.x_true

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ----------------------------------------------------------------------------- brains


class ServiceBrain:
    """The ChangeCal service, through the SDK: creates the Table 2 mappings, records the
    references, answers attempts and corrective loops."""

    def __init__(self, client: ChangeCal, names: MappingNames = PAPER_NAMES, *,
                 clock_epoch: datetime | None = None) -> None:
        """``clock_epoch``: the wall time of the cell's t = 0. Given, reference moments carry
        ``measured_at = clock_epoch + t`` (the cell's simulated clock), so that the service's
        offset tracking sees the cell's time, not how fast this machine runs the simulation
        (an experiment runs far faster than real time). None: the service's clock (a cell
        running in real time)."""
        self.client = client
        self.names = names
        self.clock_epoch = clock_epoch
        self.ids: dict[str, int] = {}
        self.needs_operator = False   # the last reference moment left a sensor offset waiting

    def setup(self, cell: Cell, cfg: ControllerConfig, ref: dict[str, Any],
              distance_noise_band: float, *, rerecord: bool = False) -> None:
        """``ref``: the readings at the reference, per channel (a list, or one number)."""
        cc = self.client
        common = dict(task_frame="conveyor", cell=self.names.cell, estimator=cfg.estimator,
                      initial_slope=cfg.initial_slope, drift_policy=cfg.drift_policy)
        lo, hi = cell.config.x_range
        dist_tol = (cfg.distance_tolerance if cfg.distance_tolerance is not None
                    else cell.config.grasp_tolerance_mm)
        dist = cc.ensure_mapping(
            name=self.names.distance, coordinate="translation_x", signal="sensor1",
            noise_band=distance_noise_band, motion_alters_signal=False, range_lo=lo,
            range_hi=hi, description="Rod position across the belt at the pick line (paper §5)",
            tolerance=dist_tol, **common)
        ylo, yhi = cell.config.yaw_range
        rot = cc.ensure_mapping(
            name=self.names.rotation, coordinate="rotation_z", signal="sensor1 - sensor2",
            noise_band=cfg.rotation_noise_band, motion_alters_signal=True, range_lo=ylo,
            range_hi=yhi, max_loop_steps=cfg.max_loop_steps,
            description="Rod yaw about the pick point (paper §5)",
            tolerance=cfg.rotation_tolerance, **common)
        # an existing mapping keeps its configuration, but the task's tolerance is the cell's
        if dist.tolerance != dist_tol:
            dist = cc.update_mapping(dist.id, tolerance=dist_tol)
        if rot.tolerance != cfg.rotation_tolerance:
            rot = cc.update_mapping(rot.id, tolerance=cfg.rotation_tolerance)
        for m in (dist, rot):
            if m.cell != self.names.cell:   # an existing mapping joins this cell
                cc.update_mapping(m.id, cell=self.names.cell)
        self.ids = {"distance": dist.id, "rotation": rot.id}
        if rerecord or dist.reference is None:
            cc.record_reference(dist.id, 0.0, {"sensor1": ref["sensor1"]},
                                note="rod at the reference, robot at p_ref")
        if rerecord or rot.reference is None:
            cc.record_reference(rot.id, 0.0, {"sensor1": ref["sensor1"], "sensor2": ref["sensor2"]},
                                note="rod at the reference, gripper yaw 0")

    def distance_attempt(self, readings: dict[str, Any]) -> Any:
        """``readings``: every reading of each channel; the service combines them."""
        return self.client.attempt(self.ids["distance"], readings)

    def rotation_loop(self, readings: dict[str, Any]) -> Any:
        return self.client.corrective_loop(self.ids["rotation"], readings)

    def reference_moment(self, readings: dict[str, Any], x_uncertainty: float,
                         note: str, t: float | None = None) -> float | None:
        """Sensor 1's readings with the rod at the Distance mapping's reference pose
        (within ± ``x_uncertainty`` mm), taken at the cell's time ``t``: its tracked offset is
        updated. Returns the offset the service applies to sensor 1 now."""
        at = (self.clock_epoch + timedelta(seconds=t)
              if self.clock_epoch is not None and t is not None else None)
        sensors = self.client.reference_readings(
            self.names.cell, {"sensor1": readings["sensor1"]}, mapping=self.ids["distance"],
            x_uncertainty=x_uncertainty, note=note, measured_at=at)
        self.needs_operator = any(s.needs_operator for s in sensors)
        return next((s.offset for s in sensors if s.channel == "sensor1"), None)

    def apply_sensor_proposals(self, note: str) -> int:
        """The operator's part: apply each sensor offset that waits for an operator on the
        Distance mapping (once for the cell: its Rotation sibling's wait ends with it)."""
        applied = 0
        for ep in self.client.drift_episodes(self.ids["distance"]):
            if ep.open and ep.needs_operator and (ep.proposal or {}).get("source") == "sensor":
                self.client.apply_drift(ep, reason=note)
                applied += 1
        self.needs_operator = False
        return applied


class _OracleAttempt:
    """Duck-types :class:`changecal.sdk.Attempt` for the oracle (nothing is learned)."""

    def __init__(self, x_est: float, clamped: bool) -> None:
        self.x_est = x_est
        self.p_est = x_est
        self.clamped = clamped
        self.state = "awaiting_check"

    @property
    def done(self) -> bool:
        return self.state in ("learned", "cancelled")

    def right(self, measured_offset: float | None = None, *,
              offset_readings: dict[str, Any] | None = None) -> _OracleAttempt:
        self.state = "learned"
        return self

    def wrong(self, guidance: str = "search") -> _OracleAttempt:
        self.state = "awaiting_guidance"
        return self

    def found(self, position: float) -> _OracleAttempt:
        self.state = "learned"
        return self

    def wait(self, timeout: float | None = None, poll: float = 0.5) -> str:
        return self.state

    def cancel(self, reason: str = "") -> _OracleAttempt:
        self.state = "cancelled"
        return self


class _OracleLoop:
    """Duck-types :class:`changecal.sdk.CorrectiveLoop`: each move is the true inverse of the
    current readings; aligned when the signal is inside the noise band (the service's rule)."""

    def __init__(self, brain: OracleBrain, readings: dict[str, float]) -> None:
        self.brain = brain
        self.moves = 0
        self.correction = 0.0
        self.status = "running"
        self._pending: float | None = None
        self._step(readings)

    def _step(self, raw: dict[str, Any]) -> None:
        b = self.brain
        readings = combined(raw)
        s = (readings["sensor1"] - readings["sensor2"]) - b.s_ref_rotation
        if abs(s) <= b.rotation_noise_band:
            self.status, self._pending = "aligned", None
            return
        if self.moves >= b.max_steps:
            self.status, self._pending = "gave_up", None
            return
        yaw = b.yaw_from(readings)  # the rod's yaw right now, relative to the reference
        lo, hi = b.yaw_range
        target = min(max(self.correction + yaw, lo), hi)
        if target == self.correction:
            self.status, self._pending = "gave_up", None
            return
        self._pending = target - self.correction

    @property
    def running(self) -> bool:
        return self.status == "running"

    def __iter__(self) -> Iterator[float]:
        while self.running and self._pending is not None:
            move = self._pending
            self.correction += move
            self.moves += 1
            self._pending = None
            yield move

    def observe(self, readings: dict[str, Any]) -> None:
        self._step(readings)

    def abort(self, reason: str = "") -> None:
        self.status = "aborted"

    @property
    def result(self) -> LoopResult:
        return LoopResult(loop_id=0, status=self.status, aligned=self.status == "aligned",
                          moves=self.moves, correction=self.correction, tuples_learned=0,
                          reason=None if self.status == "aligned" else self.status,
                          message=None)

    def __enter__(self) -> _OracleLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def combined(readings: dict[str, Any]) -> dict[str, float]:
    """Each channel's readings (a list, or one number) combined exactly as the service does."""
    return {ch: mr.combine(v) for ch, v in readings.items()}


class OracleBrain:
    """The ceiling: knows the true sensor curves (and any drift) and the geometry, and inverts
    them; it gets the same noisy readings as the service and combines them with the same
    function (:func:`changecal.method.readings.combine`). Talks to no service."""

    def __init__(self, cell: Cell) -> None:
        self.cell = cell
        self.s_ref_rotation = 0.0
        self.rotation_noise_band = 10.0
        self.max_steps = 20
        self.yaw_range = cell.config.yaw_range

    def setup(self, cell: Cell, cfg: ControllerConfig, ref: dict[str, float],
              distance_noise_band: float, *, rerecord: bool = False) -> None:
        ref = combined(ref)
        self.s_ref_rotation = ref["sensor1"] - ref["sensor2"]
        self.rotation_noise_band = cfg.rotation_noise_band
        self.max_steps = cfg.max_loop_steps

    def _distance(self, which: int, counts: float) -> float:
        """The distance the reading means, measured from where the sensor stood at the setup
        (the oracle knows the drift offset and any shift of the bracket)."""
        sensor = self.cell.sensors[which]
        t = self.cell.t
        d = float(distance_from_counts(counts, sensor.cfg, sensor.offset_v(t)))
        return d - self.cell.setback(which, t)

    def distance_attempt(self, readings: dict[str, Any]) -> _OracleAttempt:
        c = self.cell.config
        x = self._distance(0, combined(readings)["sensor1"]) - c.reference_distance_mm
        lo, hi = c.x_range
        xc = min(max(x, lo), hi)
        return _OracleAttempt(xc, xc != x)

    def yaw_from(self, readings: dict[str, Any]) -> float:
        """Rod gripped at the reference: d2 - d1 = -spacing · tan(yaw) (the cup's offset and the
        radius term cancel)."""
        readings = combined(readings)
        c = self.cell.config
        d1 = self._distance(0, readings["sensor1"])
        d2 = self._distance(1, readings["sensor2"])
        return math.degrees(math.atan2(d1 - d2, c.sensor_spacing_mm))

    def rotation_loop(self, readings: dict[str, float]) -> _OracleLoop:
        return _OracleLoop(self, readings)

    def reference_moment(self, readings: dict[str, Any], x_uncertainty: float,
                         note: str, t: float | None = None) -> float | None:
        return None   # the oracle knows the drift


# ----------------------------------------------------------------------------- the controller


class Controller:
    """Runs ``pickupRod()`` on ``cell`` with ``brain`` (service or oracle)."""

    def __init__(self, cell: Cell, brain: ServiceBrain | OracleBrain,
                 config: ControllerConfig = PAPER_CONTROLLER) -> None:
        self.cell = cell
        self.brain = brain
        self.config = config
        self.records: list[ExecutionRecord] = []
        self.reference: dict[str, float] = {}
        self.distance_noise_band: float = config.distance_noise_band or 5.0
        self._ready = False
        self._attempt: Any = None
        self._confirm_at_reference: Any = None   # a right guess confirmed once at p_ref

    # -------------------------------------------------------------- sensing

    def read(self, *channels: str) -> dict[str, list[float]]:
        """Every reading of ``channels`` over ``config.readings`` cycles, per channel (the
        brain combines them: the service, or the oracle with the service's function)."""
        cfg = self.config
        raw = self.cell.read_sensors(cfg.readings, spacing_s=cfg.reading_interval_s)
        names = channels or ("sensor1", "sensor2")
        return {ch: [float(r[ch]) for r in raw] for ch in names}

    # -------------------------------------------------------------- setup

    def setup(self, *, rerecord: bool = False) -> None:
        """Record the reference (the rod at the reference, the robot at p_ref) and make sure the
        two mappings of Table 2 exist."""
        cfg, cell = self.config, self.cell
        cell.set_phase("idle", "setup: the rod at the reference, recording the sensors there")
        cell.place_rod(0.0, 0.0)
        raw = cell.read_sensors(cfg.reference_readings, spacing_s=cfg.reading_interval_s)
        s1 = np.array([r["sensor1"] for r in raw], float)
        s2 = np.array([r["sensor2"] for r in raw], float)
        ref_readings = {"sensor1": s1.tolist(), "sensor2": s2.tolist()}
        self.reference = combined(ref_readings)
        if cfg.distance_noise_band is None:
            # sigma of one aggregated reading (the median and the trimmed mean of few readings
            # cost up to ~1.2x the mean's sigma), from the robust sigma of single readings
            factor = 1.0 if cfg.readings == 1 or cfg.aggregate == "mean" else 1.2
            sigma = max(mr.spread_sigma(s1) or 0.0, 0.5) * factor / math.sqrt(cfg.readings)
            self.distance_noise_band = max(1.0, round(cfg.noise_band_sigmas * sigma, 2))
        else:
            self.distance_noise_band = cfg.distance_noise_band
        self.brain.setup(cell, cfg, ref_readings, self.distance_noise_band, rerecord=rerecord)
        self._ready = True

    # -------------------------------------------------------------- the program

    def pickup_rod(self) -> ExecutionRecord:
        if not self._ready:
            self.setup()
        cell = self.cell
        wall0 = time.perf_counter()
        n = cell.begin_execution(len(self.records) + 1)
        rec = ExecutionRecord(n=n, t_start=cell.t)
        try:
            self._operator(rec)
            rec.x_true, rec.yaw_true = cell.arrive()
            self._grasp(rec)
            self._align(rec)
            cell.set_phase("dropping", "dropping the rod off in the box")
            cell.drop_off()
        except CellStopped:
            rec.errors.append("stopped")
            self._cancel_open("the cell was stopped")
            raise
        except ChangeCalError as exc:
            rec.errors.append(f"{type(exc).__name__}: {exc}")
            self._cancel_open(f"controller error: {type(exc).__name__}")
            self._recover()
        finally:
            rec.t_end = cell.t
            rec.wall_s = time.perf_counter() - wall0
            rec.at = datetime.now(UTC).isoformat()
            self.records.append(rec)
            cell.end_execution(grasp_without_search=rec.grasp_without_search,
                               aligned_in_one_motion=rec.aligned_in_one_motion,
                               searched=rec.probes > 0, record=rec)
        return rec

    def _operator(self, rec: ExecutionRecord) -> None:
        """Between executions the simulated operator looks at the cell (``operator``): a
        sensor offset the service would not apply by itself, beyond its bound, is applied,
        as a person who sees the step in the app would. Counted in ``operator_decisions``."""
        if (self.config.operator == "applies_sensor_offsets"
                and getattr(self.brain, "needs_operator", False)):
            rec.operator_decisions = self.brain.apply_sensor_proposals(
                f"simulated operator before execution {rec.n}: the sensor's offset beyond "
                f"what ChangeCal applies by itself, applied")

    def _cancel_open(self, reason: str) -> None:
        """Cancel an attempt left open by a failure, so nobody waits for it (best effort)."""
        att, self._attempt = self._attempt, None
        self._confirm_at_reference = None
        if att is None or getattr(att, "done", True):
            return
        try:
            att.cancel(reason)
        except ChangeCalError:
            pass

    def _recover(self) -> None:
        """After a failed call: put a gripped rod in the box so the next one can come."""
        if self.cell.holding:
            self.cell.drop_off()

    def _grasp(self, rec: ExecutionRecord) -> None:
        cell, cfg = self.cell, self.config
        cell.set_phase("estimating", "reading sensor 1, asking ChangeCal where the rod is")
        readings = self.read("sensor1")
        rec.sensor1 = mr.combine(readings["sensor1"])
        att = self.brain.distance_attempt(readings)
        self._attempt = att
        rec.x_est, rec.p_est, rec.clamped = att.x_est, att.p_est, att.clamped
        cell.set_phase("moving", f"moving to the estimate, {att.x_est:+.1f} mm from the reference")
        probe = cell.probe(att.p_est)
        cell.set_phase("checking", "vacuum switch: did the grasp hold?")
        if probe.held:
            rec.grasp_without_search = True
            if cfg.measure_offset:   # confirmed at the reference, with sensor 1's readings
                self._confirm_at_reference = att
            else:
                att.right()
            return
        lo, hi = cell.config.x_range
        if cfg.guidance == "manual":
            rec.guidance = "manual"
            att.wrong(guidance="manual")
            cell.set_phase("guidance", "the estimate was wrong: a person guides the robot onto "
                                       "the rod and confirms in the browser")
            cell.hand_guide()
            rec.probes = 1
            self._wait(att)
            position = min(max(cell.gripper_x(), lo), hi)
            att.found(position)
            if getattr(att, "state", "learned") == "awaiting_confirmation":
                self._wait(att)
            rec.found_position = position
            return
        rec.guidance = "search"
        att.wrong(guidance="search")
        cell.set_phase("searching", "the grasp failed: probing the belt at fixed intervals")
        res = cell.search(att.p_est, step=cfg.search_step_mm, pattern=cfg.search_pattern,
                          report=cfg.search_report)
        rec.probes = res.probes
        if not res.found:
            att.cancel("the search did not find the rod")
            rec.errors.append("search: rod not found")
            raise ChangeCalError("the search did not find the rod")
        position = min(max(res.position, lo), hi)
        att.found(position)
        rec.found_position = position

    def _wait(self, att: Any) -> None:
        """Poll until the person has answered (the simulated clock pauses meanwhile)."""
        cfg = self.config
        deadline = None if cfg.manual_timeout_s is None else time.monotonic() + cfg.manual_timeout_s
        while True:
            self.cell.clock.check()
            left = None if deadline is None else max(0.1, deadline - time.monotonic())
            try:
                att.wait(timeout=min(1.0, left) if left is not None else 1.0, poll=cfg.poll_s)
                return
            except TimeoutError:
                if deadline is not None and time.monotonic() >= deadline:
                    raise

    def _align(self, rec: ExecutionRecord) -> None:
        cell, cfg = self.cell, self.config
        cell.set_phase("to_reference", "carrying the rod to the reference")
        cell.move_rod_to_reference()
        cell.set_phase("aligning", "corrective loop on the rotation (sensor1 - sensor2)")
        moves = 0
        result = None
        first = self.read("sensor1", "sensor2")
        self._reference_moment(rec, first)
        for loop_no in range(cfg.max_loops):
            rec.rotation_loops = loop_no + 1
            readings = first if loop_no == 0 else self.read("sensor1", "sensor2")
            with self.brain.rotation_loop(readings) as loop:
                for move in loop:
                    cell.rotate_by(-move)
                    moves += 1
                    cell.set_phase("aligning", f"corrective move {moves}: {move:+.2f}°")
                    readings = self.read("sensor1", "sensor2")
                    loop.observe(readings)
                result = loop.result
            if result.aligned:
                break
            rec.errors.append(f"rotation loop gave up: {result.reason}")
            if result.correction:
                # undo the loop's moves before trying again (or dropping the rod off)
                cell.set_phase("aligning", f"the loop gave up ({result.reason}): turning back")
                cell.rotate_by(result.correction)
        rec.rotation_moves = moves
        rec.aligned = bool(result and result.aligned)
        if self._confirm_at_reference is not None:
            # the rod held at p_ref and turned square: sensor 1's last readings see it at the
            # estimate's error from the reference distance (unaligned, the turn shows too)
            att, self._confirm_at_reference = self._confirm_at_reference, None
            if rec.aligned:
                att.right(offset_readings={"sensor1": readings["sensor1"]})
            else:
                att.right()
        rec.loop_reason = result.reason if result else None
        rec.aligned_in_one_motion = rec.aligned and moves <= 1
        rec.residual_yaw = cell.displacement()[1]

    def _reference_moment(self, rec: ExecutionRecord, readings: dict[str, Any]) -> None:
        """The rod is gripped and held at p_ref: sensor 1 sees it at the reference distance, up
        to its offset in the cup. Post the readings when that offset is known (``track_offsets``)."""
        cfg, cell = self.config, self.cell
        rec.sensor1_drift = float(cell.sensors[0].offset_v(cell.t) / cell.sensors[0].cfg.lsb_v)
        if cfg.track_offsets == "never":
            return
        if rec.guidance == "search":
            # the cup took the rod at the centre of the probes that held (the first one: at
            # the edge of the holding interval nearest the failed estimate, no better known
            # than a right guess)
            u = (cfg.search_step_mm / 2.0 if cfg.search_report == "center"
                 else cell.config.grasp_tolerance_mm)
            how = "after a search"
        elif rec.guidance == "manual":
            u = math.sqrt(3.0) * cell.config.hand_sigma_mm
            how = "after manual guidance"
        elif cfg.track_offsets == "every_cycle":
            u = cell.config.grasp_tolerance_mm
            how = "after a right guess"
        else:
            return
        cell.set_phase("aligning", "rod held at p_ref: sensor 1's reading is a reference moment")
        applied = self.brain.reference_moment(
            readings, u, note=f"rod held at p_ref {how} (± {u:g} mm in the cup)", t=cell.t)
        if applied is not None:
            rec.sensor1_offset = applied

    def run(self, n: int, progress: Callable[[ExecutionRecord], None] | None = None
            ) -> list[ExecutionRecord]:
        out = []
        for _ in range(n):
            rec = self.pickup_rod()
            out.append(rec)
            if progress is not None:
                progress(rec)
        return out


# ----------------------------------------------------------------------------- a person


class SimulatedPerson:
    """Plays the person in the browser: answers the pending guidance steps of ``mappings``
    through the HTTP API (Confirm), once ``ready()`` says the robot is on the part.

    Use as a context manager; it polls every ``poll_s`` in its own thread."""

    def __init__(self, url: str, mappings: list[int | str], *, ready: Callable[[], bool] = lambda: True,
                 delay_s: float = 0.0, poll_s: float = 0.05, token: str | None = None) -> None:
        self.url = url
        self.mappings = mappings
        self.ready = ready
        self.delay_s = delay_s
        self.poll_s = poll_s
        self.token = token
        self.confirmed = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="simulated-person", daemon=True)

    def _run(self) -> None:
        with ChangeCal(self.url, token=self.token) as cc:
            while not self._stop.is_set():
                try:
                    for m in self.mappings:
                        for step in cc.pending_steps(m):
                            if step.kind in ("guide", "confirm") and self.ready():
                                if self.delay_s:
                                    time.sleep(self.delay_s)
                                cc.get_attempt(step.attempt_id).confirm()
                                self.confirmed += 1
                except ChangeCalError:
                    pass
                self._stop.wait(self.poll_s)

    def __enter__(self) -> SimulatedPerson:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
