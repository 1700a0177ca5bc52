"""Attempts and corrective loops are numbered within their mapping (issue 13, point 8: a new
mapping's first step read "attempt #318"): 1, 2, … per mapping, on the attempt, the loop, the
guidance step and the tuple they taught, never shared by two starts at once."""

from __future__ import annotations

import threading

import httpx

from tests.api.conftest import API, S_REF, distance_signal, post, rotation_signal
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION


def _attempt(client, mapping_id: int, x: float) -> dict:
    return post(client, f"/mappings/{mapping_id}/attempts",
                {"readings": {"sensor1": distance_signal(x)}})


def test_each_mapping_counts_its_own_attempts(client, distance):
    other = post(client, "/mappings", {**TABLE2_DISTANCE, "name": "Second belt"})
    post(client, f"/mappings/{other['id']}/reference",
         {"position": 100.0, "readings": {"sensor1": S_REF}})
    numbers = [_attempt(client, distance["id"], x)["number"] for x in (-50.0, 20.0, 90.0)]
    assert numbers == [1, 2, 3]
    first = _attempt(client, other["id"], 30.0)
    assert first["number"] == 1 and first["id"] > 3  # the id stays global, the number does not
    assert client.get(f"{API}/attempts/{first['id']}").json()["number"] == 1
    listed = client.get(f"{API}/mappings/{distance['id']}/attempts").json()
    assert sorted(a["number"] for a in listed) == [1, 2, 3]


def test_the_step_and_the_tuple_carry_the_attempts_number(client, distance):
    person = post(client, "/mappings", {**TABLE2_DISTANCE, "name": "Checked by a person",
                                        "check_by": "person"})
    post(client, f"/mappings/{person['id']}/reference",
         {"position": 100.0, "readings": {"sensor1": S_REF}})
    before = _attempt(client, distance["id"], 10.0)  # another mapping's attempt
    a = _attempt(client, person["id"], 60.0)
    assert a["id"] > before["id"] and a["number"] == 1
    (step,) = client.get(f"{API}/guidance").json()
    assert step["attempt_id"] == a["id"] and step["attempt_number"] == 1
    post(client, f"/attempts/{a['id']}/check", {"right": False, "guidance": "search"})
    post(client, f"/attempts/{a['id']}/position", {"position": 160.0})
    (t,) = client.get(f"{API}/mappings/{person['id']}/tuples").json()
    assert t["attempt_id"] == a["id"] and t["attempt_number"] == 1 and t["loop_number"] is None


def test_loops_are_numbered_per_mapping_and_their_tuples_say_so(client, rotation):
    numbers = []
    for angle in (6.0, -5.0):
        lp = post(client, f"/mappings/{rotation['id']}/loops",
                  {"readings": {"sensor1": 300.0 + rotation_signal(angle), "sensor2": 300.0}})
        applied = 0.0
        while lp["move"] is not None:
            applied += lp["move"]
            lp = post(client, f"/loops/{lp['id']}/readings", {
                "readings": {"sensor1": 300.0 + rotation_signal(angle - applied), "sensor2": 300.0},
                "after_move": lp["move_number"]})
        numbers.append(lp["number"])
    assert numbers == [1, 2]
    tuples = client.get(f"{API}/mappings/{rotation['id']}/tuples").json()
    assert tuples and {t["loop_number"] for t in tuples} <= {1, 2}
    assert all(t["attempt_number"] is None for t in tuples)


def test_simultaneous_starts_never_share_a_number(live_server):
    """Eight controllers start an attempt on one mapping at once, through uvicorn against the
    real database (SQLite and PostgreSQL): eight different numbers, 1 to 8."""
    with httpx.Client(base_url=live_server.url + API, timeout=30) as c:
        m = c.post("/mappings", json=TABLE2_DISTANCE).json()
        c.post(f"/mappings/{m['id']}/reference",
               json={"position": 100.0, "readings": {"sensor1": S_REF}})
        r = c.post("/mappings", json=TABLE2_ROTATION).json()
        c.post(f"/mappings/{r['id']}/reference",
               json={"position": 0.0, "readings": {"sensor1": 300.0, "sensor2": 300.0}})
    numbers: list[int] = []
    loops: list[int] = []
    barrier = threading.Barrier(12)

    def start(i: int) -> None:
        with httpx.Client(base_url=live_server.url + API, timeout=30) as cc:
            barrier.wait()
            if i < 8:
                a = cc.post(f"/mappings/{m['id']}/attempts",
                            json={"readings": {"sensor1": distance_signal(10.0 * i)}})
                assert a.status_code in (200, 201), a.text
                numbers.append(a.json()["number"])
            else:
                lp = cc.post(f"/mappings/{r['id']}/loops", json={
                    "readings": {"sensor1": 300.0 + rotation_signal(5.0 + i), "sensor2": 300.0}})
                assert lp.status_code in (200, 201), lp.text
                loops.append(lp.json()["number"])

    threads = [threading.Thread(target=start, args=(i,)) for i in range(12)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert sorted(numbers) == list(range(1, 9))
    assert sorted(loops) == [1, 2, 3, 4]


def test_the_sdk_reads_the_numbers(live_server):
    from changecal.sdk import ChangeCal

    with ChangeCal(live_server.url) as cc:
        d = cc.create_mapping(**{**TABLE2_DISTANCE, "check_by": "person"})
        cc.record_reference(d.id, position=100.0, readings={"sensor1": S_REF})
        a = cc.attempt(d.id, {"sensor1": distance_signal(30.0)})
        assert a.info.number == 1
        a.wrong(guidance="manual")
        (step,) = cc.pending_steps(d.id)
        assert step.attempt_number == 1
