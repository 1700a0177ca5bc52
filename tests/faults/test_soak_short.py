"""The soak of ``make bench`` (bench/soak.py), short: 20 controllers running full attempts and
corrective loops for 8 s against one service, on each backend. Goal: 0 errors. Throughput,
latency and memory are benchmark figures (``make bench``), not asserted here."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _soak_module():
    spec = importlib.util.spec_from_file_location("bench_soak", ROOT / "bench" / "soak.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_short_soak_has_no_errors(live_server, record_property):
    soak = _soak_module()
    result = soak.soak(live_server.url, os.getpid(), controllers=20, duration=8.0)
    record_property("soak", {k: result[k] for k in ("requests", "throughput_rps", "errors")})
    assert result["errors"] == {}, result["error_samples"]
    assert result["cycles"] >= 20
    endpoints = set(result["endpoints"])
    assert {"POST /mappings/{id}/attempts", "POST /attempts/{id}/check",
            "POST /mappings/{id}/loops", "POST /loops/{id}/readings"} <= endpoints
