"""The Distance task (Case 1) on the method core alone, no service: fast figures for the
estimator on many sensor curves, seeds and reading counts.

The sensors are the zoo's (:mod:`sim.zoo`: the same curves, linkage, ADC and noise as the
simulated cell, read through :func:`sim.gp2d12.noisy_counts`, one independent measuring cycle
per reading; the backlash of ``pot-backlash`` is left out: no state here). Each execution: a
part at ``x ~ U(lo, hi)``; ``m`` readings combined as the service combines them
(:func:`changecal.method.readings.combine`); ``s`` relative to a reference recorded from 16
readings at x = 0; the estimate ``x_est = f_est⁻¹(s)`` clamped to the range; a grasp holds when
``|x - x_est| <= tolerance``; otherwise a search finds the part (the centre of the probes,
``search_step`` apart, that hold) and teaches an exact tuple. A right guess teaches
``(x_est, s)``: for ``ours`` interval-censored (±tolerance), for ``paper`` as a point. The
oracle inverts the true curve (:func:`sim.gp2d12.distance_from_counts`) from the same combined
readings.

``--methods ours,measured``: ``measured`` is ours with the grasp offset measured at the
reference after a right guess (see :func:`run`), the figure of what a controller that can
measure it gains.

``python bench/case1_offline.py [--seeds 20] [--readings 1,9] [--kinds auto] [--sensors a,b]``:
the steady-state rate (executions 51-100) per sensor as a share of the oracle's, and the
*expected* share of the function learned after 50 and 100 executions (:func:`expected_share`:
the learned function against the oracle on a grid of parts × fresh readings), which compares
two variants with far less sampling noise than 50 grasps do; and the drift alarms the
service's monitor (:mod:`changecal.method.drift`, on each learned tuple's residual against the
function before it) raises in these runs, where nothing drifts (the paper's controller is
monitored too, its right guesses then count as exact).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(_ROOT / "backend"), str(_ROOT)]
from changecal.method import drift, estimate, fit, offset_at_reference, smooth  # noqa: E402
from changecal.method.readings import combine, combined_sigma_factor  # noqa: E402
from sim.gp2d12 import SensorConfig, distance_from_counts, noisy_counts  # noqa: E402
from sim.zoo import zoo_names, zoo_sensor  # noqa: E402

D_REF = 450.0  # the cell's reference distance (x = 0), as in sim.zoo


def sigma_counts(cfg: SensorConfig) -> float:
    """The standard deviation of one reading in counts (cycle and ADC noise)."""
    return math.hypot(cfg.cycle_noise_v / cfg.lsb_v, cfg.adc_noise_lsb)


def _read(cfg: SensorConfig, x: float, m: int, rng: np.random.Generator) -> float:
    return combine(noisy_counts(np.full(m, D_REF + x), cfg, rng))


def expected_share(fn, c: SensorConfig, m: int, s_ref: float, seed: int, *,  # noqa: ANN001
                   tol: float = 10.0, lo: float = -240.0, hi: float = 240.0) -> float:
    """The learned function's expected success (parts on a grid over the range × 25 draws of
    the readings each) as a share of the oracle's on the same draws: a figure of the function
    alone, without the sampling noise of the 50 outcomes of the steady-state window."""
    rng = np.random.default_rng(10_000 + seed)
    x = np.repeat(np.linspace(lo, hi, 161), 25)
    raw = np.array([combine(r) for r in noisy_counts((D_REF + x)[:, None].repeat(m, axis=1),
                                                      c, rng)])
    oracle = np.clip(distance_from_counts(raw, c) - D_REF, lo, hi)
    learned = np.asarray(fn.inverse(raw - s_ref, lo, hi))
    return float(np.mean(np.abs(learned - x) <= tol)
                 / max(float(np.mean(np.abs(oracle - x) <= tol)), 1e-9))


def run(c: SensorConfig, *, method: str, kind: str, m: int, seed: int, n: int = 100,
        tol: float = 10.0, lo: float = -240.0, hi: float = 240.0, step: float = 10.0,
        expected_at: tuple[int, ...] = (50, 100), offset_readings: int = 0
        ) -> tuple[np.ndarray, dict[int, float], list[int]]:
    """One run: the grasps' outcomes (n,), the expected share at ``expected_at``, and the
    executions at which the drift monitor alarmed.

    ``method="measured"``: ours, and after a right guess the controller reads the rod at the
    reference (``offset_readings`` readings, ``m`` if 0; the rod sits at ``x - x_est`` in the
    cup) and the offset the function before the update gives for them is learned as the
    service learns ``offset_readings`` (:func:`changecal.method.offset_at_reference`): where its
    σ (σ of the combined readings over the slope at the reference) is below the window's
    (tolerance/√3), the tuple is ``(x_est + offset, s)`` within ± √3 σ."""
    rng = np.random.default_rng(seed)
    xs_true = rng.uniform(lo, hi, n)
    s_ref = _read(c, 0.0, 16, rng)
    sigma_comb = sigma_counts(c) / math.sqrt(m) * (1.25 if m >= 3 else 1.0)
    band = 5.0 if method == "paper" else max(1.0, 3.0 * sigma_comb)
    X, S, U = [], [], []
    ok = np.zeros(n, bool)
    expected: dict[int, float] = {}
    fn = fit(np.zeros(0), np.zeros(0), kind="linear")
    monitor, alarms = drift.Monitor(), []
    for i, x in enumerate(xs_true):
        raw = _read(c, x, m, rng)
        s = raw - s_ref
        if method == "oracle":
            x_est = min(max(float(distance_from_counts(raw, c)) - D_REF, lo), hi)
        else:
            x_est = estimate(fn, s, noise_band=band, lo=lo, hi=hi).x_est
        ok[i] = abs(x - x_est) <= tol
        if method == "oracle":
            continue
        if ok[i] and method == "measured":
            # the service's rule (method.offset_at_reference): the offset through the function
            # before the update, learned within its own spread where that is below the window's
            k = offset_readings or m
            sig = sigma_counts(c) * combined_sigma_factor(k)
            got = offset_at_reference(fn, float(_read(c, x - x_est, k, rng) - s_ref), sig,
                                      tolerance=tol, x_est=x_est, lo=lo, hi=hi)
            X.append(x_est + (got.offset or 0.0))
            U.append(got.uncertainty)
        elif ok[i]:
            X.append(x_est)
            U.append(tol if method != "paper" and method != "points" else 0.0)
        else:
            probes = np.arange(-40, 41) * step + x_est
            held = probes[np.abs(probes - x) <= tol]
            X.append(float(np.clip(held.mean() if len(held) else x, lo, hi)))
            U.append(0.0)
        S.append(s)
        # the service's drift monitor on the same tuples (nothing drifts)
        # (a right guess with an offset read at the reference is judged as its window, as
        # the service judges it)
        jx, ju = (x_est, tol) if ok[i] and method == "measured" and U[-1] > 0 else (X[-1], U[-1])
        r = drift.residual(fn, jx, s, noise_band=band, lo=lo, hi=hi, informative=ju == 0.0,
                           tolerance=ju)
        monitor, alarm = drift.monitor_step(monitor, r, i)
        if alarm is not None:
            alarms.append(i + 1)
        fn = fit(np.array(X), np.array(S), kind=kind if method != "paper" else "linear",
                 x_uncertainty=np.array(U), noise_sigma=sigma_comb if method != "paper" else None,
                 domain=(lo, hi))
        if i + 1 in expected_at:
            expected[i + 1] = expected_share(fn, c, m, s_ref, seed, tol=tol, lo=lo, hi=hi)
    return ok, expected, alarms


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--readings", default="1,9")
    ap.add_argument("--kinds", default="auto")
    ap.add_argument("--methods", default="paper,ours")
    ap.add_argument("--sensors", default="")
    ap.add_argument("--offset-readings", type=int, default=0,
                    help="method 'measured': readings at the reference per offset (0: as many "
                         "as the estimate's)")
    ap.add_argument("--lambda-rules", default="min",
                    help="how the smooth kind chooses its penalty, side by side: min,one_se")
    ap.add_argument("--intervals", default=str(smooth.INTERVALS),
                    help="intervals of the smooth kind's spline, side by side: 24,64")
    args = ap.parse_args()
    names = [s for s in args.sensors.split(",") if s] or zoo_names()
    curves = [zoo_sensor(s) for s in names]
    for m in (int(v) for v in args.readings.split(",")):
        print(f"--- {m} reading(s); steady state (51-100) as a share of the oracle, median of "
              f"{args.seeds} seeds")
        for c in curves:
            t0 = time.perf_counter()
            oracle = [run(c, method="oracle", kind="", m=m, seed=sd)[0][50:].mean()
                      for sd in range(args.seeds)]
            row = [f"{c.name:18s} oracle {np.median(oracle):.3f}"]
            variants = [(method, kind, rule, k) for method in args.methods.split(",")
                        for kind in (args.kinds.split(",") if method != "paper" else ["linear"])
                        for rule in (args.lambda_rules.split(",") if method != "paper"
                                     else ["min"])
                        for k in (args.intervals.split(",") if method != "paper"
                                  else [str(smooth.INTERVALS)])]
            for method, kind, rule, k in variants:
                smooth.LAMBDA_RULE, smooth.INTERVALS = rule, int(k)
                runs = [run(c, method=method, kind=kind, m=m, seed=sd,
                            offset_readings=args.offset_readings)
                        for sd in range(args.seeds)]
                res = [r for r, _, _ in runs]
                alarms = [a for _, _, seed_alarms in runs for a in seed_alarms]
                share = [r[50:].mean() / max(o, 1e-9) for r, o in zip(res, oracle, strict=True)]
                first20 = np.median([20 - r[:20].sum() for r in res])
                e50, e100 = (np.mean([e[k] for _, e, _ in runs]) for k in (50, 100))
                row.append(f"{method}/{kind}/{rule}/{k} {np.median(share):.3f} "
                           f"[{np.min(share):.2f}] s20={first20:.0f} "
                           f"expected@50 {e50:.3f} @100 {e100:.3f} "
                           f"alarms {len(alarms)} (at {alarms[:5]})")
            print("  ".join(row), f"({time.perf_counter() - t0:.0f}s)", flush=True)


if __name__ == "__main__":
    main()
