"""The long schemathesis run of ``make fuzz``: at least 5,000 generated requests against a
fresh service (uvicorn in a subprocess on a random loopback port, a new SQLite database in a
temporary directory), every check; prints requests made, server errors and failures by check.
Exits 1 on any server error, failure or traceback in the service's log; the first distinct
tracebacks are printed, and ``--log PATH`` keeps the whole log. What is excluded, and why:
``tests/fuzz/harness.py``.

    .venv/bin/python bench/fuzz.py [--max-examples 60] [--seed N] [--max-time S] [--log PATH]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "backend"))

from changecal.localserver import free_port  # noqa: E402
from tests.fuzz import harness  # noqa: E402

MIN_REQUESTS = 5000


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-examples", type=int, default=60)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--max-time", type=float, default=900)
    ap.add_argument("--log", type=Path, default=None,
                    help="keep the service's log (stdout and stderr) at this path")
    ap.add_argument("--show-tracebacks", type=int, default=5,
                    help="print this many distinct tracebacks from the log (default 5)")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="changecal-fuzz-") as tmp:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        env = dict(os.environ, DATABASE_URL=f"sqlite:///{tmp}/changecal.sqlite3",
                   CHANGECAL_DATA_DIR=tmp, CHANGECAL_FRONTEND_DIR=f"{tmp}/no-frontend")
        log = open(Path(tmp) / "server.log", "w+")  # noqa: SIM115
        server = subprocess.Popen(
            [sys.executable, "-m", "changecal.cli", "serve", "--host", "127.0.0.1",
             "--port", str(port)], env=env, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
        try:
            deadline = time.monotonic() + 30
            while True:
                try:
                    if httpx.get(f"{url}/api/v1/health", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline or server.poll() is not None:
                    log.seek(0)
                    print(log.read(), file=sys.stderr)
                    raise SystemExit("the service did not start")
                time.sleep(0.1)
            report = harness.run(url, max_examples=args.max_examples, seed=args.seed,
                                 max_time=args.max_time)
        finally:
            server.terminate()
            server.wait(timeout=10)
        log.seek(0)
        text = log.read()
        log.close()
    if args.log is not None:
        args.log.write_text(text)
    found = harness.tracebacks(text)
    distinct = harness.distinct_tracebacks(found)
    tracebacks = len(found)
    print(report.summary())
    print(f"tracebacks in the service log: {tracebacks} ({len(distinct)} distinct)"
          + (f"; the log: {args.log}" if args.log is not None else ""))
    for (excerpt, count) in distinct[:args.show_tracebacks]:
        print(f"--- {count}x ---\n{excerpt}")
    ok = (report.requests >= MIN_REQUESTS and report.server_errors == 0 and not report.failures
          and not report.errors and tracebacks == 0)
    if report.requests < MIN_REQUESTS:
        print(f"only {report.requests} requests (< {MIN_REQUESTS}): raise --max-examples")
    print("OK" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
