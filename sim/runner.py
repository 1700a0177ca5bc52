"""Cell + controller + a thread, for the live view: :class:`CellRunner`. It builds the
scenario's controller (:class:`sim.controller.Controller`, or
:class:`sim.rod2d_controller.Rod2dController` for the 2-D alignment), so it sits above both.
"""

from __future__ import annotations

import threading
import traceback
from collections.abc import Callable
from typing import Any

from changecal.sdk import ChangeCal

from .cell import Cell, CellStopped, SimClock
from .controller import Controller, ExecutionRecord, ServiceBrain, SimulatedPerson
from .controller_config import ControllerConfig, MappingNames
from .rod2d_controller import Rod2dBrain, Rod2dController
from .scenarios import Scenario, get_scenario

__all__ = ["CellRunner"]


class CellRunner:
    """Cell + controller + a thread, for the live view (and for anything that wants the cell
    to run on its own).

    ::

        runner = CellRunner("http://127.0.0.1:8000", scenario="paper", realtime=True, speed=2)
        runner.start()            # the thread starts; executions run while it is not paused
        runner.pause(); runner.resume(); runner.speed = 4
        runner.run(10)            # queue 10 executions (``continuous=True`` runs forever)
        runner.new_rod()          # queue one execution
        runner.set_scenario("drift-warmup")   # applied between executions
        snap = runner.snapshot()  # CellSnapshot, thread-safe, cheap: call at 20-30 Hz
        runner.mapping_names, runner.mapping_ids()
        runner.stop()

    ``listener(event)`` callbacks (:class:`~sim.cell.CellEvent`) are called from the runner's
    thread on phase changes, probes and the end of every execution (``event.data["record"]``).

    - ``realtime``/``speed``: simulated time runs at ``speed`` × real time (one execution takes
      about 11 s of cell time); ``realtime=False`` runs as fast as the service answers.
    - ``continuous``: run executions one after the other while not paused (settable later);
      otherwise only queued ones (:meth:`run`, :meth:`new_rod`).
    - The mappings are the scenario's (``Distance``/``Rotation`` for ``paper``,
      ``Distance/<tag>`` for the others), prefixed by ``tag_prefix`` if given.
    - Manual guidance (scenario ``manual``): the controller waits until a person confirms in
      the browser; ``person_delay_s`` (seconds) lets a simulated person confirm instead.
    - ``scenarios``: how a scenario's name (the constructor's, :meth:`set_scenario`'s) becomes
      a :class:`~sim.scenarios.Scenario` (:func:`sim.scenarios.get_scenario`, the named ones;
      e.g. ``sim.scenarios.zoo_scenario`` for the zoo's cell variations).
    - A failure stops the thread; ``runner.error`` holds the traceback.
    """

    def __init__(self, url: str, scenario: str = "paper", *, realtime: bool = True,
                 speed: float = 1.0, continuous: bool = False, seed: int | None = None,
                 controller: ControllerConfig | None = None, token: str | None = None,
                 tag_prefix: str = "", person_delay_s: float | None = None,
                 scenarios: Callable[[str], Scenario] = get_scenario) -> None:
        self.url = url
        self.token = token
        self.client = ChangeCal(url, token=token)
        self.continuous = continuous
        self.seed = seed
        self._controller_override = controller
        self.tag_prefix = tag_prefix
        self._person_delay_s = person_delay_s
        self._clock = SimClock(realtime=realtime, speed=speed)
        self._lock = threading.RLock()
        self._queued = 0
        self._wake = threading.Event()
        self._listeners: list[Callable[[Any], None]] = []
        self._thread: threading.Thread | None = None
        self._stopping = False
        self._pending_scenario: str | None = None
        self.error: str | None = None
        self._scenarios = scenarios
        self._build(scenarios(scenario))

    def _build(self, scenario: Scenario) -> None:
        cfg = self._controller_override or scenario.controller
        names = MappingNames.tagged("/".join(t for t in (self.tag_prefix, scenario.tag) if t))
        seed = self.seed
        cell = Cell(scenario.cell, seed=seed, clock=self._clock)
        for fn in self._listeners:
            cell.add_listener(fn)
        self.scenario = scenario
        self.cell = cell
        if scenario.alignment == "2d":   # one n-D mapping (x, θ) instead of Rotation
            self.brain = Rod2dBrain(self.client, names)
            self.controller = Rod2dController(cell, self.brain, cfg)
        else:
            self.brain = ServiceBrain(self.client, names)
            self.controller = Controller(cell, self.brain, cfg)
        self.mapping_names = names

    # -------------------------------------------------------------- controls

    @property
    def speed(self) -> float:
        return self._clock.speed

    @speed.setter
    def speed(self, value: float) -> None:
        self._clock.speed = value

    @property
    def paused(self) -> bool:
        return self._clock.paused

    def pause(self) -> None:
        self._clock.pause()

    def resume(self) -> None:
        self._clock.resume()

    def run(self, n: int) -> None:
        with self._lock:
            self._queued += int(n)
        self._wake.set()

    def new_rod(self) -> None:
        self.run(1)

    @property
    def queued(self) -> int:
        with self._lock:
            return self._queued

    def set_scenario(self, name: str) -> None:
        """Switch scenario (and mappings) before the next execution."""
        self._scenarios(name)  # fail now for an unknown name
        with self._lock:
            self._pending_scenario = name
        self._wake.set()

    @property
    def pending_scenario(self) -> str | None:
        """The scenario :meth:`set_scenario` asked for, until the cell applies it (between
        executions)."""
        with self._lock:
            return self._pending_scenario

    def add_listener(self, fn: Callable[[Any], None]) -> None:
        self._listeners.append(fn)
        self.cell.add_listener(fn)

    def snapshot(self) -> Any:
        return self.cell.snapshot()

    @property
    def records(self) -> list[ExecutionRecord]:
        return list(self.controller.records)

    def mapping_ids(self) -> dict[str, int]:
        """{"distance": id, "rotation": id} of the current scenario's mappings."""
        if not self.brain.ids:
            return {"distance": self.client.mapping(self.mapping_names.distance).id,
                    "rotation": self.client.mapping(self.mapping_names.rotation).id}
        return dict(self.brain.ids)

    # -------------------------------------------------------------- the thread

    def start(self) -> CellRunner:
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="cell-runner", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 10.0) -> None:
        self._stopping = True
        self._clock.stop()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.client.close()

    def _take(self) -> bool:
        with self._lock:
            if self._pending_scenario is not None:
                name, self._pending_scenario = self._pending_scenario, None
                t = self._clock.t
                self._build(self._scenarios(name))
                self.cell._emit("scenario", name=name, t=t)
            if self.continuous:
                return True
            if self._queued > 0:
                self._queued -= 1
                return True
            return False

    def _loop(self) -> None:
        person: SimulatedPerson | None = None
        try:
            while not self._stopping:
                if not self._take():
                    self._wake.wait(0.2)
                    self._wake.clear()
                    continue
                if not self.controller._ready:
                    self.controller.setup()
                wanted = (self.controller.config.guidance == "manual"
                          and self._person_delay_s is not None)
                ids = list(self.brain.ids.values())
                if person is not None and (not wanted or person.mappings != ids):
                    person.__exit__(None, None, None)
                    person = None
                if wanted and person is None:
                    cell = self.cell
                    person = SimulatedPerson(self.url, ids, ready=lambda c=cell: c.holding,
                                             delay_s=self._person_delay_s or 0.0, token=self.token)
                    person.__enter__()
                self.controller.pickup_rod()
        except CellStopped:
            pass
        except Exception:  # noqa: BLE001 - report, do not die silently
            self.error = traceback.format_exc()
            self.cell.set_phase("idle", f"the runner stopped: {self.error.splitlines()[-1]}")
        finally:
            if person is not None:
                person.__exit__(None, None, None)
