"""One readings dict of a cell goes to every mapping: channels a mapping does not read are
ignored, and the answer names them (issue 12, what controller authors tripped over)."""

from __future__ import annotations

import pytest

from tests.api.conftest import API, S_REF, distance_signal, post, rotation_signal


def cell_readings(x: float, angle: float) -> dict:
    """Everything the cell's sensors read at one moment."""
    return {"sensor1": distance_signal(x), "sensor2": 300.0, "force": 12.5}


def test_an_estimate_ignores_channels_it_does_not_read_and_names_them(client, distance):
    alone = post(client, f"/mappings/{distance['id']}/estimate",
                 {"readings": {"sensor1": distance_signal(30.0)}})
    assert alone["ignored_channels"] == []
    both = post(client, f"/mappings/{distance['id']}/estimate",
                {"readings": cell_readings(30.0, 0.0)})
    assert both["ignored_channels"] == ["force", "sensor2"]
    assert both["x_est"] == alone["x_est"] and both["s"] == alone["s"]


def test_a_missing_channel_is_still_a_422_naming_it(client, distance):
    r = client.post(f"{API}/mappings/{distance['id']}/estimate",
                    json={"readings": {"sensr1": 400.0}})      # a typo: sensor1 is missing
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "readings.sensor1"


def test_attempts_and_loops_take_the_cells_readings(client, distance, rotation):
    a = post(client, f"/mappings/{distance['id']}/attempts",
             {"readings": {**cell_readings(30.0, 0.0), "extra": [1.0, 2.0, 3.0]}})
    assert a["ignored_channels"] == ["extra", "force", "sensor2"]
    stored = client.get(f"{API}/attempts/{a['id']}").json()
    assert set(stored["readings"]) == {"sensor1"} and stored["ignored_channels"] == []
    lp = post(client, f"/mappings/{rotation['id']}/loops",
              {"readings": {"sensor1": 300.0 + rotation_signal(6.0), "sensor2": 300.0,
                            "force": 3.0}})
    assert lp["ignored_channels"] == ["force"]
    lp = post(client, f"/loops/{lp['id']}/readings",
              {"readings": {"sensor1": 300.0 + rotation_signal(6.0 - lp["move"]),
                            "sensor2": 300.0, "force": 3.0}, "after_move": 1})
    assert lp["ignored_channels"] == ["force"]
    assert set(lp["steps"][-1]["readings"]) == {"sensor1", "sensor2"}


def test_a_reference_keeps_only_the_channels_its_mapping_reads(client):
    from tests.conftest import TABLE2_DISTANCE

    m = post(client, "/mappings", TABLE2_DISTANCE)
    m = post(client, f"/mappings/{m['id']}/reference",
             {"position": 100.0, "readings": {"sensor1": S_REF, "sensor2": 310.0}})
    assert m["reference"]["s_ref"] == pytest.approx(S_REF)
    assert set(m["reference"]["readings"]) == {"sensor1"}
