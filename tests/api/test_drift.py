"""Drift over HTTP: detection from learned tuples, the policies, re-referencing, reference
checks, the history, and that nothing alarms while nothing drifts."""

from __future__ import annotations

import random

import pytest

from tests.api.conftest import API, S_REF, distance_signal, post, rotation_signal
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION

TOLERANCE = 5.0   # a grasp holds when the estimate is this close (mm)


def run_attempt(client, mapping: dict, x_true: float, offset: float = 0.0,
                rng: random.Random | None = None) -> dict:
    """One Case 1 execution like a cell does it: estimate, check, search if wrong."""
    noise = rng.gauss(0.0, 0.5) if rng else 0.0
    a = post(client, f"/mappings/{mapping['id']}/attempts",
             {"readings": {"sensor1": distance_signal(x_true) + offset + noise}})
    if abs(a["x_est"] - x_true) <= TOLERANCE:
        return post(client, f"/attempts/{a['id']}/check", {"right": True})
    post(client, f"/attempts/{a['id']}/check", {"right": False, "guidance": "search"})
    return post(client, f"/attempts/{a['id']}/position",
                {"position": mapping["reference"]["position"] + x_true})


def make_distance(client, **config) -> dict:
    m = post(client, "/mappings", {**TABLE2_DISTANCE, **config})
    return post(client, f"/mappings/{m['id']}/reference",
                {"position": 100.0, "readings": {"sensor1": S_REF}})


def learn(client, mapping, n: int, *, offset: float = 0.0, seed: int = 0) -> list[dict]:
    rng = random.Random(seed)
    return [run_attempt(client, mapping, rng.uniform(-200, 200), offset, rng) for _ in range(n)]


def mapping_now(client, mapping) -> dict:
    return client.get(f"{API}/mappings/{mapping['id']}").json()


def episodes(client, mapping) -> list[dict]:
    r = client.get(f"{API}/mappings/{mapping['id']}/drift")
    assert r.status_code == 200, r.text
    return r.json()


def test_new_mappings_default_to_auto(client):
    m = post(client, "/mappings", TABLE2_DISTANCE)
    assert (m["drift_policy"], m["drift_window"], m["drift_half_life"]) == ("auto", 50, 30.0)
    assert m["drift"] is None and m["drift_statistic"] == 0.0


@pytest.mark.parametrize("policy", ["none", "window", "forgetting", "auto"])
def test_no_false_alarm_without_drift(client, policy):
    m = make_distance(client, drift_policy=policy, name=f"quiet {policy}")
    learn(client, m, 60, seed=3)
    assert episodes(client, m) == []
    assert mapping_now(client, m)["drift"] is None


def test_an_offset_is_detected_and_re_referenced_under_auto(client):
    m = make_distance(client)
    learn(client, m, 25)
    before = client.get(f"{API}/mappings/{m['id']}/function").json()
    ref_before = mapping_now(client, m)["reference"]
    # the sensor was knocked: +12 counts from now on
    outcomes = learn(client, m, 8, offset=12.0, seed=1)
    eps = episodes(client, m)
    assert len(eps) == 1, eps
    ep = eps[0]
    assert ep["status"] == "open" and ep["source"] == "residuals" and ep["kind"] == "offset"
    assert ep["offset_s"] == pytest.approx(12.0, abs=1.5)
    assert ep["unit"] == "mm" and ep["direction"] in (1, -1)
    assert [a["action"] for a in ep["actions"]] == ["re_referenced"]
    now = mapping_now(client, m)
    assert now["drift"]["id"] == ep["id"] and "Drift detected" in now["drift"]["message"]
    assert now["reference"]["s_ref"] == pytest.approx(ref_before["s_ref"] + ep["offset_s"])
    assert now["reference"]["position"] == ref_before["position"]
    assert ep["reference_before_id"] == ref_before["id"]
    assert ep["reference_after_id"] == now["reference"]["id"]
    # the tuples learned under the drift before the alarm were retired and re-learned
    tuples = client.get(f"{API}/mappings/{m['id']}/tuples").json()
    retired = [t for t in tuples if not t["active"]]
    assert retired and all(f"episode {ep['id']}" in t["discard_reason"] for t in retired)
    copies = [t for t in tuples if t["note"].startswith("re-referenced copy of")]
    assert len(copies) == len(retired)
    # afterwards the estimates are as right as on a mapping that never drifted
    after = learn(client, m, 12, offset=12.0, seed=2)
    control = make_distance(client, name="control")
    learn(client, control, 33)
    undisturbed = learn(client, control, 12, seed=2)
    assert (sum(a["right_first_time"] for a in after)
            >= sum(a["right_first_time"] for a in undisturbed) - 1)
    assert sum(a["right_first_time"] for a in outcomes) < 8
    # quiet for long enough: resolved; the function before the drift is still there
    ep = episodes(client, m)[0]
    assert ep["status"] == "resolved" and ep["resolved_at"] is not None
    assert mapping_now(client, m)["drift"] is None
    old = client.get(f"{API}/mappings/{m['id']}/function",
                     params={"at": ep["detected_at"]}).json()
    assert old["tuples_used"] >= before["tuples_used"]
    kinds = [e["kind"] for e in client.get(f"{API}/mappings/{m['id']}/events",
                                           params={"limit": 500}).json()]
    assert "drift.detected" in kinds and "drift.resolved" in kinds


def test_policy_none_reports_and_changes_nothing(client):
    m = make_distance(client, drift_policy="none")
    learn(client, m, 25)
    ref = mapping_now(client, m)["reference"]
    learn(client, m, 8, offset=12.0, seed=1)
    eps = episodes(client, m)
    assert len(eps) == 1 and eps[0]["actions"][0]["action"] == "reported"
    assert "policy none" in eps[0]["message"]
    assert mapping_now(client, m)["reference"]["id"] == ref["id"]
    assert all(t["active"] for t in client.get(f"{API}/mappings/{m['id']}/tuples").json())
    # a person dismisses it
    ep = post(client, f"/drift/{eps[0]['id']}/dismiss", {"reason": "sensor re-mounted"})
    assert ep["status"] == "dismissed" and ep["resolution"] == "sensor re-mounted"
    assert mapping_now(client, m)["drift"] is None
    r = client.post(f"{API}/drift/{eps[0]['id']}/dismiss", json={})
    assert r.status_code == 409
    assert client.post(f"{API}/drift/999999/dismiss", json={}).status_code == 404


def test_window_policy_uses_only_the_newest_tuples(client):
    m = make_distance(client, drift_policy="window", drift_window=5)
    learn(client, m, 12)
    est = post(client, f"/mappings/{m['id']}/estimate",
               {"readings": {"sensor1": distance_signal(50.0)}})
    assert est["tuples_used"] == 5


def test_forgetting_weights_follow_the_newest(client):
    """Contradicting tuples at one x: under forgetting the newer ones win."""
    m = make_distance(client, drift_policy="forgetting", drift_half_life=2.0)
    post(client, f"/mappings/{m['id']}/tuples/import",
         {"tuples": [{"x": 100.0, "s": -60.0}] * 10 + [{"x": 100.0, "s": -80.0}] * 10})
    f = client.get(f"{API}/mappings/{m['id']}/function").json()
    s_at_100 = f["knots"]["s"][f["knots"]["x"].index(pytest.approx(100.0))]
    assert s_at_100 == pytest.approx(-80.0, abs=1.0)
    post(client, "/mappings", {**TABLE2_DISTANCE, "name": "plain", "drift_policy": "none"})


def test_reference_check(client):
    """Within 3 noise bands (15 here) a reference check re-references by itself; beyond, the
    episode waits for an operator, who applies the measured offset (or dismisses it)."""
    m = make_distance(client)
    learn(client, m, 10)
    ok = post(client, f"/mappings/{m['id']}/reference/check", {"readings": {"sensor1": S_REF + 1}})
    assert ok["within_noise_band"] and ok["episode"] is None and not ok["re_referenced"]
    bad = post(client, f"/mappings/{m['id']}/reference/check",
               {"readings": {"sensor1": S_REF + 12}})
    assert not bad["within_noise_band"] and bad["re_referenced"]
    assert bad["offset"] == pytest.approx(12.0)
    assert bad["episode"]["source"] == "reference_check"
    assert not bad["episode"]["needs_operator"] and bad["episode"]["proposal"] is None
    now = mapping_now(client, m)
    assert now["reference"]["s_ref"] == pytest.approx(S_REF + 12)
    assert now["reference"]["readings"] == {"sensor1": S_REF + 12}
    # estimates now use the new reference
    a = run_attempt(client, now, 80.0, offset=12.0)
    assert a["right_first_time"]
    assert now["reference"]["auto_offset"] == pytest.approx(12.0)   # ChangeCal's own move
    # 12 more counts: within 3 bands for this check, but 24 in all since a person recorded
    # the reference; ChangeCal does not walk the reference away by itself
    more = post(client, f"/mappings/{m['id']}/reference/check",
                {"readings": {"sensor1": S_REF + 24}})
    assert not more["re_referenced"] and more["episode"]["needs_operator"]
    assert "+24 in all" in more["episode"]["proposal"]["reason"]
    assert mapping_now(client, m)["reference"]["s_ref"] == pytest.approx(S_REF + 12)
    # 28 more counts: more than 3 noise bands, not re-referenced by itself
    far = post(client, f"/mappings/{m['id']}/reference/check",
               {"readings": {"sensor1": S_REF + 40}})
    assert not far["re_referenced"] and far["episode"]["needs_operator"]
    assert far["episode"]["proposal"]["offset_s"] == pytest.approx(28.0)
    assert "more than 3 noise bands" in far["episode"]["proposal"]["reason"]
    assert mapping_now(client, m)["reference"]["s_ref"] == pytest.approx(S_REF + 12)
    applied = post(client, f"/drift/{far['episode']['id']}/apply", {"reason": "sensor knocked"})
    assert not applied["needs_operator"] and applied["status"] == "open"
    assert [x["action"] for x in applied["actions"]][-2:] == ["re_referenced", "applied"]
    now = mapping_now(client, m)
    assert now["reference"]["s_ref"] == pytest.approx(S_REF + 40)
    assert now["reference"]["readings"] == {"sensor1": S_REF + 40}
    assert now["reference"]["auto_offset"] is None        # a person accepted it
    assert client.post(f"{API}/drift/{far['episode']['id']}/apply", json={}).status_code == 409


def test_reference_check_refuses_bad_input(client):
    m = make_distance(client)
    r = client.post(f"{API}/mappings/{m['id']}/reference/check", json={"readings": {"sensr1": 1}})
    assert r.status_code == 422 and r.json()["errors"][0]["field"].startswith("readings")
    r = client.post(f"{API}/mappings/{m['id']}/reference/check",
                    json={"readings": {"sensor1": "NaN"}})
    assert r.status_code == 422
    plain = post(client, "/mappings", {**TABLE2_DISTANCE, "name": "no reference"})
    r = client.post(f"{API}/mappings/{plain['id']}/reference/check",
                    json={"readings": {"sensor1": 1.0}})
    assert r.status_code == 409


@pytest.mark.parametrize("field,value", [("drift_policy", "sometimes"), ("drift_window", 1),
                                         ("drift_window", 2.5), ("drift_half_life", 0),
                                         ("drift_window_age_s", -1), ("drift_half_life", "NaN")])
def test_bad_drift_config_names_the_field(client, field, value):
    r = client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, field: value})
    assert r.status_code == 422
    assert r.json()["errors"][0]["field"] == field


def test_rotation_loops_without_drift_raise_no_alarm(client):
    """Case 2: one residual per aligned loop feeds the monitor; noiseless loops on an
    arcus-tangens curve (which the rational estimator cannot fit exactly) stay quiet."""
    m = post(client, "/mappings", TABLE2_ROTATION)
    m = post(client, f"/mappings/{m['id']}/reference",
             {"position": 0.0, "readings": {"sensor1": 300.0, "sensor2": 300.0}})
    rng = random.Random(5)

    def loop(angle: float, offset: float) -> dict:
        applied = 0.0

        def rd() -> dict:
            return {"readings": {"sensor1": 300.0 + rotation_signal(angle - applied) + offset,
                                 "sensor2": 300.0}}

        lp = post(client, f"/mappings/{m['id']}/loops", rd())
        while lp["move"] is not None:
            applied += lp["move"]
            lp = post(client, f"/loops/{lp['id']}/readings", {**rd(), "after_move": lp["move_number"]})
        return lp

    for _ in range(20):
        loop(rng.uniform(-9, 9), 0.0)
    assert episodes(client, m) == []


def test_a_fixture_shift_moves_the_tuples_and_the_reference(client):
    """The sensor's bracket slipped 15 mm: every reading is the old one for x + 15. An alarm
    of three residuals is taken for an offset (a shift needs five): re-referencing and, on
    the next alarms, down-weighting the tuples from before bring the estimates back."""
    m = make_distance(client)
    learn(client, m, 25)
    rng = random.Random(4)
    for _ in range(30):
        x_true = rng.uniform(-180, 180)
        a = post(client, f"/mappings/{m['id']}/attempts",
                 {"readings": {"sensor1": distance_signal(x_true + 15.0)}})
        if abs(a["x_est"] - x_true) <= TOLERANCE:
            post(client, f"/attempts/{a['id']}/check", {"right": True})
        else:
            post(client, f"/attempts/{a['id']}/check", {"right": False, "guidance": "search"})
            post(client, f"/attempts/{a['id']}/position", {"position": 100.0 + x_true})
    eps = episodes(client, m)
    assert eps, "the shift must be detected"
    messages = [a["message"] for ep in eps for a in ep["actions"]]
    assert any("re-referenced" in msg for msg in messages)
    # afterwards the estimates are much closer than the 15 mm the stale function was off by
    for x_true in (-150.0, -60.0, 30.0, 120.0):
        est = post(client, f"/mappings/{m['id']}/estimate",
                   {"readings": {"sensor1": distance_signal(x_true + 15.0)}})
        assert est["x_est"] == pytest.approx(x_true, abs=2 * TOLERANCE)


def test_a_large_offset_waits_for_an_operator(client):
    """+30 counts (6 noise bands): detected, nothing changed by itself; the mapping shows the
    episode waiting for an operator with the proposed offset; applying it re-references, and
    the episode resolves only on tuples learned after that."""
    m = make_distance(client, name="knocked hard")
    learn(client, m, 25)
    ref = mapping_now(client, m)["reference"]
    n_tuples = len(client.get(f"{API}/mappings/{m['id']}/tuples").json())
    learn(client, m, 8, offset=30.0, seed=1)
    eps = episodes(client, m)
    assert len(eps) == 1
    ep = eps[0]
    assert ep["status"] == "open" and ep["needs_operator"]
    assert ep["actions"][0]["action"] == "needs_operator"
    assert "re_referenced" not in [a["action"] for a in ep["actions"]]
    assert 15.0 < ep["proposal"]["offset_s"] == pytest.approx(30.0, abs=10.0)
    assert ep["proposal"]["source"] == "residuals"
    assert "waiting for an operator" in ep["message"]
    now = mapping_now(client, m)
    assert now["drift"]["needs_operator"] and now["reference"]["id"] == ref["id"]
    tuples = client.get(f"{API}/mappings/{m['id']}/tuples").json()
    assert all(t["active"] for t in tuples) and len(tuples) > n_tuples
    # while it waits, further alarms change nothing either
    learn(client, m, 6, offset=30.0, seed=5)
    ep = episodes(client, m)[0]
    assert ep["status"] == "open" and ep["needs_operator"]
    assert mapping_now(client, m)["reference"]["id"] == ref["id"]
    assert "re_referenced" not in [a["action"] for a in ep["actions"]]
    # a reference check measures the offset exactly: the proposal is replaced by it
    checked = post(client, f"/mappings/{m['id']}/reference/check",
                   {"readings": {"sensor1": S_REF + 30}})["episode"]
    assert checked["id"] == ep["id"] and checked["needs_operator"]
    assert checked["proposal"]["source"] == "reference_check"
    assert checked["proposal"]["offset_s"] == pytest.approx(30.0)
    applied = post(client, f"/drift/{ep['id']}/apply", {})
    assert not applied["needs_operator"] and applied["actions"][-1]["action"] == "applied"
    assert mapping_now(client, m)["reference"]["s_ref"] == pytest.approx(S_REF + 30)
    after = learn(client, m, 12, offset=30.0, seed=2)
    assert sum(a["right_first_time"] for a in after) >= 10
    ep = episodes(client, m)[0]
    assert ep["status"] == "resolved"
    kinds = [e["kind"] for e in client.get(f"{API}/mappings/{m['id']}/events",
                                           params={"limit": 500}).json()]
    assert "drift.needs_operator" in kinds and "drift.applied" in kinds


def test_a_case_2_mapping_is_never_re_referenced_from_its_own_residuals(client):
    """Rotation seeded with a function of half the true gain: its loops' tuples contradict it
    in one direction and raise an alarm. `auto` does not re-reference a Case 2 mapping from
    those residuals; the episode waits for an operator, and the loops that end meanwhile are
    no clean successes in /stats."""
    m = post(client, "/mappings", {**TABLE2_ROTATION, "name": "rotation seeded wrong"})
    m = post(client, f"/mappings/{m['id']}/reference",
             {"position": 0.0, "readings": {"sensor1": 300.0, "sensor2": 300.0}})
    seeds = [{"x": x / 4.0, "s": 0.5 * rotation_signal(x / 4.0)} for x in range(-36, 37) if x] * 4
    post(client, f"/mappings/{m['id']}/tuples/import", {"tuples": seeds})
    ref = mapping_now(client, m)["reference"]
    rng = random.Random(3)
    loops = []
    for _ in range(12):
        angle, applied = rng.uniform(3.0, 9.0), 0.0

        def rd(left: float) -> dict:
            return {"readings": {"sensor1": 300.0 + rotation_signal(left), "sensor2": 300.0}}

        lp = post(client, f"/mappings/{m['id']}/loops", rd(angle))
        while lp["move"] is not None:
            applied += lp["move"]
            lp = post(client, f"/loops/{lp['id']}/readings",
                      {**rd(angle - applied), "after_move": lp["move_number"]})
        loops.append(lp)
    eps = episodes(client, m)
    assert eps, "the contradiction must be detected"
    assert all("re_referenced" not in [a["action"] for a in ep["actions"]] for ep in eps)
    open_ep = [ep for ep in eps if ep["status"] == "open"]
    assert open_ep and open_ep[0]["needs_operator"]
    assert "motion alters" in open_ep[0]["proposal"]["reason"]
    assert mapping_now(client, m)["reference"]["id"] == ref["id"]
    assert not any(t["note"].startswith("re-referenced copy")
                   for t in client.get(f"{API}/mappings/{m['id']}/tuples").json())
    under = [lp for lp in loops if lp["drift_episode_id"] is not None]
    assert under
    stats = client.get(f"{API}/mappings/{m['id']}/stats").json()
    assert stats["successes_under_drift"] == sum(
        o["success"] and o["under_drift"] for o in stats["outcomes"])
    assert stats["clean_successes"] == stats["successes"] - sum(
        o["success"] and (o["under_drift"] or o["tuples_dropped"] > 0)
        for o in stats["outcomes"])
    assert sum(o["under_drift"] for o in stats["outcomes"]) == len(under)


def test_a_tracked_sensors_mapping_is_not_re_referenced_from_residuals(client):
    """The mapping's sensor is tracked (reference moments measure its offset directly): an
    offset that residuals alone suggest, even within the bound, waits for a person. The same
    knock on a mapping whose sensor is not tracked is re-referenced by itself (the test
    above), so the difference is the tracking."""
    m = make_distance(client, name="tracked", cell="tracked-cell")
    post(client, "/cells/tracked-cell/reference-readings",
         {"readings": {"sensor1": [S_REF] * 9}, "mapping": m["id"]})
    learn(client, m, 25)
    ref = mapping_now(client, m)["reference"]
    learn(client, m, 8, offset=12.0, seed=1)   # within 3 bands (15): auto would apply it
    (ep,) = episodes(client, m)
    assert ep["source"] == "residuals" and ep["needs_operator"], ep
    assert "re_referenced" not in [a["action"] for a in ep["actions"]]
    assert "tracked from reference moments" in ep["message"]
    assert mapping_now(client, m)["reference"]["id"] == ref["id"]
    assert ep["proposal"]["offset_s"] == pytest.approx(12.0, abs=1.5)


def test_a_changed_slope_alarms_as_shape_and_the_reference_stays(client):
    """The signal now changes 1.4 times as much per mm (a fixture that moved, a gain that
    changed), still right at the reference: residuals of one sign on one side of it and of the
    other on the other side. The tilt sums find it; ``auto`` moves no reference and lets the
    tuples learned since outweigh the older ones, and the grasps come back."""
    m = make_distance(client)
    learn(client, m, 40, seed=5)
    assert episodes(client, m) == []
    reference = mapping_now(client, m)["reference"]["id"]
    rng = random.Random(6)
    outcomes = []
    for _ in range(40):
        x = rng.uniform(-200, 200)
        # the reading 1.4 times as far from the reference's as before
        steeper = 0.4 * (distance_signal(x) - S_REF)
        outcomes.append(run_attempt(client, m, x, steeper, rng)["right_first_time"])
        if any(e["kind"] == "shape" for e in episodes(client, m)):
            break
    eps = episodes(client, m)
    assert [e["kind"] for e in eps] == ["shape"], eps
    ep = eps[0]
    assert ep["source"] == "residuals" and ep["direction"] == 0
    assert [a["action"] for a in ep["actions"]] == ["down_weighted"]
    assert "slope changed" in ep["message"]
    assert mapping_now(client, m)["reference"]["id"] == reference     # nothing re-referenced
    assert len(outcomes) <= 15, "found within 15 executions"
    after = []
    for _ in range(40):
        x = rng.uniform(-200, 200)
        after.append(run_attempt(client, m, x, 0.4 * (distance_signal(x) - S_REF),
                                 rng)["right_first_time"])
    assert sum(after[-20:]) >= 17, after       # learned again from the newer tuples
