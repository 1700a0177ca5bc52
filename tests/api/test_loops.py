"""Corrective loops (Case 2) over HTTP: relative moves, the end, unwinding into tuples."""

from __future__ import annotations

import pytest

from tests.api.conftest import API, post, rotation_signal


def readings(angle_left: float, after_move: int | None = None) -> dict:
    body: dict = {"readings": {"sensor1": 300.0 + rotation_signal(angle_left), "sensor2": 300.0}}
    if after_move is not None:
        body["after_move"] = after_move
    return body


def run_loop(client, mapping, x_star):
    loop = post(client, f"/mappings/{mapping['id']}/loops", readings(x_star))
    applied = 0.0
    while loop["move"] is not None:
        applied += loop["move"]
        loop = post(client, f"/loops/{loop['id']}/readings",
                    readings(x_star - applied, loop["move_number"]))
    return loop, applied


def test_loop_aligns_and_unwinds_one_tuple_per_step(client, rotation):
    loop, applied = run_loop(client, rotation, 7.0)
    assert loop["status"] == "aligned" and loop["reason"] == "within_noise_band"
    assert abs(rotation_signal(7.0 - applied)) <= 10.0
    assert loop["moves"] == len(loop["steps"]) - 1 == loop["tuples_learned"]
    assert loop["correction"] == pytest.approx(applied)
    tuples = client.get(f"{API}/mappings/{rotation['id']}/tuples").json()
    assert {t["source"] for t in tuples} == {"corrective_loop"}
    assert all(t["loop_id"] == loop["id"] for t in tuples)
    # each tuple is (C - c_j, s_j): the first is the whole displacement at the first reading
    # (f_est was the initial line, a guess: no residual correction from it)
    assert tuples[0]["x"] == pytest.approx(applied)
    assert tuples[0]["s"] == pytest.approx(rotation_signal(7.0))
    u = loop["unwinding"]
    assert u["root_method"] == "paper" and "guess" in u["root_reason"]
    assert u["root"] == pytest.approx(applied) and u["dropped"] == []
    assert loop["tuples_dropped"] == 0 and loop["drift_episode_id"] is None


def test_a_loop_unwinds_with_the_residual_of_its_final_reading(client, rotation):
    """C' = C + f_est⁻¹(s_k): the final reading is inside the band but not 0 (paper §4.1 + ours).

    The first loop runs on the initial line (a guess): it unwinds at C itself. The second loop
    uses the f_est learned from the first, and so does its residual correction.
    """
    import numpy as np

    from changecal.method import fit, source_weight

    _, first_applied = run_loop(client, rotation, 7.0)
    learned = client.get(f"{API}/mappings/{rotation['id']}/tuples").json()
    assert max(t["x"] for t in learned) == pytest.approx(first_applied)  # no correction
    mapping = client.get(f"{API}/mappings/{rotation['id']}").json()
    lo, hi = mapping["range_lo"], mapping["range_hi"]
    fn = fit(np.array([t["x"] for t in learned]), np.array([t["s"] for t in learned]),
             kind=mapping["estimator"], initial_slope=mapping["initial_slope"],
             weights=np.array([source_weight(t["source"]) for t in learned]), domain=(lo, hi))

    loop, applied = run_loop(client, rotation, -4.0)
    assert loop["status"] == "aligned" and loop["moves"] >= 1
    residual = float(fn.inverse(loop["steps"][-1]["reading"], lo - (hi - lo), hi + (hi - lo)))
    assert residual != 0.0
    tuples = [t for t in client.get(f"{API}/mappings/{rotation['id']}/tuples").json()
              if t["loop_id"] == loop["id"]]
    assert len(tuples) == loop["moves"]
    by_s = {round(t["s"], 9): t["x"] for t in tuples}
    for step in loop["steps"][:-1]:
        assert by_s[round(step["reading"], 9)] == pytest.approx(
            applied + residual - step["correction"])
    # closer to the true displacement than the uncorrected C
    assert abs(applied + residual + 4.0) < abs(applied + 4.0) + 1e-9
    u = loop["unwinding"]
    assert u["root_method"] == "residual_corrected"
    assert u["residual"] == pytest.approx(residual) and u["root"] == pytest.approx(applied + residual)


def test_loops_get_shorter_as_the_function_is_learned(client, rotation):
    import random

    rng = random.Random(7)
    moves = []
    for _ in range(12):
        loop, _ = run_loop(client, rotation, rng.uniform(-9.0, 9.0))
        assert loop["status"] == "aligned"
        moves.append(loop["moves"])
    assert sum(moves[-4:]) < sum(moves[:4])
    stats = client.get(f"{API}/mappings/{rotation['id']}/stats").json()
    assert stats["kind"] == "loop" and stats["executions"] == 12


def test_reading_for_a_finished_loop_is_409_and_changes_nothing(client, rotation):
    loop, applied = run_loop(client, rotation, 3.0)
    r = client.post(f"{API}/loops/{loop['id']}/readings", json=readings(0.0, loop["moves"] + 1))
    assert r.status_code == 409
    assert client.get(f"{API}/loops/{loop['id']}").json() == loop
    assert client.post(f"{API}/loops/{loop['id']}/abort", json={}).status_code == 409


def test_abort(client, rotation):
    loop = post(client, f"/mappings/{rotation['id']}/loops", readings(6.0))
    loop = post(client, f"/loops/{loop['id']}/abort", {"reason": "operator stop"})
    assert loop["status"] == "aborted" and loop["move"] is None
    assert client.get(f"{API}/mappings/{rotation['id']}/tuples").json() == []


def test_loop_gives_up_when_the_sensor_sees_nothing(client, rotation):
    loop = post(client, f"/mappings/{rotation['id']}/loops",
                {"readings": {"sensor1": 400.0, "sensor2": 300.0}})
    for _ in range(40):
        if loop["move"] is None:
            break
        loop = post(client, f"/loops/{loop['id']}/readings",
                    {"readings": {"sensor1": 400.0, "sensor2": 300.0},
                     "after_move": loop["move_number"]})
    assert loop["status"] == "gave_up" and loop["reason"] and loop["message"]
    assert loop["moves"] <= rotation["max_loop_steps"]
    assert loop["tuples_learned"] == 0


def test_start_within_the_noise_band_is_aligned_at_once(client, rotation):
    loop = post(client, f"/mappings/{rotation['id']}/loops", readings(0.05))
    assert loop["status"] == "aligned" and loop["move"] is None and loop["moves"] == 0


def test_loop_on_a_case_1_mapping_is_409(client, distance):
    r = client.post(f"{API}/mappings/{distance['id']}/loops", json={"readings": {"sensor1": 1.0}})
    assert r.status_code == 409


def test_unwound_tuples_outside_the_range_are_dropped_and_the_answer_says_so(client):
    """A wrong-sign initial line sends the first move to -10 for a part at +8: the step read
    there unwinds to x = 18, outside [-10, 10]. It is not stored; the loop says why."""
    from tests.conftest import TABLE2_ROTATION

    m = post(client, "/mappings", {**TABLE2_ROTATION, "name": "wrong sign", "initial_slope": -1.0})
    m = post(client, f"/mappings/{m['id']}/reference",
             {"position": 0.0, "readings": {"sensor1": 300.0, "sensor2": 300.0}})
    loop, applied = run_loop(client, m, 8.0)
    assert loop["status"] == "aligned" and loop["steps"][1]["correction"] == -10.0
    assert loop["tuples_dropped"] >= 1 == len([d for d in loop["unwinding"]["dropped"]
                                               if d["x"] == pytest.approx(applied + 10.0)])
    assert loop["tuples_learned"] + loop["tuples_dropped"] == loop["moves"]
    for d in loop["unwinding"]["dropped"]:
        assert not -10.0 <= d["x"] <= 10.0 and "outside the range" in d["reason"]
    assert "dropped" in loop["unwinding"]["message"]
    tuples = client.get(f"{API}/mappings/{m['id']}/tuples").json()
    assert tuples and all(-10.0 <= t["x"] <= 10.0 for t in tuples)
    assert len(tuples) == loop["tuples_learned"]
    events = client.get(f"{API}/mappings/{m['id']}/events", params={"limit": 100}).json()
    unwound = [e for e in events if e["kind"] == "loop.unwound"]
    assert unwound and unwound[0]["data"]["dropped"] == loop["tuples_dropped"]
    stats = client.get(f"{API}/mappings/{m['id']}/stats").json()
    assert stats["outcomes"][0]["tuples_dropped"] == loop["tuples_dropped"]
    assert not stats["outcomes"][0]["clean"] and stats["clean_successes"] == 0


def test_a_tuple_outside_the_range_is_refused_at_every_door(client, rotation, distance):
    """Seeds/imports and reported positions are 422 naming the field."""
    r = client.post(f"{API}/mappings/{rotation['id']}/tuples/import",
                    json={"tuples": [{"x": 12.0, "s": 50.0}]})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "tuples.0.x"
    a = post(client, f"/mappings/{distance['id']}/attempts", {"readings": {"sensor1": 300.0}})
    post(client, f"/attempts/{a['id']}/check", {"right": False, "guidance": "search"})
    r = client.post(f"{API}/attempts/{a['id']}/position",
                    json={"position": distance["reference"]["position"] + 300.0})
    assert r.status_code == 422
    assert client.get(f"{API}/mappings/{distance['id']}/tuples").json() == []


def test_a_reading_names_the_move_it_follows(client, rotation):
    loop = post(client, f"/mappings/{rotation['id']}/loops", readings(7.0))
    assert loop["move_number"] == 1 and loop["moves"] == 0
    r = client.post(f"{API}/loops/{loop['id']}/readings", json=readings(7.0 - loop["move"]))
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "after_move"
    r = client.post(f"{API}/loops/{loop['id']}/readings",
                    json=readings(7.0 - loop["move"], after_move=2))
    assert r.status_code == 409 and r.json()["errors"][0]["field"] == "after_move"
    assert "only 1 moves" in r.json()["detail"]
    assert client.get(f"{API}/loops/{loop['id']}").json() == loop
    second = post(client, f"/loops/{loop['id']}/readings", readings(7.0 - loop["move"], 1))
    assert second["moves"] == 1 and second["move_number"] in (2, None)


def test_a_second_post_of_one_reading_is_409_and_moves_nothing(client, rotation):
    """Two posts of the reading after move 1 (a controller that retried without an
    Idempotency-Key, or two threads): the first advances the loop, the second is refused."""
    loop = post(client, f"/mappings/{rotation['id']}/loops", readings(8.0))
    body = readings(8.0 - loop["move"], after_move=1)
    first = post(client, f"/loops/{loop['id']}/readings", body)
    r = client.post(f"{API}/loops/{loop['id']}/readings", json=body)
    assert r.status_code == 409 and r.json()["errors"][0]["field"] == "after_move"
    assert "answered move 1 already" in r.json()["detail"]
    now = client.get(f"{API}/loops/{loop['id']}").json()
    assert now == first and len(now["steps"]) == 2


def test_racing_posts_of_one_reading_advance_the_loop_once(live_server):
    """The issue's race, on real threads through uvicorn against the real database: of five
    simultaneous posts of the reading after move 1, exactly one advances the loop."""
    import threading

    import httpx

    from tests.conftest import TABLE2_ROTATION

    with httpx.Client(base_url=live_server.url + API, timeout=30) as c:
        m = c.post("/mappings", json=TABLE2_ROTATION).json()
        c.post(f"/mappings/{m['id']}/reference",
               json={"position": 0.0, "readings": {"sensor1": 300.0, "sensor2": 300.0}})
        loop = c.post(f"/mappings/{m['id']}/loops", json=readings(8.0)).json()
    body = readings(8.0 - loop["move"], after_move=1)
    codes: list[int] = []
    barrier = threading.Barrier(5)

    def send() -> None:
        with httpx.Client(base_url=live_server.url + API, timeout=30) as cc:
            barrier.wait()
            codes.append(cc.post(f"/loops/{loop['id']}/readings", json=body).status_code)

    threads = [threading.Thread(target=send) for _ in range(5)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert sorted(codes) == [200, 409, 409, 409, 409]
    with httpx.Client(base_url=live_server.url + API) as c:
        now = c.get(f"/loops/{loop['id']}").json()
    assert now["moves"] == 1 and len(now["steps"]) == 2
