"""Measures what four large bodies sent without a token do to a real service: its resident memory
before, at the peak and after, and how long ``GET /health`` takes meanwhile. Not a test (the
figures are in docs/decisions.md); run it by hand:

    .venv/bin/python -m tests.security.measure_body_cap                       # this tree
    .venv/bin/python -m tests.security.measure_body_cap --max-body-bytes 0    # the cap disabled
    .venv/bin/python -m tests.security.measure_body_cap --auth required       # tokens required
    PYTHONPATH=/other/tree/backend .venv/bin/python -m tests.security.measure_body_cap  # another

Each body is a syntactically valid tuple import of ``--mb`` MB (the issue's 66 MB), sent at
once from four threads to ``POST /mappings/1/tuples/import``; ``/health`` is polled every 50 ms
from another thread. Traffic goes to 127.0.0.1 only, and the run stops by itself.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import httpx

from tests.security.measured import measured_service, rss_mib


def body_of(mb: int) -> bytes:
    item = b'{"x": 1.25, "s": -3.5}, '
    n = mb * 1000 * 1000 // len(item)
    return b'{"tuples": [' + item * (n - 1) + b'{"x": 1.25, "s": -3.5}], "dry_run": true}'


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--auth", default="open", choices=["open", "required"])
    parser.add_argument("--max-body-bytes", type=int, default=None,
                        help="CHANGECAL_MAX_BODY_BYTES (default: the service's default)")
    parser.add_argument("--mb", type=int, default=66, help="size of each body in MB")
    parser.add_argument("--bodies", type=int, default=4)
    args = parser.parse_args()

    env = {"CHANGECAL_AUTH": args.auth}
    if args.max_body_bytes is not None:
        env["CHANGECAL_MAX_BODY_BYTES"] = str(args.max_body_bytes)
    with measured_service(env, admin_token=args.auth == "required") as svc:
        url = svc.url
        with httpx.Client(base_url=url + "/api/v1", headers=svc.headers, timeout=30) as c:
            for _ in range(20):
                c.get("/health")
        time.sleep(1.0)
        before, _ = rss_mib(svc.pid)
        body = body_of(args.mb)
        statuses: list[str] = []
        latencies: list[float] = []
        done = threading.Event()

        def send() -> None:
            try:
                with httpx.Client(timeout=300) as c:  # no token
                    r = c.post(f"{url}/api/v1/mappings/{svc.mapping_id}/tuples/import", content=body,
                               headers={"Content-Type": "application/json"})
                    statuses.append(str(r.status_code))
            except httpx.HTTPError as exc:
                statuses.append(type(exc).__name__)

        def poll() -> None:
            with httpx.Client(timeout=60) as c:
                while not done.is_set():
                    t0 = time.monotonic()
                    c.get(f"{url}/api/v1/health")
                    latencies.append(time.monotonic() - t0)
                    time.sleep(0.05)

        poller = threading.Thread(target=poll, daemon=True)
        poller.start()
        time.sleep(0.3)
        t0 = time.monotonic()
        senders = [threading.Thread(target=send) for _ in range(args.bodies)]
        for t in senders:
            t.start()
        for t in senders:
            t.join(300)
        elapsed = time.monotonic() - t0
        time.sleep(1.0)
        done.set()
        poller.join(60)
        after, peak = rss_mib(svc.pid)
        latencies.sort()
        print(json.dumps({
            "code": sys.modules["changecal"].__file__,
            "auth": args.auth, "max_body_bytes": args.max_body_bytes,
            "bodies": f"{args.bodies} x {args.mb} MB", "statuses": sorted(statuses),
            "seconds": round(elapsed, 2),
            "rss_mib": {"before": round(before), "peak": round(peak), "after": round(after)},
            "health_ms": {"p50": round(latencies[len(latencies) // 2] * 1000, 1),
                          "max": round(latencies[-1] * 1000, 1), "n": len(latencies)},
        }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
