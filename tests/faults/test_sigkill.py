"""SIGKILL in the middle of a load of concurrent controllers, then a restart on the same
database: every acknowledged tuple is there exactly once, nothing is half-written, every open
attempt or loop is continued or aborted by its controller, and the retries of the requests
that were in flight (same Idempotency-Key) create no duplicates."""

from __future__ import annotations

import threading
import time

import httpx

from tests.conftest import wipe
from tests.faults.harness import (
    API,
    P_REF,
    Controller,
    Ledger,
    ServiceProcess,
    check_database,
    distance_signal,
    replay_acknowledged,
    rotation_signal,
    setup_mappings,
)

CONTROLLERS = 8


def test_sigkill_mid_load_loses_nothing_acknowledged(database_url, tmp_path, record_property):
    wipe(database_url)
    service = ServiceProcess(database_url, tmp_path).start()
    try:
        distance_id, rotation_id = setup_mappings(service.url)
        ledger, stop, outage = Ledger(), threading.Event(), threading.Event()
        controllers = [Controller(i, [service.url], distance_id, rotation_id, ledger, stop,
                                  outage=outage) for i in range(CONTROLLERS)]
        for c in controllers:
            c.start()
        time.sleep(3.0)
        before_kill = len(ledger.requests)
        service.kill()                              # mid-load: requests are in flight
        outage.set()
        time.sleep(0.5)                             # controllers keep retrying meanwhile
        service.start()                             # same port, same database
        time.sleep(2.5)
        stop.set()
        for c in controllers:
            c.join(40)
        assert not any(c.is_alive() for c in controllers)
        assert ledger.errors == []
        assert before_kill > 20, "the load did not get going before the kill"
        assert ledger.retried_after_failure > 0, "no request was in flight at the kill"
        assert all(c.cycles > 0 for c in controllers)
        assert sum(c.gave_up_after_outage for c in controllers) > 0
        replay_acknowledged(service.url, ledger)
        counts = check_database(database_url, ledger)
        assert counts["open_attempts"] == 0 and counts["running_loops"] == 0, counts
        assert counts["tuples_found"] == counts["tuples_acknowledged"], counts
        for key, value in counts.items():
            record_property(key, value)
        print(f"\nSIGKILL ({database_url.split(':')[0]}): {counts}, "
              f"{ledger.retried_after_failure} requests retried across the kill")
    finally:
        service.stop()


def test_open_work_left_by_a_kill_can_be_continued_or_aborted(database_url, tmp_path):
    """An attempt and a loop opened before the kill are finished or aborted after it."""
    wipe(database_url)
    service = ServiceProcess(database_url, tmp_path).start()
    try:
        distance_id, rotation_id = setup_mappings(service.url)
        with httpx.Client(base_url=service.url + API, timeout=10) as c:
            a1 = c.post(f"/mappings/{distance_id}/attempts",
                        json={"readings": {"sensor1": distance_signal(50.0)}}).json()
            a2 = c.post(f"/mappings/{distance_id}/attempts",
                        json={"readings": {"sensor1": distance_signal(-80.0)}}).json()
            c.post(f"/attempts/{a2['id']}/check", json={"right": False, "guidance": "search"})
            rd = {"readings": {"sensor1": 300.0 + rotation_signal(6.0), "sensor2": 300.0}}
            l1 = c.post(f"/mappings/{rotation_id}/loops", json=rd).json()
            l2 = c.post(f"/mappings/{rotation_id}/loops", json=rd).json()
        service.kill()
        service.start()
        with httpx.Client(base_url=service.url + API, timeout=10) as c:
            r = c.post(f"/attempts/{a1['id']}/check", json={"right": False})
            assert r.status_code == 200 and r.json()["state"] == "awaiting_guidance", r.text
            r = c.post(f"/attempts/{a1['id']}/cancel", json={"reason": "after restart"})
            assert r.json()["state"] == "cancelled", r.text
            r = c.post(f"/attempts/{a2['id']}/position", json={"position": P_REF - 80.0})
            assert r.json()["state"] == "learned", r.text
            applied, lp = 0.0, l1
            while lp["move"] is not None:
                applied += lp["move"]
                lp = c.post(f"/loops/{lp['id']}/readings", json={"readings": {
                    "sensor1": 300.0 + rotation_signal(6.0 - applied), "sensor2": 300.0},
                    "after_move": lp["move_number"]}).json()
            assert lp["status"] == "aligned" and lp["tuples_learned"] == lp["moves"] > 0
            r = c.post(f"/loops/{l2['id']}/abort", json={"reason": "after restart"})
            assert r.json()["status"] == "aborted", r.text
        counts = check_database(database_url, Ledger())
        assert counts["open_attempts"] == 0 and counts["running_loops"] == 0
        assert counts["tuples_found"] == 1 + lp["tuples_learned"]
    finally:
        service.stop()
