"""Mappings of several coordinates over HTTP (issue 15): create, read, update (every refusal a
4xx naming the field, nothing written), the reference, tuples, estimate vectors before and
after enough tuples, Broyden corrective loops on the peg-in-hole cell (sim/peghole.py) that
converge and store tuples inside the box, a loop that drops what lies outside, abort, and the
function sampled for plots. SQLite and PostgreSQL (the ``client`` fixture)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from sim import peghole
from tests.api.conftest import API

BOX = 5.0


def peg_mapping(**kw) -> dict:
    base = dict(
        name="Peg", task_frame="fixture",
        coordinates=[dict(name="x", unit="mm", range_lo=-BOX, range_hi=BOX, tolerance=0.5),
                     dict(name="y", unit="mm", range_lo=-BOX, range_hi=BOX, tolerance=0.5)],
        signals=[dict(name="Fx", expression="fx", unit="N", noise_band=0.12),
                 dict(name="Fy", expression="fy", unit="N", noise_band=0.12)])
    return base | kw


def raw(readings: np.ndarray) -> dict:
    return {"fx": readings[:, 0].tolist(), "fy": readings[:, 1].tolist()}


def with_reference(client: TestClient, rng: np.random.Generator, **kw) -> dict:
    ref = peghole.PegAtHole.at_reference(0.0, 0.0).readings(16, rng)
    r = client.post(API + "/nd-mappings",
                    json=peg_mapping(reference=dict(pose=[0.0, 0.0], readings=raw(ref)), **kw))
    assert r.status_code == 201, r.text
    return r.json()


def field_of(r) -> set[str]:
    return {e["field"] for e in r.json()["errors"]}


def run_loop(client: TestClient, mid: int, peg: peghole.PegAtHole,
             rng: np.random.Generator) -> tuple[dict, int]:
    r = client.post(f"{API}/nd-mappings/{mid}/loops", json={"readings": raw(peg.readings(9, rng))})
    assert r.status_code == 201, r.text
    loop, moves = r.json(), 0
    while loop["move"] is not None:
        assert len(loop["move"]) == 2
        peg.correct(loop["move"])
        moves += 1
        r = client.post(f"{API}/nd-loops/{loop['id']}/readings",
                        json={"readings": raw(peg.readings(9, rng)),
                              "after_move": loop["move_number"]})
        assert r.status_code == 200, r.text
        loop = r.json()
    return loop, moves


def test_create_and_read(client: TestClient):
    rng = np.random.default_rng(0)
    m = with_reference(client, rng)
    assert (m["kind"], m["n"], m["m"], m["case"]) == ("nd", 2, 2, "corrective_loop")
    assert m["channels"] == ["fx", "fy"]
    assert m["initial_jacobian"] == [[1.0, 0.0], [0.0, 1.0]]
    assert len(m["reference"]["s_ref"]) == 2 and m["reference"]["readings_used"] == 16
    assert [c["tolerance_source"] for c in m["coordinates"]] == ["set", "set"]
    got = client.get(f"{API}/nd-mappings/{m['id']}").json()
    assert got == m
    assert [x["id"] for x in client.get(API + "/nd-mappings").json()] == [m["id"]]
    # the 1-D list is unchanged by it
    assert client.get(API + "/mappings").json() == []
    # a name is one mapping's, 1-D or n-D
    r = client.post(API + "/nd-mappings", json=peg_mapping())
    assert r.status_code == 409 and field_of(r) == {"name"}


@pytest.mark.parametrize(("change", "field"), [
    ({"signals": [dict(expression="fx", noise_band=0.1)]}, "signals"),
    ({"coordinates": [dict(name="x", unit="mm", range_lo=1, range_hi=5)]},
     "coordinates.0.range_lo"),
    ({"coordinates": [dict(name="x", unit="mm", range_lo=-1, range_hi=-2)]},
     "coordinates.0.range_hi"),
    ({"coordinates": [dict(name="x", unit="mm", range_lo=-1, range_hi=1, tolerance=3)]},
     "coordinates.0.tolerance"),
    ({"coordinates": [dict(name="x", unit="mm", range_lo=-1, range_hi=1),
                      dict(name="x", unit="mm", range_lo=-1, range_hi=1)]}, "coordinates.1.name"),
    ({"initial_jacobian": [[1.0, 0.0]]}, "initial_jacobian"),
    ({"initial_jacobian": [[1.0, 2.0], [2.0, 4.0]]}, "initial_jacobian"),
    ({"signals": [dict(expression="fx", noise_band=0), dict(expression="fy", noise_band=1)]},
     "signals.0.noise_band"),
    ({"signals": [dict(expression="fx +", noise_band=1), dict(expression="fy", noise_band=1)]},
     "signals.0.expression"),
    ({"reference": dict(pose=[0.0], s_ref=[0.0, 0.0])}, "reference.pose"),
    ({"reference": dict(pose=[0.0, 0.0], s_ref=[0.0])}, "reference.s_ref"),
    ({"reference": dict(pose=[0.0, 0.0], readings={"fx": 1.0})}, "reference.readings.fy"),
    ({"reference": dict(pose=[0.0, 0.0])}, "reference"),
    ({"max_loop_steps": 0}, "max_loop_steps"),
])
def test_create_refusals_name_the_field(client: TestClient, change: dict, field: str):
    r = client.post(API + "/nd-mappings", json=peg_mapping(**change))
    assert r.status_code == 422, r.text
    assert any(f == field or f.startswith(field + ".") for f in field_of(r)), r.json()
    assert client.get(API + "/nd-mappings").json() == []   # nothing written


def test_nan_is_refused(client: TestClient):
    body = json.dumps(peg_mapping()).replace('"noise_band": 0.12', '"noise_band": NaN', 1)
    r = client.post(API + "/nd-mappings", content=body,
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and field_of(r) == {"signals.0.noise_band"}
    assert client.get(API + "/nd-mappings").json() == []


def test_update(client: TestClient):
    rng = np.random.default_rng(1)
    m = with_reference(client, rng)
    mid = m["id"]
    r = client.patch(f"{API}/nd-mappings/{mid}", json={"name": "Peg 2", "max_loop_steps": 10})
    assert r.status_code == 200, r.text
    assert (r.json()["name"], r.json()["max_loop_steps"]) == ("Peg 2", 10)
    assert r.json()["revision"] == m["revision"] + 1
    # a third coordinate with the reference of two: refused, nothing changed
    coords = [{k: v for k, v in c.items() if k != "tolerance_source"} for c in m["coordinates"]]
    coords.append(dict(name="z", unit="mm", range_lo=-1, range_hi=1))
    signals = [dict(expression=e, noise_band=0.12) for e in ("fx", "fy", "fz")]
    r = client.patch(f"{API}/nd-mappings/{mid}", json={"coordinates": coords,
                                                       "signals": signals})
    assert r.status_code == 409 and field_of(r) == {"reference"}
    r = client.patch(f"{API}/nd-mappings/{mid}", json={
        "coordinates": coords, "signals": signals,
        "reference": dict(pose=[0, 0, 0], s_ref=[0, 0, 0])})
    assert r.status_code == 200, r.text
    assert (r.json()["n"], r.json()["m"]) == (3, 3)
    assert r.json()["coordinates"][2]["tolerance_source"] == "derived"
    # with tuples the shape stays
    r = client.post(f"{API}/nd-mappings/{mid}/tuples", json={"tuples": [
        {"x": [0.5, 0.0, 0.0], "s": [0.6, 0.0, 0.0]}]})
    assert r.status_code == 201, r.text
    r = client.patch(f"{API}/nd-mappings/{mid}", json={"coordinates": coords[:2],
                                                       "signals": signals[:2]})
    assert r.status_code == 409 and field_of(r) == {"coordinates"}
    r = client.patch(f"{API}/nd-mappings/{mid}", json={"coordinates": [
        dict(name="x", unit="mm", range_lo=0.5, range_hi=1)] + coords[1:]})
    assert r.status_code == 422 and field_of(r) == {"coordinates.0.range_lo"}
    assert client.get(f"{API}/nd-mappings/{mid}").json()["n"] == 3
    assert client.patch(f"{API}/nd-mappings/999", json={}).status_code == 404


def test_tuples_and_estimate(client: TestClient):
    rng = np.random.default_rng(2)
    cfg = peghole.PegHoleConfig()
    m = with_reference(client, rng)
    mid = m["id"]
    readings = raw(peghole.PegAtHole.at_reference(2.0, -1.0).readings(9, rng))
    r = client.post(f"{API}/nd-mappings/{mid}/estimate", json={"readings": readings})
    assert r.status_code == 200, r.text
    est = r.json()
    assert est["fit"]["method"] == "initial" and not est["fit"]["enough_tuples"]
    assert "fewer than n + 2" in est["message"]
    assert len(est["x_est"]) == len(est["expected_error"]) == 2 and est["readings_used"] == 9
    # a tuple outside the box is refused whole
    r = client.post(f"{API}/nd-mappings/{mid}/tuples", json={"tuples": [
        {"x": [1.0, 1.0], "s": [1.0, 1.0]}, {"x": [1.0, 6.0], "s": [1.0, 1.0]}]})
    assert r.status_code == 422 and field_of(r) == {"tuples.1.x.1"}
    assert client.get(f"{API}/nd-mappings/{mid}/tuples").json() == []
    # found positions (a search) teach it: then the estimate is a fit
    grid = [(a, b) for a in np.linspace(-4, 4, 5) for b in np.linspace(-4, 4, 5)]
    tuples = [{"x": [a, b], "readings": raw(peghole.PegAtHole.at_reference(a, b).readings(9, rng)),
               "source": "search"} for a, b in grid]
    r = client.post(f"{API}/nd-mappings/{mid}/tuples", json={"tuples": tuples})
    assert r.status_code == 201, r.text
    listed = client.get(f"{API}/nd-mappings/{mid}/tuples?limit=1000").json()
    assert len(listed) == 25 and {t["source"] for t in listed} == {"search"}
    est = client.post(f"{API}/nd-mappings/{mid}/estimate", json={"readings": readings}).json()
    assert est["fit"]["method"] in ("rbf", "lwlr") and est["fit"]["enough_tuples"]
    assert est["message"] is None and est["change_detected"]
    assert np.allclose(est["x_est"], [2.0, -1.0], atol=0.3), est
    assert all(0 < e < 1.0 for e in est["expected_error"])
    assert est["p_est"] == est["x_est"]   # the reference pose is 0
    assert peghole.sensor_forces(np.array([2.0, -1.0]), cfg).shape == (2,)
    # a missing channel names it
    r = client.post(f"{API}/nd-mappings/{mid}/estimate", json={"readings": {"fx": 1.0}})
    assert r.status_code == 422 and field_of(r) == {"readings.fy"}


def test_estimate_needs_a_reference(client: TestClient):
    mid = client.post(API + "/nd-mappings", json=peg_mapping()).json()["id"]
    r = client.post(f"{API}/nd-mappings/{mid}/estimate", json={"readings": {"fx": 1, "fy": 1}})
    assert r.status_code == 409 and "reference" in r.json()["detail"]


def test_corrective_loops_converge_inside_the_box(client: TestClient):
    rng = np.random.default_rng(3)
    mid = with_reference(client, rng)["id"]
    motions = []
    for i in range(12):
        peg = peghole.PegAtHole.at_reference(*rng.uniform(-4.5, 4.5, 2))
        loop, moves = run_loop(client, mid, peg, rng)
        assert loop["status"] == "aligned", loop
        assert np.all(np.abs(peg.offset) <= peghole.TOLERANCE_MM), (i, peg.offset)
        assert loop["jacobian_source"] == ("initial" if i == 0 else "estimate")
        assert loop["tuples_learned"] + loop["tuples_dropped"] == loop["moves"] == moves
        assert len(loop["steps"]) == moves + 1 and loop["steps"][0]["correction"] == [0.0, 0.0]
        motions.append(moves)
    assert np.mean(motions[-6:]) < np.mean(motions[:3])   # it learned
    tuples = client.get(f"{API}/nd-mappings/{mid}/tuples?limit=1000").json()
    assert tuples and {t["source"] for t in tuples} == {"corrective_loop"}
    assert all(abs(v) <= BOX for t in tuples for v in t["x"])
    loops = client.get(f"{API}/nd-mappings/{mid}/loops").json()
    assert len(loops) == 12 and all(lp["status"] == "aligned" for lp in loops)
    assert client.get(f"{API}/nd-loops/{loops[0]['id']}").json()["steps"] == loops[0]["steps"]
    # the plot's data: slices per coordinate, the plane's grid, the tuples
    f = client.get(f"{API}/nd-mappings/{mid}/function?points=11&grid=7").json()
    assert [s["coordinate"] for s in f["slices"]] == ["x", "y"]
    fx_along_x = f["slices"][0]["signals"][0]
    assert len(fx_along_x) == 11 and None not in fx_along_x
    assert np.all(np.diff(fx_along_x) > 0)   # Fx grows with x (sim/peghole.py)
    assert len(f["grid"]["signals"]) == 2 and len(f["grid"]["signals"][0]) == 7
    assert len(f["grid"]["expected_error"][1][0]) == 7
    assert len(f["tuples"]) == len(tuples) and f["fit"]["method"] in ("rbf", "lwlr")


def test_a_loop_drops_what_lies_outside_the_box(client: TestClient):
    """A wrong-signed initial guess sends the first move the wrong way: the step read there
    unwinds to a displacement beyond the range, which is dropped and said so."""
    a = np.array([[2.0, 0.5], [0.3, 1.5]])
    body = peg_mapping(name="Linear", initial_jacobian=[[-1.0, 0.0], [0.0, -1.0]],
                       signals=[dict(expression="fx", noise_band=0.1),
                                dict(expression="fy", noise_band=0.1)],
                       reference=dict(pose=[10.0, 20.0], s_ref=[0.0, 0.0]))
    mid = client.post(API + "/nd-mappings", json=body).json()["id"]
    x, c = np.array([4.0, 3.0]), np.zeros(2)

    def read() -> dict:
        s = a @ (x - c)
        return {"fx": float(s[0]), "fy": float(s[1])}

    loop = client.post(f"{API}/nd-mappings/{mid}/loops", json={"readings": read()}).json()
    while loop["move"] is not None:
        c = c + np.array(loop["move"])
        loop = client.post(f"{API}/nd-loops/{loop['id']}/readings",
                           json={"readings": read(), "after_move": loop["move_number"]}).json()
    assert loop["status"] == "aligned"
    assert loop["tuples_dropped"] == 1 and "outside the range" in \
        loop["unwinding"]["dropped"][0]["reason"]
    tuples = client.get(f"{API}/nd-mappings/{mid}/tuples").json()
    assert len(tuples) == loop["tuples_learned"] == loop["moves"] - 1
    assert all(abs(v) <= BOX for t in tuples for v in t["x"])


def test_abort_and_refusals_of_a_loop(client: TestClient):
    rng = np.random.default_rng(4)
    mid = with_reference(client, rng)["id"]
    peg = peghole.PegAtHole.at_reference(3.0, -2.0)
    r = client.post(f"{API}/nd-mappings/{mid}/loops", json={"readings": raw(peg.readings(9, rng))})
    loop = r.json()
    assert loop["status"] == "running" and loop["move_number"] == 1
    r = client.post(f"{API}/nd-loops/{loop['id']}/readings",
                    json={"readings": raw(peg.readings(9, rng)), "after_move": 2})
    assert r.status_code == 409 and field_of(r) == {"after_move"}
    r = client.post(f"{API}/nd-loops/{loop['id']}/abort", json={"reason": "gripper lost it"})
    assert r.status_code == 200 and r.json()["status"] == "aborted"
    assert r.json()["message"] == "gripper lost it" and r.json()["move"] is None
    r = client.post(f"{API}/nd-loops/{loop['id']}/readings",
                    json={"readings": raw(peg.readings(9, rng)), "after_move": 1})
    assert r.status_code == 409
    assert client.post(f"{API}/nd-loops/{loop['id']}/abort", json={}).status_code == 409
    assert client.get(f"{API}/nd-mappings/{mid}/tuples").json() == []
    # a change of the reference ends a running loop
    loop = client.post(f"{API}/nd-mappings/{mid}/loops",
                       json={"readings": raw(peg.readings(9, rng))}).json()
    r = client.post(f"{API}/nd-mappings/{mid}/reference",
                    json={"pose": [0.0, 0.0], "s_ref": [0.0, 0.0]})
    assert r.status_code == 200, r.text
    ended = client.get(f"{API}/nd-loops/{loop['id']}").json()
    assert (ended["status"], ended["reason"]) == ("aborted", "reference_changed")
    # a mapping whose motion does not alter the signals takes no loops; deleted, none at all
    r = client.patch(f"{API}/nd-mappings/{mid}", json={"motion_alters_signal": False})
    assert r.json()["case"] == "estimate"
    r = client.post(f"{API}/nd-mappings/{mid}/loops", json={"readings": raw(peg.readings(9, rng))})
    assert r.status_code == 409
    assert client.delete(f"{API}/nd-mappings/{mid}").status_code == 200
    r = client.post(f"{API}/nd-mappings/{mid}/estimate", json={"readings": {"fx": 1, "fy": 1}})
    assert r.status_code == 410 and "deleted_at" in r.json()
    assert client.get(f"{API}/nd-loops/999").status_code == 404


def test_one_coordinate_from_three_signals(client: TestClient):
    """n = 1, m = 3: slices only (no plane), least-squares loop steps."""
    body = dict(name="Rod x", coordinates=[dict(name="x", unit="mm", range_lo=-10, range_hi=10)],
                signals=[dict(expression=e, noise_band=1.0) for e in ("a", "b", "a - b")],
                initial_jacobian=[[1.0], [0.5], [0.5]],
                reference=dict(pose=[100.0], readings={"a": 500.0, "b": 400.0}))
    r = client.post(API + "/nd-mappings", json=body)
    assert r.status_code == 201, r.text
    m = r.json()
    assert m["reference"]["s_ref"] == [500.0, 400.0, 100.0]
    x, c = 6.0, 0.0

    def read() -> dict:
        r_ = x - c
        return {"a": 500.0 + 3.0 * r_, "b": 400.0 + 1.0 * r_}

    loop = client.post(f"{API}/nd-mappings/{m['id']}/loops", json={"readings": read()}).json()
    while loop["move"] is not None:
        c += loop["move"][0]
        loop = client.post(f"{API}/nd-loops/{loop['id']}/readings",
                           json={"readings": read(), "after_move": loop["move_number"]}).json()
    assert loop["status"] == "aligned" and abs(x - c) < 0.5
    f = client.get(f"{API}/nd-mappings/{m['id']}/function").json()
    assert f["grid"] is None and len(f["slices"]) == 1 and len(f["slices"][0]["signals"]) == 3


@pytest.mark.parametrize(("band", "span", "slope", "reading"), [
    (1e-6, 1e-12, 1e-12, 1e12), (1e-6, 1e12, 1e12, 1e12), (1e12, 1e-12, 1e-12, 1e-6)])
def test_extreme_numbers_are_answered_never_a_server_error(client: TestClient, band, span,
                                                           slope, reading):
    body = peg_mapping(coordinates=[dict(name=c, unit="mm", range_lo=-span, range_hi=span)
                                    for c in "xy"],
                       signals=[dict(expression=e, noise_band=band) for e in ("fx", "fy")],
                       initial_jacobian=[[slope, 0.0], [0.0, slope]],
                       reference=dict(pose=[0.0, 0.0], s_ref=[0.0, 0.0]))
    r = client.post(API + "/nd-mappings", json=body)
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    readings = {"readings": {"fx": reading, "fy": -reading}}
    tuples = [{"x": [span * a, span * b], "s": [reading * b, a]}
              for a, b in ((0.5, 0.1), (-0.3, 0.7), (0.2, -0.9), (0.9, 0.4), (-0.6, -0.2))]
    for method_, path, js in (("POST", "/estimate", readings), ("POST", "/loops", readings),
                              ("POST", "/tuples", {"tuples": tuples}),
                              ("POST", "/estimate", readings), ("POST", "/loops", readings),
                              ("GET", "/function?points=5&grid=3", None)):
        r = client.request(method_, f"{API}/nd-mappings/{mid}{path}", json=js)
        assert r.status_code < 500, (path, r.text)
        assert r.status_code in (200, 201) or r.json()["errors"], r.text
    r = client.post(API + "/nd-mappings", json=peg_mapping(name="Tiny", signals=[
        dict(expression=e, noise_band=1e-7) for e in ("fx", "fy")]))
    assert r.status_code == 422 and field_of(r) == {"signals.0.noise_band", "signals.1.noise_band"}


def test_a_retried_reading_is_answered_once(client: TestClient):
    rng = np.random.default_rng(5)
    mid = with_reference(client, rng)["id"]
    peg = peghole.PegAtHole.at_reference(2.0, 2.0)
    loop = client.post(f"{API}/nd-mappings/{mid}/loops",
                       json={"readings": raw(peg.readings(9, rng))}).json()
    peg.correct(loop["move"])
    body = {"readings": raw(peg.readings(9, rng)), "after_move": 1}
    first = client.post(f"{API}/nd-loops/{loop['id']}/readings", json=body,
                        headers={"Idempotency-Key": "step-1"})
    again = client.post(f"{API}/nd-loops/{loop['id']}/readings", json=body,
                        headers={"Idempotency-Key": "step-1"})
    assert first.status_code == again.status_code == 200 and first.json() == again.json()
    assert len(client.get(f"{API}/nd-loops/{loop['id']}").json()["steps"]) == 2


def test_the_reference_route_names_its_own_fields(client):
    """POST …/reference takes the reference itself: a refusal names ``pose`` or
    ``readings.<channel>`` as sent, not the mapping body's ``reference.…``."""
    m = client.post(f"{API}/nd-mappings", json=peg_mapping()).json()
    r = client.post(f"{API}/nd-mappings/{m['id']}/reference",
                    json={"pose": [0.0], "s_ref": [0.0, 0.0]})
    assert r.status_code == 422 and [e["field"] for e in r.json()["errors"]] == ["pose"], r.text
    r = client.post(f"{API}/nd-mappings/{m['id']}/reference",
                    json={"pose": [0.0, 0.0], "readings": {"fx": 1.0}})
    assert r.status_code == 422, r.text
    assert [e["field"] for e in r.json()["errors"]] == ["readings.fy"], r.text
