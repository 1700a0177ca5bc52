"""Measures what many open event streams cost a real service: its CPU time while idle, its
resident memory, and the latency of estimates meanwhile. Not a test (the figures are in
docs/decisions.md); run it by hand:

    .venv/bin/python -m tests.security.measure_streams --streams 1000        # this tree
    PYTHONPATH=/other/tree/backend .venv/bin/python -m tests.security.measure_streams  # another

The service runs in open mode on SQLite (the stream and connection caps raised to let
``--streams`` in). The
streams are opened from one asyncio client, then, with all of them open: the server's CPU
seconds over ``--idle`` seconds of nothing happening, and ``--estimates`` sequential
``POST /estimate`` (p50 and max). Traffic goes to 127.0.0.1 only, and the run stops by itself.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import time
from pathlib import Path

import httpx

from tests.security.measured import measured_service, rss_mib


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def hold_streams(url: str, n: int, opened: asyncio.Event, stop: asyncio.Event,
                       codes: list[int]) -> None:
    limits = httpx.Limits(max_connections=None, max_keepalive_connections=0)
    async with httpx.AsyncClient(timeout=httpx.Timeout(60.0, read=None), limits=limits) as c:
        async def one() -> None:
            async with c.stream("GET", f"{url}/api/v1/events/stream") as r:
                codes.append(r.status_code)
                if len(codes) == n:
                    opened.set()
                if r.status_code != 200:
                    return
                async for _ in r.aiter_lines():
                    if stop.is_set():
                        return

        tasks = [asyncio.create_task(one()) for _ in range(n)]
        await stop.wait()
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


def estimates(url: str, mapping_id: int, count: int) -> list[float]:
    out = []
    with httpx.Client(base_url=url + "/api/v1", timeout=60) as c:
        for i in range(count):
            t0 = time.perf_counter()
            r = c.post(f"/mappings/{mapping_id}/estimate",
                       json={"readings": {"sensor1": 400.0 - (i % 50)}})
            out.append(time.perf_counter() - t0)
            r.raise_for_status()
    return out


async def run(url: str, pid: int, mapping_id: int, args: argparse.Namespace) -> dict:
    opened, stop = asyncio.Event(), asyncio.Event()
    codes: list[int] = []
    holder = asyncio.create_task(hold_streams(url, args.streams, opened, stop, codes))
    if args.streams:
        await asyncio.wait_for(opened.wait(), 120)
    await asyncio.sleep(2.0)
    cpu0 = cpu_seconds(pid)
    await asyncio.sleep(args.idle)
    idle_cpu = cpu_seconds(pid) - cpu0
    lat = await asyncio.to_thread(estimates, url, mapping_id, args.estimates)
    rss, _ = rss_mib(pid)
    stop.set()
    await holder
    lat.sort()
    return {"streams": args.streams, "opened": sum(c == 200 for c in codes),
            "refused": sum(c != 200 for c in codes),
            "idle_cpu_share": round(idle_cpu / args.idle, 3), "rss_mib": round(rss),
            "estimate_p50_ms": round(lat[len(lat) // 2] * 1000, 1),
            "estimate_max_ms": round(lat[-1] * 1000, 1)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--streams", type=int, default=1000)
    parser.add_argument("--idle", type=float, default=10.0)
    parser.add_argument("--estimates", type=int, default=200)
    args = parser.parse_args()
    env = {"CHANGECAL_AUTH": "open", "CHANGECAL_SSE_MAX_STREAMS": str(max(args.streams, 1)),
           "CHANGECAL_SSE_MAX_STREAMS_PER_CREDENTIAL": str(max(args.streams, 1)),
           "CHANGECAL_MAX_CONNECTIONS": str(args.streams + 100)}
    with measured_service(env) as svc:
        print(asyncio.run(run(svc.url, svc.pid, svc.mapping_id, args)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
