"""The service the measure scripts (``measure_*.py``) run: ``changecal serve`` in a process of
its own on a fresh SQLite database in a temporary folder, its settings from the environment,
with the Distance mapping of Table 2 and its reference."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

from changecal.localserver import free_port, wait_healthy

DISTANCE = {"name": "Distance", "coordinate": "translation_x", "signal": "sensor1",
            "noise_band": 5.0, "motion_alters_signal": False, "range_lo": -240.0,
            "range_hi": 240.0}


@dataclass(frozen=True)
class Measured:
    url: str
    pid: int
    mapping_id: int
    headers: dict[str, str]


def rss_mib(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) of ``pid`` in MiB: now, and the peak so far."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("VmRSS", "VmHWM"):
            fields[name] = int(value.split()[0]) / 1024
    return fields["VmRSS"], fields["VmHWM"]


@contextmanager
def measured_service(env: dict[str, str], *, admin_token: bool = False) -> Iterator[Measured]:
    """The service with ``CHANGECAL_*`` settings ``env``; ``admin_token``: an admin token is
    made first (a service that requires tokens will not start without one)."""
    with tempfile.TemporaryDirectory() as tmp:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        full = dict(os.environ, DATABASE_URL=f"sqlite:///{tmp}/measure.sqlite3",
                    CHANGECAL_DATA_DIR=tmp, CHANGECAL_FRONTEND_DIR=f"{tmp}/no-frontend",
                    CHANGECAL_HOST="127.0.0.1", **env)
        cli = [sys.executable, "-m", "changecal.cli"]
        subprocess.run([*cli, "migrate"], env=full, check=True, capture_output=True)
        headers: dict[str, str] = {}
        if admin_token:
            out = subprocess.run([*cli, "tokens", "create", "--name", "m", "--role", "admin"],
                                 env=full, check=True, capture_output=True, text=True).stdout
            headers["Authorization"] = "Bearer " + next(w for w in out.split()
                                                        if w.startswith("cc_"))
        proc = subprocess.Popen([*cli, "serve", "--host", "127.0.0.1", "--port", str(port),
                                 "--log-level", "warning"], env=full,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_healthy(url, proc, 30)
            with httpx.Client(base_url=url + "/api/v1", headers=headers, timeout=30) as c:
                r = c.post("/mappings", json=DISTANCE)
                assert r.status_code == 201, r.text
                m = r.json()
                c.post(f"/mappings/{m['id']}/reference",
                       json={"position": 100.0, "readings": {"sensor1": 400.0}}).raise_for_status()
            yield Measured(url, proc.pid, m["id"], headers)
        finally:
            proc.terminate()
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(15)
