"""Figures like the paper's 5–9, from the experiment's runs (matplotlib, Agg backend).

- ``fig5-7_functions.png``: the estimated change functions (Distance, Rotation) after 0, 10 and
  100 executions against the true one, for the paper-faithful configuration and ours, with
  the knots each estimate is built from (one seed).
- ``fig8_distance_success.png``, ``fig9_rotation_success.png``: per configuration, success
  per execution (red dots, one seed), the running overall rate (green) and the rate over
  the last 20 (blue); the blue band is the last-20 rate's range over all seeds.
- ``comparison.png``: the last-20 rates' medians over seeds, configurations together.

:func:`write_figures` returns the data of every figure (also written into results.json).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .cell import Cell  # noqa: E402
from .results import ROLL, rolling_rate, running_rates  # noqa: E402
from .runs import CONFIGS  # noqa: E402
from .scenarios import get_scenario  # noqa: E402

COLORS = {"paper": "tab:orange", "ours": "tab:blue", "oracle": "tab:green",
          "oracle-1": "tab:olive"}


def _label(name: str) -> str:
    return CONFIGS[name].label if name in CONFIGS else name


def functions_figure(runs: list[Any], out: Path, *, scenario: str, seed: int) -> dict[str, Any]:
    sc = get_scenario(scenario)
    cell = Cell(sc.cell, seed=seed)
    chosen = [r for r in runs if r.seed == seed and r.functions]
    if not chosen:
        return {}
    checkpoints = sorted({int(k) for r in chosen for k in r.functions}, key=int)
    fig, axes = plt.subplots(2, len(checkpoints), figsize=(4.6 * len(checkpoints), 7.6),
                             squeeze=False)
    data: dict[str, Any] = {"seed": seed, "checkpoints": checkpoints, "panels": []}
    x_lo, x_hi = sc.cell.x_range
    y_lo, y_hi = sc.cell.yaw_range
    for col, k in enumerate(checkpoints):
        t = 0.0
        for r in chosen:
            if k > 0 and len(r.records) >= k:
                t = r.records[k - 1].t_end
                break
        for row, (key, lo, hi, unit, truth) in enumerate((
                ("distance", x_lo, x_hi, "mm", cell.true_distance_function),
                ("rotation", y_lo, y_hi, "°", cell.true_rotation_function))):
            ax = axes[row][col]
            xs = np.linspace(lo, hi, 97)
            true_s = truth(xs, t)
            ax.plot(xs, true_s, color="black", lw=2.2, label="true $f_{real}$")
            panel = {"mapping": key, "executions": k, "true": {"x": xs.tolist(), "s": true_s.tolist()},
                     "estimates": {}}
            for r in chosen:
                fn = r.functions.get(str(k), {}).get(key)
                if not fn:
                    continue
                color = COLORS.get(r.config, None)
                ax.plot(fn["x"], fn["s"], color=color, lw=1.6,
                        label=f"{_label(r.config)} ({fn['tuples_used']} tuples)")
                kx, ks = np.array(fn["knots_x"]), np.array(fn["knots_s"])
                keep = (kx >= lo) & (kx <= hi)
                ax.plot(kx[keep], ks[keep], "o", ms=3, color=color, alpha=0.6)
                panel["estimates"][r.config] = fn
            data["panels"].append(panel)
            pad = 0.15 * (np.nanmax(true_s) - np.nanmin(true_s))
            ax.set_ylim(np.nanmin(true_s) - pad, np.nanmax(true_s) + pad)
            ax.set_xlim(lo, hi)
            ax.axhline(0, color="0.8", lw=0.8)
            ax.axvline(0, color="0.8", lw=0.8)
            name = "Distance (translation x)" if key == "distance" else "Rotation (about z)"
            ax.set_title(f"{name}, after {k} executions", fontsize=10)
            ax.set_xlabel(f"x [{unit}]")
            ax.set_ylabel("s [counts]" if key == "distance" else "s = s1 - s2 [counts]")
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"Estimated change functions vs the true one (paper Figs. 5–7), "
                 f"scenario '{scenario}', seed {seed}", fontsize=11)
    fig.tight_layout()
    fig.savefig(out / "fig5-7_functions.png", dpi=110)
    plt.close(fig)
    return data


def success_figure(runs: list[Any], out: Path, *, key: str, seed: int, n: int,
                   filename: str, title: str) -> dict[str, Any]:
    configs = list(dict.fromkeys(r.config for r in runs))
    fig, axes = plt.subplots(len(configs), 1, figsize=(9.5, 2.3 * len(configs) + 0.6),
                             squeeze=False, sharex=True)
    data: dict[str, Any] = {"seed": seed, "series": {}}
    for ax, cfg in zip(axes[:, 0], configs, strict=True):
        mine = [r for r in runs if r.config == cfg]
        succ = np.array([[getattr(rec, key) for rec in r.records] for r in mine], dtype=float)
        lasts = np.array([running_rates(s)[1] for s in succ])
        shown = next((r for r in mine if r.seed == seed), mine[0])
        s = np.array([getattr(rec, key) for rec in shown.records], dtype=float)
        overall, last = running_rates(s)
        ex = np.arange(1, len(s) + 1)
        ax.fill_between(ex, lasts.min(axis=0), lasts.max(axis=0), color="tab:blue", alpha=0.12,
                        lw=0, label=f"last 20, range over {len(mine)} seeds")
        ax.plot(ex, np.median(lasts, axis=0), color="tab:blue", lw=1, ls="--",
                label="last 20, median over seeds")
        ax.plot(ex, s, "o", color="tab:red", ms=3, label=f"success (seed {shown.seed})")
        ax.plot(ex, overall, color="tab:green", lw=1.8, label="overall")
        ax.plot(ex, last, color="tab:blue", lw=1.8, label="last 20")
        ax.set_ylim(-0.08, 1.08)
        ax.set_xlim(0, n + 1)
        ax.set_ylabel("rate")
        ax.set_title(f"{_label(cfg)}: overall {overall[-1]:.0%}, last 20 {last[-1]:.0%} "
                     f"(seed {shown.seed})", fontsize=9)
        ax.grid(alpha=0.3)
        data["series"][cfg] = {"success": s.tolist(), "overall": overall.tolist(),
                               "last20": last.tolist(),
                               "last20_median": np.median(lasts, axis=0).tolist(),
                               "last20_min": lasts.min(axis=0).tolist(),
                               "last20_max": lasts.max(axis=0).tolist()}
    handles, labels = axes[0, 0].get_legend_handles_labels()
    axes[-1, 0].set_xlabel("execution")
    fig.suptitle(title, fontsize=11, y=0.995)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.legend(handles, labels, loc="upper center", ncol=5, fontsize=7.5, frameon=False,
               bbox_to_anchor=(0.5, 0.975))
    fig.savefig(out / filename, dpi=110)
    plt.close(fig)
    return data


def comparison_figure(runs: list[Any], out: Path, *, n: int) -> dict[str, Any]:
    configs = list(dict.fromkeys(r.config for r in runs))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    data: dict[str, Any] = {}
    for ax, (key, title) in zip(axes, (("grasp_without_search", "grasp without search"),
                                       ("aligned_in_one_motion", "rotation aligned in one motion")),
                                strict=True):
        data[key] = {}
        for cfg in configs:
            mine = [r for r in runs if r.config == cfg]
            lasts = np.array([running_rates(np.array([getattr(x, key) for x in r.records], float))[1]
                              for r in mine])
            med = np.median(lasts, axis=0)
            ex = np.arange(1, lasts.shape[1] + 1)
            ax.plot(ex, med, lw=1.8, color=COLORS.get(cfg), label=_label(cfg))
            data[key][cfg] = med.tolist()
        ax.set_title(f"{title}: last-20 rate, median over seeds", fontsize=10)
        ax.set_xlabel("execution")
        ax.set_ylim(0, 1.05)
        ax.set_xlim(0, n + 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "comparison.png", dpi=110)
    plt.close(fig)
    return data


def write_figures(runs: list[Any], summary: dict[str, Any], out: Path, *, scenario: str,
                  seed: int, n: int) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    figs: dict[str, Any] = {"files": []}
    f = functions_figure(runs, out, scenario=scenario, seed=seed)
    if f:
        figs["fig5-7_functions"] = f
        figs["files"].append("fig5-7_functions.png")
    figs["fig8_distance_success"] = success_figure(
        runs, out, key="grasp_without_search", seed=seed, n=n,
        filename="fig8_distance_success.png",
        title=f"Grasp without search, per execution (paper Fig. 8), scenario '{scenario}'")
    figs["fig9_rotation_success"] = success_figure(
        runs, out, key="aligned_in_one_motion", seed=seed, n=n,
        filename="fig9_rotation_success.png",
        title=f"Rotation aligned with one motion, per execution (paper Fig. 9), scenario '{scenario}'")
    figs["comparison"] = comparison_figure(runs, out, n=n)
    figs["files"] += ["fig8_distance_success.png", "fig9_rotation_success.png", "comparison.png"]
    return figs


# ----------------------------------------------------------------------------- drift

DRIFT_COLORS = {"paper": "tab:orange", "ours-nopolicy": "tab:purple", "ours": "tab:blue",
                "oracle": "tab:green"}


def _s_ref_at(refs: list[dict[str, Any]], at: str) -> float:
    """The reference's s_ref as it stood at ``at`` (the last one recorded at or before it)."""
    from datetime import datetime

    t = datetime.fromisoformat(at).timestamp()
    chosen = refs[0]["s_ref"]
    for r in sorted(refs, key=lambda r: r["recorded_at"]):
        if datetime.fromisoformat(r["recorded_at"]).timestamp() <= t + 1e-6:
            chosen = r["s_ref"]
    return float(chosen)


def drift_function_figure(runs: list[Any], out: Path, *, scenario: str, seed: int,
                          configs: tuple[str, ...] = ("paper", "ours")) -> dict[str, Any]:
    """The Distance change function before the drift, two executions into it (stale) and at
    the end of the run, against the true curves; in raw counts relative to the reference
    recorded at setup, so that a re-referenced estimate (s_ref moved) shows where it stands."""
    chosen = {r.config: r for r in runs if r.scenario == scenario and r.seed == seed
              and r.config in configs and r.service.get("functions")}
    if not chosen:
        return {}
    sc = get_scenario(scenario)
    cell = Cell(sc.cell, seed=seed)
    x_lo, x_hi = sc.cell.x_range
    xs = np.linspace(x_lo, x_hi, 97)
    origin = float(cell.true_distance_raw(np.asarray(0.0), 0.0))
    moments = (("before", "before the drift"), ("after", "just after it (2 executions in)"),
               ("end", "at the end of the run"))
    fig, axes = plt.subplots(2, 3, figsize=(14.5, 8.2), squeeze=False,
                             gridspec_kw={"height_ratios": (3, 2)})
    data: dict[str, Any] = {"scenario": scenario, "seed": seed, "panels": []}
    tol = sc.cell.grasp_tolerance_mm
    for col, (key, title) in enumerate(moments):
        ax, ax_err = axes[0][col], axes[1][col]
        panel: dict[str, Any] = {"moment": key, "estimates": {}}
        t_true = None
        for cfg, r in chosen.items():
            fn = r.service["functions"].get(key)
            if not fn:
                continue
            t_true = fn["t"] if t_true is None else t_true
            refs = r.service["distance"]["references"]
            shift = _s_ref_at(refs, fn["at"]) - refs[0]["s_ref"] if refs else 0.0
            s = np.asarray(fn["s"], float) + shift
            color = DRIFT_COLORS.get(cfg)
            ax.plot(fn["x"], s, color=color, lw=1.6,
                    label=f"{_label(cfg)} after execution {fn['execution']} "
                          f"({fn['tuples_used']} tuples, s_ref {shift:+.1f})")
            kx, ks = np.asarray(fn["knots_x"], float), np.asarray(fn["knots_s"], float) + shift
            keep = (kx >= x_lo) & (kx <= x_hi)
            ax.plot(kx[keep], ks[keep], "o", ms=2.5, color=color, alpha=0.5)
            # where this estimate sends the robot for a rod at x, against the truth of then
            fx = np.asarray(fn["x"], float)
            order = np.argsort(s)
            t_fn = min(fn["t"], r.t_begin - 1e-3) if key == "before" else fn["t"]
            true_s = cell.true_distance_raw(xs, t_fn) - origin
            err = np.interp(true_s, s[order], fx[order]) - xs
            ax_err.plot(xs, err, color=color, lw=1.6, label=_label(cfg))
            panel["estimates"][cfg] = {**fn, "s_ref_shift": shift, "x_error": err.tolist()}
        before_t = max(0.0, chosen[next(iter(chosen))].t_begin - 1.0)
        true_before = cell.true_distance_raw(xs, before_t) - origin
        ax.plot(xs, true_before, color="black", lw=2.0, ls="--" if key != "before" else "-",
                label="true, before the drift")
        panel["true_before"] = {"x": xs.tolist(), "s": true_before.tolist()}
        if key != "before" and t_true is not None:
            true_now = cell.true_distance_raw(xs, t_true) - origin
            ax.plot(xs, true_now, color="black", lw=2.2, label=f"true at t = {t_true:.0f} s")
            panel["true_now"] = {"x": xs.tolist(), "s": true_now.tolist(), "t": t_true}
        ax.axhline(0, color="0.8", lw=0.8)
        ax.axvline(0, color="0.8", lw=0.8)
        ax.set_xlim(x_lo, x_hi)
        ax.set_title(f"Distance, {title}", fontsize=10)
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("s_raw − s_ref(setup) [counts]")
        ax.legend(fontsize=6.5, loc="upper right")
        ax.grid(alpha=0.25)
        ax_err.axhspan(-tol, tol, color="tab:green", alpha=0.1, lw=0,
                       label=f"grasp holds (±{tol:g} mm)")
        ax_err.axhline(0, color="0.6", lw=0.8)
        ax_err.set_xlim(x_lo, x_hi)
        ax_err.set_ylim(-40, 40)
        ax_err.set_xlabel("true x [mm]")
        ax_err.set_ylabel("x_est − x [mm]")
        ax_err.set_title("position error of that estimate (truth of the same time)", fontsize=9)
        ax_err.legend(fontsize=6.5, loc="lower left")
        ax_err.grid(alpha=0.25)
        data["panels"].append(panel)
    fig.suptitle(f"Scenario '{scenario}', seed {seed}: the Distance change function before and "
                 f"after the drift (estimates shifted by their s_ref changes)", fontsize=11)
    fig.tight_layout()
    name = f"drift_functions_{scenario}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    data["file"] = name
    return data


def drift_rate_figure(runs: list[Any], out: Path, *, scenarios: list[str],
                      before: int = 30, after: int = 40) -> dict[str, Any]:
    """Rolling grasp rate (last 10) against executions since the drift began (0, marked),
    median over seeds with the range of paper and ours shaded, per scenario."""
    fig, axes = plt.subplots(len(scenarios), 1, figsize=(10, 2.7 * len(scenarios) + 0.5),
                             squeeze=False, sharex=True)
    data: dict[str, Any] = {}
    rel = np.arange(-before, after)
    for ax, sc in zip(axes[:, 0], scenarios, strict=True):
        data[sc] = {}
        for cfg in ("oracle", "ours-nopolicy", "paper", "ours"):
            mine = [r for r in runs if r.scenario == sc and r.config == cfg and r.begin is not None]
            if not mine:
                continue
            rows = []
            for r in mine:
                rr = rolling_rate([x.grasp_without_search for x in r.records], ROLL)
                idx = r.begin + rel
                row = np.full(len(rel), np.nan)
                ok = (idx >= 0) & (idx < len(rr))
                row[ok] = rr[idx[ok]]
                rows.append(row)
            arr = np.array(rows)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: no data
                med = np.nanmedian(arr, axis=0)
                lo, hi = np.nanmin(arr, axis=0), np.nanmax(arr, axis=0)
            color = DRIFT_COLORS.get(cfg)
            thin = cfg in ("oracle", "ours-nopolicy")
            if not thin:
                ax.fill_between(rel + 1, lo, hi, color=color, alpha=0.12, lw=0)
            ax.plot(rel + 1, med, color=color, lw=1.0 if thin else 1.9,
                    ls="--" if thin else "-", label=f"{_label(cfg)} (median of {len(mine)})")
            data[sc][cfg] = {"median": med.tolist(), "min": lo.tolist(), "max": hi.tolist()}
        ax.axvline(1, color="tab:red", lw=1.2, ls=":")
        ax.text(1.5, 0.05, "drift begins" if sc != "paper" else "control (no drift)",
                color="tab:red", fontsize=8)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(f"rate, last {ROLL}")
        ax.set_title(f"scenario '{sc}'", fontsize=10)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("execution, counted from the first one after the drift began (1)")
    fig.suptitle("Grasp without search: rolling rate around the drift (median over seeds; "
                 "shaded: range)", fontsize=11, y=0.995)
    fig.tight_layout(rect=(0, 0, 1, 0.965))
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=4, fontsize=7.5, frameon=False,
               bbox_to_anchor=(0.5, 0.98))
    fig.savefig(out / "drift_rates.png", dpi=110)
    plt.close(fig)
    data["file"] = "drift_rates.png"
    return data


def write_drift_figures(runs: list[Any], summary: dict[str, Any], out: Path, *,
                        seed: int) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    figs: dict[str, Any] = {"files": []}
    scenarios = list(summary)
    for sc in scenarios:
        if sc == "paper":
            continue
        f = drift_function_figure(runs, out, scenario=sc, seed=seed)
        if f:
            figs[f"functions_{sc}"] = f
            figs["files"].append(f["file"])
    figs["rates"] = drift_rate_figure(runs, out, scenarios=scenarios)
    figs["files"].append("drift_rates.png")
    return figs
