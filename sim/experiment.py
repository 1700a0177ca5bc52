"""The paper's experiment (§5), measured: ``python -m sim.experiment --help``.

N executions of ``pickupRod()`` (default 100) for several seeds, for configurations side by
side, against a ChangeCal service that this module starts as a subprocess on a random
loopback port with a fresh SQLite database in a temporary directory (or one given by
``--url``). Every configuration and seed gets its own pair of mappings
(``Distance/<config>/s<seed>``, ``Rotation/<config>/s<seed>``). The same seed gives the same
rods to every configuration (paired comparison).

Configurations (``--configs``, see :data:`sim.runs.CONFIGS`, which runs them for every
experiment):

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

This module is the command line of every experiment: ``--zoo`` and ``--drift`` dispatch to
:mod:`sim.zoo_experiment` and :mod:`sim.drift_experiment`, imported only then; those and this
module share :mod:`sim.runs` (configurations, one run, the service, progress) and
:mod:`sim.results` (statistics over seeds, JSON) and import neither this module nor each
other.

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
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from .controller import ExecutionRecord
from .results import clean, json_default, seed_stat
from .runs import (
    CONFIGS,
    DEFAULT_CONFIGS,
    Configuration,
    Progress,
    RunResult,
    command_line,
    run_one,
    service_for,
    start_service,
)
from .scenarios import get_scenario, scenario_names

# Configuration, CONFIGS, RunResult, run_one, start_service, service_for, command_line:
# sim.runs's, named here too for the callers of old
__all__ = ["Configuration", "CONFIGS", "RunResult", "run_one", "metrics", "summarise",
           "run_experiment", "start_service", "service_for", "command_line", "main"]

#: The paper's reported figures (§5): grasps without search overall and in the last 20,
#: rotation aligned with one motion in the last 20 (14 of 20; the text says 75 %).
PAPER_REPORTED = {"grasp_overall": 0.80, "grasp_last20": 1.00, "aligned_last20": 0.70}


# ----------------------------------------------------------------------------- metrics


def first_streak(success: np.ndarray, length: int = 20) -> int | None:
    """The first execution (1-based) from which ``length`` in a row succeed; None if never."""
    run = 0
    for i, ok in enumerate(success):
        run = run + 1 if ok else 0
        if run >= length:
            return i - length + 2
    return None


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
    # the 1-D program's scenarios (rod-2d's 2-D alignment is measured by bench/nd_offline.py)
    p.add_argument("--scenario", default="paper",
                   choices=[n for n in scenario_names() if get_scenario(n).alignment == "1d"])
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
