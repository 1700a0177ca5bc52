"""Scenarios: the paper's cell (default) and variations of it, by name.

A scenario is a frozen :class:`Scenario`: the cell's configuration (sensors, noise, drift,
gripper), the controller configuration the live view uses, and a tag for the mapping names
(``Distance`` / ``Rotation`` for the paper, ``Distance/drift-step`` … for the others: a
different sensor or a drifting one needs its own change function).

=================  ==========================================================================
``paper``          §5 as published: two GP2D12, Table 2, search after a failed grasp.
``drift-warmup``   both sensors warm up: an offset growing to +60 mV (sensor 1) and +30 mV
                   (sensor 2) with a 10 min time constant (≈ 12 and 6 counts).
``drift-ramp``     sensor 1 alone warms up by about 16 counts over the run, almost linearly
                   (+0.31 V, time constant 1 h): Distance and Rotation both read it.
``drift-step``     at t = 10 min (about execution 55) sensor 1 steps by +40 mV (≈ 8 counts):
                   it was knocked, or its bracket was re-tightened.
``drift-fixture``  at t = 10 min sensor 1's bracket slips 15 mm back along its beam (away from
                   the belt): a geometric change, not a voltage offset. At the reference the
                   reading drops by about 4 counts, but the GP2D12's curve is not linear, so
                   the change function changes shape: the stale function puts every rod
                   15 mm too far; re-referenced by the offset alone it is right at x = 0 and
                   wrong by up to 11 mm (x = -240) and 17 mm (x = +240) at the ends. The
                   Rotation signal (sensor1 - sensor2) moves by the same 4 counts at yaw 0,
                   about 2° of yaw, inside its noise band of 10.
``more-noise``     three times the Gaussian noise and the spike rate (a long unshielded cable,
                   no decoupling capacitor).
``other-sensor``   two Sharp GP2Y0A21YK instead (same range, another curve: d = 29.988 V^-1.173).
``manual``         no search: after a failed grasp a person guides the robot onto the rod and
                   confirms in the browser; the controller waits.
``rod-2d``         issue 15's 2-D rod: the paper's cell and Distance attempt, then, with the rod
                   held at the reference off-centre in the cup (the grasp's error, within the
                   ±10 mm the cup forgives) and turned (±10°), ONE 2-D mapping (x, θ) from
                   (sensor1, sensor2) aligns both through the service's n-D corrective loop
                   (:mod:`sim.rod2d_controller`; ``alignment="2d"``).
``zoo-<name>``     both sensors the zoo sensor ``<name>`` (:mod:`sim.zoo`: Sharp tables, an
                   ultrasonic ranger, inductive, Hall + magnet, LVDT, load cell, a potentiometer
                   with backlash); :func:`zoo_scenario` makes the cell variations (grasp
                   tolerance, noise factor, the reference at another point of the curve).
=================  ==========================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from .cell import BracketShift, CellConfig
from .controller_config import DEFAULT_CONTROLLER, ControllerConfig, MappingNames
from .gp2d12 import GP2D12_CONFIG, GP2Y0A21_CONFIG, Drift
from .zoo import ZOO, zoo_cell

__all__ = ["Scenario", "SCENARIOS", "get_scenario", "scenario_names", "zoo_scenario"]


@dataclass(frozen=True)
class Scenario:
    name: str
    title: str
    description: str
    cell: CellConfig = field(default_factory=CellConfig)
    controller: ControllerConfig = DEFAULT_CONTROLLER
    tag: str = ""
    #: how the rod is aligned at the reference: ``1d`` the Rotation mapping's corrective loop
    #: (the paper), ``2d`` one n-D mapping (x, θ) from (sensor1, sensor2), both at once
    alignment: Literal["1d", "2d"] = "1d"

    @property
    def mapping_names(self) -> MappingNames:
        return MappingNames.tagged(self.tag)

    def with_controller(self, controller: ControllerConfig) -> Scenario:
        """The same cell with a different controller configuration; guidance stays the
        scenario's (manual guidance is part of the scenario)."""
        return replace(self, controller=replace(controller, guidance=self.controller.guidance))


_base = CellConfig()

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("paper", "The paper's cell (§5)",
                 "Two GP2D12 44 cm apart, Table 2's mappings, a search after a failed grasp."),
        Scenario(
            "drift-warmup", "Sensor warm-up drift",
            "Both sensors' outputs drift up while they warm up (+60 mV and +30 mV, time "
            "constant 10 min): old tuples slowly become wrong.",
            cell=replace(_base,
                         sensor1=replace(GP2D12_CONFIG, drift=Drift(warmup_v=0.060, warmup_tau_s=600.0)),
                         sensor2=replace(GP2D12_CONFIG, drift=Drift(warmup_v=0.030, warmup_tau_s=600.0))),
            tag="drift-warmup"),
        Scenario(
            "drift-ramp", "Sensor 1 warms up by 16 counts",
            "Sensor 1's output alone drifts up by about 16 counts over the 100 executions, "
            "almost linearly (+0.31 V with a time constant of an hour): the Distance estimates "
            "and the Rotation signal (sensor1 - sensor2) both move with it.",
            cell=replace(_base,
                         sensor1=replace(GP2D12_CONFIG, drift=Drift(warmup_v=0.308, warmup_tau_s=3600.0))),
            tag="drift-ramp"),
        Scenario(
            "drift-step", "A step in sensor 1",
            "At t = 10 min sensor 1's output steps by +40 mV (it was knocked): every tuple "
            "learned before is off by about 8 counts.",
            cell=replace(_base, sensor1=replace(GP2D12_CONFIG, drift=Drift(step_v=0.040, step_at_s=600.0))),
            tag="drift-step"),
        Scenario(
            "drift-fixture", "Sensor 1's bracket slips 15 mm",
            "At t = 10 min sensor 1's bracket slips 15 mm back along its beam (a knock on the "
            "fixture): the reading at the reference drops by about 4 counts and, the curve "
            "not being linear, the change function's shape changes too (re-referencing "
            "alone leaves up to 17 mm of error at the ends of the range).",
            cell=replace(_base, bracket_shift=BracketShift(setback_mm=15.0, at_s=600.0)),
            tag="drift-fixture"),
        Scenario(
            "more-noise", "Three times the noise",
            "Three times the Gaussian noise and the spike rate: a long unshielded cable, no "
            "decoupling capacitor.",
            cell=replace(_base, sensor1=GP2D12_CONFIG.with_noise(3.0),
                         sensor2=GP2D12_CONFIG.with_noise(3.0)),
            tag="more-noise"),
        Scenario(
            "other-sensor", "A different sensor (GP2Y0A21YK)",
            "Two Sharp GP2Y0A21YK: same 10-80 cm range, another curve; the program is unchanged.",
            cell=replace(_base, sensor1=GP2Y0A21_CONFIG, sensor2=GP2Y0A21_CONFIG),
            tag="other-sensor"),
        Scenario(
            "manual", "Manual guidance instead of search",
            "After a failed grasp a person guides the robot onto the rod and confirms in the "
            "browser; the controller waits for the confirmation.",
            controller=replace(DEFAULT_CONTROLLER, guidance="manual"), tag="manual"),
        Scenario(
            "rod-2d", "The rod off-centre and turned: one 2-D mapping (issue 15)",
            "The paper's cell and Distance attempt; at the reference the rod sits off-centre in "
            "the cup (the grasp's error) and turned, both sensors see both, and one 2-D "
            "mapping (x, θ) from (sensor1, sensor2) aligns both with a Broyden loop.",
            tag="rod-2d", alignment="2d"),
    )
}


def zoo_scenario(name: str, *, tolerance_mm: float = 10.0, noise: float = 1.0,
                 at: float = 0.5) -> Scenario:
    """Both sensors the zoo sensor ``name``; a cell variation when the defaults are changed:
    grasp tolerance (5 / 10 / 20 mm), noise factor (0.5 / 1 / 2), the reference at the fraction
    ``at`` of the sensor's useful span (0.5: the middle). Mapping tag ``zoo-<name>`` plus the
    variation (``zoo-hall/tol5/noise2/at0.25``)."""
    spec = ZOO[name]
    tag = f"zoo-{name}"
    parts = []
    if tolerance_mm != 10.0:
        parts.append(f"tol{tolerance_mm:g}")
    if noise != 1.0:
        parts.append(f"noise{noise:g}")
    if at != 0.5:
        parts.append(f"at{at:g}")
    full = "/".join([tag, *parts])
    return Scenario(full, f"Zoo: {spec.title}",
                    f"Both sensors {spec.title} ({spec.measurand}); " + spec.source,
                    cell=zoo_cell(name, at=at, noise=noise, tolerance_mm=tolerance_mm),
                    tag=full)


SCENARIOS.update({f"zoo-{n}": zoo_scenario(n) for n in ZOO})


def scenario_names() -> list[str]:
    return list(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise KeyError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}") from None
