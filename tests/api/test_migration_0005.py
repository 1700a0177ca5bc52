"""Migration 0005 on a database from before it: mappings are in the cell "default", their
references have no sensor offsets, and the service then tracks that cell's sensors."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from alembic import command

from changecal.migrate import alembic_config
from tests.conftest import BACKENDS
from tests.migrated import migrated_database, row_values, service_on, tables_after_downgrade


@pytest.fixture(params=BACKENDS)
def database_0004(request, tmp_path):
    """A database migrated to 0004 only (the schema before cells and sensors)."""
    with migrated_database(request.param, tmp_path, "0004") as url:
        yield url


def test_existing_mappings_are_in_the_default_cell(database_0004, tmp_path):
    engine = sa.create_engine(database_0004)
    meta = sa.MetaData()
    meta.reflect(engine)
    mappings, refs = meta.tables["mappings"], meta.tables["mapping_references"]
    with engine.begin() as conn:
        conn.execute(mappings.insert().values(**row_values(
            mappings, id=1, name="Distance", noise_band=5.0, range_lo=-240.0, range_hi=240.0,
            initial_slope=1.0, signal="sensor1", coordinate="translation_x", unit="mm",
            estimator="pchip", motion_alters_signal=False, check_by="sensor",
            task_frame="conveyor", description="", revision=1, max_loop_steps=20,
            confirm_positions=False, tolerance=10.0, drift_policy="auto", drift_window=50,
            drift_window_age_s=0.0, drift_half_life=30.0, drift_monitor={}, tuples_epoch=0,
            p_ref=0.0, s_ref=400.0, reference_id=1)))
        conn.execute(refs.insert().values(**row_values(
            refs, id=1, mapping_id=1, position=0.0, readings={"sensor1": 400.0}, s_ref=400.0,
            note="", actor="local", readings_used=1)))
    command.upgrade(alembic_config(database_0004), "head")

    with service_on(database_0004, tmp_path) as client:
        (m,) = client.get("/api/v1/mappings").json()
        assert m["cell"] == "default" and m["reference"]["offsets"] == {}
        e = client.post("/api/v1/mappings/1/estimate", json={"readings": {"sensor1": 400.0}})
        assert e.status_code == 200 and e.json()["offsets"] == {}
        assert e.json()["reference_id"] == 1
        r = client.post("/api/v1/cells/default/reference-readings",
                        json={"readings": {"sensor1": [402.0] * 9}, "mapping": 1})
        assert r.status_code == 200, r.text
        (s1,) = r.json()["sensors"]
        assert s1["baseline"] == 400.0 and s1["mappings"] == [1]
        e = client.post("/api/v1/mappings/1/estimate", json={"readings": {"sensor1": 400.0}})
        assert e.json()["offsets"]["sensor1"] == pytest.approx(s1["offset"])
    engine.dispose()


def test_it_downgrades_to_0004(tmp_path):
    tables = tables_after_downgrade(tmp_path, "0004")
    assert "sensors" not in tables and "cell" not in tables["mappings"]
    assert "offsets" not in tables["mapping_references"]
