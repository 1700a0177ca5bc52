"""A controller cannot move a reference by any amount through `reference/check` (issue 12,
Medium): ChangeCal re-references by itself only within `drift_auto_max_bands` noise bands;
anything larger waits for an operator, and the reference stays where it was."""

from __future__ import annotations

import pytest

from tests.conftest import TABLE2_DISTANCE, ok

API = "/api/v1"


@pytest.mark.parametrize("offset", [900_000.0, -900_000.0, 40.0])
def test_a_huge_offset_from_a_reference_check_waits_for_an_operator(open_client, offset):
    c = open_client
    m = ok(c.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "drift_policy": "auto"}))
    m = ok(c.post(f"{API}/mappings/{m['id']}/reference",
                  json={"position": 100.0, "readings": {"sensor1": 400.0}}))
    s_ref = m["reference"]["s_ref"]
    for _ in range(3):   # said again and again: never applied by itself
        check = ok(c.post(f"{API}/mappings/{m['id']}/reference/check",
                          json={"readings": {"sensor1": 400.0 + offset}}))
        assert check["within_noise_band"] is False and check["re_referenced"] is False
    now = ok(c.get(f"{API}/mappings/{m['id']}"))
    assert now["reference"]["s_ref"] == s_ref
    assert len(ok(c.get(f"{API}/mappings/{m['id']}/references"))) == 1
    ep = check["episode"]
    assert ep is not None and ep["proposal"] is not None      # a person decides
    assert ep["status"] == "open"
