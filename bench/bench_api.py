"""API benchmark of ChangeCal: estimate throughput against a bare endpoint, and the cost of a
large change function (10⁵ tuples versus 10²) and of refitting it.

Starts its own service (uvicorn, one process, on 127.0.0.1 and a random port) with a fresh
SQLite database in a temporary directory, seeds it through the SDK, measures, prints a table
and writes ``bench-results/api.json``. Run from the project root::

    .venv/bin/python bench/bench_api.py            # about a minute on 2 cores

Load generator and service share the machine: on 2 cores the figures are a lower bound of
what the service alone would do, the same for the bare endpoint and the estimate.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "backend"))

from changecal.localserver import free_port, wait_healthy  # noqa: E402
from changecal.sdk import ChangeCal  # noqa: E402

API = "/api/v1"
P_REF = 500.0
RANGE = (-240.0, 240.0)
DISTANCE = dict(task_frame="conveyor", coordinate="translation_x", signal="sensor1",
                noise_band=5.0, motion_alters_signal=False, range_lo=RANGE[0],
                range_hi=RANGE[1], estimator="pchip")


def sensor1(x: float) -> float:
    """A GP2D12-like raw reading of the rod displaced by x mm (falls off with distance)."""
    return 2000.0 * math.exp(-(300.0 + x) / 200.0)


S_REF = sensor1(0.0)


# ---------------------------------------------------------------------------- the service




class Service:
    """uvicorn in a subprocess with a fresh SQLite database (migrated on start)."""

    def __init__(self, workdir: Path) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.db = workdir / "bench.sqlite3"
        self.log_path = workdir / "uvicorn.log"
        env = {**os.environ,
               "DATABASE_URL": f"sqlite:///{self.db}",
               "CHANGECAL_DATA_DIR": str(workdir),
               "CHANGECAL_HOST": "127.0.0.1",
               "CHANGECAL_AUTH": "auto",
               "PYTHONPATH": os.pathsep.join(
                   [str(ROOT / "backend"), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
        self.log = open(self.log_path, "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "changecal.main:create_app", "--factory",
             "--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning",
             "--no-access-log"],
            env=env, stdout=self.log, stderr=subprocess.STDOUT, cwd=workdir)

    def wait_ready(self, timeout: float = 30.0) -> None:
        try:
            wait_healthy(self.url, self.proc, timeout)
        except RuntimeError as exc:
            raise RuntimeError(f"{exc}:\n{self.tail()}") from None

    def cpu_s(self) -> float:
        """User + system CPU seconds the service process has used so far."""
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            return float("nan")

    def rss_mb(self) -> float | None:
        try:
            for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
        except OSError:
            return None
        return None

    def tail(self) -> str:
        self.log.flush()
        return self.log_path.read_text(errors="replace")[-3000:]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.log.close()


# ---------------------------------------------------------------------------- measuring


def pct(values: list[float], q: float) -> float:
    """The q-th percentile (nearest rank) of values, in the values' unit."""
    ordered = sorted(values)
    if not ordered:
        return float("nan")
    k = max(0, min(len(ordered) - 1, math.ceil(q / 100 * len(ordered)) - 1))
    return ordered[k]


def summary(lat_s: list[float], elapsed: float | None = None) -> dict[str, float]:
    out = {"requests": len(lat_s), "p50_ms": pct(lat_s, 50) * 1e3,
           "p99_ms": pct(lat_s, 99) * 1e3, "mean_ms": statistics.fmean(lat_s) * 1e3}
    if elapsed is not None:
        out["seconds"] = elapsed
        out["req_per_s"] = len(lat_s) / elapsed
    return out


def estimate_bodies(n: int, seed: int) -> list[bytes]:
    rng = random.Random(seed)
    return [json.dumps({"readings": {"sensor1": sensor1(rng.uniform(*RANGE))}}).encode()
            for _ in range(n)]


Request = Callable[[httpx.Client, int], httpx.Response]


def load(svc: Service, request: Request, *, clients: int, duration: float,
         warmup: float) -> dict[str, float]:
    """``clients`` threads, each with its own keep-alive connection, send ``request`` back to
    back; latencies are kept after ``warmup`` seconds, for ``duration`` seconds."""
    start = threading.Barrier(clients + 1)
    t_measure = [0.0]
    results: list[list[float]] = [[] for _ in range(clients)]
    errors: list[str] = []

    def worker(i: int) -> None:
        lat = results[i]
        with httpx.Client(base_url=svc.url + API, timeout=30) as http:
            request(http, 0)  # connect before the clock starts
            start.wait()
            n = 0
            while True:
                t0 = time.perf_counter()
                if t0 >= t_measure[0] + duration:
                    break
                r = request(http, n)
                t1 = time.perf_counter()
                if r.status_code != 200:
                    errors.append(f"{r.status_code} {r.text[:200]}")
                    break
                if t0 >= t_measure[0]:
                    lat.append(t1 - t0)
                n += 1

    threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(clients)]
    for t in threads:
        t.start()
    t_measure[0] = time.perf_counter() + warmup
    start.wait()
    time.sleep(warmup)
    cpu_client, cpu_server = time.process_time(), svc.cpu_s()
    for t in threads:
        t.join()
    cpu_client, cpu_server = time.process_time() - cpu_client, svc.cpu_s() - cpu_server
    if errors:
        raise RuntimeError(f"{len(errors)} failed requests, first: {errors[0]}")
    lat = [x for r in results for x in r]
    # Requests still in flight at the end add their time; the window is duration long.
    out = summary(lat, duration)
    out["client_cpu_s"], out["server_cpu_s"] = cpu_client, cpu_server
    out["server_cpu_ms_per_req"] = cpu_server / max(1, len(lat)) * 1e3
    return out


def sequential(http: httpx.Client, path: str, bodies: list[bytes]) -> list[float]:
    lat = []
    headers = {"content-type": "application/json"}
    for body in bodies:
        t0 = time.perf_counter()
        r = http.post(path, content=body, headers=headers)
        lat.append(time.perf_counter() - t0)
        r.raise_for_status()
    return lat


# ---------------------------------------------------------------------------- the bench


def seed_tuples(n: int, seed: int) -> list[tuple[float, float]]:
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        x = rng.uniform(*RANGE)
        out.append((x, sensor1(x) - S_REF + rng.gauss(0.0, 0.5)))
    return out


def run(args: argparse.Namespace) -> dict:
    t_start = time.perf_counter()
    report: dict = {
        "when": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform(), "database": "sqlite (WAL)",
                    "server": "uvicorn, 1 process, 127.0.0.1"},
        "config": {"clients": args.clients, "duration_s": args.duration,
                   "warmup_s": args.warmup, "small": args.small, "large": args.large,
                   "latency_requests": args.requests, "refit_rounds": args.rounds},
    }
    with tempfile.TemporaryDirectory(prefix="changecal-bench-") as tmp:
        svc = Service(Path(tmp))
        try:
            svc.wait_ready()
            report["results"] = measure(svc, args)
            report["server_rss_mb"] = svc.rss_mb()
        finally:
            svc.stop()
    report["bench_seconds"] = time.perf_counter() - t_start
    return report


def measure(svc: Service, args: argparse.Namespace) -> dict:
    res: dict = {}
    log = (lambda *a: print(*a, file=sys.stderr, flush=True)) if not args.quiet else (
        lambda *a: None)
    with ChangeCal(svc.url, timeout=300, retries=2) as cc:
        small = cc.create_mapping(name=f"Distance n={args.small}", **DISTANCE)
        large = cc.create_mapping(name=f"Distance n={args.large}", **DISTANCE)
        for m in (small, large):
            cc.record_reference(m, P_REF, {"sensor1": S_REF})
        cc.import_tuples(small, seed_tuples(args.small, 1))
        log(f"seeding {args.large:,} tuples in chunks of 10,000 ...")
        t0 = time.perf_counter()
        cc.import_tuples(large, seed_tuples(args.large, 2), chunk_size=10_000)
        seed_s = time.perf_counter() - t0
        res["seed"] = {"tuples": args.large, "chunks": math.ceil(args.large / 10_000),
                       "seconds": seed_s, "tuples_per_s": args.large / seed_s}
        assert cc.mapping(large).active_tuples == args.large
        assert cc.mapping(small).active_tuples == args.small

        # first estimates after seeding: the fit is built once per revision
        with httpx.Client(base_url=svc.url + API, timeout=300) as http:
            first = {}
            for name, m in (("small", small), ("large", large)):
                body = estimate_bodies(1, 99)
                first[name] = sequential(http, f"/mappings/{m.id}/estimate", body)[0] * 1e3
            res["first_estimate_after_seed_ms"] = first

        # -- throughput: bare endpoint vs estimate, same process, same load generator
        bodies = estimate_bodies(997, 7)
        headers = {"content-type": "application/json"}
        est_path = f"/mappings/{small.id}/estimate"

        def ping(http: httpx.Client, n: int) -> httpx.Response:
            return http.get("/ping")

        def estimate(http: httpx.Client, n: int) -> httpx.Response:
            return http.post(est_path, content=bodies[n % len(bodies)], headers=headers)

        log(f"throughput: {args.clients} clients, {args.duration:g} s per endpoint ...")
        tp_ping = load(svc, ping, clients=args.clients, duration=args.duration,
                       warmup=args.warmup)
        tp_est = load(svc, estimate, clients=args.clients, duration=args.duration,
                      warmup=args.warmup)
        res["throughput"] = {
            "ping": tp_ping, "estimate_small": tp_est,
            "ratio_estimate_to_ping": {
                "req_per_s": tp_est["req_per_s"] / tp_ping["req_per_s"],
                "p50": tp_est["p50_ms"] / tp_ping["p50_ms"],
                "p99": tp_est["p99_ms"] / tp_ping["p99_ms"],
                "server_cpu_per_req": tp_est["server_cpu_ms_per_req"]
                / tp_ping["server_cpu_ms_per_req"]},
        }

        # -- latency: 10^5 vs 10^2 active tuples, one client, interleaved
        log(f"latency: {args.requests} sequential estimates per mapping ...")
        with httpx.Client(base_url=svc.url + API, timeout=60) as http:
            lat_small: list[float] = []
            lat_large: list[float] = []
            seq = estimate_bodies(args.requests, 11)
            http.get("/ping")
            for i in range(0, len(seq), 50):
                chunk = seq[i:i + 50]
                lat_small += sequential(http, f"/mappings/{small.id}/estimate", chunk)
                lat_large += sequential(http, f"/mappings/{large.id}/estimate", chunk)
            s_small, s_large = summary(lat_small), summary(lat_large)
            res["latency"] = {
                "tuples_small": s_small, "tuples_large": s_large,
                "ratio_large_to_small": {"p50": s_large["p50_ms"] / s_small["p50_ms"],
                                     "p99": s_large["p99_ms"] / s_small["p99_ms"]}}

            # -- refit: add one tuple at 10^5, then the first estimate refits, the next not
            log(f"refit: {args.rounds} rounds at {args.large:,} tuples ...")
            rng = random.Random(5)
            adds, firsts, seconds_, revisions = [], [], [], []
            body = estimate_bodies(1, 12)
            for _ in range(args.rounds):
                x = rng.uniform(*RANGE)
                t0 = time.perf_counter()
                cc.add_tuple(large, x, sensor1(x) - S_REF)
                adds.append(time.perf_counter() - t0)
                a = sequential(http, f"/mappings/{large.id}/estimate", body)[0]
                t0 = time.perf_counter()
                r = http.post(f"/mappings/{large.id}/estimate", content=body[0], headers=headers)
                b = time.perf_counter() - t0
                revisions.append(r.json()["tuples_used"])
                firsts.append(a)
                seconds_.append(b)
            res["refit_large"] = {
                "rounds": args.rounds,
                "add_tuple_ms": {"median": statistics.median(adds) * 1e3,
                                 "max": max(adds) * 1e3},
                "first_estimate_ms": {"median": statistics.median(firsts) * 1e3,
                                      "max": max(firsts) * 1e3},
                "second_estimate_ms": {"median": statistics.median(seconds_) * 1e3,
                                       "max": max(seconds_) * 1e3},
                "tuples_used_after": revisions[-1],
                "cached_after_refit": statistics.median(seconds_) * 5 < statistics.median(firsts),
            }

            # -- a change while many controllers estimate: do they all refit?
            x = rng.uniform(*RANGE)
            cc.add_tuple(large, x, sensor1(x) - S_REF)
            res["refit_burst_large"] = burst(svc.url, f"/mappings/{large.id}/estimate", body[0],
                                           args.clients)
            res["refit_burst_large"]["single_refit_ms"] = res["refit_large"]["first_estimate_ms"][
                "median"]
    return res


def burst(url: str, path: str, body: bytes, clients: int) -> dict[str, float]:
    """``clients`` estimates sent at the same instant right after a change."""
    barrier = threading.Barrier(clients)
    lat = [0.0] * clients
    done = [0.0] * clients
    headers = {"content-type": "application/json"}
    https = [httpx.Client(base_url=url + API, timeout=300) for _ in range(clients)]
    for h in https:
        h.get("/ping")

    def worker(i: int) -> None:
        barrier.wait()
        t0 = time.perf_counter()
        https[i].post(path, content=body, headers=headers).raise_for_status()
        done[i] = time.perf_counter()
        lat[i] = done[i] - t0

    t0 = time.perf_counter()
    threads = [threading.Thread(target=worker, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = max(done) - t0
    for h in https:
        h.close()
    return {"clients": clients, "wall_ms": wall * 1e3, "p50_ms": pct(lat, 50) * 1e3,
            "max_ms": max(lat) * 1e3}


# ---------------------------------------------------------------------------- output


def n10(n: int) -> str:
    """10² for 100, 10⁵ for 100000, else the number."""
    e = round(math.log10(n)) if n > 0 else 0
    sup = str.maketrans("0123456789", "⁰¹²³⁴⁵⁶⁷⁸⁹")
    return f"10{str(e).translate(sup)}" if n == 10**e else f"{n:,}"


def table(rep: dict) -> str:
    r = rep["results"]
    m, c = rep["machine"], rep["config"]
    tp, lat, rf, bu = r["throughput"], r["latency"], r["refit_large"], r["refit_burst_large"]
    ratio = tp["ratio_estimate_to_ping"]
    sm, lg = n10(c["small"]), n10(c["large"])
    cpu = (f"  server CPU per request: ping {tp['ping']['server_cpu_ms_per_req']:.2f} ms, "
           f"estimate {tp['estimate_small']['server_cpu_ms_per_req']:.2f} ms "
           f"(ratio {ratio['server_cpu_per_req']:.1f}); CPU s in the window, client/server: "
           + ", ".join(f"{k} {tp[k]['client_cpu_s']:.1f}/{tp[k]['server_cpu_s']:.1f}"
                       for k in ("ping", "estimate_small")))
    lines = [
        f"ChangeCal API bench  {rep['when']}  {m['cpus']} CPUs, Python {m['python']}, "
        f"{m['database']}, {m['server']}",
        f"seeded {r['seed']['tuples']:,} tuples in {r['seed']['chunks']} chunks: "
        f"{r['seed']['seconds']:.1f} s ({r['seed']['tuples_per_s']:,.0f} tuples/s); "
        f"server RSS {rep.get('server_rss_mb') or float('nan'):.0f} MB",
        "",
        f"Throughput, {c['clients']} concurrent clients (threads, keep-alive), "
        f"{c['duration_s']:g} s each",
        f"  {'endpoint':<34}{'req/s':>10}{'p50 ms':>10}{'p99 ms':>10}",
        f"  {'GET  /ping (bare, no DB)':<34}{tp['ping']['req_per_s']:>10.0f}"
        f"{tp['ping']['p50_ms']:>10.1f}{tp['ping']['p99_ms']:>10.1f}",
        f"  {f'POST /estimate ({sm} tuples)':<34}{tp['estimate_small']['req_per_s']:>10.0f}"
        f"{tp['estimate_small']['p50_ms']:>10.1f}{tp['estimate_small']['p99_ms']:>10.1f}",
        f"  {'ratio estimate / ping':<34}{ratio['req_per_s']:>10.2f}{ratio['p50']:>10.2f}"
        f"{ratio['p99']:>10.2f}",
        cpu,
        "",
        f"Estimate latency, one client, {c['latency_requests']} requests each (interleaved)",
        f"  {'active tuples':<34}{'p50 ms':>10}{'p99 ms':>10}",
        f"  {sm:<34}{lat['tuples_small']['p50_ms']:>10.2f}"
        f"{lat['tuples_small']['p99_ms']:>10.2f}",
        f"  {lg:<34}{lat['tuples_large']['p50_ms']:>10.2f}"
        f"{lat['tuples_large']['p99_ms']:>10.2f}",
        f"  {f'ratio {lg} / {sm}':<34}{lat['ratio_large_to_small']['p50']:>10.2f}"
        f"{lat['ratio_large_to_small']['p99']:>10.2f}",
        "",
        f"Refit at {lg} tuples: add one tuple, then estimate ({rf['rounds']} rounds)",
        f"  {'':<34}{'median ms':>10}{'max ms':>10}",
        f"  {'POST /tuples (add one)':<34}{rf['add_tuple_ms']['median']:>10.1f}"
        f"{rf['add_tuple_ms']['max']:>10.1f}",
        f"  {'first estimate (refits)':<34}{rf['first_estimate_ms']['median']:>10.1f}"
        f"{rf['first_estimate_ms']['max']:>10.1f}",
        f"  {'second estimate (cached)':<34}{rf['second_estimate_ms']['median']:>10.2f}"
        f"{rf['second_estimate_ms']['max']:>10.2f}",
        f"  cached after the refit: {'yes' if rf['cached_after_refit'] else 'NO'}; "
        f"first estimates after seeding: {sm} {r['first_estimate_after_seed_ms']['small']:.1f} "
        f"ms, {lg} {r['first_estimate_after_seed_ms']['large']:.1f} ms",
        f"  {bu['clients']} estimates at once right after a change: wall {bu['wall_ms']:.0f} ms, "
        f"p50 {bu['p50_ms']:.0f} ms, max {bu['max_ms']:.0f} ms "
        f"(= {bu['wall_ms'] / bu['single_refit_ms']:.1f}× one refit)",
        "",
        f"bench took {rep['bench_seconds']:.0f} s",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clients", type=int, default=32)
    p.add_argument("--duration", type=float, default=6.0, help="seconds per throughput run")
    p.add_argument("--warmup", type=float, default=1.0)
    p.add_argument("--small", type=int, default=100)
    p.add_argument("--large", type=int, default=100_000)
    p.add_argument("--requests", type=int, default=500, help="sequential estimates per mapping")
    p.add_argument("--rounds", type=int, default=5, help="refit rounds")
    p.add_argument("--out", type=Path, default=ROOT / "bench-results" / "api.json")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    rep = run(args)
    print(table(rep))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rep, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
