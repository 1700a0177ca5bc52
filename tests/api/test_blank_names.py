"""A name of only whitespace (any Unicode space, not just U+0020) is refused by the schema's own
pattern, so a client that validates against the OpenAPI schema and the service agree: ``make
fuzz`` once found a name of only U+00A0 that matched the pattern and was then refused after
stripping (a ``positive_data_acceptance`` failure)."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from tests.api.conftest import API
from tests.conftest import TABLE2_DISTANCE

SPACES = [" ", "\u00a0", "\u1680", "\u2003", "\u2009", "\u202f", "\u205f", "\u3000", "\u2028",
          "\u0085"]


def name_pattern(client: TestClient) -> str:
    schema = client.get("/openapi.json").json()["components"]["schemas"]
    return schema["MappingCreate"]["properties"]["name"]["pattern"]


@pytest.mark.parametrize("space", SPACES, ids=lambda s: f"U+{ord(s):04X}")
def test_a_blank_name_is_refused_by_the_schema_and_by_the_service(client: TestClient,
                                                                   space: str) -> None:
    name = space * 3
    assert re.search(name_pattern(client), name) is None  # the schema says so itself
    r = client.post(API + "/mappings", json=dict(TABLE2_DISTANCE, name=name))
    assert r.status_code == 422, r.text
    assert [e["field"] for e in r.json()["errors"]] == ["name"], r.text


@pytest.mark.parametrize("space", SPACES[:3], ids=lambda s: f"U+{ord(s):04X}")
def test_surrounding_spaces_are_stripped(client: TestClient, space: str) -> None:
    name = f"{space}Distance{space}"
    assert re.search(name_pattern(client), name) is not None
    r = client.post(API + "/mappings", json=dict(TABLE2_DISTANCE, name=name))
    assert r.status_code == 201, r.text
    assert r.json()["name"] == "Distance"
