"""Task tolerance, no self-confirmation (x_uncertainty, measured offsets), several readings per
request and the readings advice, over HTTP."""

from __future__ import annotations

import pytest

from tests.api.conftest import API, S_REF, distance_signal, post
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION


def errors_of(r) -> dict[str, str]:
    assert r.status_code == 422, r.text
    return {e["field"]: e["message"] for e in r.json()["errors"]}


# ------------------------------------------------------------------ tolerance


def test_a_mapping_without_tolerance_gets_a_derived_one(client):
    d = post(client, "/mappings", TABLE2_DISTANCE)
    r = post(client, "/mappings", TABLE2_ROTATION)
    # 2 · noise band / |initial slope| within 1 % … 10 % of the span: Table 2 gives ±10 mm, ±2°
    assert (d["tolerance"], d["tolerance_source"]) == (pytest.approx(10.0), "derived")
    assert (r["tolerance"], r["tolerance_source"]) == (pytest.approx(2.0), "derived")


def test_a_set_tolerance_is_kept_and_said_so(client):
    m = post(client, "/mappings", {**TABLE2_DISTANCE, "tolerance": 5.0})
    assert (m["tolerance"], m["tolerance_source"]) == (5.0, "set")
    m2 = client.patch(f"{API}/mappings/{m['id']}", json={"noise_band": 20.0}).json()
    assert (m2["tolerance"], m2["tolerance_source"]) == (5.0, "set")   # set stays set


def test_a_derived_tolerance_follows_the_noise_band_until_it_is_set(client):
    m = post(client, "/mappings", TABLE2_DISTANCE)
    m = client.patch(f"{API}/mappings/{m['id']}", json={"noise_band": 8.0}).json()
    assert (m["tolerance"], m["tolerance_source"]) == (pytest.approx(16.0), "derived")
    m = client.patch(f"{API}/mappings/{m['id']}", json={"tolerance": 12.5}).json()
    assert (m["tolerance"], m["tolerance_source"]) == (12.5, "set")
    history = client.get(f"{API}/mappings/{m['id']}/events",
                         params={"kind": "mapping.updated"}).json()
    assert history[-1]["data"]["changes"]["tolerance"] == {"from": 16.0, "to": 12.5}


@pytest.mark.parametrize("bad", [0.0, -1.0, 481.0, "10", True, float("nan")])
def test_a_bad_tolerance_is_a_422_naming_it_and_nothing_is_stored(client, bad):
    body = {**TABLE2_DISTANCE, "tolerance": bad}
    if bad != bad:   # NaN cannot be sent as JSON: send the token pydantic refuses
        r = client.post(f"{API}/mappings", content=b'{"name": "x", "tolerance": NaN}',
                        headers={"content-type": "application/json"})
    else:
        r = client.post(f"{API}/mappings", json=body)
    assert "tolerance" in errors_of(r)
    assert client.get(f"{API}/mappings").json() == []


def test_a_range_change_that_makes_a_set_tolerance_too_large_is_refused(client):
    m = post(client, "/mappings", {**TABLE2_DISTANCE, "tolerance": 100.0})
    r = client.patch(f"{API}/mappings/{m['id']}", json={"range_lo": -40.0, "range_hi": 40.0})
    assert "tolerance" in errors_of(r)
    assert client.get(f"{API}/mappings/{m['id']}").json()["range_lo"] == -240.0
    r = client.patch(f"{API}/mappings/{m['id']}", json={"tolerance": 0})
    assert "tolerance" in errors_of(r)


# ------------------------------------------------------------------ no self-confirmation


def start(client, mapping, readings):
    return post(client, f"/mappings/{mapping['id']}/attempts", {"readings": readings})


def tuples_of(client, mapping):
    return client.get(f"{API}/mappings/{mapping['id']}/tuples").json()


def test_a_right_guess_is_stored_with_the_tolerance_as_its_uncertainty(client, distance):
    a = start(client, distance, {"sensor1": distance_signal(40.0)})
    post(client, f"/attempts/{a['id']}/check", {"right": True})
    [t] = tuples_of(client, distance)
    assert t["source"] == "confirmed_estimate" and t["x"] == a["x_est"]
    assert t["x_uncertainty"] == pytest.approx(distance["tolerance"])


def test_searched_guided_and_seed_tuples_are_exact(client, distance):
    a = start(client, distance, {"sensor1": distance_signal(60.0)})
    post(client, f"/attempts/{a['id']}/check", {"right": False})
    post(client, f"/attempts/{a['id']}/position", {"position": 160.0})
    post(client, f"/mappings/{distance['id']}/tuples", {"x": 20.0, "s": -20.0})
    assert [t["x_uncertainty"] for t in tuples_of(client, distance)] == [0.0, 0.0]


def test_a_measured_offset_makes_the_right_guess_exact(client, distance):
    a = start(client, distance, {"sensor1": distance_signal(40.0)})
    a = post(client, f"/attempts/{a['id']}/check", {"right": True, "measured_offset": -3.5})
    assert a["state"] == "learned" and a["measured_offset"] == -3.5
    [t] = tuples_of(client, distance)
    assert t["source"] == "confirmed_estimate"
    assert t["x"] == pytest.approx(a["x_est"] - 3.5) and t["x_uncertainty"] == 0.0
    assert client.get(f"{API}/attempts/{a['id']}").json()["measured_offset"] == -3.5


@pytest.mark.parametrize("body", [
    {"right": True, "measured_offset": 10.5},       # beyond the tolerance ±10 mm: not right
    {"right": True, "measured_offset": "1"},
    {"right": True, "measured_offset": True},
    {"right": False, "measured_offset": 1.0},       # only a right guess has an offset
])
def test_a_bad_measured_offset_is_a_422_and_nothing_is_learned(client, distance, body):
    a = start(client, distance, {"sensor1": distance_signal(40.0)})
    r = client.post(f"{API}/attempts/{a['id']}/check", json=body)
    assert "measured_offset" in errors_of(r)
    assert tuples_of(client, distance) == []
    assert client.get(f"{API}/attempts/{a['id']}").json()["state"] == "awaiting_check"


def learned(client, mapping, xs=(-200.0, -120.0, -60.0, -20.0, 20.0, 60.0, 120.0, 200.0)):
    post(client, f"/mappings/{mapping['id']}/tuples/import", {"tuples": [
        {"x": x, "s": distance_signal(x) - S_REF} for x in xs]})


def test_offset_readings_at_the_reference_measure_the_right_guess(client, distance):
    """The part read at the reference after the grasp sits at x_true - x_est: the service
    measures that offset with the function and learns the guess within the offset's own
    spread (√3 σ over the slope at the reference), narrower than the tolerance."""
    learned(client, distance)
    a = start(client, distance, {"sensor1": distance_signal(40.0)})
    offset = 3.0                       # the part was 3 mm beyond the estimate
    a = post(client, f"/attempts/{a['id']}/check",
             {"right": True, "offset_readings": {"sensor1": [distance_signal(offset)]}})
    assert a["state"] == "learned"
    assert a["measured_offset"] == pytest.approx(offset, abs=0.3)
    t = [t for t in tuples_of(client, distance) if t["source"] == "confirmed_estimate"][0]
    assert t["x"] == pytest.approx(a["x_est"] + a["measured_offset"])
    # σ of one unmeasured reading is the band / 3; the slope at the reference 1.35 counts/mm
    spread = 3 ** 0.5 * (TABLE2_DISTANCE["noise_band"] / 3.0) / 1.35
    assert t["x_uncertainty"] == pytest.approx(spread, rel=0.1)
    assert 0 < t["x_uncertainty"] < distance["tolerance"]
    [ev] = client.get(f"{API}/mappings/{distance['id']}/events",
                      params={"kind": "attempt.checked"}).json()
    assert ev["data"]["offset_note"] == "measured"


def test_offset_readings_before_a_slope_is_learned_leave_the_window(client, distance):
    a = start(client, distance, {"sensor1": distance_signal(40.0)})
    a = post(client, f"/attempts/{a['id']}/check",
             {"right": True, "offset_readings": {"sensor1": distance_signal(2.0)}})
    assert a["state"] == "learned" and a["measured_offset"] is None
    [t] = tuples_of(client, distance)
    assert t["x"] == a["x_est"] and t["x_uncertainty"] == pytest.approx(distance["tolerance"])
    [ev] = client.get(f"{API}/mappings/{distance['id']}/events",
                      params={"kind": "attempt.checked"}).json()
    assert "slope" in ev["data"]["offset_note"]


def test_an_offset_far_beyond_the_tolerance_is_not_used(client, distance):
    """Readings at the reference that put the part 130 mm off are not what a right guess
    leaves: the guess stays its tolerance window, and the event says why."""
    learned(client, distance)
    a = start(client, distance, {"sensor1": distance_signal(50.0)})
    a = post(client, f"/attempts/{a['id']}/check",
             {"right": True, "offset_readings": {"sensor1": distance_signal(130.0)}})
    assert a["state"] == "learned" and a["measured_offset"] is None
    t = [t for t in tuples_of(client, distance) if t["source"] == "confirmed_estimate"][0]
    assert t["x"] == a["x_est"] and t["x_uncertainty"] == pytest.approx(distance["tolerance"])
    [ev] = client.get(f"{API}/mappings/{distance['id']}/events",
                      params={"kind": "attempt.checked"}).json()
    assert "beyond the tolerance" in ev["data"]["offset_note"]


def test_an_offset_read_beyond_the_range_keeps_the_tuple_inside_it(client, distance):
    learned(client, distance)
    a = start(client, distance, {"sensor1": S_REF - 5000.0})   # clamped at the range's end
    assert a["clamped"] and a["x_est"] in (-240.0, 240.0)
    outward = 6.0 if a["x_est"] > 0 else -6.0
    a = post(client, f"/attempts/{a['id']}/check",
             {"right": True, "offset_readings": {"sensor1": distance_signal(outward)}})
    assert a["state"] == "learned" and a["measured_offset"] == 0.0
    [t] = [t for t in tuples_of(client, distance) if t["source"] == "confirmed_estimate"]
    assert -240.0 <= t["x"] <= 240.0


@pytest.mark.parametrize("body", [
    {"right": False, "offset_readings": {"sensor1": 400.0}},       # only a right guess
    {"right": True, "offset_readings": {"sensor1": 400.0}, "measured_offset": 1.0},
    {"right": True, "offset_readings": {"sensor9": 400.0}},        # not the signal's channel
    {"right": True, "offset_readings": {"sensor1": "400"}},
])
def test_bad_offset_readings_are_a_422_naming_them_and_nothing_is_learned(client, distance,
                                                                         body):
    learned(client, distance)
    a = start(client, distance, {"sensor1": distance_signal(40.0)})
    r = client.post(f"{API}/attempts/{a['id']}/check", json=body)
    assert any(f.startswith("offset_readings") for f in errors_of(r)), r.text
    assert all(t["source"] != "confirmed_estimate" for t in tuples_of(client, distance))
    assert client.get(f"{API}/attempts/{a['id']}").json()["state"] == "awaiting_check"


def test_a_measured_offset_that_leaves_the_range_is_refused(client, distance):
    a = start(client, distance, {"sensor1": S_REF - 5000.0})   # clamped at the range's end
    assert a["clamped"] and a["x_est"] in (-240.0, 240.0)
    offset = 5.0 if a["x_est"] > 0 else -5.0
    r = client.post(f"{API}/attempts/{a['id']}/check",
                    json={"right": True, "measured_offset": offset})
    assert "measured_offset" in errors_of(r)
    assert tuples_of(client, distance) == []


def test_x_uncertainty_can_be_imported_and_is_checked(client, distance):
    out = post(client, f"/mappings/{distance['id']}/tuples/import",
               {"tuples": [{"x": 10.0, "s": -9.0, "x_uncertainty": 2.5},
                           {"x": 30.0, "s": -29.0}]})
    assert [t["x_uncertainty"] for t in out["tuples"]] == [2.5, 0.0]
    for bad in (-1.0, 481.0, "2"):
        r = client.post(f"{API}/mappings/{distance['id']}/tuples/import",
                        json={"tuples": [{"x": 5.0, "s": -5.0, "x_uncertainty": bad}]})
        assert "tuples.0.x_uncertainty" in errors_of(r)
    assert len(tuples_of(client, distance)) == 2


# ------------------------------------------------------------------ several readings


def test_several_readings_are_combined_robustly_and_counted(client, distance):
    one = post(client, f"/mappings/{distance['id']}/estimate",
               {"readings": {"sensor1": distance_signal(50.0)}})
    # one spike among nine: the trimmed mean ignores it
    s = distance_signal(50.0)
    many = post(client, f"/mappings/{distance['id']}/estimate",
                {"readings": {"sensor1": [s - 1, s + 1, s, s - 0.5, s + 0.5, s, s, s + 900, s]}})
    assert one["readings_used"] == 1 and many["readings_used"] == 9
    assert many["s_raw"] == pytest.approx(s, abs=0.2)
    assert many["x_est"] == pytest.approx(one["x_est"], abs=0.3)
    two = post(client, f"/mappings/{distance['id']}/estimate",
               {"readings": {"sensor1": [s - 2, s + 2]}})
    assert two["readings_used"] == 2 and two["s_raw"] == pytest.approx(s)


def test_readings_lists_everywhere_readings_are_sent(client, rotation):
    m = post(client, f"/mappings/{rotation['id']}/reference",
             {"position": 0.0, "readings": {"sensor1": [300.0, 301.0, 299.0, 300.5, 299.5],
                                            "sensor2": [300.0, 300.0, 300.2, 299.8, 300.0]}})
    assert m["reference"]["readings_used"] == 5
    assert m["reference"]["readings"]["sensor1"] == pytest.approx(300.0)
    loop = post(client, f"/mappings/{rotation['id']}/loops",
                {"readings": {"sensor1": [360.0, 361.0, 359.0], "sensor2": 300.0}})
    assert loop["steps"][0]["readings_used"] == 1      # the fewest of any channel
    assert loop["steps"][0]["readings"] == {"sensor1": 360.0, "sensor2": 300.0}
    loop = post(client, f"/loops/{loop['id']}/readings",
                {"readings": {"sensor1": [330.0, 330.0, 331.0], "sensor2": [300.0] * 3},
                 "after_move": 1})
    assert loop["steps"][1]["readings_used"] == 3
    check = post(client, f"/mappings/{rotation['id']}/reference/check",
                 {"readings": {"sensor1": [300.0, 300.5, 299.5], "sensor2": [300.0] * 4}})
    assert check["readings_used"] == 3 and check["within_noise_band"]


@pytest.mark.parametrize("value, field", [
    ([], "readings.sensor1"),
    ([1.0] * 101, "readings.sensor1"),
    ([400.0, "401"], "readings.sensor1"),
    ([400.0, True], "readings.sensor1"),
    ([400.0, 1e13], "readings.sensor1"),
    ([[400.0]], "readings.sensor1"),
    ({"a": 1}, "readings.sensor1"),
])
def test_a_bad_readings_list_is_a_422_naming_the_channel(client, distance, value, field):
    r = client.post(f"{API}/mappings/{distance['id']}/attempts",
                    json={"readings": {"sensor1": value}})
    assert field in errors_of(r)
    assert client.get(f"{API}/mappings/{distance['id']}/attempts").json() == []


def test_non_finite_readings_in_a_list_are_refused(client, distance):
    r = client.post(f"{API}/mappings/{distance['id']}/estimate",
                    content=b'{"readings": {"sensor1": [400.0, NaN]}}',
                    headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_a_channel_the_mapping_does_not_read_is_named_with_a_list_too(client, distance):
    r = client.post(f"{API}/mappings/{distance['id']}/estimate",
                    json={"readings": {"sensor1": [400.0, 401.0], "sensr1": [1.0]}})
    assert r.status_code == 200 and r.json()["ignored_channels"] == ["sensr1"]
    r = client.post(f"{API}/mappings/{distance['id']}/estimate",
                    json={"readings": {"sensr1": [400.0, 401.0]}})
    assert "readings.sensor1" in errors_of(r)


# ------------------------------------------------------------------ noise and advice


def test_the_noise_sigma_falls_back_to_the_noise_band_and_is_measured_at_the_reference(client):
    m = post(client, "/mappings", TABLE2_DISTANCE)
    assert (m["noise_sigma"], m["noise_sigma_source"]) == (pytest.approx(5.0 / 3), "noise_band")
    values = [400.0, 402.0, 398.0, 401.0, 399.0, 400.0, 403.0, 397.0, 400.0, 950.0]
    m = post(client, f"/mappings/{m['id']}/reference", {"position": 0.0,
                                                        "readings": {"sensor1": values}})
    assert m["noise_sigma_source"] == "reference"
    assert m["reference"]["noise_sigma"] == pytest.approx(m["noise_sigma"])
    assert 1.0 < m["noise_sigma"] < 3.5     # MAD-based: the spike at 950 does not count


def test_multi_reading_requests_measure_the_noise(client, distance):
    s = distance_signal(30.0)
    for _ in range(3):
        start(client, distance, {"sensor1": [s + d for d in (-4, -2, 0, 2, 4, 0, 1, -1, 3)]})
    m = client.get(f"{API}/mappings/{distance['id']}").json()
    assert m["noise_sigma_source"] == "readings" and 1.0 < m["noise_sigma"] < 5.0


def test_the_estimate_advises_more_readings_when_the_noise_is_large(client):
    # slope 1 count per mm (the initial line), σ = 5 counts, tolerance ±10 mm:
    # 3·5/(√m·1) ≤ 5  ->  m ≥ 9
    m = post(client, "/mappings", {**TABLE2_DISTANCE, "noise_band": 15.0, "tolerance": 10.0})
    m = post(client, f"/mappings/{m['id']}/reference", {"position": 0.0,
                                                        "readings": {"sensor1": S_REF}})
    assert m["noise_sigma"] == pytest.approx(5.0)
    one = post(client, f"/mappings/{m['id']}/estimate", {"readings": {"sensor1": S_REF + 40}})
    assert one["readings_used"] == 1 and one["readings_advised"] == 9
    assert one["advice"].startswith("send 9 readings per channel: with 1 the noise alone "
                                    "moves the estimate by ±15.0 mm against a tolerance of "
                                    "±10 mm")
    spread = [S_REF + 40 + d for d in (-5, 5, 0, -3, 3, -7, 7, 1, -1)]
    many = post(client, f"/mappings/{m['id']}/estimate", {"readings": {"sensor1": spread}})
    # a mapping without a measured σ takes this request's spread (MAD: about 4.4 counts)
    assert many["readings_used"] == 9 and many["readings_advised"] <= 9
    assert many["advice"] is None
    att = start(client, m, {"sensor1": S_REF + 40})
    assert att["readings_advised"] == 9 and att["advice"] == one["advice"]
    assert client.get(f"{API}/attempts/{att['id']}").json()["advice"] == one["advice"]


def test_a_quiet_sensor_needs_one_reading(client, distance):
    est = post(client, f"/mappings/{distance['id']}/estimate",
               {"readings": {"sensor1": distance_signal(20.0)}})
    # σ = 5/3, slope 1, tolerance 10: 3·(5/3)/1 = 5 ≤ 5
    assert est["readings_advised"] == 1 and est["advice"] is None
    assert est["tolerance"] == pytest.approx(10.0)


# ------------------------------------------------------------------ the estimator's choice


def test_a_new_mapping_chooses_its_estimator_and_says_which(client, distance):
    assert distance["estimator"] == "auto"
    seeds = [{"x": x, "s": distance_signal(x) - S_REF} for x in range(-200, 201, 25)]
    post(client, f"/mappings/{distance['id']}/tuples/import", {"tuples": seeds})
    fn = client.get(f"{API}/mappings/{distance['id']}/function").json()
    assert fn["estimator"] == "auto" and fn["kind"] in ("smooth", "linear", "pchip", "rational")
    assert fn["cv_error"] == pytest.approx(fn["candidates"][fn["kind"]])
    assert fn["cv_error"] == min(fn["candidates"].values())
    est = post(client, f"/mappings/{distance['id']}/estimate",
               {"readings": {"sensor1": distance_signal(60.0)}})
    assert est["estimator"] == fn["kind"]


def test_several_readings_narrow_the_expected_error_and_the_function_view_follows(client):
    """The noise of a combined reading, not of one, goes into the expected error: nine
    readings narrow it about threefold, and the function view takes the readings the
    controller typically sends."""
    m = post(client, "/mappings", {**TABLE2_DISTANCE, "noise_band": 15.0, "tolerance": 10.0})
    m = post(client, f"/mappings/{m['id']}/reference", {"position": 0.0,
                                                        "readings": {"sensor1": S_REF}})
    # the initial line (no tuples): the expected error is the noise term plus |x_est|
    one = post(client, f"/mappings/{m['id']}/estimate", {"readings": {"sensor1": S_REF}})
    assert one["expected_error"] - abs(one["x_est"]) == pytest.approx(15.0)  # the band
    spread = [S_REF + d for d in (-5, 5, 0, -3, 3, -7, 7, 1, -1)]   # σ ≈ 4.4 (MAD)
    nine = post(client, f"/mappings/{m['id']}/estimate", {"readings": {"sensor1": spread}})
    noise_nine = nine["expected_error"] - abs(nine["x_est"])
    # 3 σ · 1.2 / √9 of the request's spread while the mapping's σ is not measured
    assert noise_nine == pytest.approx(3.0 * 4.4478 * 1.2 / 3.0, rel=1e-3)
    view = client.get(f"{API}/mappings/{m['id']}/function").json()
    before = min(view["expected_error"]["x"])
    # a controller that sends nine readings per request: the view narrows with it
    for _ in range(3):
        start(client, m, {"sensor1": spread})
    assert client.get(f"{API}/mappings/{m['id']}").json()["noise_sigma_source"] == "readings"
    after = min(client.get(f"{API}/mappings/{m['id']}/function").json()["expected_error"]["x"])
    assert after < before / 2
