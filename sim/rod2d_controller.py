"""The 2-D rod scenario of issue 15 in the live cell: ``pickupRod()`` with the Distance attempt
as it is, then ONE 2-D mapping (x, θ) from (sensor1, sensor2) aligns the gripped rod at the
reference through the service's n-D corrective loop (Broyden), over the SDK::

    PROGRAM pickupRod2d() {
      offset_est = getCorrection(Distance);  MOVE offset_est;            (as the paper)
      IF (grasp did not hold) THEN  searchRod();  update(Distance, HERE);
      graspRod();  MOVE p_ref;
      DO  (Δx, Δθ) = getCorrection(Alignment);  MOVE (-Δx, -Δθ);  WHILE (not aligned)
      MOVE p_dropoff;  releaseRod();
    }

At the reference the rod sits in the cup off-centre across the belt by the grasp's error (the
cup forgives ±10 mm) and turned by the belt's yaw (±10°): the geometry of :mod:`sim.rod2d`
(``GrippedRod``), which the cell itself is (tests/sim/test_rod2d.py). Both sensors see both
coordinates: x moves both readings (about -0.28 counts per mm at the reference), the turn
moves sensor 2 (about 2.2 counts per degree).

Conventions as :mod:`sim.controller`: the loop's move ``Δ = (Δx, Δθ)`` takes Δ out of the
rod's displacement, so the cup moves by ``-Δx`` across the belt and turns by ``-Δθ`` about its
own axis, both in one straight motion (:meth:`Rod2dController.move_by`).

The mapping (:meth:`Rod2dBrain.setup`): coordinates ``x`` (mm, range ± ``X_RANGE_MM``,
tolerance ``X_TOLERANCE_MM``) and ``theta`` (deg, the cell's yaw range, the Rotation
mapping's tolerance), signals ``sensor1`` and ``sensor2`` with one noise band by the rule the
controller derives Distance's with (3 σ of one combined reading, never below one count; σ from
both sensors' reference readings pooled, :func:`noise_band`), the initial Jacobian the
service's default (1 on the diagonal: the bisecting line of each), and the reference recorded
at setup from the same readings as the 1-D references: the rod at (0, 0), the cup at p_ref.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from changecal.method import readings as mr
from changecal.sdk import ChangeCal, NdCorrectiveLoop, NdMapping, NotFoundError

from .cell import Cell
from .controller import PAPER_NAMES, Controller, ExecutionRecord, ServiceBrain
from .controller_config import ControllerConfig, MappingNames

__all__ = ["Alignment2D", "Rod2dBrain", "Rod2dController", "nd_name", "X_RANGE_MM",
           "X_TOLERANCE_MM", "HISTORY"]

#: The correction box in x: the cup's ±10 mm across the axis, 1 / cos 10° more where the axis
#: crosses the pick line (10.2 mm), and a margin.
X_RANGE_MM = 12.0
#: The task tolerance in x drawn by the view and reported by estimates (informational: the
#: loop stops when both signals are inside their noise bands, about ±6 mm of x in sensor 1
#: alone at 0.28 counts per mm): half of what the cup forgives.
X_TOLERANCE_MM = 5.0
#: Alignments kept for the view (their start and end).
HISTORY = 200


def nd_name(names: MappingNames) -> str:
    """The 2-D mapping's name beside ``Distance/<tag>``: ``Alignment/<tag>``."""
    return "Alignment" + names.distance[len("Distance"):]


def noise_band(readings: Sequence[list[float] | np.ndarray], cfg: ControllerConfig) -> float:
    """The Distance rule of :meth:`sim.controller.Controller.setup` (3 σ of one combined
    reading, never below one count) with σ of one reading from the spread of every sensor's
    reference readings pooled, each about its own median: both are the same model, and a MAD
    of 16 whole counts comes out at 0, 0.74, 1.48 or 2.22 (seeds 0-7) where the model's σ is
    1.52, while 32 pooled give 1.48 in 7 of 8 (1.11 once)."""
    pooled = np.concatenate([np.asarray(r, float) - np.median(np.asarray(r, float))
                             for r in readings])
    factor = 1.0 if cfg.readings == 1 or cfg.aggregate == "mean" else 1.2
    sigma = max(mr.spread_sigma(pooled) or 0.0, 0.5) * factor / math.sqrt(cfg.readings)
    return max(1.0, round(cfg.noise_band_sigmas * sigma, 2))


@dataclass
class Alignment2D:
    """One execution's 2-D alignment: the rod's true displacement ``(x, θ)`` at the reference
    before the first move and after every move (the simulation's truth, for the view and the
    tests), and how the service's loops ended."""

    n: int
    path: list[tuple[float, float]] = field(default_factory=list)
    moves: int = 0
    loops: int = 0
    aligned: bool = False
    finished: bool = False
    reason: str | None = None
    loop_ids: list[int] = field(default_factory=list)
    tuples_learned: int = 0
    tuples_dropped: int = 0

    @property
    def start(self) -> tuple[float, float]:
        return self.path[0]

    @property
    def end(self) -> tuple[float, float]:
        return self.path[-1]


class Rod2dBrain(ServiceBrain):
    """The service over the SDK for the 2-D scenario: the Distance mapping as
    :class:`~sim.controller.ServiceBrain` makes it (attempts and reference moments are its
    own), and the 2-D mapping ``Alignment/<tag>`` instead of Rotation. ``ids`` holds Distance
    only (what the simulated person and the sensor proposals look at); ``nd_id`` the 2-D one."""

    def __init__(self, client: ChangeCal, names: MappingNames = PAPER_NAMES, **kw: Any) -> None:
        super().__init__(client, names, **kw)
        self.nd_name = nd_name(names)
        self.nd_id: int | None = None
        self.nd_mapping: NdMapping | None = None

    def setup(self, cell: Cell, cfg: ControllerConfig, ref: dict[str, Any],
              distance_noise_band: float, *, rerecord: bool = False) -> None:
        cc = self.client
        lo, hi = cell.config.x_range
        dist_tol = (cfg.distance_tolerance if cfg.distance_tolerance is not None
                    else cell.config.grasp_tolerance_mm)
        dist = cc.ensure_mapping(
            name=self.names.distance, coordinate="translation_x", signal="sensor1",
            noise_band=distance_noise_band, motion_alters_signal=False, range_lo=lo,
            range_hi=hi, description="Rod position across the belt at the pick line (paper §5)",
            tolerance=dist_tol, task_frame="conveyor", cell=self.names.cell,
            estimator=cfg.estimator, initial_slope=cfg.initial_slope,
            drift_policy=cfg.drift_policy)
        if dist.tolerance != dist_tol:
            dist = cc.update_mapping(dist.id, tolerance=dist_tol)
        if dist.cell != self.names.cell:
            cc.update_mapping(dist.id, cell=self.names.cell)
        self.ids = {"distance": dist.id}
        if rerecord or dist.reference is None:
            cc.record_reference(dist.id, 0.0, {"sensor1": ref["sensor1"]},
                                note="rod at the reference, robot at p_ref")

        band = noise_band([ref["sensor1"], ref["sensor2"]], cfg)
        reference = {"pose": [0.0, 0.0],
                     "readings": {"sensor1": list(ref["sensor1"]), "sensor2": list(ref["sensor2"])},
                     "note": "rod at the reference (0, 0), the cup at p_ref, yaw 0"}
        try:
            nd = cc.nd_mapping(self.nd_name)
        except NotFoundError:
            ylo, yhi = cell.config.yaw_range
            nd = cc.create_nd_mapping(
                self.nd_name,
                coordinates=[dict(name="x", unit="mm", range_lo=-X_RANGE_MM, range_hi=X_RANGE_MM,
                                  tolerance=X_TOLERANCE_MM),
                             dict(name="theta", unit="deg", range_lo=ylo, range_hi=yhi,
                                  tolerance=cfg.rotation_tolerance)],
                signals=[dict(name="s1", expression="sensor1", unit="counts", noise_band=band),
                         dict(name="s2", expression="sensor2", unit="counts", noise_band=band)],
                description="The gripped rod at the reference: its offset across the belt and "
                            "its turn, from both sensors (issue 15)",
                task_frame="conveyor", cell=self.names.cell,
                max_loop_steps=cfg.max_loop_steps, reference=reference)
        else:
            if rerecord or nd.reference is None:
                nd = cc.record_nd_reference(nd.id, reference["pose"],
                                            readings=reference["readings"],
                                            note=reference["note"])
        self.nd_id = nd.id
        self.nd_mapping = nd

    def alignment_loop(self, readings: dict[str, Any]) -> NdCorrectiveLoop:
        """A 2-D corrective loop from the first readings at the reference."""
        assert self.nd_id is not None, "setup() first"
        return self.client.nd_corrective_loop(self.nd_id, readings)


class Rod2dController(Controller):
    """``pickupRod()`` with the 2-D alignment: :meth:`_align` is the only difference.

    ``alignments`` holds every execution's :class:`Alignment2D`; ``current`` the one under way
    (or the last), which the view reads while the loop runs (its path only grows; read a copy
    through :meth:`alignment_view`)."""

    brain: Rod2dBrain

    def __init__(self, cell: Cell, brain: Rod2dBrain, config: ControllerConfig) -> None:
        super().__init__(cell, brain, config)
        self.alignments: list[Alignment2D] = []
        self.current: Alignment2D | None = None
        self._view_lock = threading.Lock()

    def alignment_view(self) -> tuple[Alignment2D | None, list[Alignment2D]]:
        """A copy of the alignment under way (or the last) and the finished ones (newest
        ``HISTORY``): thread-safe, for the view."""
        with self._view_lock:
            cur = self.current
            copy = None if cur is None else Alignment2D(
                n=cur.n, path=list(cur.path), moves=cur.moves, loops=cur.loops,
                aligned=cur.aligned, finished=cur.finished, reason=cur.reason,
                loop_ids=list(cur.loop_ids), tuples_learned=cur.tuples_learned,
                tuples_dropped=cur.tuples_dropped)
            return copy, list(self.alignments[-HISTORY:])

    def move_by(self, move: tuple[float, ...] | np.ndarray, sign: float = -1.0) -> None:
        """The loop's move ``(Δx, Δθ)`` (``sign`` -1) or its undoing (+1): the cup moves by
        ``sign · Δx`` across the belt and turns by ``sign · Δθ``, in one motion."""
        dx, dyaw = (float(v) for v in move)
        g = self.cell.gripper()
        self.cell.move_to(x=g.x + sign * dx, yaw_deg=g.yaw_deg + sign * dyaw)

    def _align(self, rec: ExecutionRecord) -> None:
        cell, cfg = self.cell, self.config
        cell.set_phase("to_reference", "carrying the rod to the reference")
        cell.move_rod_to_reference()
        cell.set_phase("aligning", "one 2-D corrective loop on (x, θ) from (sensor1, sensor2)")
        first = self.read("sensor1", "sensor2")
        self._reference_moment(rec, first)
        live = Alignment2D(n=rec.n, path=[cell.displacement()])
        with self._view_lock:
            self.current = live
        moves = 0
        result = None
        readings = first
        for loop_no in range(cfg.max_loops):
            rec.rotation_loops = live.loops = loop_no + 1
            if loop_no:
                readings = self.read("sensor1", "sensor2")
            with self.brain.alignment_loop(readings) as loop:
                live.loop_ids.append(loop.id)
                for move in loop:
                    self.move_by(move)
                    moves += 1
                    with self._view_lock:
                        live.path.append(cell.displacement())
                        live.moves = moves
                    cell.set_phase("aligning", f"2-D corrective move {moves}: "
                                               f"Δx {move[0]:+.2f} mm, Δθ {move[1]:+.2f}°")
                    readings = self.read("sensor1", "sensor2")
                    loop.observe(readings)
                result = loop.result
            live.tuples_learned += result.tuples_learned
            live.tuples_dropped += result.tuples_dropped
            if result.aligned:
                break
            rec.errors.append(f"2-D loop gave up: {result.reason}")
            if any(result.correction):
                cell.set_phase("aligning", f"the loop gave up ({result.reason}): moving back")
                self.move_by(result.correction, sign=+1.0)
                with self._view_lock:
                    live.path.append(cell.displacement())
        rec.rotation_moves = moves
        rec.aligned = bool(result and result.aligned)
        if self._confirm_at_reference is not None:
            # aligned in 2-D the cup has moved by the rod's offset: sensor 1 no longer sees
            # the estimate's error at p_ref, so the right guess is confirmed as a window
            att, self._confirm_at_reference = self._confirm_at_reference, None
            att.right()
        rec.loop_reason = result.reason if result else None
        rec.aligned_in_one_motion = rec.aligned and moves <= 1
        rec.residual_yaw = cell.displacement()[1]
        with self._view_lock:
            live.aligned, live.reason, live.finished = rec.aligned, rec.loop_reason, True
            self.alignments.append(live)
