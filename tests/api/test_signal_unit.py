"""The signal's unit (``signal_unit``): given on create, "counts" when left out, changed like any
other setting (a new revision, in the history), refused with a 422 naming it when it is not a
short visible text; and the signal expression's 422 says where (its column)."""

from __future__ import annotations

import pytest

from tests.api.conftest import API, post
from tests.conftest import TABLE2_DISTANCE

FORCE = {"name": "Peg depth", "coordinate": "translation_z", "signal": "force",
         "signal_unit": "N", "noise_band": 0.3, "motion_alters_signal": True,
         "range_lo": 0.0, "range_hi": 15.0}


def test_given_on_create_and_counts_by_default(client):
    force = post(client, "/mappings", FORCE)
    assert force["signal_unit"] == "N"
    assert client.get(f"{API}/mappings/{force['id']}").json()["signal_unit"] == "N"
    distance = post(client, "/mappings", TABLE2_DISTANCE)
    assert distance["signal_unit"] == "counts"
    assert " N " not in str(distance)  # one mapping's unit is not another's


def test_spaces_around_it_are_dropped(client):
    m = post(client, "/mappings", {**FORCE, "signal_unit": "  mV "})
    assert m["signal_unit"] == "mV"


def test_update_is_versioned_like_other_fields(client):
    m = post(client, "/mappings", FORCE)
    r = client.patch(f"{API}/mappings/{m['id']}", json={"signal_unit": "kN"})
    assert r.status_code == 200, r.text
    assert r.json()["signal_unit"] == "kN" and r.json()["revision"] == m["revision"] + 1
    events = client.get(f"{API}/mappings/{m['id']}/events").json()
    assert [e["kind"] for e in events] == ["mapping.created", "mapping.updated"]
    assert events[0]["data"]["config"]["signal_unit"] == "N"
    assert events[1]["data"]["changes"] == {"signal_unit": {"from": "N", "to": "kN"}}
    # the same unit again is no change: no new revision
    r = client.patch(f"{API}/mappings/{m['id']}", json={"signal_unit": "kN"})
    assert r.json()["revision"] == m["revision"] + 1
    # other changes leave it alone
    r = client.patch(f"{API}/mappings/{m['id']}", json={"noise_band": 0.5})
    assert r.json()["signal_unit"] == "kN"


@pytest.mark.parametrize("bad", ["", "   ", "x" * 21, "N\x00", "N\u202e", 5, None, True])
def test_bad_values_are_422_naming_it(client, bad):
    r = client.post(f"{API}/mappings", json={**FORCE, "signal_unit": bad})
    assert r.status_code == 422, r.text
    assert [e["field"] for e in r.json()["errors"]] == ["signal_unit"], r.json()
    assert client.get(f"{API}/mappings").json() == []
    m = post(client, "/mappings", FORCE)
    r = client.patch(f"{API}/mappings/{m['id']}", json={"signal_unit": bad})
    assert r.status_code == 422
    assert [e["field"] for e in r.json()["errors"]] == ["signal_unit"]
    assert client.get(f"{API}/mappings/{m['id']}").json()["signal_unit"] == "N"


def test_twenty_characters_are_enough(client):
    m = post(client, "/mappings", {**FORCE, "signal_unit": "x" * 20})
    assert m["signal_unit"] == "x" * 20


def test_in_the_openapi_schema_of_create_update_and_public(client):
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    for name in ("MappingCreate", "MappingUpdate", "MappingPublic"):
        assert "signal_unit" in schemas[name]["properties"], name
    assert schemas["MappingCreate"]["properties"]["signal_unit"]["default"] == "counts"
    assert "signal_unit" in schemas["MappingPublic"]["required"]


@pytest.mark.parametrize(("signal", "column", "length", "words"), [
    ("2 x force", 3, 1, "'x' is not an operator"),
    ("abs(force)", 1, 4, "Functions such as abs(…) are not available"),
    ("3", 1, 1, "Name at least one channel"),
])
def test_a_signal_error_names_its_column(client, signal, column, length, words):
    r = client.post(f"{API}/mappings", json={**FORCE, "signal": signal})
    assert r.status_code == 422
    (err,) = r.json()["errors"]
    assert err["field"] == "signal" and err["column"] == column and err["length"] == length
    assert words in err["message"] and f"(column {column})" in err["message"]
    assert "A signal is a sum of channels with optional factors" in err["message"]


def test_other_errors_have_no_column(client):
    r = client.post(f"{API}/mappings", json={**FORCE, "noise_band": 0})
    (err,) = r.json()["errors"]
    assert err["field"] == "noise_band" and "column" not in err
