"""What the experiments share to run: the configurations (:data:`CONFIGS`), a ChangeCal
service to run them against (:func:`service_for`), one run of ``pickupRod()``
(:func:`run_one`), a progress bar and the command line as typed.

Below the experiments: :mod:`sim.experiment` (the paper's, and the command line that
dispatches to the others), :mod:`sim.drift_experiment` and :mod:`sim.zoo_experiment` import
it, and it imports none of them.

The configurations (:data:`CONFIGS`: ``paper``, ``ours``, the oracles, the ablations) are
described in :mod:`sim.experiment`.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx

from changecal.localserver import free_port
from changecal.sdk import ChangeCal

from .cell import Cell
from .controller import (
    DEFAULT_CONTROLLER,
    PAPER_CONTROLLER,
    Controller,
    ControllerConfig,
    ExecutionRecord,
    MappingNames,
    OracleBrain,
    ServiceBrain,
    SimulatedPerson,
)
from .scenarios import Scenario, get_scenario

__all__ = ["Configuration", "CONFIGS", "DEFAULT_CONFIGS", "CHECKPOINTS", "RunResult", "run_one",
           "start_service", "service_for", "sim_clock", "command_line", "Progress"]


@dataclass(frozen=True)
class Configuration:
    name: str
    label: str
    controller: ControllerConfig
    oracle: bool = False


CONFIGS: dict[str, Configuration] = {c.name: c for c in (
    Configuration("paper", "paper-faithful", PAPER_CONTROLLER),
    Configuration("ours", "our defaults", DEFAULT_CONTROLLER),
    Configuration("ours-nopolicy", "ours, no drift policy",
                  replace(DEFAULT_CONTROLLER, drift_policy="none", track_offsets="never")),
    Configuration("ours-notrack", "ours, no offset tracking",
                  replace(DEFAULT_CONTROLLER, track_offsets="never")),
    Configuration("ours-everycycle", "ours, tracking every cycle",
                  replace(DEFAULT_CONTROLLER, track_offsets="every_cycle")),
    Configuration("oracle", "oracle (ours' readings)", DEFAULT_CONTROLLER, oracle=True),
    Configuration("oracle-1", "oracle (1 reading)", PAPER_CONTROLLER, oracle=True),
    # ablations: one change at a time
    Configuration("ours-1reading", "ours, 1 reading", replace(DEFAULT_CONTROLLER, readings=1)),
    Configuration("ours-nooffset", "ours, grasp offset not measured",
                  replace(DEFAULT_CONTROLLER, measure_offset=False)),
    Configuration("ours-1reading-nooffset", "ours, 1 reading, grasp offset not measured",
                  replace(DEFAULT_CONTROLLER, readings=1, measure_offset=False)),
    Configuration("ours-5readings", "ours, 5 readings", replace(DEFAULT_CONTROLLER, readings=5)),
    Configuration("ours-band5", "ours, band 5.0", replace(DEFAULT_CONTROLLER, distance_noise_band=5.0)),
    Configuration("ours-first", "ours, first probe", replace(DEFAULT_CONTROLLER, search_report="first")),
    Configuration("ours-linear", "ours, linear", replace(DEFAULT_CONTROLLER, estimator="linear")),
    Configuration("ours-median", "ours, median", replace(DEFAULT_CONTROLLER, aggregate="median")),
    Configuration("paper-9readings", "paper, 9 readings", replace(PAPER_CONTROLLER, readings=9)),
    Configuration("paper-pchip", "paper, PCHIP", replace(PAPER_CONTROLLER, estimator="pchip")),
)}

DEFAULT_CONFIGS = ("paper", "ours", "oracle", "oracle-1")
CHECKPOINTS = (0, 10, 100)


# ----------------------------------------------------------------------------- the service


@contextmanager
def start_service(*, log: Path | None = None, timeout: float = 30.0) -> Iterator[str]:
    """A ChangeCal service in a subprocess on a random loopback port, with a fresh SQLite
    database in a temporary directory; yields its URL and stops it afterwards."""
    tmp = Path(tempfile.mkdtemp(prefix="changecal-exp-"))
    port = free_port()
    env = dict(os.environ, DATABASE_URL=f"sqlite:///{tmp / 'changecal.sqlite3'}",
               CHANGECAL_HOST="127.0.0.1", CHANGECAL_PORT=str(port), CHANGECAL_AUTH="open",
               CHANGECAL_DATA_DIR=str(tmp))
    exe = Path(sys.executable).with_name("changecal")
    cmd = ([str(exe)] if exe.exists() else [sys.executable, "-m", "changecal.cli"]) + [
        "serve", "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"]
    out = open(log, "w") if log else subprocess.DEVNULL  # noqa: SIM115
    proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + timeout
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"the service exited with code {proc.returncode}"
                                   + (f"; see {log}" if log else ""))
            try:
                if httpx.get(f"{url}/api/v1/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("the service did not start in time")
            time.sleep(0.1)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        if log:
            out.close()  # type: ignore[union-attr]
        shutil.rmtree(tmp, ignore_errors=True)


@contextmanager
def service_for(url: str | None, out: Path, *, needed: bool = True) -> Iterator[tuple[str | None, str]]:
    """The service a run talks to, and a tag for its mappings: ``url`` if given (a shared
    service may hold an earlier run's mappings, so the tag is the time, to name this run's
    apart), else a fresh one (:func:`start_service`, log in ``out/service.log``; no tag), or
    none if ``needed`` is false (oracle-only runs)."""
    if url:
        yield url, datetime.now().strftime("%Y%m%d-%H%M%S")
    elif not needed:
        yield None, ""
    else:
        with start_service(log=out / "service.log") as fresh:
            yield fresh, ""


def command_line(argv: list[str] | None) -> str:
    """The command as typed (``python -m sim.experiment …``), for the head of a table."""
    return shlex.join(["python", "-m", "sim.experiment",
                       *(sys.argv[1:] if argv is None else argv)])


# ----------------------------------------------------------------------------- one run


@dataclass
class RunResult:
    config: str
    seed: int
    scenario: str
    records: list[ExecutionRecord]
    mapping_names: MappingNames | None
    setup_at: str
    functions: dict[str, Any]  # checkpoint -> {"distance": {...}, "rotation": {...}}
    wall_s: float
    distance_noise_band: float


def _sample_function(cc: ChangeCal, mapping: str, at: str, points: int = 97) -> dict[str, Any]:
    fn = cc.change_function(mapping, at=datetime.fromisoformat(at), points=points)
    return {"x": list(fn.curve.x), "s": list(fn.curve.s), "knots_x": list(fn.knots.x),
            "knots_s": list(fn.knots.s), "tuples_used": fn.tuples_used,
            "estimator": fn.estimator}


def sim_clock() -> bool:
    """Whether reference moments carry the cell's simulated time (the default;
    ``CHANGECAL_SIM_CLOCK=0``: the service's clock, on which a run that goes 50× faster than
    real time sees 1/50 of the offset's random walk per execution, and a result depends on the
    machine)."""
    return os.environ.get("CHANGECAL_SIM_CLOCK", "1") != "0"


def run_one(config: Configuration, seed: int, *, n: int, url: str | None,
            scenario: str | Scenario = "paper", progress: Any = None,
            checkpoints: tuple[int, ...] = CHECKPOINTS, run_tag: str = "") -> RunResult:
    """``n`` executions of one configuration for one seed (the cell's seed). The mappings are
    ``Distance/<config>/s<seed>[/<scenario>][/<run_tag>]``, created fresh (a name that exists
    already would be reused with its tuples: give a ``run_tag`` on a shared service).
    ``scenario``: a name or a :class:`~sim.scenarios.Scenario` (e.g. one with its step moved)."""
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    ctl_cfg = replace(config.controller, guidance=sc.controller.guidance)
    cell = Cell(sc.cell, seed=seed)
    wall0 = time.perf_counter()
    names: MappingNames | None = None
    cc: ChangeCal | None = None
    person: SimulatedPerson | None = None
    if config.oracle:
        brain: Any = OracleBrain(cell)
    else:
        if url is None:
            raise ValueError("a service URL is needed for a non-oracle configuration")
        tag = "/".join(t for t in (config.name, f"s{seed}", sc.tag, run_tag) if t)
        names = MappingNames.tagged(tag)
        cc = ChangeCal(url, timeout=30.0)
        # the cell's simulated clock times the offset tracking (measured_at), not how fast
        # this machine runs the simulation (CHANGECAL_SIM_CLOCK=0: the service's clock)
        brain = ServiceBrain(cc, names,
                             clock_epoch=datetime.now(UTC) if sim_clock() else None)
    ctl = Controller(cell, brain, ctl_cfg)
    try:
        ctl.setup()
        setup_at = datetime.now().astimezone().isoformat()
        if cc is not None and ctl_cfg.guidance == "manual":
            person = SimulatedPerson(url, list(brain.ids.values()), ready=lambda: cell.holding)
            person.__enter__()
        ctl.run(n, progress=progress)
        functions: dict[str, Any] = {}
        if cc is not None and names is not None:
            for k in checkpoints:
                if k > n:
                    continue
                at = setup_at if k == 0 else ctl.records[k - 1].at
                functions[str(k)] = {
                    "at": at,
                    "distance": _sample_function(cc, names.distance, at),
                    "rotation": _sample_function(cc, names.rotation, at),
                }
    finally:
        if person is not None:
            person.__exit__(None, None, None)
        if cc is not None:
            cc.close()
    return RunResult(config.name, seed, sc.name, list(ctl.records), names, setup_at, functions,
                     time.perf_counter() - wall0, ctl.distance_noise_band)


# ----------------------------------------------------------------------------- progress


class Progress:
    """A plain progress bar on stderr (no dependency)."""

    def __init__(self, total: int, stream: Any = sys.stderr, width: int = 30) -> None:
        self.total, self.done, self.stream, self.width = total, 0, stream, width
        self.t0 = time.perf_counter()
        self._lock = threading.Lock()
        self.tty = getattr(stream, "isatty", lambda: False)()
        self._last = 0.0

    def step(self, label: str = "") -> None:
        with self._lock:
            self.done += 1
            now = time.perf_counter()
            if not self.tty and self.done != self.total and now - self._last < 5.0:
                return
            self._last = now
            frac = self.done / self.total
            bar = "#" * int(frac * self.width)
            el = now - self.t0
            eta = el / frac - el if frac else 0
            msg = (f"[{bar:<{self.width}}] {self.done}/{self.total} executions "
                   f"{el:5.0f} s elapsed, ~{eta:4.0f} s left  {label}")
            self.stream.write(("\r" if self.tty else "") + msg + ("" if self.tty else "\n"))
            if self.tty and self.done == self.total:
                self.stream.write("\n")
            self.stream.flush()
