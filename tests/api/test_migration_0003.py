"""Migration 0003 on a database from before it: mappings get derived tolerances, confirmed
estimates their uncertainty, other tuples stay exact; the service then reads them."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from alembic import command

from changecal.migrate import alembic_config
from tests.conftest import BACKENDS
from tests.migrated import migrated_database, row_values, service_on


@pytest.fixture(params=BACKENDS)
def old_database(request, tmp_path):
    """A database migrated to 0002 only (the schema before tolerances)."""
    with migrated_database(request.param, tmp_path, "0002") as url:
        yield url


def test_an_old_database_upgrades_with_derived_tolerances(old_database, tmp_path):
    engine = sa.create_engine(old_database)
    meta = sa.MetaData()
    meta.reflect(engine)
    mappings, tuples = meta.tables["mappings"], meta.tables["tuples"]
    with engine.begin() as conn:
        for i, (name, band, lo, hi, slope) in enumerate([
            ("Distance", 5.0, -240.0, 240.0, 1.0),   # 2·5/1 = 10 mm
            ("Rotation", 10.0, -10.0, 10.0, 1.0),    # 20, capped at 10 % of the span: 2°
            ("Fine", 0.01, -100.0, 100.0, 1.0),      # 0.02, raised to 1 % of the span: 2
        ], start=1):
            conn.execute(mappings.insert().values(**row_values(
                mappings, id=i, name=name, noise_band=band, range_lo=lo, range_hi=hi,
                initial_slope=slope, signal="sensor1", coordinate="translation_x", unit="mm",
                estimator="pchip", motion_alters_signal=False, check_by="sensor",
                task_frame="world", description="", revision=1, max_loop_steps=20,
                confirm_positions=False)))
        conn.execute(tuples.insert().values(**row_values(
            tuples, id=1, mapping_id=1, x=12.0, s=-12.0, source="confirmed_estimate",
            active=True, note="", actor="local")))
        conn.execute(tuples.insert().values(**row_values(
            tuples, id=2, mapping_id=1, x=30.0, s=-29.0, source="search", active=True, note="",
            actor="local")))
    command.upgrade(alembic_config(old_database), "head")

    with service_on(old_database, tmp_path) as client:
        out = {m["name"]: m for m in client.get("/api/v1/mappings").json()}
        assert {n: (m["tolerance"], m["tolerance_source"]) for n, m in out.items()} == {
            "Distance": (10.0, "derived"), "Rotation": (2.0, "derived"), "Fine": (2.0, "derived")}
        assert out["Distance"]["noise_sigma_source"] == "noise_band"
        ts = client.get(f"/api/v1/mappings/{out['Distance']['id']}/tuples").json()
        assert [(t["source"], t["x_uncertainty"]) for t in ts] == [
            ("confirmed_estimate", 10.0), ("search", 0.0)]
        # the migrated mapping keeps working, and its tolerance can be set
        r = client.patch(f"/api/v1/mappings/{out['Distance']['id']}", json={"tolerance": 7.0})
        assert (r.json()["tolerance"], r.json()["tolerance_source"]) == (7.0, "set")
    engine.dispose()
