"""Migration 0005 on a database from before it: mappings are in the cell "default", their
references have no sensor offsets, and the service then tracks that cell's sensors."""

from __future__ import annotations

import uuid

import pytest
import sqlalchemy as sa
from alembic import command
from fastapi.testclient import TestClient

from changecal.config import Settings
from changecal.main import create_app
from changecal.migrate import alembic_config
from tests.api.test_migration_0003 import _row
from tests.conftest import POSTGRES_URL, _postgres_schema_url


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def database_0004(request, tmp_path):
    """A database migrated to 0004 only (the schema before cells and sensors)."""
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path / 'old.sqlite3'}"
        command.upgrade(alembic_config(url), "0004")
        yield url
        return
    if not POSTGRES_URL:
        pytest.skip("TEST_POSTGRES_URL is not set")
    schema = f"cc_mig5_{uuid.uuid4().hex[:10]}"
    admin = sa.create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sa.text(f'CREATE SCHEMA "{schema}"'))
    url = _postgres_schema_url(POSTGRES_URL, schema)
    try:
        command.upgrade(alembic_config(url), "0004")
        yield url
    finally:
        with admin.connect() as conn:
            conn.execute(sa.text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


def test_existing_mappings_are_in_the_default_cell(database_0004, tmp_path):
    engine = sa.create_engine(database_0004)
    meta = sa.MetaData()
    meta.reflect(engine)
    mappings, refs = meta.tables["mappings"], meta.tables["mapping_references"]
    with engine.begin() as conn:
        conn.execute(mappings.insert().values(**_row(
            mappings, id=1, name="Distance", noise_band=5.0, range_lo=-240.0, range_hi=240.0,
            initial_slope=1.0, signal="sensor1", coordinate="translation_x", unit="mm",
            estimator="pchip", motion_alters_signal=False, check_by="sensor",
            task_frame="conveyor", description="", revision=1, max_loop_steps=20,
            confirm_positions=False, tolerance=10.0, drift_policy="auto", drift_window=50,
            drift_window_age_s=0.0, drift_half_life=30.0, drift_monitor={}, tuples_epoch=0,
            p_ref=0.0, s_ref=400.0, reference_id=1)))
        conn.execute(refs.insert().values(**_row(
            refs, id=1, mapping_id=1, position=0.0, readings={"sensor1": 400.0}, s_ref=400.0,
            note="", actor="local", readings_used=1)))
    command.upgrade(alembic_config(database_0004), "head")

    settings = Settings(database_url=database_0004, migrate_on_start=False, data_dir=tmp_path,
                        frontend_dir=tmp_path / "no-frontend", allowed_hosts=["testserver"])
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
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
    url = f"sqlite:///{tmp_path / 'down.sqlite3'}"
    command.upgrade(alembic_config(url), "head")
    command.downgrade(alembic_config(url), "0004")
    engine = sa.create_engine(url)
    meta = sa.MetaData()
    meta.reflect(engine)
    assert "sensors" not in meta.tables and "cell" not in meta.tables["mappings"].columns
    assert "offsets" not in meta.tables["mapping_references"].columns
    engine.dispose()
