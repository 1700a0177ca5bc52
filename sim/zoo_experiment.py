"""The zoo experiment (issue 10): ``python -m sim.experiment --zoo [--seeds 20] [--quick]
[--sensors a,b]``.

Every zoo sensor (:mod:`sim.zoo`, scenario ``zoo-<name>``) × the configurations

- ``paper``: the paper as published (:data:`sim.controller.PAPER_CONTROLLER`, one reading);
- ``ours-1``: our defaults (:data:`sim.controller.DEFAULT_CONTROLLER`) with one reading;
- ``ours-9``: our defaults, nine readings per estimate;
- ``oracle-1`` / ``oracle-9``: the oracle (inverts the true curve) with the same readings,

each for ``--seeds`` seeds (20; ``--quick``: 3) × 100 executions, against one ChangeCal service
(the runs overlap in ``--jobs`` threads, as in :mod:`sim.experiment`). One configuration for
all sensors: nothing is tuned per sensor. The same seed gives the same rods to every
configuration, so the comparison with the oracle is paired.

Metrics per sensor and configuration (median and [min, max] over seeds):

- ``steady``: grasps without search over executions 51–100;
- ``share``: ``steady`` / the oracle's ``steady`` with the same readings, per seed, then the
  median (``paper`` and ``ours-1`` against ``oracle-1``, ``ours-9`` against ``oracle-9``);
- ``reach``: the first execution ``k`` from which the 20 executions ``k … k+19`` succeed at
  ≥ 0.95 × the (paired) oracle's ``steady``: 1 = at oracle level from the start; ``never``
  (shown as > n) if no such window;
- ``searches20``: searches in the first 20 executions;
- ``aligned20``: rotation aligned with one motion over the last 20 executions;
- ``drift_alarms``: drift alarms where nothing drifts: the drift episodes the service opened
  on the run's Distance and Rotation mappings (``ChangeCal.drift_episodes``; no zoo sensor
  drifts, so every one is false; ``drift_alarms_distance`` / ``_rotation`` apart; the oracle
  talks to no service and has none). The table adds the total over seeds (Σ).

Done when (issue 10), medians: ``share`` ≥ 0.98 for ``ours-1`` and ``ours-9`` on every sensor;
``reach`` ≤ 20; ``searches20`` at most half the paper's; and ``0 drift alarms``: the total
over seeds is 0. Printed as PASS/FAIL lines, under the command line and the wall time.

Written to ``--out``: ``zoo-table.txt``, ``zoo-results.json`` (every number, per run the
per-execution successes) and ``zoo_share.png`` (the steady-state rate as a share of the oracle,
per sensor, bars for paper / ours-1 / ours-9 with min–max whiskers, the 0.98 line).
"""

from __future__ import annotations

import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from changecal.sdk import ChangeCal

from .controller import DEFAULT_CONTROLLER, PAPER_CONTROLLER, ExecutionRecord, MappingNames
from .results import clean, executions_until_recovery, seed_stat, window_rate
from .runs import Configuration, Progress, command_line, run_one, service_for
from .scenarios import zoo_scenario
from .zoo import ZOO, zoo_names

__all__ = ["ZOO_CONFIGS", "ORACLE_OF", "zoo_run_metrics", "summarise_zoo", "format_zoo_table",
           "zoo_targets", "run_zoo", "zoo_main", "ZooRun", "drift_episode_counts"]

ZOO_CONFIGS: dict[str, Configuration] = {c.name: c for c in (
    Configuration("paper", "paper-faithful", PAPER_CONTROLLER),
    Configuration("ours-1", "ours, 1 reading", replace(DEFAULT_CONTROLLER, readings=1)),
    Configuration("ours-9", "ours, 9 readings", replace(DEFAULT_CONTROLLER, readings=9)),
    Configuration("oracle-1", "oracle, 1 reading", PAPER_CONTROLLER, oracle=True),
    Configuration("oracle-9", "oracle, 9 readings", replace(DEFAULT_CONTROLLER, readings=9),
                  oracle=True),
)}
#: the oracle with the same readings as each learning configuration
ORACLE_OF = {"paper": "oracle-1", "ours-1": "oracle-1", "ours-9": "oracle-9"}
LEARNERS = ("paper", "ours-1", "ours-9")
SHARE_TARGET = 0.98
REACH_FRACTION = 0.95
REACH_WINDOW = 20
REACH_TARGET = 20
STEADY_FROM = 50  # executions 51-100 (0-based slice start)


@dataclass
class ZooRun:
    sensor: str
    config: str
    seed: int
    grasp: list[bool]
    aligned: list[bool]
    searched: list[bool]
    x_error: list[float]
    errors: int
    wall_s: float
    #: drift episodes the service opened on the run's Distance / Rotation mapping (None: the
    #: oracle, which talks to no service)
    drift_distance: int | None = None
    drift_rotation: int | None = None

    @classmethod
    def of(cls, sensor: str, config: str, seed: int, records: list[ExecutionRecord],
           wall_s: float, drift: tuple[int, int] | None = None) -> ZooRun:
        d, r_ = drift if drift is not None else (None, None)
        return cls(sensor, config, seed, [bool(r.grasp_without_search) for r in records],
                   [bool(r.aligned_in_one_motion) for r in records],
                   [r.probes > 0 for r in records],
                   [float(r.estimate_error) for r in records],
                   sum(bool(r.errors) for r in records), wall_s, d, r_)


# ----------------------------------------------------------------------------- metrics


def steady_rate(grasp: np.ndarray | list[bool]) -> float:
    """Grasps without search over executions 51-100 (the second half if fewer than 100)."""
    n = len(grasp)
    return window_rate(grasp, STEADY_FROM if n >= 2 * STEADY_FROM else n // 2, 50)


def reach_execution(grasp: np.ndarray | list[bool], threshold: float,
                    window: int = REACH_WINDOW) -> int | None:
    """The first execution ``k`` (1-based) such that executions ``k … k+window-1`` succeed at a
    rate >= ``threshold``; None if no full window does (the drift experiment's recovery
    from the first execution, 1-based)."""
    k = executions_until_recovery(grasp, 0, threshold, window)
    return None if k is None else k + 1


def zoo_run_metrics(run: ZooRun, oracle: ZooRun | None) -> dict[str, Any]:
    """The metrics of one run; ``oracle``: the paired oracle run (same sensor, seed, readings)."""
    g = np.asarray(run.grasp, dtype=bool)
    a = np.asarray(run.aligned, dtype=bool)
    steady = steady_rate(g)
    o_steady = steady_rate(oracle.grasp) if oracle is not None else math.nan
    share = steady / o_steady if o_steady and math.isfinite(o_steady) else math.nan
    reach = reach_execution(g, REACH_FRACTION * o_steady) if oracle is not None else None
    err = np.asarray(run.x_error, dtype=float)
    return {
        "steady": steady,
        "share": share,
        "reach": reach,
        "searches20": int(np.sum(run.searched[:20])),
        "aligned20": float(a[-20:].mean()) if len(a) else math.nan,
        "grasp_overall": float(g.mean()) if len(g) else math.nan,
        "x_error_rms_steady": float(np.sqrt(np.nanmean(err[STEADY_FROM:] ** 2)))
        if len(err) > STEADY_FROM and np.any(np.isfinite(err[STEADY_FROM:])) else math.nan,
        "errors": run.errors,
        **drift_alarm_metrics(run),
    }


def drift_alarm_metrics(run: ZooRun) -> dict[str, float]:
    """Drift episodes opened on the run's mappings (NaN for a run without a service)."""
    d, r = run.drift_distance, run.drift_rotation
    if d is None or r is None:
        return {"drift_alarms": math.nan, "drift_alarms_distance": math.nan,
                "drift_alarms_rotation": math.nan}
    return {"drift_alarms": float(d + r), "drift_alarms_distance": float(d),
            "drift_alarms_rotation": float(r)}


def total(st: dict[str, Any]) -> float:
    """The sum over seeds of a count metric (its NaN seeds left out)."""
    return float(np.nansum(np.asarray(st["values"], dtype=float)))


def summarise_zoo(runs: list[ZooRun], n: int) -> dict[str, dict[str, dict[str, Any]]]:
    """``summary[sensor][config][metric]`` = median/min/max over seeds (paired with the oracle)."""
    by = {(r.sensor, r.config, r.seed): r for r in runs}
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for sensor in dict.fromkeys(r.sensor for r in runs):
        out[sensor] = {}
        for cfg in dict.fromkeys(r.config for r in runs if r.sensor == sensor):
            ms = []
            for r in (x for x in runs if x.sensor == sensor and x.config == cfg):
                oracle = by.get((sensor, ORACLE_OF.get(cfg, cfg), r.seed))
                ms.append(zoo_run_metrics(r, oracle))
            out[sensor][cfg] = {k: seed_stat([m[k] for m in ms], n) for k in ms[0]}
            out[sensor][cfg]["seeds"] = len(ms)
    return out


def zoo_targets(summary: dict[str, dict[str, dict[str, Any]]]) -> list[tuple[str, bool, str]]:
    """The Done-when check of issue 10, per sensor: (text, ok, numbers)."""
    out = []
    for sensor, s in summary.items():
        for cfg in ("ours-1", "ours-9"):
            if cfg not in s:
                continue
            share = s[cfg]["share"]["median"]
            out.append((f"{sensor} {cfg}: steady rate >= {SHARE_TARGET} x oracle",
                        bool(share >= SHARE_TARGET), f"{share:.3f}"))
            reach = s[cfg]["reach"]["median"]
            out.append((f"{sensor} {cfg}: 20-window at {REACH_FRACTION} x oracle from execution "
                        f"<= {REACH_TARGET}", bool(reach <= REACH_TARGET), f"{reach:.0f}"))
            if "paper" in s:
                mine, paper = s[cfg]["searches20"]["median"], s["paper"]["searches20"]["median"]
                out.append((f"{sensor} {cfg}: searches in the first 20 <= half the paper's",
                            bool(mine <= 0.5 * paper), f"{mine:.1f} vs paper {paper:.1f}"))
            dist, rot = (total(s[cfg][k]) for k in ("drift_alarms_distance",
                                                     "drift_alarms_rotation"))
            out.append((f"{sensor} {cfg}: 0 drift alarms (no drift; total over "
                        f"{s[cfg]['seeds']} seeds)", dist + rot == 0,
                        f"{dist + rot:.0f} (Distance {dist:.0f}, Rotation {rot:.0f})"))
    return out


# ----------------------------------------------------------------------------- printing


def _cell(st: dict[str, Any], kind: str, n: int) -> str:
    if kind == "count":  # drift alarms: median [min–max] and the total over seeds
        return f"{_cell(st, 'int', n)} Σ{total(st):.0f}" if np.isfinite(st["median"]) else "–"
    def f(v: float) -> str:
        if not math.isfinite(v):
            return "–"
        if kind == "rate":
            return f"{v:.2f}"
        if kind == "int":
            return f">{n}" if v > n else f"{v:.0f}"
        return f"{v:.1f}"
    return f"{f(st['median'])} [{f(st['min'])}–{f(st['max'])}]"


BLOCKS = (
    ("steady", "grasps without search, executions 51-100", "rate",
     ("paper", "ours-1", "ours-9", "oracle-1", "oracle-9")),
    ("share", "steady-state rate as a share of the oracle (same readings, paired)", "rate",
     LEARNERS),
    ("reach", f"first execution of a {REACH_WINDOW}-window at >= {REACH_FRACTION} x oracle",
     "int", LEARNERS),
    ("searches20", "searches in the first 20 executions", "f1",
     ("paper", "ours-1", "ours-9", "oracle-1", "oracle-9")),
    ("aligned20", "rotation aligned in one motion, last 20", "rate",
     ("paper", "ours-1", "ours-9", "oracle-1", "oracle-9")),
    ("drift_alarms", "drift alarms where nothing drifts: episodes opened, Distance + Rotation",
     "count", LEARNERS),
)


def format_zoo_table(summary: dict[str, dict[str, dict[str, Any]]], n: int) -> str:
    lines: list[str] = []
    sensors = list(summary)
    for key, title, kind, cfgs in BLOCKS:
        cfgs = [c for c in cfgs if any(c in summary[s] for s in sensors)]
        if not cfgs:
            continue
        rows = [["sensor", *cfgs]]
        for s in sensors:
            rows.append([s, *(_cell(summary[s][c][key], kind, n) if c in summary[s] else "–"
                              for c in cfgs)])
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines.append(f"{title} (median [min–max] over seeds)")
        for i, r in enumerate(rows):
            lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
            if i == 0:
                lines.append("  ".join("-" * w for w in widths))
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def write_zoo_figure(summary: dict[str, dict[str, dict[str, Any]]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sensors = list(summary)
    fig, ax = plt.subplots(figsize=(max(7.0, 1.0 * len(sensors) + 2), 4.2))
    width = 0.26
    colours = {"paper": "#9e9e9e", "ours-1": "#64b5f6", "ours-9": "#1565c0"}
    x = np.arange(len(sensors))
    for i, cfg in enumerate(LEARNERS):
        med = np.array([summary[s].get(cfg, {}).get("share", {}).get("median", math.nan)
                        for s in sensors], dtype=float)
        lo = np.array([summary[s].get(cfg, {}).get("share", {}).get("min", math.nan)
                       for s in sensors], dtype=float)
        hi = np.array([summary[s].get(cfg, {}).get("share", {}).get("max", math.nan)
                       for s in sensors], dtype=float)
        yerr = np.vstack([np.clip(med - lo, 0, None), np.clip(hi - med, 0, None)])
        ax.bar(x + (i - 1) * width, med, width, yerr=yerr, capsize=2, label=cfg,
               color=colours[cfg], error_kw={"lw": 0.8})
    ax.axhline(SHARE_TARGET, color="#c62828", lw=1, ls="--", label=f"{SHARE_TARGET} x oracle")
    ax.set_xticks(x, sensors, rotation=30, ha="right")
    ax.set_ylabel("steady-state grasp rate / oracle's")
    ax.set_ylim(0.0, 1.25)
    ax.set_title("Grasps without search, executions 51-100, as a share of the oracle "
                 "(median, min-max over seeds)", fontsize=9)
    ax.legend(fontsize=8, ncol=4, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- running


def drift_episode_counts(url: str, names: MappingNames) -> tuple[int, int]:
    """The drift episodes the service opened on a run's Distance and Rotation mappings."""
    with ChangeCal(url, timeout=30.0) as cc:
        return len(cc.drift_episodes(names.distance)), len(cc.drift_episodes(names.rotation))


def run_zoo(*, sensors: list[str], configs: list[str], seeds: list[int], n: int,
            url: str | None, jobs: int = 3, quiet: bool = False, run_tag: str = "",
            scenario_kw: dict[str, Any] | None = None) -> list[ZooRun]:
    """Every sensor × configuration × seed, ``n`` executions each (threads, one service)."""
    kw = scenario_kw or {}
    scenarios = {s: zoo_scenario(s, **kw) for s in sensors}
    items = [(s, c, seed) for seed in seeds for s in sensors for c in configs]
    bar = None if quiet else Progress(len(items) * n)

    def work(item: tuple[str, str, int]) -> ZooRun:
        sensor, cfg, seed = item
        label = f"{sensor} {cfg} s{seed}"
        r = run_one(ZOO_CONFIGS[cfg], seed, n=n, url=url, scenario=scenarios[sensor],
                    run_tag=run_tag, checkpoints=(),
                    progress=(lambda _r: bar.step(label)) if bar else None)
        drift = (drift_episode_counts(url, r.mapping_names)
                 if url is not None and r.mapping_names is not None else None)
        return ZooRun.of(sensor, cfg, seed, r.records, r.wall_s, drift)

    # service-bound runs first, so the quick oracle runs fill the gaps at the end
    items.sort(key=lambda it: ZOO_CONFIGS[it[1]].oracle)
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        return list(pool.map(work, items))


def zoo_main(args: Any) -> int:
    """Entry from :func:`sim.experiment.main` (``--zoo``)."""
    sensors = ([s.strip() for s in args.sensors.split(",") if s.strip()]
               if getattr(args, "sensors", None) else zoo_names())
    unknown = [s for s in sensors if s not in ZOO]
    if unknown:
        raise SystemExit(f"unknown zoo sensor(s): {', '.join(unknown)}; "
                         f"choose from {', '.join(ZOO)}")
    configs = list(ZOO_CONFIGS)
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    n = args.executions
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    variation = {"tolerance_mm": args.tolerance, "noise": args.noise_factor,
                 "at": args.reference_at}
    for flag, value, below_one in (("--tolerance", args.tolerance, False),
                                   ("--noise-factor", args.noise_factor, False),
                                   ("--reference-at", args.reference_at, True)):
        if not (math.isfinite(value) and value > 0 and (value < 1 or not below_one)):
            raise SystemExit(f"{flag} must be positive{' and below 1' if below_one else ''}, "
                             f"got {value:g}")
    with service_for(args.url, out) as (url, tag):
        runs = run_zoo(sensors=sensors, configs=configs, seeds=seeds, n=n, url=url,
                       jobs=args.jobs, quiet=args.quiet, run_tag=tag, scenario_kw=variation)
    wall = time.perf_counter() - t0
    summary = summarise_zoo(runs, n)
    table = format_zoo_table(summary, n)
    command = getattr(args, "command", None) or command_line(None)
    head = (f"$ {command}\n"
            f"Zoo: {len(sensors)} sensors x {len(configs)} configurations x {len(seeds)} seeds "
            f"x {n} executions, {wall:.0f} s wall time ({args.jobs} threads); cell: grasp "
            f"tolerance {variation['tolerance_mm']:g} mm, noise x {variation['noise']:g}, "
            f"reference at {variation['at']:g} of the span\n")
    print("\n" + head)
    print(table)
    checks = zoo_targets(summary)
    lines = ["Done when (issue 10), medians over seeds:"]
    lines += [f"  {'PASS' if ok else 'FAIL'}  {text}: {nums}" for text, ok, nums in checks]
    passed = sum(ok for _, ok, _ in checks)
    lines.append(f"  {passed}/{len(checks)} checks pass")
    print("\n".join(lines))
    fig = write_zoo_figure(summary, out / "zoo_share.png")
    (out / "zoo-table.txt").write_text(head + "\n" + table + "\n" + "\n".join(lines) + "\n")
    doc = {
        "args": {"command": command, "n": n, "seeds": seeds, "sensors": sensors,
                 "variation": variation,
                 "configs": configs, "jobs": args.jobs, "wall_s": wall},
        "sensors": {s: {"title": ZOO[s].title, "source": ZOO[s].source} for s in sensors},
        "summary": summary,
        # drift alarms where nothing drifts: per sensor and configuration, totals over seeds
        "drift_alarms": {s: {c: {k: total(v[f"drift_alarms_{k}"])
                                 for k in ("distance", "rotation")}
                             for c, v in cs.items() if c in LEARNERS}
                         for s, cs in summary.items()},
        "targets": [{"target": t, "met": ok, "numbers": v} for t, ok, v in checks],
        "runs": [asdict(r) for r in runs],
    }
    (out / "zoo-results.json").write_text(json.dumps(clean(doc), indent=1, allow_nan=False))
    print(f"\nWrote {out / 'zoo-table.txt'}, {out / 'zoo-results.json'}, {fig} "
          f"({wall:.0f} s)")
    return 0
