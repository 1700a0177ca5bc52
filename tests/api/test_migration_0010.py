"""Migration 0010 on a database from before it: new tables for mappings of several
coordinates, the 1-D mappings and their tuples left exactly as they were (and served as
before), n-D mappings made and learned on the upgraded database, and it downgrades."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from alembic import command

from changecal.migrate import alembic_config
from tests.api.test_migration_0009 import MAPPING
from tests.conftest import BACKENDS
from tests.migrated import migrated_database, row_values, service_on, tables_after_downgrade

ND_TABLES = {"nd_mappings", "nd_tuples", "nd_loops", "nd_loop_steps"}


@pytest.fixture(params=BACKENDS)
def database_0009(request, tmp_path):
    with migrated_database(request.param, tmp_path, "0009") as url:
        yield url


def test_the_1d_data_stays_and_nd_mappings_work(database_0009, tmp_path):
    engine = sa.create_engine(database_0009)
    meta = sa.MetaData()
    meta.reflect(engine)
    assert not ND_TABLES & set(meta.tables)
    mappings, tuples = meta.tables["mappings"], meta.tables["tuples"]
    with engine.begin() as conn:
        conn.execute(mappings.insert().values(**row_values(
            mappings, id=1, name="Distance", p_ref=100.0, s_ref=400.0, **MAPPING)))
        for i, (x, s) in enumerate([(10.0, -20.0), (-15.0, 31.0), (30.0, -58.0)], start=1):
            conn.execute(tuples.insert().values(**row_values(
                tuples, id=i, mapping_id=1, x=x, s=s, x_uncertainty=0.0, source="search",
                active=True, note="", actor="test")))
    with engine.connect() as conn:
        before = {t: [tuple(r) for r in conn.execute(sa.select(meta.tables[t]).order_by(
            meta.tables[t].c.id))] for t in ("mappings", "tuples")}
    command.upgrade(alembic_config(database_0009), "head")

    after_meta = sa.MetaData()
    after_meta.reflect(engine)
    assert ND_TABLES <= set(after_meta.tables)
    with engine.connect() as conn:
        after = {t: [tuple(r) for r in conn.execute(sa.select(meta.tables[t]).order_by(
            meta.tables[t].c.id))] for t in ("mappings", "tuples")}
    assert after == before
    engine.dispose()
    with service_on(database_0009, tmp_path) as client:
        r = client.get("/api/v1/mappings/1/tuples")
        assert r.status_code == 200 and len(r.json()) == 3
        assert client.post("/api/v1/mappings/1/estimate",
                           json={"readings": {"sensor1": 380.0}}).status_code == 200
        r = client.post("/api/v1/nd-mappings", json=dict(
            name="Peg", coordinates=[dict(name="x", unit="mm", range_lo=-5, range_hi=5),
                                     dict(name="y", unit="mm", range_lo=-5, range_hi=5)],
            signals=[dict(expression="fx", noise_band=0.1), dict(expression="fy", noise_band=0.1)],
            reference=dict(pose=[0, 0], s_ref=[0, 0])))
        assert r.status_code == 201, r.text
        mid = r.json()["id"]
        loop = client.post(f"/api/v1/nd-mappings/{mid}/loops",
                           json={"readings": {"fx": 2.0, "fy": -1.0}}).json()
        assert loop["move"] == [2.0, -1.0]            # to the initial guess's estimate
        loop = client.post(f"/api/v1/nd-loops/{loop['id']}/readings",
                           json={"readings": {"fx": 0.0, "fy": 0.0}, "after_move": 1}).json()
        assert loop["status"] == "aligned" and loop["tuples_learned"] == 1
        # a name is one mapping's, 1-D or n-D
        r = client.post("/api/v1/nd-mappings", json=dict(
            name="Distance", coordinates=[dict(name="x", unit="mm", range_lo=-5, range_hi=5)],
            signals=[dict(expression="a", noise_band=1.0)]))
        assert r.status_code == 409


def test_it_downgrades_to_0009(tmp_path):
    tables = tables_after_downgrade(tmp_path, "0009")
    assert not ND_TABLES & set(tables)
    assert "open_drift_episode_id" in tables["mappings"]
