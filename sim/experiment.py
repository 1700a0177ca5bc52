"""The paper's experiment (§5), measured: ``python -m sim.experiment --help``.

N executions of ``pickupRod()`` (default 100) for several seeds, for configurations side by
side, against a ChangeCal service that this module starts as a subprocess on a random
loopback port with a fresh SQLite database in a temporary directory (or one given by
``--url``). Every configuration and seed gets its own pair of mappings
(``Distance/<config>/s<seed>``, ``Rotation/<config>/s<seed>``). The same seed gives the same
rods to every configuration (paired comparison).

Configurations (``--configs``, see :data:`CONFIGS`):

- ``paper``: the paper as published: linear interpolation, one reading per estimate, the
  search reports the first probe that held, Table 2's noise bands.
- ``ours``: our defaults (:data:`sim.controller.DEFAULT_CONTROLLER`): PCHIP, the trimmed mean
  of nine readings per estimate, a robust reference, the Distance noise band from the measured
  noise, the search reports the centre of the probes that held.
- ``oracle`` / ``oracle-1``: the ceiling: a controller that knows the true change functions
  (inverts the true sensor model) under the same noise, with ``ours``' nine readings /
  ``paper``'s one reading; it talks to no service.
- ablations (``ours-1reading``, ``ours-5readings``, ``ours-band5``, ``ours-first``,
  ``ours-linear``, ``ours-median``, ``paper-9readings``, ``paper-pchip``) change one thing.

``--drift`` runs the drift experiment instead (issue 6; :mod:`sim.drift_experiment`):
``python -m sim.experiment --drift --seeds 20`` (120 executions), or ``--drift --quick`` (3
seeds, 100 executions); configuration ``ours-nopolicy`` is ours with drift policy ``none``.

Printed: a table of medians and [min, max] over seeds, the paper's reported figures and the
targets of issue 3. Written to ``--out`` (default ``experiment-results/``): PNG figures like
the paper's Figures 5–9 (see :mod:`sim.figures`) and ``results.json`` with every number.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np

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
from .results import clean, json_default, seed_stat
from .scenarios import Scenario, get_scenario, scenario_names

__all__ = ["Configuration", "CONFIGS", "RunResult", "run_one", "metrics", "summarise",
           "run_experiment", "start_service", "service_for", "command_line", "main"]

#: The paper's reported figures (§5): grasps without search overall and in the last 20,
#: rotation aligned with one motion in the last 20 (14 of 20; the text says 75 %).
PAPER_REPORTED = {"grasp_overall": 0.80, "grasp_last20": 1.00, "aligned_last20": 0.70}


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


# ----------------------------------------------------------------------------- metrics


def first_streak(success: np.ndarray, length: int = 20) -> int | None:
    """The first execution (1-based) from which ``length`` in a row succeed; None if never."""
    run = 0
    for i, ok in enumerate(success):
        run = run + 1 if ok else 0
        if run >= length:
            return i - length + 2
    return None


def running_rates(success: np.ndarray, window: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Running overall rate and rate over the last ``window`` (fewer at the start)."""
    s = np.asarray(success, dtype=float)
    k = np.arange(1, len(s) + 1)
    c = np.cumsum(s)
    overall = c / k
    lagged = np.concatenate([np.zeros(window), c])[: len(s)]
    last = (c - lagged) / np.minimum(k, window)
    return overall, last


def metrics(records: list[ExecutionRecord]) -> dict[str, Any]:
    g = np.array([r.grasp_without_search for r in records], dtype=bool)
    a = np.array([r.aligned_in_one_motion for r in records], dtype=bool)
    moves = np.array([r.rotation_moves for r in records], dtype=float)
    aligned = np.array([r.aligned for r in records], dtype=bool)
    probes = np.array([r.probes for r in records if not r.grasp_without_search], dtype=float)
    err = np.array([r.estimate_error for r in records], dtype=float)
    half = len(records) // 2
    streak = first_streak(g)
    return {
        "n": len(records),
        "grasp_overall": float(g.mean()) if len(g) else math.nan,
        "grasp_last20": float(g[-20:].mean()) if len(g) else math.nan,
        "grasp_second_half": float(g[half:].mean()) if len(g) else math.nan,
        "first_20_in_a_row": streak,
        "aligned_last20": float(a[-20:].mean()) if len(a) else math.nan,
        "aligned_overall": float(a.mean()) if len(a) else math.nan,
        "loops_aligned": float(aligned.mean()) if len(aligned) else math.nan,
        "motions_per_alignment": float(moves.mean()) if len(moves) else math.nan,
        "motions_when_moved": float(moves[moves > 0].mean()) if np.any(moves > 0) else 0.0,
        "probes_per_search": float(probes.mean()) if len(probes) else 0.0,
        "estimate_error_rms_second_half": float(np.sqrt(np.nanmean(err[half:] ** 2)))
        if len(err) else math.nan,
        "residual_yaw_rms": float(np.sqrt(np.nanmean(
            np.array([r.residual_yaw for r in records]) ** 2))) if records else math.nan,
        "errors": int(sum(bool(r.errors) for r in records)),
    }


def summarise(runs: list[RunResult], n: int) -> dict[str, dict[str, Any]]:
    by: dict[str, list[dict[str, Any]]] = {}
    for r in runs:
        by.setdefault(r.config, []).append(metrics(r.records))
    out: dict[str, dict[str, Any]] = {}
    for cfg, ms in by.items():
        out[cfg] = {key: seed_stat([m[key] for m in ms], n) for key in ms[0] if key != "n"}
        out[cfg]["seeds"] = len(ms)
    return out


# ----------------------------------------------------------------------------- printing

ROWS = (
    ("grasp_overall", "grasps without search, overall", "pct", "grasp_overall"),
    ("grasp_last20", "grasps without search, last 20", "pct", "grasp_last20"),
    ("first_20_in_a_row", "first execution of 20 in a row", "int", None),
    ("aligned_last20", "rotation in one motion, last 20", "pct", "aligned_last20"),
    ("aligned_overall", "rotation in one motion, overall", "pct", None),
    ("motions_per_alignment", "mean motions per alignment", "f2", None),
    ("probes_per_search", "probes per search", "f1", None),
    ("estimate_error_rms_second_half", "x_est error, RMS, 2nd half (mm)", "f1", None),
    ("residual_yaw_rms", "yaw left after alignment, RMS (°)", "f2", None),
    ("errors", "executions with errors", "int", None),
)


def _fmt(v: float, kind: str, n: int) -> str:
    if kind == "pct":
        return f"{100 * v:.0f}%"
    if kind == "int":
        return f">{n}" if v > n else f"{v:.0f}"
    if kind == "f1":
        return f"{v:.1f}"
    return f"{v:.2f}"


def format_table(summary: dict[str, dict[str, Any]], configs: list[str], n: int) -> str:
    labels = [CONFIGS[c].label if c in CONFIGS else c for c in configs]
    head = ["", *labels, "paper reported"]
    rows = [head]
    for key, title, kind, paper_key in ROWS:
        row = [title]
        for c in configs:
            s = summary.get(c, {}).get(key)
            if s is None:
                row.append("–")
                continue
            cell = _fmt(s["median"], kind, n)
            if s["min"] != s["max"]:
                cell += f" [{_fmt(s['min'], kind, n)}–{_fmt(s['max'], kind, n)}]"
            row.append(cell)
        row.append(_fmt(PAPER_REPORTED[paper_key], "pct", n) if paper_key else
                   ("~50 (text)" if key == "first_20_in_a_row" else ""))
        rows.append(row)
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def targets(summary: dict[str, dict[str, Any]], n: int) -> list[tuple[str, bool | None, str]]:
    """Issue 3's targets, on medians over seeds: (target, met?, the numbers)."""
    out: list[tuple[str, bool | None, str]] = []
    ours, oracle, paper = summary.get("ours"), summary.get("oracle"), summary.get("paper")
    if ours and oracle:
        a, b = ours["grasp_last20"]["median"], oracle["grasp_last20"]["median"]
        out.append(("last-20 grasp rate >= 0.99 x oracle", a >= 0.99 * b, f"{a:.3f} vs {0.99 * b:.3f}"))
        a, b = ours["grasp_overall"]["median"], oracle["grasp_overall"]["median"]
        out.append(("overall grasp rate >= 0.95 x oracle", a >= 0.95 * b, f"{a:.3f} vs {0.95 * b:.3f}"))
    if ours and paper:
        a, b = ours["first_20_in_a_row"]["median"], paper["first_20_in_a_row"]["median"]
        out.append(("20 in a row at least twice as early as paper", a <= b / 2,
                    f"{_fmt(a, 'int', n)} vs paper {_fmt(b, 'int', n)}"))
    if ours:
        a = ours["aligned_last20"]["median"]
        out.append(("rotation in one motion >= 95 % of last 20", a >= 0.95, f"{a:.3f}"))
    return out


# ----------------------------------------------------------------------------- the experiment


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


def run_experiment(*, configs: list[str], seeds: list[int], n: int, url: str | None,
                   scenario: str = "paper", jobs: int = 2, quiet: bool = False,
                   run_tag: str = "") -> list[RunResult]:
    jobs_list = [(CONFIGS[c], s) for s in seeds for c in configs]
    bar = None if quiet else Progress(len(jobs_list) * n)

    def work(item: tuple[Configuration, int]) -> RunResult:
        cfg, seed = item
        label = f"{cfg.name} s{seed}"
        return run_one(cfg, seed, n=n, url=url, scenario=scenario, run_tag=run_tag,
                       progress=(lambda _r: bar.step(label)) if bar else None)

    # oracle runs are pure CPU and quick; the service-bound ones overlap in threads
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        return list(pool.map(work, jobs_list))


def results_json(runs: list[RunResult], summary: dict[str, Any], args: dict[str, Any],
                 figures: dict[str, Any]) -> dict[str, Any]:
    return {
        "args": args,
        "paper_reported": PAPER_REPORTED,
        "summary": summary,
        "targets": [{"target": t, "met": ok, "numbers": s} for t, ok, s in targets(summary, args["n"])],
        "runs": [{
            "config": r.config, "seed": r.seed, "scenario": r.scenario, "wall_s": r.wall_s,
            "distance_noise_band": r.distance_noise_band,
            "mappings": asdict(r.mapping_names) if r.mapping_names else None,
            "metrics": metrics(r.records), "records": [rec.to_dict() for rec in r.records],
            "functions": r.functions,
        } for r in runs],
        "figures": figures,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m sim.experiment",
        description="The paper's experiment (Deiterding & Henrich §5) in the simulated cell: "
                    "N executions x seeds, configurations side by side, against a ChangeCal "
                    "service (started here unless --url is given).")
    p.add_argument("-n", "--executions", type=int, default=None,
                   help="executions per run (100; --quick: 90; --drift: 120, with --quick 100)")
    p.add_argument("--seeds", type=int, default=None,
                   help="number of seeds (5; --quick: 3; 20 for the full measurement)")
    p.add_argument("--drift", action="store_true",
                   help="the drift experiment (issue 6): scenarios paper, drift-step, "
                        "drift-warmup, drift-fixture x configurations paper, ours-nopolicy, "
                        "ours, oracle (--configs and --scenario are ignored); see "
                        "sim.drift_experiment")
    p.add_argument("--zoo", action="store_true",
                   help="the zoo experiment (issue 10): every zoo sensor x paper, ours-1, ours-9, "
                        "oracle-1, oracle-9, 20 seeds x 100 executions (--quick: 3 seeds); "
                        "see sim.zoo_experiment")
    p.add_argument("--sensors", default=None,
                   help="with --zoo: comma-separated zoo sensors (default: all; see sim.zoo)")
    p.add_argument("--tolerance", type=float, default=10.0,
                   help="with --zoo: the grasp tolerance of the cell variation, mm (5 / 10 / 20; "
                        "%(default)s)")
    p.add_argument("--noise-factor", type=float, default=1.0,
                   help="with --zoo: the sensors' noise x this factor (0.5 / 1 / 2; %(default)s)")
    p.add_argument("--reference-at", type=float, default=0.5,
                   help="with --zoo: the reference at this fraction of the sensor's useful span "
                        "(%(default)s: the middle)")
    p.add_argument("--quick", action="store_true",
                   help="a quick run: 3 seeds (and fewer executions) unless given")
    p.add_argument("--seed0", type=int, default=0, help="first seed (0)")
    p.add_argument("--configs", default=",".join(DEFAULT_CONFIGS),
                   help=f"comma-separated, from: {', '.join(CONFIGS)} (default: %(default)s)")
    p.add_argument("--scenario", default="paper", choices=scenario_names())
    p.add_argument("--url", help="use this ChangeCal service instead of starting one")
    p.add_argument("--out", default="experiment-results", help="output folder (%(default)s)")
    p.add_argument("--jobs", type=int, default=3, help="runs in parallel (threads; %(default)s)")
    p.add_argument("--figure-seed", type=int, default=None, help="seed shown in the figures (first)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    args.command = command_line(argv)
    if args.zoo:
        if args.executions is None:
            args.executions = 100
        if args.seeds is None:
            args.seeds = 3 if args.quick else 20
        from .zoo_experiment import zoo_main

        return zoo_main(args)
    if args.executions is None:
        # drift: the step comes at t = 10 min (about execution 60); leave room after it
        args.executions = (100 if args.quick else 120) if args.drift else (90 if args.quick else 100)
    if args.seeds is None:
        args.seeds = 3 if args.quick else 5
    if args.drift:
        from .drift_experiment import drift_main

        return drift_main(args)

    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        p.error(f"unknown configuration(s): {', '.join(unknown)}")
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    needs_service = any(not CONFIGS[c].oracle for c in configs)
    with service_for(args.url, out, needed=needs_service) as (url, tag):
        runs = run_experiment(configs=configs, seeds=seeds, n=args.executions, url=url,
                              scenario=args.scenario, jobs=args.jobs, quiet=args.quiet,
                              run_tag=tag)
    summary = summarise(runs, args.executions)
    table = format_table(summary, configs, args.executions)
    print(f"\nScenario {args.scenario!r}: {args.executions} executions x {len(seeds)} seeds "
          f"(median [min–max] over seeds), {time.perf_counter() - t0:.0f} s\n")
    print(table)
    tg = targets(summary, args.executions)
    if tg:
        print("\nTargets of issue 3 (medians):")
        for text, ok, nums in tg:
            print(f"  [{'met' if ok else 'NOT met'}] {text}: {nums}")
    figures: dict[str, Any] = {}
    if not args.no_figures:
        from .figures import write_figures

        fseed = args.figure_seed if args.figure_seed is not None else seeds[0]
        figures = write_figures(runs, summary, out, scenario=args.scenario, seed=fseed,
                                n=args.executions)
        print(f"\nFigures: {', '.join(sorted(figures.get('files', [])))} in {out}/")
    doc = results_json(runs, summary, {"n": args.executions, "seeds": seeds, "configs": configs,
                                       "scenario": args.scenario}, figures)
    (out / "results.json").write_text(json.dumps(clean(doc), indent=1, default=json_default,
                                                 allow_nan=False))
    (out / "table.txt").write_text(table + "\n")
    print(f"Results: {out / 'results.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
