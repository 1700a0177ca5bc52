"""How the integrator set the cell up: :class:`ControllerConfig` (the paper's Table 2 and
program, :data:`PAPER_CONTROLLER`, and our defaults, :data:`DEFAULT_CONTROLLER`) and the
mappings' names (:class:`MappingNames`).

Plain data, imported by the controller that runs it (:mod:`sim.controller`, which names it
too) and by the scenarios that choose it (:mod:`sim.scenarios`); it imports neither.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

__all__ = ["Aggregate", "MappingNames", "ControllerConfig", "PAPER_CONTROLLER",
           "DEFAULT_CONTROLLER"]

Aggregate = Literal["mean", "median", "trimmed"]


@dataclass(frozen=True)
class MappingNames:
    """The two mappings' names and the cell they are in (whose sensors they read: a tracked
    sensor offset applies to the mappings of its cell only)."""

    distance: str = "Distance"
    rotation: str = "Rotation"
    cell: str = field(default="default", compare=False)

    @classmethod
    def tagged(cls, tag: str) -> MappingNames:
        """``Distance/<tag>``, ``Rotation/<tag>`` (e.g. one pair per configuration and seed), in
        the cell ``cell-<tag>`` (with ``-`` for ``/``): every simulated cell its own."""
        if not tag:
            return cls()
        return cls(f"Distance/{tag}", f"Rotation/{tag}", "cell-" + tag.replace("/", "-"))


@dataclass(frozen=True)
class ControllerConfig:
    """How the integrator set the cell up. The defaults are the paper's Table 2 and program.

    - ``estimator``, ``initial_slope``: the mappings' estimator (``linear`` is the paper's)
      and initial straight line (1 count per mm / per degree: the "bisecting line").
    - ``distance_noise_band``: Table 2's 5.0 counts; ``None`` derives it at setup from the
      reference readings: ``noise_band_sigmas`` × the standard deviation of one aggregated
      reading (never below one count). ``rotation_noise_band``: Table 2's 10.0.
    - ``readings``: sensor readings per estimate, ``reading_interval_s`` apart (50 ms: longer
      than the GP2D12's measuring cycle of 38.3 ± 9.6 ms, so each is a fresh measurement).
      The controller sends them all; the service combines them
      (:func:`changecal.method.readings.combine`: the mean without the extremes) and
      measures the noise from their spread, and the oracle combines the same readings with
      the same function. ``aggregate`` only sets how the noise band is derived (below).
    - ``reference_readings``: readings sent when recording the reference (the service
      combines them the same way and measures the sensor noise there).
    - ``distance_tolerance`` (mm; ``None``: the cell's grasp tolerance) and
      ``rotation_tolerance`` (deg, 2): the mappings' task tolerance, set at setup.
    - ``guidance``: after a failed grasp, ``search`` (the paper) or ``manual`` (a person guides
      the robot and confirms in the browser; the controller polls).
    - ``search_*``: the search: step, pattern (``outward`` from the failed estimate, or
      ``sweep``) and what is reported: the ``first`` probe that held (the paper's
      ``update(Distance, HERE)``) or the ``center`` of the probes that hold.
    - ``max_loops``: corrective loops started before the controller gives up aligning a rod
      (a loop that gave up is undone, turning the rod back, and followed by a fresh one).
    - ``drift_policy``: the mappings' drift policy (``none``: the paper, every tuple counts
      alike and a detected drift is only reported; ``auto``: re-reference an offset, then let
      newer tuples outweigh older ones; ``window``, ``forgetting``). Set when the mappings are
      created; an existing mapping keeps its own.
    - ``track_offsets``: reference moments posted for sensor 1's offset tracking. While the
      Rotation loop holds the rod at ``p_ref``, sensor 1 looks at it from the reference
      distance, up to the rod's own offset in the cup: ``known_pose`` posts those readings
      when that offset is known independently of the Distance estimate (after a search: the
      centre of the probes that held, ± half a search step; after manual guidance: the hand's
      own error), ``every_cycle`` after a right guess too (± the grasp tolerance), ``never``
      not at all (the paper). After a right guess the cup's offset *is* the estimate's error,
      which the tracked offset itself shaped: such a reading confirms the offset applied, it
      does not measure it.
    - ``measure_offset``: after a right guess, confirm it only once the rod is held at
      ``p_ref``, with sensor 1's readings there (``offset_readings``): the rod sits in the cup
      at the estimate's error, which the service reads through the function and learns within
      its own spread where the readings are precise enough (the tolerance window otherwise).
    """

    estimator: str = "linear"
    initial_slope: float = 1.0
    distance_noise_band: float | None = 5.0
    rotation_noise_band: float = 10.0
    noise_band_sigmas: float = 3.0
    readings: int = 1
    aggregate: Aggregate = "median"
    reading_interval_s: float = 0.05
    reference_readings: int = 16
    guidance: Literal["search", "manual"] = "search"
    search_step_mm: float = 10.0
    search_pattern: Literal["outward", "sweep"] = "outward"
    search_report: Literal["first", "center"] = "first"
    max_loop_steps: int = 20
    max_loops: int = 2
    manual_timeout_s: float | None = 600.0
    poll_s: float = 0.1
    drift_policy: Literal["none", "window", "forgetting", "auto"] = "none"
    distance_tolerance: float | None = None
    rotation_tolerance: float = 2.0
    track_offsets: Literal["never", "known_pose", "every_cycle"] = "never"
    operator: Literal["none", "applies_sensor_offsets"] = "none"
    measure_offset: bool = False


#: The paper's program and Table 2: linear interpolation, one reading, first probe reported,
#: no drift policy (every tuple counts alike; a detected drift is only reported).
PAPER_CONTROLLER = ControllerConfig()
#: Our defaults: the ``auto`` estimator (the service's default: chosen by cross-validated
#: error, right guesses learned as intervals); nine readings per estimate
#: (0.45 s), trimmed mean; a robust reference;
#: the Distance noise band from the measured noise (3 σ of the combined reading, ≈ 1.5 counts
#: instead of Table 2's 5.0, which is 3 σ of a single reading); the search reports the centre
#: of the probes that held. The Rotation noise band stays Table 2's 10.0. Drift policy
#: ``auto`` (the service's default for new mappings); sensor 1's offset tracked from the
#: reference moments with a known pose; a right guess confirmed with sensor 1's readings of the
#: rod aligned at ``p_ref`` (the service measures the grasp offset from them).
DEFAULT_CONTROLLER = ControllerConfig(estimator="auto", readings=9, aggregate="trimmed",
                                      distance_noise_band=None,
                                      search_report="center", drift_policy="auto",
                                      track_offsets="known_pose",
                                      operator="applies_sensor_offsets", measure_offset=True)
