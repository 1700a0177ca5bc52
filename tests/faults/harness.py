"""Helpers of the fault tests: the service as a subprocess, simulated controllers that retry
with the same Idempotency-Key, and a consistency check of the database after the fact."""

from __future__ import annotations

import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import httpx
from sqlalchemy import create_engine, text

from changecal.localserver import wait_healthy
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION, free_port

API = "/api/v1"
S_REF = 400.0
P_REF = 100.0
TERMINAL_ATTEMPT = {"learned", "rejected", "cancelled"}


def distance_signal(x: float) -> float:
    return S_REF - 150.0 * math.tanh(x / 120.0) - 0.1 * x


def rotation_signal(angle: float) -> float:
    return 90.0 * math.atan(angle / 4.0)


class ServiceProcess:
    """``changecal serve`` in a subprocess on a loopback port; ``kill()`` sends SIGKILL."""

    def __init__(self, database_url: str, tmp: Path, port: int | None = None) -> None:
        self.database_url = database_url
        self.tmp = tmp
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self.log = tmp / f"service-{self.port}.log"

    def start(self, timeout: float = 30.0) -> ServiceProcess:
        env = dict(os.environ, DATABASE_URL=self.database_url, CHANGECAL_DATA_DIR=str(self.tmp),
                   CHANGECAL_FRONTEND_DIR=str(self.tmp / "no-frontend"),
                   CHANGECAL_SSE_POLL_SECONDS="0.2", CHANGECAL_AUTH="open")
        with open(self.log, "ab") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "changecal.cli", "serve", "--host", "127.0.0.1",
                 "--port", str(self.port), "--log-level", "warning"],
                env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            wait_healthy(self.url, self.proc, timeout)
        except RuntimeError as exc:
            raise RuntimeError(f"{exc}: {self.log.read_text()[-3000:]}") from None
        return self

    def kill(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)

    def __enter__(self) -> ServiceProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def setup_mappings(url: str) -> tuple[int, int]:
    """The paper's Distance (Case 1) and Rotation (Case 2) mappings, with references."""
    with httpx.Client(base_url=url + API, timeout=30) as c:
        d = c.post("/mappings", json=TABLE2_DISTANCE)
        assert d.status_code == 201, d.text
        r = c.post(f"/mappings/{d.json()['id']}/reference",
                   json={"position": P_REF, "readings": {"sensor1": S_REF}})
        assert r.status_code in (200, 201), r.text
        rot = c.post("/mappings", json=TABLE2_ROTATION)
        assert rot.status_code == 201, rot.text
        r = c.post(f"/mappings/{rot.json()['id']}/reference",
                   json={"position": 0.0, "readings": {"sensor1": 300.0, "sensor2": 300.0}})
        assert r.status_code in (200, 201), r.text
        return d.json()["id"], rot.json()["id"]


@dataclass
class Ledger:
    """What the service acknowledged (2xx), by attempt id and loop id."""

    attempts: dict[int, dict] = field(default_factory=dict)    # newest acknowledged answer
    loops: dict[int, dict] = field(default_factory=dict)
    requests: list[tuple[str, dict, str, dict]] = field(default_factory=list)  # path, body, key, answer
    retried_after_failure: int = 0
    errors: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def ack(self, path: str, body: dict, key: str, answer: dict) -> None:
        with self.lock:
            self.requests.append((path, body, key, answer))
            if "/loops" in path:
                self.loops[answer["id"]] = answer
            else:
                self.attempts[answer["id"]] = answer

    @property
    def learned_attempts(self) -> int:
        return sum(1 for a in self.attempts.values() if a["state"] == "learned")

    @property
    def loop_tuples(self) -> int:
        return sum(lp["tuples_learned"] for lp in self.loops.values() if lp["status"] == "aligned")


class Controller(threading.Thread):
    """A robot controller: attempts on Distance and corrective loops on Rotation, each write
    with an Idempotency-Key that is reused, with backoff, until the service answers."""

    def __init__(self, index: int, urls: list[str], distance_id: int, rotation_id: int,
                 ledger: Ledger, stop: threading.Event, *, retry_for: float = 30.0,
                 outage: threading.Event | None = None) -> None:
        super().__init__(daemon=True, name=f"controller-{index}")
        self.index = index
        self.urls = urls
        self.distance_id = distance_id
        self.rotation_id = rotation_id
        self.ledger = ledger
        self.stop_event = stop
        self.retry_for = retry_for
        self.rng = random.Random(index)
        self.outage = outage            # set by the test once the service was killed
        self.gave_up_after_outage = False
        self.cycles = 0
        self.clients = [httpx.Client(base_url=u + API, timeout=10) for u in urls]

    def post(self, path: str, body: dict) -> dict:
        key = f"c{self.index}-{uuid.uuid4().hex}"
        deadline = time.monotonic() + self.retry_for
        failed = False
        delay = 0.05
        while True:
            client = self.clients[self.rng.randrange(len(self.clients))]
            try:
                r = client.post(path, json=body, headers={"Idempotency-Key": key})
            except httpx.TransportError:
                r = None
            if r is not None and r.status_code < 500:
                if not 200 <= r.status_code < 300:
                    raise AssertionError(f"{path} {body}: {r.status_code} {r.text}")
                answer = r.json()
                self.ledger.ack(path, body, key, answer)
                if failed:
                    with self.ledger.lock:
                        self.ledger.retried_after_failure += 1
                return answer
            if r is not None and r.status_code != 503:
                raise AssertionError(f"{path}: {r.status_code} {r.text}")
            failed = True
            if time.monotonic() > deadline:
                raise TimeoutError(f"{path}: no answer for {self.retry_for} s")
            time.sleep(delay)
            delay = min(delay * 2, 0.5)

    def _abandon_now(self) -> bool:
        """After the restart, even controllers cancel what they had open (once)."""
        if self.outage is not None and self.outage.is_set() and not self.gave_up_after_outage \
                and self.index % 2 == 0:
            self.gave_up_after_outage = True
            return True
        return False

    def attempt(self) -> None:
        x = self.rng.uniform(-200.0, 200.0)
        att = self.post(f"/mappings/{self.distance_id}/attempts",
                        {"readings": {"sensor1": distance_signal(x)}})
        if self._abandon_now():
            self.post(f"/attempts/{att['id']}/cancel", {"reason": "cell restarted"})
            return
        if abs(att["x_est"] - x) <= 5.0:
            att = self.post(f"/attempts/{att['id']}/check", {"right": True})
        else:
            att = self.post(f"/attempts/{att['id']}/check", {"right": False, "guidance": "search"})
            if self._abandon_now():
                self.post(f"/attempts/{att['id']}/cancel", {"reason": "cell restarted"})
                return
            att = self.post(f"/attempts/{att['id']}/position", {"position": P_REF + x})
        assert att["state"] == "learned", att

    def loop(self) -> None:
        angle = self.rng.uniform(-9.0, 9.0)

        def readings(applied: float) -> dict:
            return {"readings": {"sensor1": 300.0 + rotation_signal(angle - applied),
                                 "sensor2": 300.0}}

        lp = self.post(f"/mappings/{self.rotation_id}/loops", readings(0.0))
        applied = 0.0
        while lp["move"] is not None:
            if self._abandon_now() or len(lp["steps"]) > 30:
                lp = self.post(f"/loops/{lp['id']}/abort", {"reason": "cell restarted"})
                assert lp["status"] == "aborted"
                return
            applied += lp["move"]
            lp = self.post(f"/loops/{lp['id']}/readings",
                           {**readings(applied), "after_move": lp["move_number"]})
        assert lp["status"] != "running", lp

    def run(self) -> None:
        try:
            while not self.stop_event.is_set():
                if self.rng.random() < 0.5:
                    self.attempt()
                else:
                    self.loop()
                self.cycles += 1
        except Exception as exc:  # noqa: BLE001 - reported by the test
            self.ledger.errors.append(f"{self.name}: {type(exc).__name__}: {exc}")
        finally:
            for c in self.clients:
                c.close()


def check_database(database_url: str, ledger: Ledger) -> dict:
    """Nothing half-written, every acknowledged tuple there exactly once. Returns counts."""
    engine = create_engine(database_url)
    try:
        with engine.connect() as conn:
            attempts = {r.id: r for r in conn.execute(text(
                "SELECT id, state FROM attempts"))}
            loops = {r.id: r for r in conn.execute(text(
                "SELECT id, status, moves FROM loops"))}
            by_attempt: dict[int, int] = {}
            by_loop: dict[int, int] = {}
            for r in conn.execute(text("SELECT attempt_id, loop_id FROM tuples")):
                if r.attempt_id is not None:
                    by_attempt[r.attempt_id] = by_attempt.get(r.attempt_id, 0) + 1
                if r.loop_id is not None:
                    by_loop[r.loop_id] = by_loop.get(r.loop_id, 0) + 1
            steps: dict[int, list[int]] = {}
            for r in conn.execute(text("SELECT loop_id, k FROM loop_steps ORDER BY loop_id, k")):
                steps.setdefault(r.loop_id, []).append(r.k)
            n_tuples = conn.execute(text("SELECT count(*) FROM tuples")).scalar_one()
    finally:
        engine.dispose()

    # nothing half-written
    for aid, row in attempts.items():
        want = 1 if row.state == "learned" else 0
        assert by_attempt.get(aid, 0) == want, f"attempt {aid} {row.state}: {by_attempt.get(aid)}"
    for lid, row in loops.items():
        ks = steps.get(lid, [])
        assert ks == list(range(len(ks))), f"loop {lid}: steps {ks} have gaps"
        assert len(ks) == row.moves + 1, f"loop {lid}: {row.moves} moves, steps {ks}"
        if row.status == "aligned":
            assert by_loop.get(lid, 0) == row.moves, f"loop {lid}: {by_loop.get(lid)} tuples"
        else:
            assert by_loop.get(lid, 0) == 0, f"loop {lid} {row.status} has tuples"
    assert set(by_attempt) <= set(attempts) and set(by_loop) <= set(loops)
    # every acknowledged answer is there, exactly once
    acked_tuples = 0
    for aid, ans in ledger.attempts.items():
        assert aid in attempts, f"acknowledged attempt {aid} is missing"
        if ans["state"] == "learned":
            assert attempts[aid].state == "learned"
            assert by_attempt.get(aid) == 1
            acked_tuples += 1
    for lid, ans in ledger.loops.items():
        assert lid in loops, f"acknowledged loop {lid} is missing"
        assert len(steps.get(lid, [])) >= len(ans["steps"]), f"loop {lid} lost steps"
        if ans["status"] != "running":
            assert loops[lid].status == ans["status"]
        if ans["status"] == "aligned":
            assert by_loop.get(lid, 0) == ans["tuples_learned"]
            acked_tuples += ans["tuples_learned"]
    return {"attempts": len(attempts), "loops": len(loops), "tuples_found": n_tuples,
            "tuples_acknowledged": acked_tuples,
            "open_attempts": sum(1 for r in attempts.values() if r.state not in TERMINAL_ATTEMPT),
            "running_loops": sum(1 for r in loops.values() if r.status == "running")}


def replay_acknowledged(url: str, ledger: Ledger, n: int = 30) -> None:
    """Send acknowledged requests again with their keys: the first answer, nothing new."""
    rng = random.Random(5)
    with httpx.Client(base_url=url + API, timeout=30) as c:
        for path, body, key, answer in rng.sample(ledger.requests, min(n, len(ledger.requests))):
            r = c.post(path, json=body, headers={"Idempotency-Key": key})
            assert r.status_code in (200, 201), r.text
            got = r.json()
            assert got["id"] == answer["id"]
            assert got.get("state", got.get("status")) == answer.get("state", answer.get("status"))
            assert len(got.get("steps", [])) == len(answer.get("steps", []))
