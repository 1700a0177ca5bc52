"""Migration 0007 on a database from before it: existing mappings get the signal unit "counts",
and it can be changed afterwards like any setting."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from alembic import command

from changecal.migrate import alembic_config
from tests.conftest import BACKENDS
from tests.migrated import migrated_database, row_values, service_on, tables_after_downgrade


@pytest.fixture(params=BACKENDS)
def database_0006(request, tmp_path):
    """A database migrated to 0006 only (mappings without a signal unit)."""
    with migrated_database(request.param, tmp_path, "0006") as url:
        yield url


def test_existing_mappings_get_counts(database_0006, tmp_path):
    engine = sa.create_engine(database_0006)
    meta = sa.MetaData()
    meta.reflect(engine)
    mappings = meta.tables["mappings"]
    assert "signal_unit" not in mappings.columns
    with engine.begin() as conn:
        conn.execute(mappings.insert().values(**row_values(
            mappings, id=1, name="Distance", noise_band=5.0, range_lo=-240.0, range_hi=240.0,
            initial_slope=1.0, signal="sensor1", coordinate="translation_x", unit="mm",
            estimator="pchip", motion_alters_signal=False, check_by="sensor",
            task_frame="conveyor", description="", revision=1, max_loop_steps=20,
            confirm_positions=False, tolerance=10.0, drift_policy="auto", drift_window=50,
            drift_window_age_s=0.0, drift_half_life=30.0, drift_monitor={}, tuples_epoch=0,
            cell="default")))
    command.upgrade(alembic_config(database_0006), "head")

    with service_on(database_0006, tmp_path) as client:
        (m,) = client.get("/api/v1/mappings").json()
        assert m["signal_unit"] == "counts"
        r = client.patch("/api/v1/mappings/1", json={"signal_unit": "V"})
        assert r.status_code == 200, r.text
        assert client.get("/api/v1/mappings/1").json()["signal_unit"] == "V"
    engine.dispose()


def test_it_downgrades_to_0006(tmp_path):
    tables = tables_after_downgrade(tmp_path, "0006")
    assert "signal_unit" not in tables["mappings"]
