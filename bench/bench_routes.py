"""Per-route cost of the ChangeCal API: the server's CPU per request as a ratio to ``/ping``'s,
and the SQL statements each request runs (issue 14's figures).

**CPU.** The real service (uvicorn, one process, 127.0.0.1) on a fresh SQLite database in a
temporary directory, as ``bench_api.py`` starts it. Through the API: a Distance mapping for the
reads (reference, seed tuples, a few attempts learned), one for the attempt writes and a
Rotation mapping for the corrective loops, every one with the estimator ``--estimator``
(pchip by default, as in ``bench_api.py``). Then, route by route, ``--requests`` sequential
requests from one keep-alive client, in ``--rounds`` rounds of all routes in turn; the server
process's CPU time (user + system, all its threads, read with nanosecond resolution from its
POSIX process CPU clock; ``/proc/<pid>/stat`` where that is not available) before and after
each window, divided by the number of requests. Each window follows as many ``/ping``s, and a
route's ratio is its CPU over theirs. What a request needs (an attempt waiting for its check, a
running loop) is made before its window. The writes run once without and once with an
``Idempotency-Key``.

**SQL.** The same scenario once more in this process, against a fresh app on a fresh database
(FastAPI's TestClient), with a ``before_cursor_execute`` listener on every SQLAlchemy engine:
the cursor executions of each request (``executemany`` is one), transaction control (``BEGIN``
/ ``BEGIN IMMEDIATE``) counted apart; no change to the service. The statements of one request
per route and count seen are written to ``bench-results/routes-sql.txt``.

Run from the project root::

    .venv/bin/python bench/bench_routes.py                  # about three minutes on 2 cores
    .venv/bin/python bench/bench_routes.py --requests 500 --sql-requests 50

Load generator and service share the machine; the server's CPU time is disturbed less by
other work than its wall time, but a busy machine still costs it cache misses.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import statistics
import sys
import tempfile
import threading
import time
import uuid
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_api import API, ROOT, Service, pct  # noqa: E402  (puts backend/ on the path)

P_REF = 500.0
RANGE = (-240.0, 240.0)
DISTANCE = dict(task_frame="conveyor", coordinate="translation_x", signal="sensor1",
                noise_band=5.0, motion_alters_signal=False, range_lo=RANGE[0],
                range_hi=RANGE[1])
ROTATION = dict(task_frame="conveyor", coordinate="rotation_z", signal="sensor1 - sensor2",
                noise_band=10.0, motion_alters_signal=True, range_lo=-10.0, range_hi=10.0)
S2 = 300.0  # sensor2 of the rotation (constant); sensor1 = S2 + rotation_signal at the reference


def sensor1(x: float) -> float:
    """A GP2D12-like raw reading of the rod displaced by x mm (falls off with distance)."""
    return 2000.0 * math.exp(-(300.0 + x) / 200.0)


S_REF = sensor1(0.0)


def rotation_signal(angle: float) -> float:
    return 90.0 * math.atan(angle / 4.0)


def displacement(rng: random.Random, lo: float, hi: float) -> float:
    """A displacement in ±[lo, hi]: far enough from the reference to be a change."""
    return rng.choice((-1.0, 1.0)) * rng.uniform(lo, hi)


# ---------------------------------------------------------------------------- the scenario

#: (method, path, JSON body or None)
Request = tuple[str, str, dict | None]

WRITE_CPU = 3.0          # issue 14: each attempt or loop write ≤ 3 × /ping's CPU
WRITE_SQL = (4, 6)       # ≤ 4 SQL statements per write, 6 with an Idempotency-Key


@dataclass
class Route:
    name: str
    write: bool
    prepare: Callable[[int], list[Request]]     # n requests, made ready before the window
    cpu_target: float | None = None             # × /ping
    sql_target: tuple[int, int | None] | None = None  # without, with an Idempotency-Key


def ok(r: httpx.Response) -> dict:
    if not 200 <= r.status_code < 300:
        raise RuntimeError(f"{r.request.method} {r.request.url.path}: {r.status_code} "
                           f"{r.text[:300]}")
    return r.json()


class Scenario:
    """The mappings a bench run works on, and the routes with their requests."""

    def __init__(self, http: httpx.Client, seed: int = 1, estimator: str = "pchip") -> None:
        self.http = http
        self.rng = random.Random(seed)
        self.estimator = estimator
        self.reads = self._distance("reads", seed_tuples=30, attempts=20)
        self.attempts = self._distance("attempt writes", seed_tuples=30, attempts=0)
        self.loops = ok(http.post("/mappings", json={"name": "Rotation: loops", **ROTATION,
                                                    "estimator": estimator}))["id"]
        ok(http.post(f"/mappings/{self.loops}/reference",
                     json={"position": 0.0, "readings": {"sensor1": S2, "sensor2": S2}}))
        ok(http.post(f"/mappings/{self.loops}/tuples/import", json={"tuples": [
            {"x": a, "s": rotation_signal(a)} for a in (-9, -6, -3, -1.5, 1.5, 3, 6, 9)]}))

    def _distance(self, tag: str, *, seed_tuples: int, attempts: int) -> int:
        http, rng = self.http, self.rng
        mid = ok(http.post("/mappings", json={"name": f"Distance: {tag}", **DISTANCE,
                                                    "estimator": self.estimator}))["id"]
        ok(http.post(f"/mappings/{mid}/reference",
                     json={"position": P_REF, "readings": {"sensor1": S_REF}}))
        xs = [rng.uniform(*RANGE) for _ in range(seed_tuples)]
        ok(http.post(f"/mappings/{mid}/tuples/import", json={"tuples": [
            {"x": x, "s": sensor1(x) - S_REF + rng.gauss(0.0, 0.5)} for x in xs]}))
        for _ in range(attempts):          # a history for the stats, by the controller's steps
            x = displacement(rng, 20.0, 200.0)
            att = ok(http.post(f"/mappings/{mid}/attempts",
                               json={"readings": {"sensor1": sensor1(x)}}))
            if abs(att["x_est"] - x) <= 5.0:
                ok(http.post(f"/attempts/{att['id']}/check", json={"right": True}))
            else:
                ok(http.post(f"/attempts/{att['id']}/check",
                             json={"right": False, "guidance": "search"}))
                ok(http.post(f"/attempts/{att['id']}/position", json={"position": P_REF + x}))
        return mid

    # -- what each route's requests need

    def _x(self) -> float:
        return displacement(self.rng, 20.0, 200.0)

    def _start_attempts(self, n: int) -> list[tuple[int, float]]:
        out = []
        for _ in range(n):
            x = self._x()
            att = ok(self.http.post(f"/mappings/{self.attempts}/attempts",
                                    json={"readings": {"sensor1": sensor1(x)}}))
            out.append((att["id"], x))
        return out

    def _loop_readings(self, angle: float, applied: float) -> dict:
        return {"sensor1": S2 + rotation_signal(angle - applied), "sensor2": S2}

    def _start_loops(self, n: int) -> list[tuple[dict, float]]:
        out = []
        while len(out) < n:
            angle = displacement(self.rng, 2.0, 9.0)
            lp = ok(self.http.post(f"/mappings/{self.loops}/loops",
                                   json={"readings": self._loop_readings(angle, 0.0)}))
            if lp["move"] is not None:
                out.append((lp, angle))
        return out

    def routes(self) -> list[Route]:
        m, a, lo = self.reads, self.attempts, self.loops

        def ping(n: int) -> list[Request]:
            return [("GET", "/ping", None)] * n

        def estimate(n: int) -> list[Request]:
            ok(self.http.post(f"/mappings/{m}/estimate",
                              json={"readings": {"sensor1": S_REF + 50}}))  # the fit, cached
            return [("POST", f"/mappings/{m}/estimate",
                     {"readings": {"sensor1": sensor1(self.rng.uniform(*RANGE))}})
                    for _ in range(n)]

        def start_attempt(n: int) -> list[Request]:
            return [("POST", f"/mappings/{a}/attempts", {"readings": {"sensor1": sensor1(x)}})
                    for x in (self._x() for _ in range(n))]

        def check_right(n: int) -> list[Request]:
            return [("POST", f"/attempts/{i}/check", {"right": True})
                    for i, _ in self._start_attempts(n)]

        def position(n: int) -> list[Request]:
            out = []
            for i, x in self._start_attempts(n):
                ok(self.http.post(f"/attempts/{i}/check",
                                  json={"right": False, "guidance": "search"}))
                out.append(("POST", f"/attempts/{i}/position", {"position": P_REF + x}))
            return out

        def start_loop(n: int) -> list[Request]:
            return [("POST", f"/mappings/{lo}/loops",
                     {"readings": self._loop_readings(displacement(self.rng, 2.0, 9.0), 0.0)})
                    for _ in range(n)]

        def loop_step(n: int) -> list[Request]:
            return [("POST", f"/loops/{lp['id']}/readings",
                     {"readings": self._loop_readings(angle, lp["move"]),
                      "after_move": lp["move_number"]})
                    for lp, angle in self._start_loops(n)]

        def abort(n: int) -> list[Request]:
            return [("POST", f"/loops/{lp['id']}/abort", {"reason": "bench"})
                    for lp, _ in self._start_loops(n)]

        def reference_check(n: int) -> list[Request]:
            return [("POST", f"/mappings/{a}/reference/check",
                     {"readings": {"sensor1": S_REF + self.rng.uniform(-1.0, 1.0)}})
                    for _ in range(n)]

        def get(path: str) -> Callable[[int], list[Request]]:
            return lambda n: [("GET", path, None)] * n

        w = WRITE_SQL
        return [
            Route("GET  /ping", False, ping),
            Route("POST estimate (cached fit)", False, estimate, 1.5, (1, None)),
            Route("GET  one mapping", False, get(f"/mappings/{m}"), 2.0),
            Route("GET  mappings (list of 3)", False, get("/mappings")),
            Route("POST start attempt", True, start_attempt, WRITE_CPU, w),
            Route("POST check attempt (right)", True, check_right, WRITE_CPU, w),
            Route("POST report position (search)", True, position, WRITE_CPU, w),
            Route("POST start loop", True, start_loop, WRITE_CPU, w),
            Route("POST loop observation step", True, loop_step, WRITE_CPU, w),
            Route("POST abort loop", True, abort, WRITE_CPU, w),
            Route("POST reference check", True, reference_check, None, w),
            Route("GET  tuples (list)", False, get(f"/mappings/{m}/tuples")),
            Route("GET  change function", False, get(f"/mappings/{m}/function")),
            Route("GET  stats", False, get(f"/mappings/{m}/stats")),
        ]


def send(http: httpx.Client, req: Request, key: bool) -> httpx.Response:
    method, path, body = req
    headers = {"Idempotency-Key": uuid.uuid4().hex} if key else None
    return http.request(method, path, json=body, headers=headers)


def variants(route: Route) -> list[bool]:
    """Without an Idempotency-Key, and for a write with one too."""
    return [False, True] if route.write else [False]


# ---------------------------------------------------------------------------- CPU, out of process


def cpu_clock(pid: int) -> tuple[Callable[[], float], str]:
    """Seconds of CPU the process ``pid`` has used (all its threads, the ended ones too): its
    POSIX process CPU clock, which Linux lets any process read (ns), else ``/proc/<pid>/stat``
    (clock ticks); and which of the two."""
    clock = ((~pid) << 3) | 2          # MAKE_PROCESS_CPUCLOCK(pid, CPUCLOCK_SCHED)
    try:
        time.clock_gettime(clock)
        return (lambda: time.clock_gettime(clock)), "process CPU clock, ns"
    except OSError:
        tick = os.sysconf("SC_CLK_TCK")

        def from_proc() -> float:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / tick
        return from_proc, "/proc/<pid>/stat, clock ticks"


def measure_cpu(args: argparse.Namespace, log: Callable[..., None]) -> dict:
    """Every route (and write variant) ``--rounds`` times in turn, ``--requests / --rounds``
    requests each time, each window right after as many ``/ping``s: a route's ratio is its
    CPU over that of the pings next to it, so that other work on the machine, which comes and
    goes, weighs on both alike."""
    out: dict = {}
    per_round = max(1, math.ceil(args.requests / args.rounds))
    with tempfile.TemporaryDirectory(prefix="changecal-routes-") as tmp:
        svc = Service(Path(tmp))
        try:
            svc.wait_ready()
            cpu, out["cpu_clock"] = cpu_clock(svc.proc.pid)
            acc: dict[tuple[str, bool], dict] = {}
            pings: list[float] = []            # ms per request, each /ping window
            with httpx.Client(base_url=svc.url + API, timeout=60) as http:

                def window(reqs: list[Request], key: bool) -> tuple[float, list[float]]:
                    lat = []
                    time.sleep(0.02)
                    c0 = cpu()
                    for req in reqs:
                        t0 = time.perf_counter()
                        ok(send(http, req, key))
                        lat.append(time.perf_counter() - t0)
                    return cpu() - c0, lat

                routes = Scenario(http, seed=args.seed, estimator=args.estimator).routes()
                ping_reqs = routes[0].prepare(per_round)
                for rnd in range(args.rounds):
                    for route in routes:
                        for key in variants(route):
                            reqs = route.prepare(per_round)
                            if not route.write:                # warm a read's path
                                for req in reqs[:3]:
                                    ok(send(http, req, key))
                            ping_s, _ = window(ping_reqs, False)
                            pings.append(ping_s / len(ping_reqs) * 1e3)
                            cpu_s, lat = window(reqs, key)
                            a = acc.setdefault((route.name, key), {
                                "route": route.name, "idempotency_key": key,
                                "cpu_target": route.cpu_target, "sql_target": route.sql_target,
                                "requests": 0, "cpu_s": 0.0, "ping_s": 0.0, "lat": []})
                            a["requests"] += len(reqs)
                            a["cpu_s"] += cpu_s
                            a["ping_s"] += ping_s
                            a["lat"] += lat
                    log(f"  round {rnd + 1}/{args.rounds}: /ping "
                        f"{statistics.median(pings[-len(acc):]):.3f} ms CPU (median)")
            rows = []
            for a in acc.values():
                lat = a.pop("lat")
                rows.append({**a, "cpu_ms": a["cpu_s"] / a["requests"] * 1e3,
                             "ratio": a["cpu_s"] / a["ping_s"],
                             "wall_p50_ms": pct(lat, 50) * 1e3, "wall_p99_ms": pct(lat, 99) * 1e3})
            rows[0]["cpu_ms"] = statistics.fmean(pings)      # /ping: all its windows
            out["rows"] = rows
            out["ping_windows_ms"] = pings
            out["server_rss_mb"] = svc.rss_mb()
        finally:
            svc.stop()
    return out


# ---------------------------------------------------------------------------- SQL, in process


@dataclass
class StatementCounter:
    """Every cursor execution of every SQLAlchemy engine of this process, while ``on``."""

    on: bool = False
    statements: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, conn, cursor, statement, parameters, context, executemany) -> None:  # noqa: ANN001
        if self.on:
            with self.lock:
                self.statements.append(" ".join(statement.split()))

    @contextmanager
    def counting(self) -> Iterator[list[str]]:
        with self.lock:
            self.statements = []
        self.on = True
        try:
            yield self.statements
        finally:
            self.on = False


def is_tx(statement: str) -> bool:
    return statement.split(" ", 1)[0].upper() in {"BEGIN", "COMMIT", "ROLLBACK", "SAVEPOINT",
                                                   "RELEASE"}


def measure_sql(args: argparse.Namespace, log: Callable[..., None]) -> dict:
    from sqlalchemy import Engine, event

    with warnings.catch_warnings():     # Starlette's advice to use httpx2: not this bench's
        warnings.simplefilter("ignore", DeprecationWarning)
        from fastapi.testclient import TestClient

    from changecal.config import Settings
    from changecal.main import create_app

    counter = StatementCounter()
    event.listen(Engine, "before_cursor_execute", counter)
    rows, samples = [], {}
    try:
        with tempfile.TemporaryDirectory(prefix="changecal-routes-sql-") as tmp:
            settings = Settings(database_url=f"sqlite:///{tmp}/bench.sqlite3", data_dir=tmp,
                                frontend_dir=Path(tmp) / "none", host="127.0.0.1",
                                auth="auto")
            app = create_app(settings)
            with TestClient(app, base_url="http://127.0.0.1" + API) as http:
                scenario = Scenario(http, seed=args.seed, estimator=args.estimator)
                for route in scenario.routes():
                    for key in variants(route):
                        counts, txs, seen = [], [], {}
                        for req in route.prepare(args.sql_requests):
                            with counter.counting() as st:
                                ok(send(http, req, key))
                            data = [s for s in st if not is_tx(s)]
                            counts.append(len(data))
                            txs.append(len(st) - len(data))
                            seen.setdefault(len(data), list(st))
                        samples[(route.name, key)] = [seen[n] for n in sorted(seen)]
                        rows.append({"route": route.name, "idempotency_key": key,
                                     "requests": len(counts),
                                     "sql_median": statistics.median(counts),
                                     "sql_min": min(counts), "sql_max": max(counts),
                                     "transactions": statistics.median(txs)})
                        log(f"  sql  {route.name:<32}{' +key' if key else '     '}"
                            f"{rows[-1]['sql_median']:6g}")
    finally:
        event.remove(Engine, "before_cursor_execute", counter)
    return {"rows": rows, "samples": samples}


# ---------------------------------------------------------------------------- output


def fmt_sql(row: dict | None) -> str:
    if row is None:
        return "-"
    med = f"{row['sql_median']:g}"
    return med if row["sql_min"] == row["sql_max"] else f"{med}({row['sql_min']}-{row['sql_max']})"


def fmt_load(load: tuple[float, ...] | None) -> str:
    return "/".join(f"{x:.1f}" for x in load) if load else "?"


def judge(row: dict, key_row: dict | None, sql: dict | None, sql_k: dict | None) -> str:
    """yes / no: what fails / — (no target): the worse variant, the worst request's SQL."""
    fails, judged = [], False
    if row["cpu_target"] is not None:
        judged = True
        worst = max(row["ratio"], key_row["ratio"] if key_row else 0.0)
        if worst > row["cpu_target"]:
            fails.append("CPU")
    if row["sql_target"] is not None and sql is not None:
        judged = True
        lim, lim_k = row["sql_target"]
        if sql["sql_max"] > lim or (lim_k is not None and sql_k is not None
                                    and sql_k["sql_max"] > lim_k):
            fails.append("SQL")
    return ("no: " + ", ".join(fails)) if fails else ("yes" if judged else "-")


def table(rep: dict) -> str:
    cpu_rows = rep["cpu"]["rows"]
    sql_rows = {(r["route"], r["idempotency_key"]): r for r in rep["sql"]["rows"]}
    key_cpu = {r["route"]: r for r in cpu_rows if r["idempotency_key"]}
    m, c = rep["machine"], rep["config"]
    lines = [
        f"ChangeCal per-route bench  {rep['when']}  {m['cpus']} CPUs, Python {m['python']}, "
        "SQLite (WAL), uvicorn 1 process on 127.0.0.1",
        f"CPU: the server process's (all threads; {rep['cpu']['cpu_clock']}), over "
        f"{c['requests']} sequential requests per route and variant from one keep-alive "
        f"client, in {c['rounds']} rounds of all routes in turn;",
        "  each route's ratio: its CPU over that of as many /pings just before each of its "
        "windows (/ping's own: the noise of that pairing); /ping's CPU per request over its "
        f"{len(rep['cpu']['ping_windows_ms'])} windows, ms: min "
        f"{min(rep['cpu']['ping_windows_ms']):.3f}, median "
        f"{statistics.median(rep['cpu']['ping_windows_ms']):.3f}, max "
        f"{max(rep['cpu']['ping_windows_ms']):.3f}.",
        f"SQL: cursor executions per request, in process, {c['sql_requests']} requests per "
        "route and variant: the median, (min-max) where they differ;",
        "  BEGIN not counted; tx = transactions per request (without a key).",
        "+key: the same write with an Idempotency-Key. p50: the client's wall time per "
        f"request. Every mapping's estimator: {c['estimator']}.",
        "",
        f"{'route':<31}{'CPU ms':>7}{'xping':>7}{'+key':>7}{'xping':>7}{'target':>7}"
        f"{'p50 ms':>8}{'SQL':>12}{'+key':>12}{'target':>7}{'tx':>3}  meets",
    ]
    for row in cpu_rows:
        if row["idempotency_key"]:
            continue
        name = row["route"]
        kr = key_cpu.get(name)
        sql, sql_k = sql_rows.get((name, False)), sql_rows.get((name, True))
        cpu_t = f"<={row['cpu_target']:g}" if row["cpu_target"] is not None else "-"
        sql_t = "-"
        if row["sql_target"] is not None:
            lim, lim_k = row["sql_target"]
            sql_t = f"<={lim}" + (f"/{lim_k}" if lim_k is not None else "")
        key_cols = (f"{kr['cpu_ms']:>7.2f}{kr['ratio']:>7.2f}" if kr
                    else f"{'-':>7}{'-':>7}")
        tx = f"{sql['transactions']:g}" if sql else "-"
        lines.append(
            f"{name:<31}{row['cpu_ms']:>7.2f}{row['ratio']:>7.2f}{key_cols}{cpu_t:>7}"
            f"{row['wall_p50_ms']:>8.2f}{fmt_sql(sql):>12}{fmt_sql(sql_k):>12}{sql_t:>7}"
            f"{tx:>3}  {judge(row, kr, sql, sql_k)}")
    lines += [
        "",
        "Targets (issue 14): an estimate <= 1.5 x /ping's CPU, a mapping read <= 2 x, each "
        "attempt or loop write <= 3 x;",
        "<= 4 SQL statements per write (6 with an Idempotency-Key), 1 per cached estimate. "
        "'meets' judges the worse of the two variants and the worst request's SQL.",
        f"Server RSS at the end {rep['cpu'].get('server_rss_mb') or float('nan'):.0f} MB; "
        f"the bench took {rep['bench_seconds']:.0f} s; load average (1, 5, 15 min) at the "
        f"start {fmt_load(m.get('loadavg_start'))}, at the end {fmt_load(m.get('loadavg_end'))}.",
    ]
    return "\n".join(lines)


def sql_dump(rep: dict) -> str:
    """The statements of one request per route and variant, and of one more for each other
    count seen (the first of each), for reading."""
    out = []
    for (name, key), requests in rep["sql"]["samples"].items():
        for statements in requests:
            out.append(f"== {name}{' (with Idempotency-Key)' if key else ''}: "
                       f"{sum(not is_tx(s) for s in statements)} statements")
            out += [f"  {s[:400]}" for s in statements]
            out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--requests", type=int, default=200,
                   help="sequential requests per route and variant for the CPU (default 200)")
    p.add_argument("--sql-requests", type=int, default=20,
                   help="requests per route and variant whose statements are counted")
    p.add_argument("--rounds", type=int, default=4,
                   help="the routes in turn this many times, --requests split among them")
    p.add_argument("--estimator", default="pchip",
                   help="every mapping's estimator (default pchip, as bench_api.py: a refit "
                        "costs little beside the service's own work; auto refits with "
                        "cross-validation)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--skip-sql", action="store_true")
    p.add_argument("--out", type=Path, default=ROOT / "bench-results" / "routes.json")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    log = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr,
                                                                  flush=True))
    t0 = time.perf_counter()
    rep: dict = {
        "when": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform(), "loadavg_start": os.getloadavg()},
        "config": {"requests": args.requests, "rounds": args.rounds,
                   "sql_requests": args.sql_requests, "estimator": args.estimator,
                   "seed": args.seed},
    }
    log(f"CPU per request, {args.requests} requests per route ...")
    rep["cpu"] = measure_cpu(args, log)
    log(f"SQL statements per request, {args.sql_requests} requests per route ...")
    rep["sql"] = {"rows": [], "samples": {}} if args.skip_sql else measure_sql(args, log)
    rep["bench_seconds"] = time.perf_counter() - t0
    rep["machine"]["loadavg_end"] = os.getloadavg()
    print(table(rep))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    (args.out.parent / "routes-sql.txt").write_text(sql_dump(rep) + "\n")
    rep["sql"]["samples"] = {f"{n}{' +key' if k else ''}": s
                             for (n, k), s in rep["sql"]["samples"].items()}
    args.out.write_text(json.dumps(rep, indent=2) + "\n")
    print(f"wrote {args.out} and {args.out.parent / 'routes-sql.txt'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
