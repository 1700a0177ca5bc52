"""Names an attacker (or a careless integrator) chooses to be taken for others (issue 12):
bidirectional overrides that reorder what a name shows, names of only invisible characters,
and look-alikes of an existing mapping, cell, task frame or token ("Distance" beside
"Ｄｉｓｔａｎｃｅ", "Dis\\u200btance", "distance"). Each is refused naming the field, and
nothing is stored; names are kept in Unicode NFC."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from tests.conftest import TABLE2_DISTANCE, ok
from tests.security.conftest import API

BIDI = ["\u202e", "\u202d", "\u202a", "\u202b", "\u202c", "\u2066", "\u2067", "\u2068",
        "\u2069", "\u200e", "\u200f", "\u061c"]
CONTROLS = ["\x00", "\x1b", "\x7f", "\x85", "\x9b", "\u2028", "\u2029"]
INVISIBLE = ["\u200b", "\u200c", "\u200d", "\u2060", "\ufeff", "\u00ad", "\u034f", "\u3164",
             "\ufe0f", "\u2800", "\U000e0041"]
# (look-alike, of) — each reads as the other
LOOKALIKES = [
    ("distance", "Distance"),                    # case
    ("DISTANCE", "Distance"),
    ("Ｄｉｓｔａｎｃｅ", "Distance"),            # full-width
    ("Dis\u200btance", "Distance"),              # zero-width space inside
    ("Dis\u00adtance", "Distance"),              # soft hyphen
    ("Distance\ufe0f", "Distance"),              # variation selector
    ("Rod\u00a01", "Rod 1"),                      # no-break space
    ("Rod  1", "Rod 1"),                          # two spaces (HTML shows one)
    ("ﬁxture", "fixture"),                        # ligature
    ("Strasse", "Straße"),                        # casefolding
]


def pattern_of(client: TestClient, model: str, field: str) -> str:
    schema = client.get("/openapi.json").json()["components"]["schemas"]
    return schema[model]["properties"][field]["pattern"]


def count(client: TestClient, path: str) -> int:
    return len(ok(client.get(f"{API}{path}")))


def refused(r, status: int, field: str) -> str:
    assert r.status_code == status, r.text
    errors = r.json()["errors"]
    assert [e["field"] for e in errors] == [field], r.text
    return errors[0]["message"]


@pytest.mark.parametrize("ch", BIDI, ids=lambda c: f"U+{ord(c):04X}")
@pytest.mark.parametrize("field", ["name", "cell", "task_frame"])
def test_bidi_controls_are_refused_in_every_name(open_client: TestClient, ch: str,
                                                 field: str) -> None:
    value = f"Dist{ch}ance"
    r = open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, field: value})
    assert "bidirectional" in refused(r, 422, field)
    assert re.search(pattern_of(open_client, "MappingCreate", field), value) is None
    assert count(open_client, "/mappings") == 0


@pytest.mark.parametrize("ch", CONTROLS, ids=lambda c: f"U+{ord(c):04X}")
def test_control_characters_are_refused(open_client: TestClient, ch: str) -> None:
    r = open_client.post(f"{API}/tokens", json={"name": f"cell{ch}3", "role": "viewer"})
    assert "control" in refused(r, 422, "name")
    assert re.search(pattern_of(open_client, "TokenCreate", "name"), f"cell{ch}3") is None


@pytest.mark.parametrize("ch", INVISIBLE, ids=lambda c: f"U+{ord(c):04X}")
def test_a_name_of_only_invisible_characters_is_refused(open_client: TestClient,
                                                        ch: str) -> None:
    for value in (ch, ch * 3, f" {ch} "):
        r = open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": value})
        assert "visible" in refused(r, 422, "name")
        r = open_client.post(f"{API}/tokens", json={"name": value, "role": "admin"})
        refused(r, 422, "name")
        if ord(ch) < 0x10000:   # the schema's pattern says so too (it can name BMP characters)
            assert re.search(pattern_of(open_client, "MappingCreate", "name"), value) is None
    assert count(open_client, "/mappings") == 0 and count(open_client, "/tokens") == 0
    # inside a name they are allowed (a joiner in an emoji, a non-joiner in Persian)
    r = open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": f"a{ch}b"})
    assert r.status_code == 201, r.text


@pytest.mark.parametrize(("alike", "existing"), LOOKALIKES)
def test_a_lookalike_mapping_name_is_a_409_naming_the_existing_one(
        open_client: TestClient, alike: str, existing: str) -> None:
    first = ok(open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": existing}))
    r = open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": alike})
    assert f"'{existing}'" in refused(r, 409, "name")
    # nor can another mapping be renamed to it
    other = ok(open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": "Other"}))
    r = open_client.patch(f"{API}/mappings/{other['id']}", json={"name": alike})
    assert f"'{existing}'" in refused(r, 409, "name")
    names = sorted(m["name"] for m in ok(open_client.get(f"{API}/mappings")))
    assert names == sorted([existing, "Other"])
    # the mapping itself may change its own spelling
    r = open_client.patch(f"{API}/mappings/{first['id']}", json={"name": alike})
    assert r.status_code == 200, r.text
    # and once it is deleted, its name is free
    ok(open_client.delete(f"{API}/mappings/{first['id']}"))
    assert open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE,
                                                     "name": existing}).status_code == 201


def test_lookalike_cells_and_task_frames(open_client: TestClient) -> None:
    ok(open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "cell": "bench",
                                                 "task_frame": "conveyor"}))
    r = open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": "D2",
                                                  "cell": "Bench"})
    assert "'bench'" in refused(r, 409, "cell")
    r = open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": "D2",
                                                  "cell": "bench", "task_frame": "Conveyor"})
    assert "'conveyor'" in refused(r, 409, "task_frame")
    # the same cell and frame, spelt the same, is what shares them
    ok(open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": "D2",
                                                 "cell": "bench", "task_frame": "conveyor"}))
    assert count(open_client, "/mappings") == 2


def test_lookalike_token_names(open_client: TestClient) -> None:
    ok(open_client.post(f"{API}/tokens", json={"name": "cell-3", "role": "controller"}))
    # the same name again: a rotated token (the old one is revoked next)
    old = ok(open_client.post(f"{API}/tokens", json={"name": "cell-3", "role": "controller"}))
    for alike in ("Cell-3", "cell\u200b-3", "ｃｅｌｌ-３"):
        r = open_client.post(f"{API}/tokens", json={"name": alike, "role": "admin"})
        assert "'cell-3'" in refused(r, 409, "name")
    assert count(open_client, "/tokens") == 2
    # a revoked token's name does not count
    tokens = ok(open_client.get(f"{API}/tokens"))
    for t in tokens:
        ok(open_client.delete(f"{API}/tokens/{t['id']}"))
    assert old["id"] in {t["id"] for t in tokens}
    assert open_client.post(f"{API}/tokens", json={"name": "Cell-3",
                                                   "role": "viewer"}).status_code == 201


def test_names_are_stored_in_nfc_and_found_so(open_client: TestClient) -> None:
    decomposed = "Cafe\u0301 line"      # e + combining acute
    m = ok(open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": decomposed,
                                                     "cell": " Zelle\u0301 "}))
    assert m["name"] == "Caf\u00e9 line" and m["cell"] == "Zell\u00e9"
    # the precomposed spelling is the same name (not a look-alike: a duplicate)
    r = open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": "Caf\u00e9 line"})
    assert "exists already" in refused(r, 409, "name")
    found = ok(open_client.get(f"{API}/mappings", params={"name": decomposed}))
    assert [x["id"] for x in found] == [m["id"]]
    assert ok(open_client.get(f"{API}/cells/Zelle\u0301/sensors")) == []
    # NFC only: a compatibility form is kept as written (NFKC would turn ² into 2)
    m2 = ok(open_client.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "name": "Area m²"}))
    assert m2["name"] == "Area m²"
