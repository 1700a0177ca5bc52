"""Nasty inputs, endpoint by endpoint: each is refused with a 4xx whose body says what was
wrong, and leaves every table exactly as it was (a dump of all rows before and after)."""

from __future__ import annotations

import json
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select

from changecal.models import Base
from tests.api.conftest import API, S_REF, distance_signal, post

EMOJI = "🤖📏🔧" * 10
RTL = "\u202eמיפוי-מרחק\u202c"
LONG = "n" * 10_000


def dump(url: str) -> dict[str, list[tuple]]:
    engine = create_engine(url)
    try:
        with engine.connect() as conn:
            return {t.name: sorted((tuple(r) for r in conn.execute(select(t))), key=repr)
                    for t in Base.metadata.sorted_tables}
    finally:
        engine.dispose()


def nested(depth: int) -> bytes:
    return b'{"readings": ' + b"[" * depth + b"]" * depth + b"}"


def mapping(**kw: Any) -> dict:
    base = dict(name="Nasty", task_frame="world", coordinate="translation_x", signal="sensor1",
                noise_band=5.0, motion_alters_signal=False, range_lo=-100.0, range_hi=100.0)
    return base | kw


def raw(body: bytes | str, content_type: str = "application/json") -> dict:
    return {"content": body, "headers": {"Content-Type": content_type}}


# (label, method, path with {d} distance / {r} rotation / {a} learned attempt / {l} finished
#  loop / {t} a tuple, request kwargs, expected status or None for any 4xx)
CASES: list[tuple[str, str, str, dict, int | None]] = [
    # mappings: numbers
    ("NaN number", "POST", "/mappings", raw('{"name":"x","coordinate":"translation_x",'
     '"signal":"sensor1","noise_band":NaN,"motion_alters_signal":false,"range_lo":-1,'
     '"range_hi":1}'), 422),
    ("Infinity number", "POST", "/mappings", raw(json.dumps(mapping()).replace(
        '"range_hi": 100.0', '"range_hi": Infinity')), 422),
    ("-Infinity number", "POST", "/mappings", raw(json.dumps(mapping()).replace(
        '"range_lo": -100.0', '"range_lo": -Infinity')), 422),
    ("NaN string", "POST", "/mappings", {"json": mapping(noise_band="NaN")}, 422),
    ("inf string", "POST", "/mappings", {"json": mapping(range_hi="inf")}, 422),
    ("1e308", "POST", "/mappings", {"json": mapping(range_hi=1e308)}, 422),
    ("1e999 overflows", "POST", "/mappings", raw(json.dumps(mapping()).replace(
        '"range_hi": 100.0', '"range_hi": 1e999')), 422),
    ("slope 0", "POST", "/mappings", {"json": mapping(initial_slope=0)}, 422),
    ("slope -0.0", "POST", "/mappings", {"json": mapping(initial_slope=-0.0)}, 422),
    ("bool as number", "POST", "/mappings", {"json": mapping(noise_band=True)}, 422),
    # mappings: expressions
    ("empty expression", "POST", "/mappings", {"json": mapping(signal="")}, 422),
    ("blank expression", "POST", "/mappings", {"json": mapping(signal="   ")}, 422),
    ("10 kB expression", "POST", "/mappings",
     {"json": mapping(signal=" + ".join(f"s{i}" for i in range(2000)))}, 422),
    ("17 channels", "POST", "/mappings",
     {"json": mapping(signal="+".join(f"c{i}" for i in range(17)))}, 422),
    ("expression of a number", "POST", "/mappings", {"json": mapping(signal="42")}, 422),
    ("expression with eval", "POST", "/mappings",
     {"json": mapping(signal="__import__('os').system('x')")}, 422),
    ("expression with unicode", "POST", "/mappings", {"json": mapping(signal="sensör1")}, 422),
    # mappings: names
    ("10k-char name", "POST", "/mappings", {"json": mapping(name=LONG)}, 422),
    ("blank name", "POST", "/mappings", {"json": mapping(name="   ")}, 422),
    ("control chars in name", "POST", "/mappings", {"json": mapping(name="a\x00b")}, 422),
    ("name taken", "POST", "/mappings", {"json": mapping(name="Distance")}, 409),
    ("emoji name, inverted range", "POST", "/mappings",
     {"json": mapping(name=EMOJI, range_lo=100.0, range_hi=-100.0)}, 422),
    ("RTL name, zero-width range", "POST", "/mappings",
     {"json": mapping(name=RTL, range_lo=0.0, range_hi=0.0)}, 422),
    ("range without 0", "POST", "/mappings", {"json": mapping(range_lo=10.0, range_hi=20.0)}, 422),
    ("unknown field", "POST", "/mappings", {"json": mapping(colour="red")}, 422),
    ("max_loop_steps 20.5", "POST", "/mappings", {"json": mapping(max_loop_steps=20.5)}, 422),
    ("max_loop_steps '20'", "POST", "/mappings", {"json": mapping(max_loop_steps="20")}, 422),
    ("PATCH inverted range", "PATCH", "/mappings/{d}", {"json": {"range_lo": 300.0}}, 422),
    ("PATCH null", "PATCH", "/mappings/{d}", {"json": {"name": None}}, 422),
    ("PATCH 10k name", "PATCH", "/mappings/{d}", {"json": {"name": LONG}}, 422),
    ("PATCH unknown mapping", "PATCH", "/mappings/999999", {"json": {"name": "x"}}, 404),
    ("DELETE unknown mapping", "DELETE", "/mappings/999999", {}, 404),
    # body format
    ("malformed JSON", "POST", "/mappings", raw('{"name": "x",'), 422),
    ("not JSON at all", "POST", "/mappings", raw("\xff\xfe garbage"), 422),
    ("wrong content type", "POST", "/mappings", raw(json.dumps(mapping()), "text/plain"), None),
    ("form body", "POST", "/mappings", raw("name=x", "application/x-www-form-urlencoded"), None),
    ("JSON array body", "POST", "/mappings", raw("[1, 2, 3]"), 422),
    ("deeply nested JSON", "POST", "/mappings/{d}/estimate", raw(nested(100_000)), 422),
    ("nested readings", "POST", "/mappings/{d}/estimate",
     {"json": {"readings": {"sensor1": {"v": 1}}}}, 422),
    # references and estimates: readings
    ("reference NaN string", "POST", "/mappings/{d}/reference",
     {"json": {"position": 0, "readings": {"sensor1": "NaN"}}}, 422),
    ("reference raw NaN", "POST", "/mappings/{d}/reference",
     raw('{"position": NaN, "readings": {"sensor1": 1}}'), 422),
    ("reference unknown channel", "POST", "/mappings/{d}/reference",
     {"json": {"position": 0, "readings": {"sensr1": 1.0}}}, 422),
    ("reference 1e308", "POST", "/mappings/{d}/reference",
     {"json": {"position": 0, "readings": {"sensor1": 1e308}}}, 422),
    ("reference overflow", "POST", "/mappings/{r}/reference",
     {"json": {"position": 0, "readings": {"sensor1": 1e308, "sensor2": -1e308}}}, 422),
    ("readings over 1e12", "POST", "/mappings/{r}/estimate",
     {"json": {"readings": {"sensor1": 1.0000001e12, "sensor2": 0}}}, 422),
    ("estimate Infinity", "POST", "/mappings/{d}/estimate",
     raw('{"readings": {"sensor1": Infinity}}'), 422),
    ("estimate missing channel", "POST", "/mappings/{r}/estimate",
     {"json": {"readings": {"sensor1": 1.0}}}, 422),
    ("estimate empty readings", "POST", "/mappings/{d}/estimate", {"json": {"readings": {}}}, 422),
    ("estimate emoji channel", "POST", "/mappings/{d}/estimate",
     {"json": {"readings": {EMOJI: 1.0}}}, 422),
    ("estimate 10k channel name", "POST", "/mappings/{d}/estimate",
     {"json": {"readings": {LONG: 1.0}}}, 422),
    ("estimate unknown mapping", "POST", "/mappings/999999/estimate",
     {"json": {"readings": {"sensor1": 1.0}}}, 404),
    # attempts
    ("attempt -Infinity", "POST", "/mappings/{d}/attempts",
     raw('{"readings": {"sensor1": -Infinity}}'), 422),
    ("attempt on a loop mapping", "POST", "/mappings/{r}/attempts",
     {"json": {"readings": {"sensor1": 1.0, "sensor2": 1.0}}}, 409),
    ("check a finished attempt", "POST", "/attempts/{a}/check", {"json": {"right": True}}, 409),
    ("check right with guidance", "POST", "/attempts/{a}/check",
     {"json": {"right": True, "guidance": "manual"}}, 422),
    ("check 'true' string", "POST", "/attempts/{a}/check", {"json": {"right": "true"}}, 422),
    ("position of a finished attempt", "POST", "/attempts/{a}/position",
     {"json": {"position": 1.0}}, 409),
    ("position NaN string", "POST", "/attempts/{a}/position", {"json": {"position": "NaN"}}, 422),
    ("confirm an attempt not awaiting it", "POST", "/attempts/{a}/confirm", {}, 409),
    ("reject a finished attempt", "POST", "/attempts/{a}/reject", {"json": {"reason": "x"}}, 409),
    ("cancel a finished attempt", "POST", "/attempts/{a}/cancel", {"json": {}}, 409),
    ("cancel with 10k reason", "POST", "/attempts/{a}/cancel", {"json": {"reason": LONG}}, 422),
    ("confirm unknown attempt", "POST", "/attempts/999999/confirm", {}, 404),
    ("attempt id 0", "GET", "/attempts/0", {}, 422),
    ("attempt id huge", "GET", "/attempts/99999999999999999999999", {}, 422),
    # loops
    ("readings for a finished loop", "POST", "/loops/{l}/readings",
     {"json": {"readings": {"sensor1": 300.0, "sensor2": 300.0}, "after_move": 1}}, 409),
    ("abort a finished loop", "POST", "/loops/{l}/abort", {"json": {}}, 409),
    ("loop on an estimate mapping", "POST", "/mappings/{d}/loops",
     {"json": {"readings": {"sensor1": 1.0}}}, 409),
    ("loop overflow", "POST", "/mappings/{r}/loops",
     {"json": {"readings": {"sensor1": 1e308, "sensor2": -1e308}}}, 422),
    # tuples
    ("tuple NaN", "POST", "/mappings/{d}/tuples", raw('{"x": NaN, "s": 1}'), 422),
    ("tuple inf string", "POST", "/mappings/{d}/tuples", {"json": {"x": 1, "s": "inf"}}, 422),
    ("tuple outside range", "POST", "/mappings/{d}/tuples", {"json": {"x": 1e6, "s": 1}}, 422),
    ("tuple s and readings", "POST", "/mappings/{d}/tuples",
     {"json": {"x": 1, "s": 1, "readings": {"sensor1": 1}}}, 422),
    ("tuple neither s nor readings", "POST", "/mappings/{d}/tuples", {"json": {"x": 1}}, 422),
    ("import 10,001 tuples", "POST", "/mappings/{d}/tuples/import",
     {"json": {"tuples": [{"x": 1.0, "s": 1.0}] * 10_001}}, 422),
    ("import one bad of many", "POST", "/mappings/{d}/tuples/import",
     {"json": {"tuples": [{"x": 1.0, "s": -1.0}] * 50 + [{"x": 1e6, "s": 1.0}]}}, 422),
    ("import empty", "POST", "/mappings/{d}/tuples/import", {"json": {"tuples": []}}, 422),
    ("discard unknown tuple", "POST", "/tuples/999999/discard", {"json": {}}, 404),
    ("restore an active tuple", "POST", "/tuples/{t}/restore", {"json": {}}, None),
    # queries
    ("function inverted at", "GET", "/mappings/{d}/function?at=0.5", {}, 422),
    ("function 10^6 points", "GET", "/mappings/{d}/function?points=1000000", {}, 422),
    ("tuples since as number", "GET", "/mappings/{d}/tuples?since=12", {}, 422),
    ("tuples until garbage", "GET", "/mappings/{d}/tuples?until=NaN", {}, 422),
    ("events limit 0", "GET", "/events?limit=0", {}, 422),
    ("events after -1", "GET", "/events?after=-1", {}, 422),
    # tokens
    ("token 10k name", "POST", "/tokens", {"json": {"name": LONG, "role": "admin"}}, 422),
    ("token unknown role", "POST", "/tokens", {"json": {"name": "x", "role": "god"}}, 422),
    ("revoke unknown token", "DELETE", "/tokens/999999", {}, 404),
]


@pytest.fixture
def world(client: TestClient, distance: dict, rotation: dict) -> dict[str, int]:
    """A distance mapping with a learned attempt and a tuple, a rotation mapping with an
    aborted loop."""
    attempt = post(client, f"/mappings/{distance['id']}/attempts",
                   {"readings": {"sensor1": distance_signal(10.0)}})
    post(client, f"/attempts/{attempt['id']}/check", {"right": True})
    loop = post(client, f"/mappings/{rotation['id']}/loops",
                {"readings": {"sensor1": 320.0, "sensor2": 300.0}})
    post(client, f"/loops/{loop['id']}/abort", {"reason": "done"})
    tup = post(client, f"/mappings/{distance['id']}/tuples", {"x": 20.0, "s": -40.0})
    assert S_REF
    return {"d": distance["id"], "r": rotation["id"], "a": attempt["id"], "l": loop["id"],
            "t": tup["id"]}


@pytest.mark.parametrize(("label", "method", "path", "kwargs", "expected"), CASES,
                         ids=[c[0] for c in CASES])
def test_nasty_input_is_refused_and_changes_nothing(
    client: TestClient, world: dict[str, int], database_url: str, label: str, method: str,
    path: str, kwargs: dict, expected: int | None,
) -> None:
    before = dump(database_url)
    r = client.request(method, API + path.format(**world), **kwargs)
    assert 400 <= r.status_code < 500, (label, r.status_code, r.text[:500])
    if expected is not None:
        assert r.status_code == expected, (label, r.text[:500])
    body = r.json()
    assert isinstance(body.get("detail"), str) and body["detail"].strip(), body
    if r.status_code == 422:
        assert body["errors"] and all(e["field"] for e in body["errors"]), body
    assert dump(database_url) == before, label


def test_magnitude_limit_is_1e12(client: TestClient, rotation: dict) -> None:
    ok = client.post(f"{API}/mappings/{rotation['id']}/estimate",
                     json={"readings": {"sensor1": 1e12, "sensor2": -1e12}})
    assert ok.status_code == 200, ok.text
    too_big = client.post(f"{API}/mappings/{rotation['id']}/estimate",
                          json={"readings": {"sensor1": 1.0000001e12, "sensor2": 0.0}})
    assert too_big.status_code == 422
    assert too_big.json()["errors"][0]["field"] == "readings.sensor1"


