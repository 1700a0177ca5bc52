"""Soak and growth benchmark of ChangeCal.

Soak: ``--controllers`` (default 50) simulated robot controllers, one thread each, run full
attempts (Case 1) and corrective loops (Case 2) for ``--duration`` seconds (default 60) against
one service process on loopback. Reports throughput, p50/p99 per endpoint, errors (goal 0) and
the server's RSS sampled over time.

Growth: estimate and loop-step latency with 10², 10⁴ and 10⁶ stored tuples (plus the history
the seeding writes), as ratios to 10². Tuples are seeded through
``POST /mappings/{id}/tuples/import`` in chunks of 10,000; when the first chunks project more
than ``--import-budget`` seconds (default 180) for a size, the rest of it is inserted directly
with SQLAlchemy Core (and the mapping's revision bumped, as the service does), and the result
says so. Writes ``bench-results/soak.json``. Run from the project root::

    .venv/bin/python bench/soak.py                      # SQLite in a temporary directory
    .venv/bin/python bench/soak.py --duration 20 --sizes 100,10000
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections import defaultdict
from datetime import UTC, datetime
from pathlib import Path

import httpx

from changecal.localserver import free_port

ROOT = Path(__file__).resolve().parents[1]
API = "/api/v1"
P_REF, S_REF = 100.0, 400.0
DISTANCE = dict(task_frame="conveyor", coordinate="translation_x", signal="sensor1",
                noise_band=5.0, motion_alters_signal=False, range_lo=-240.0, range_hi=240.0)
ROTATION = dict(task_frame="conveyor", coordinate="rotation_z", signal="sensor1 - sensor2",
                noise_band=10.0, motion_alters_signal=True, range_lo=-10.0, range_hi=10.0)


def distance_signal(x: float) -> float:
    return S_REF - 150.0 * math.tanh(x / 120.0) - 0.1 * x


def rotation_signal(angle: float) -> float:
    return 90.0 * math.atan(angle / 4.0)




def start_service(database_url: str, tmp: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = dict(os.environ, DATABASE_URL=database_url, CHANGECAL_DATA_DIR=str(tmp),
               CHANGECAL_FRONTEND_DIR=str(tmp / "none"), CHANGECAL_AUTH="open")
    proc = subprocess.Popen([sys.executable, "-m", "changecal.cli", "serve", "--host",
                             "127.0.0.1", "--port", str(port), "--log-level", "warning"],
                            env=env, cwd=ROOT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(url + API + "/health", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            time.sleep(0.1)
    proc.kill()
    raise SystemExit("the service did not start")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def make_mappings(c: httpx.Client, tag: str) -> tuple[int, int]:
    d = c.post("/mappings", json={"name": f"Distance {tag}", **DISTANCE}).json()
    c.post(f"/mappings/{d['id']}/reference",
           json={"position": P_REF, "readings": {"sensor1": S_REF}}).raise_for_status()
    r = c.post("/mappings", json={"name": f"Rotation {tag}", **ROTATION}).json()
    c.post(f"/mappings/{r['id']}/reference",
           json={"position": 0.0, "readings": {"sensor1": 300.0, "sensor2": 300.0}}
           ).raise_for_status()
    return d["id"], r["id"]


class Recorder:
    def __init__(self) -> None:
        self.lat: dict[str, list[float]] = defaultdict(list)
        self.errors: dict[str, int] = defaultdict(int)
        self.samples: list[str] = []
        self.lock = threading.Lock()

    def post(self, c: httpx.Client, name: str, path: str, body: dict) -> dict | None:
        t = time.perf_counter()
        try:
            r = c.post(path, json=body, headers={"Idempotency-Key": uuid.uuid4().hex})
        except httpx.HTTPError as exc:
            with self.lock:
                self.errors[f"{name}: {type(exc).__name__}"] += 1
            return None
        dt = time.perf_counter() - t
        with self.lock:
            if 200 <= r.status_code < 300:
                self.lat[name].append(dt)
                return r.json()
            self.errors[f"{name}: {r.status_code}"] += 1
            if len(self.samples) < 5:
                self.samples.append(f"{name} {r.status_code} {r.text[:200]}")
        return None


def attempt(rec: Recorder, c: httpx.Client, rng: random.Random, mid: int) -> None:
    x = rng.uniform(-200.0, 200.0)
    att = rec.post(c, "POST /mappings/{id}/attempts", f"/mappings/{mid}/attempts",
                   {"readings": {"sensor1": distance_signal(x)}})
    if att is None:
        return
    if abs(att["x_est"] - x) <= 5.0:
        rec.post(c, "POST /attempts/{id}/check", f"/attempts/{att['id']}/check", {"right": True})
        return
    if rec.post(c, "POST /attempts/{id}/check", f"/attempts/{att['id']}/check",
                {"right": False, "guidance": "search"}) is None:
        return
    rec.post(c, "POST /attempts/{id}/position", f"/attempts/{att['id']}/position",
             {"position": P_REF + x})


def loop(rec: Recorder, c: httpx.Client, rng: random.Random, mid: int) -> None:
    angle = rng.uniform(-9.0, 9.0)

    def rd(applied: float) -> dict:
        return {"readings": {"sensor1": 300.0 + rotation_signal(angle - applied),
                             "sensor2": 300.0}}

    lp = rec.post(c, "POST /mappings/{id}/loops", f"/mappings/{mid}/loops", rd(0.0))
    applied = 0.0
    while lp is not None and lp["move"] is not None:
        if len(lp["steps"]) > 30:
            rec.post(c, "POST /loops/{id}/abort", f"/loops/{lp['id']}/abort", {})
            break
        applied += lp["move"]
        lp = rec.post(c, "POST /loops/{id}/readings", f"/loops/{lp['id']}/readings",
                      {**rd(applied), "after_move": lp["move_number"]})


def soak(url: str, pid: int, controllers: int, duration: float) -> dict:
    with httpx.Client(base_url=url + API, timeout=30) as c:
        distance_id, rotation_id = make_mappings(c, f"soak {uuid.uuid4().hex[:6]}")
    rec, stop = Recorder(), threading.Event()
    cycles = [0] * controllers

    def controller(i: int) -> None:
        rng = random.Random(i)
        with httpx.Client(base_url=url + API, timeout=30) as c:
            while not stop.is_set():
                if rng.random() < 0.5:
                    attempt(rec, c, rng, distance_id)
                else:
                    loop(rec, c, rng, rotation_id)
                cycles[i] += 1

    memory: list[tuple[float, float]] = []
    t0 = time.monotonic()

    def sampler() -> None:
        while not stop.is_set():
            memory.append((round(time.monotonic() - t0, 1), round(rss_mb(pid), 1)))
            stop.wait(2.0)

    threads = [threading.Thread(target=controller, args=(i,), daemon=True)
               for i in range(controllers)]
    mem_thread = threading.Thread(target=sampler, daemon=True)
    mem_thread.start()
    for t in threads:
        t.start()
    time.sleep(duration)
    stop.set()
    for t in threads:
        t.join(60)
    elapsed = time.monotonic() - t0
    memory.append((round(elapsed, 1), round(rss_mb(pid), 1)))
    every = [x for v in rec.lat.values() for x in v]
    total = len(every)
    warm = [m for t, m in memory if t >= duration / 3]
    return {
        "controllers": controllers, "duration_s": round(elapsed, 1),
        "requests": total, "throughput_rps": round(total / elapsed, 1),
        "cycles": sum(cycles),
        "errors": dict(rec.errors), "error_samples": rec.samples,
        "endpoints": {k: {"n": len(v), "p50_ms": round(pct(v, 0.5) * 1000, 1),
                          "p99_ms": round(pct(v, 0.99) * 1000, 1)}
                      for k, v in sorted(rec.lat.items())},
        "all": {"n": total, "p50_ms": round(pct(every, 0.5) * 1000, 1),
                "p99_ms": round(pct(every, 0.99) * 1000, 1)},
        "rss_mb": memory,
        "rss_growth_once_warm_mb": round(max(warm) - min(warm), 1) if warm else None,
    }


def seed(c: httpx.Client, database_url: str, mid: int, n: int, fn, lo: float, hi: float,
         budget: float) -> dict:
    """n tuples on ``fn`` (plus noise) for mapping ``mid``; via import, or Core if too slow."""
    rng = random.Random(n)
    xs = [rng.uniform(lo, hi) for _ in range(n)]
    items = [{"x": x, "s": fn(x) + rng.gauss(0.0, 0.5)} for x in xs]
    chunk = 10_000
    t0 = time.monotonic()
    done = 0
    while done < n:
        body = {"tuples": items[done:done + chunk], "dry_run": False}
        c.post(f"/mappings/{mid}/tuples/import", json=body).raise_for_status()
        done += len(body["tuples"])
        spent = time.monotonic() - t0
        if done < n and spent / done * n > budget:
            break
    via = "import"
    if done < n:
        via = f"import ({done}) + SQLAlchemy Core ({n - done})"
        sys.path.insert(0, str(ROOT / "backend"))
        from sqlalchemy import create_engine, update

        from changecal import models as m

        engine = create_engine(database_url)
        now = datetime.now(UTC)
        with engine.begin() as conn:
            ref = conn.execute(m.Mapping.__table__.select().where(m.Mapping.id == mid)
                               ).mappings().one()["reference_id"]
            rows = [{"mapping_id": mid, "x": it["x"], "s": it["s"], "source": "seed",
                     "reference_id": ref, "note": "bench", "active": True,
                     "created_at": now, "actor": "bench"} for it in items[done:]]
            for i in range(0, len(rows), 50_000):
                conn.execute(m.CalibrationTuple.__table__.insert(), rows[i:i + 50_000])
            # the service's cache is keyed by the revision: bump it like every change does
            conn.execute(update(m.Mapping).where(m.Mapping.id == mid)
                         .values(revision=m.Mapping.revision + 1))
        engine.dispose()
    return {"seconds": round(time.monotonic() - t0, 1), "via": via}


def growth(url: str, database_url: str, sizes: list[int], budget: float) -> dict:
    out: dict = {}
    with httpx.Client(base_url=url + API, timeout=600) as c:
        for n in sizes:
            d_id, r_id = make_mappings(c, f"growth {n} {uuid.uuid4().hex[:6]}")
            seeded_d = seed(c, database_url, d_id, n, lambda x: distance_signal(x) - S_REF,
                            -240.0, 240.0, budget)
            seeded_r = seed(c, database_url, r_id, n, rotation_signal, -10.0, 10.0, budget)
            rec = Recorder()
            rng = random.Random(1)

            def est(rec: Recorder = rec, d_id: int = d_id, rng: random.Random = rng) -> None:
                rec.post(c, "estimate", f"/mappings/{d_id}/estimate",
                         {"readings": {"sensor1": distance_signal(rng.uniform(-200, 200))}})

            est()
            first_fit = rec.lat.pop("estimate")[0]       # the fit after the seeding
            for _ in range(100):
                est()
            t_loops = time.monotonic()
            for _ in range(10):                           # each aligned loop learns: refits
                loop(rec, c, rng, r_id)
            out[str(n)] = {
                "seeded": {"distance": seeded_d, "rotation": seeded_r},
                "estimate_p50_ms": round(pct(rec.lat["estimate"], 0.5) * 1000, 2),
                "estimate_p99_ms": round(pct(rec.lat["estimate"], 0.99) * 1000, 2),
                "estimate_after_change_ms": round(first_fit * 1000, 1),
                "loop_step_p50_ms": round(pct(rec.lat["POST /loops/{id}/readings"], 0.5) * 1000, 2),
                "loop_step_p99_ms": round(pct(rec.lat["POST /loops/{id}/readings"], 0.99) * 1000, 2),
                "loop_start_p50_ms": round(pct(rec.lat["POST /mappings/{id}/loops"], 0.5) * 1000, 2),
                "loops_s": round(time.monotonic() - t_loops, 1),
                "errors": dict(rec.errors),
            }
            print(f"  {n:>8} tuples: {out[str(n)]}", flush=True)
    base = out[str(sizes[0])]
    for n in sizes:
        row = out[str(n)]
        row["ratio"] = {k: round(row[k] / base[k], 2) if base[k] else None for k in (
            "estimate_p50_ms", "estimate_after_change_ms", "loop_step_p50_ms",
            "loop_start_p50_ms")}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--controllers", type=int, default=50)
    ap.add_argument("--database-url", default="", help="default: SQLite in a temp directory")
    ap.add_argument("--sizes", default="100,10000,1000000")
    ap.add_argument("--import-budget", type=float, default=180.0)
    ap.add_argument("--skip-growth", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "bench-results" / "soak.json"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        database_url = args.database_url or f"sqlite:///{tmp}/soak.sqlite3"
        proc, url = start_service(database_url, Path(tmp))
        try:
            print(f"soak: {args.controllers} controllers for {args.duration:.0f} s on {url} "
                  f"({database_url.split(':')[0]})", flush=True)
            result: dict = {"database": database_url.split(":")[0], "cores": os.cpu_count(),
                            "soak": soak(url, proc.pid, args.controllers, args.duration)}
            s = result["soak"]
            print(f"  {s['requests']} requests, {s['throughput_rps']} req/s, "
                  f"{s['cycles']} controller cycles, RSS {s['rss_mb'][0][1]} -> "
                  f"{s['rss_mb'][-1][1]} MB (growth once warm {s['rss_growth_once_warm_mb']} MB)")
            n_err = sum(s["errors"].values())
            print(f"  errors: {n_err}" + (" (" + ", ".join(
                f"{k} x{v}" for k, v in sorted(s["errors"].items())) + ")" if n_err else ""))
            for sample in s["error_samples"]:
                print(f"    e.g. {sample}")
            a = s["all"]
            print(f"    {'all requests':<32} n={a['n']:>6}  p50 {a['p50_ms']:>7} ms  "
                  f"p99 {a['p99_ms']:>7} ms")
            for k, v in s["endpoints"].items():
                print(f"    {k:<32} n={v['n']:>6}  p50 {v['p50_ms']:>7} ms  p99 {v['p99_ms']:>7} ms")
            if not args.skip_growth:
                print("growth:", flush=True)
                sizes = [int(x) for x in args.sizes.split(",")]
                result["growth"] = growth(url, database_url, sizes, args.import_budget)
                for n, row in result["growth"].items():
                    print(f"  {n:>8}: ratios {row['ratio']}")
        finally:
            proc.terminate()
            proc.wait(10)
    Path(args.out).parent.mkdir(exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")
    return 1 if sum(result["soak"]["errors"].values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
