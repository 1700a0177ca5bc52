"""The sensor zoo (sim/zoo.py), its scenarios and the zoo experiment's metrics (no service)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sim import gp2d12 as g
from sim.cell import Cell
from sim.controller import PAPER_CONTROLLER, Controller, OracleBrain
from sim.scenarios import SCENARIOS, get_scenario, zoo_scenario
from sim.zoo import X_SPAN_MM, ZOO, linkage, zoo_cell, zoo_curve, zoo_names, zoo_sensor
from sim.zoo_experiment import (
    ZooRun,
    format_zoo_table,
    reach_execution,
    steady_rate,
    summarise_zoo,
    zoo_run_metrics,
    zoo_targets,
)

NAMES = zoo_names()
D_REF = 450.0


def _used_span() -> np.ndarray:
    """Beam distances the task can produce: x in [-240, 240] around the reference."""
    return np.linspace(D_REF - X_SPAN_MM, D_REF + X_SPAN_MM, 2001)


def test_at_least_nine_sensors_with_sources() -> None:
    assert len(ZOO) >= 9
    for spec in ZOO.values():
        assert len(spec.source) > 80, spec.name


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("at", [0.25, 0.5, 0.75])
def test_monotone_on_the_used_span_and_exact_inverse(name: str, at: float) -> None:
    curve = zoo_curve(name, at=at)
    d = _used_span()
    v = curve.volts(d)
    dv = np.diff(v)
    assert np.all(dv > 0) or np.all(dv < 0), name
    back = curve.distance(v)
    np.testing.assert_allclose(back, d, atol=1e-6)
    # the measurand stays inside the useful span (the linkage's rule)
    lo, hi = ZOO[name].span
    m = curve.measurand(d)
    assert m.min() >= lo - 1e-9 and m.max() <= hi + 1e-9


@pytest.mark.parametrize("name", [n for n in NAMES if ZOO[n].table is not None])
def test_table_points_are_reproduced(name: str) -> None:
    spec = ZOO[name]
    m, v = (np.asarray(a, float) for a in spec.table)
    np.testing.assert_allclose(spec.transfer(m), v, rtol=1e-12)
    # between the points it stays inside the neighbours' values (monotone interpolation)
    mid = 0.5 * (m[1:] + m[:-1])
    vm = spec.transfer(mid)
    assert np.all((vm - v[1:]) * (vm - v[:-1]) <= 0)


def test_sharp_tables_fall_and_the_ranger_rises() -> None:
    for name in ("gp2d12", "gp2y0a21", "gp2y0a02", "gp2y0a41", "hall", "inductive"):
        assert not zoo_curve(name).rising, name
    sonar = zoo_curve("maxsonar")
    assert sonar.rising
    # Vcc/512 per inch: 9.77 mV per 25.4 mm, 2 counts per inch on a 10-bit 5 V ADC
    v = sonar.volts(np.array([D_REF, D_REF + 25.4]))
    assert v[1] - v[0] == pytest.approx(5.0 / 512.0)


def test_ranger_reports_whole_inches() -> None:
    cfg = replace(zoo_sensor("maxsonar"), cycle_noise_v=0.0, adc_noise_lsb=0.0,
                  spike_probability=0.0)
    sensor = g.GP2D12(cfg, np.random.default_rng(0))
    readings = {sensor.read(d, t=i * 0.1) for i, d in enumerate(np.linspace(450, 460, 11))}
    # 10 mm is less than an inch: at most two steps of 2 counts
    assert len(readings) <= 2 and all(r % 2 == 0 for r in readings)


def test_hysteresis_depends_on_the_direction_of_approach() -> None:
    cfg = replace(zoo_sensor("pot-backlash"), cycle_noise_v=0.0, adc_noise_lsb=0.0,
                  spike_probability=0.0)
    s = g.GP2D12(cfg, np.random.default_rng(0))
    s.read(400.0, 0.0)
    from_below = s.read(450.0, 0.1)
    s.read(500.0, 0.2)
    from_above = s.read(450.0, 0.3)
    assert from_below != from_above
    # the play is 4 mm: coming down, the wiper stays 2 mm behind (at 452 mm)
    assert s.lag_mm == pytest.approx(-2.0)
    # the oracle's inverse knows the state: the input distance of the latest read
    v = g.counts_to_volts(from_above, s.cfg)
    assert float(g.distance_from_volts(v, s.cfg)) == pytest.approx(450.0, abs=3.0)
    exact = float(s.cfg.curve.distance(np.asarray(s.cfg.curve.volts(452.0))))
    assert exact == pytest.approx(450.0, abs=1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_counts_stay_inside_the_adc(name: str) -> None:
    cfg = zoo_sensor(name, noise=2.0)
    rng = np.random.default_rng(1)
    d = np.concatenate([np.linspace(0.0, 2000.0, 500), [np.inf]])
    counts = g.noisy_counts(d, cfg, rng)
    assert counts.min() >= 0 and counts.max() <= cfg.full_scale - 1
    s = g.GP2D12(cfg, np.random.default_rng(2))
    for i, di in enumerate(d):
        assert 0 <= s.read(float(di), i * 0.05) <= cfg.full_scale - 1


def test_linkage_puts_the_reference_where_asked() -> None:
    spec = ZOO["hall"]
    lo, hi = spec.span
    for at in (0.25, 0.5, 0.75):
        m_ref, gain = linkage(spec, at)
        assert m_ref == pytest.approx(lo + at * (hi - lo))
        assert m_ref - gain * X_SPAN_MM >= lo and m_ref + gain * X_SPAN_MM <= hi
    assert linkage(ZOO["gp2d12"])[1] == 1.0  # a distance sensor sees the rod directly


def test_zoo_scenarios_and_variations() -> None:
    for name in NAMES:
        sc = get_scenario(f"zoo-{name}")
        assert sc.tag == f"zoo-{name}"
        assert sc.cell.sensor1 == sc.cell.sensor2
    v = zoo_scenario("hall", tolerance_mm=5, noise=2.0, at=0.25)
    assert v.cell.grasp_tolerance_mm == 5
    assert v.cell.sensor1.cycle_noise_v == pytest.approx(2 * zoo_sensor("hall").cycle_noise_v)
    assert v.tag == "zoo-hall/tol5/noise2/at0.25" and v.name not in SCENARIOS
    with pytest.raises(ValueError):
        zoo_cell("hall", base=replace(Cell().config, reference_distance_mm=300.0))


@pytest.mark.parametrize("name", NAMES)
def test_every_zoo_scenario_runs_with_the_oracle(name: str) -> None:
    sc = get_scenario(f"zoo-{name}")
    cell = Cell(sc.cell, seed=3)
    ctl = Controller(cell, OracleBrain(cell), PAPER_CONTROLLER)
    ctl.run(4)
    assert len(ctl.records) == 4
    assert not any(r.errors for r in ctl.records)
    # the oracle's estimates are right up to the noise (a few mm; the ranger's inch steps)
    err = np.array([r.estimate_error for r in ctl.records])
    assert np.all(np.abs(err) < (40.0 if name in ("maxsonar", "gp2y0a02", "hall") else 25.0))
    # the true change function is the curve's (f(0) = 0, monotone)
    x = np.linspace(-240, 240, 49)
    f = cell.true_distance_function(x)
    assert f[24] == pytest.approx(0.0, abs=1e-9)
    assert np.all(np.diff(f) > 0) or np.all(np.diff(f) < 0)


# ----------------------------------------------------------------------------- metrics


def _run(cfg: str, grasp: list[bool], seed: int = 0, sensor: str = "s") -> ZooRun:
    n = len(grasp)
    return ZooRun(sensor, cfg, seed, list(grasp), [True] * n, [not x for x in grasp],
                  [0.0] * n, 0, 0.0)


def test_steady_rate_and_reach() -> None:
    g_ = [False] * 30 + [True] * 70
    assert steady_rate(g_) == 1.0
    assert steady_rate([True] * 50 + [False] * 25 + [True] * 25) == 0.5
    assert reach_execution(g_, 0.95) == 30  # executions 30..49: 19/20 = 0.95
    assert reach_execution([True] * 100, 0.95) == 1
    assert reach_execution([False] * 100, 0.5) is None


def test_zoo_metrics_paired_share_and_targets() -> None:
    oracle = _run("oracle-1", [True] * 100)
    ours = _run("ours-1", [False] * 10 + [True] * 90)
    paper = _run("paper", [False] * 40 + [True] * 40 + [False] * 20)
    m = zoo_run_metrics(ours, oracle)
    assert m["share"] == 1.0 and m["reach"] == 10 and m["searches20"] == 10
    mp = zoo_run_metrics(paper, oracle)
    assert mp["share"] == pytest.approx(0.6) and mp["searches20"] == 20
    runs = [oracle, ours, paper, _run("oracle-9", [True] * 100), _run("ours-9", [True] * 100)]
    summary = summarise_zoo(runs, 100)
    assert summary["s"]["ours-1"]["share"]["median"] == 1.0
    checks = {t: ok for t, ok, _ in zoo_targets(summary)}
    assert all(checks.values())
    assert "share of the oracle" in format_zoo_table(summary, 100)


def _drift_run(cfg: str, seed: int, drift: tuple[int, int] | None) -> ZooRun:
    run = _run(cfg, [True] * 100, seed=seed)
    run.drift_distance, run.drift_rotation = drift if drift is not None else (None, None)
    return run


def test_drift_alarms_where_nothing_drifts_are_counted_and_must_total_zero() -> None:
    runs = [_drift_run(c, seed, None) for c in ("oracle-1", "oracle-9") for seed in (0, 1)]
    runs += [_drift_run("paper", 0, (1, 0)), _drift_run("paper", 1, (0, 0)),
             _drift_run("ours-1", 0, (0, 0)), _drift_run("ours-1", 1, (0, 0)),
             _drift_run("ours-9", 0, (0, 2)), _drift_run("ours-9", 1, (1, 0))]
    summary = summarise_zoo(runs, 100)
    s = summary["s"]
    assert s["ours-9"]["drift_alarms"]["values"] == [2.0, 1.0]
    assert s["ours-9"]["drift_alarms_rotation"]["values"] == [2.0, 0.0]
    assert s["paper"]["drift_alarms_distance"]["max"] == 1.0
    # the oracle talks to no service: no number, not zero
    assert np.isnan(s["oracle-1"]["drift_alarms"]["median"])
    lines = {t: (ok, nums) for t, ok, nums in zoo_targets(summary)}
    ok1, _ = lines["s ours-1: 0 drift alarms (no drift; total over 2 seeds)"]
    ok9, nums9 = lines["s ours-9: 0 drift alarms (no drift; total over 2 seeds)"]
    assert ok1 and not ok9  # PASS only when the total over seeds is 0 (a median of 1.5 fails)
    assert nums9 == "3 (Distance 1, Rotation 2)"
    table = format_zoo_table(summary, 100)
    assert "drift alarms where nothing drifts" in table
    row = next(line for line in table.splitlines()
               if line.startswith("s ") and "Σ" in line)
    assert "Σ1" in row and "Σ0" in row and "Σ3" in row  # paper, ours-1, ours-9 totals


def test_zoo_run_keeps_the_service_drift_counts() -> None:
    from sim.controller import ExecutionRecord

    recs = [ExecutionRecord(n=i, grasp_without_search=True) for i in range(3)]
    r = ZooRun.of("s", "ours-1", 0, recs, 1.0, drift=(2, 1))
    assert (r.drift_distance, r.drift_rotation) == (2, 1)
    assert zoo_run_metrics(r, None)["drift_alarms"] == 3.0
    assert ZooRun.of("s", "oracle-1", 0, recs, 1.0).drift_distance is None


def test_sim_modules_import_without_a_circle() -> None:
    """experiment dispatches --zoo and --drift lazily: neither imports the other at load; the
    zoo and drift experiments share their helpers through sim.results, not each other."""
    import subprocess
    import sys

    code = ("import sys; import sim.experiment; "
            "assert 'sim.zoo_experiment' not in sys.modules; "
            "assert 'sim.drift_experiment' not in sys.modules; "
            "import sim.zoo_experiment; "
            "assert 'sim.drift_experiment' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("argv, message", [
    (["--tolerance", "0"], "--tolerance must be positive"),
    (["--noise-factor", "nan"], "--noise-factor must be positive"),
    (["--reference-at", "1.0"], "--reference-at must be positive and below 1"),
])
def test_zoo_cell_variation_flags_are_checked(argv: list[str], message: str, tmp_path) -> None:
    from sim.experiment import main

    with pytest.raises(SystemExit) as exc:
        main(["--zoo", "--quick", "--sensors", "lvdt", "--out", str(tmp_path), *argv])
    assert message in str(exc.value)
