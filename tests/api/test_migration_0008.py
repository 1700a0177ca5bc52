"""Migration 0008 on a database from before it: existing attempts and loops are numbered within
their mapping in the order they were made, the mapping's counters continue from there, and it
downgrades."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from alembic import command

from changecal.migrate import alembic_config
from tests.conftest import BACKENDS
from tests.migrated import migrated_database, row_values, tables_after_downgrade

MAPPING = dict(noise_band=5.0, range_lo=-240.0, range_hi=240.0, initial_slope=1.0,
               signal="sensor1", coordinate="translation_x", unit="mm", estimator="pchip",
               motion_alters_signal=False, check_by="sensor", task_frame="conveyor",
               description="", revision=1, max_loop_steps=20, confirm_positions=False,
               tolerance=10.0, drift_policy="auto", drift_window=50, drift_window_age_s=0.0,
               drift_half_life=30.0, drift_monitor={}, tuples_epoch=0, cell="default")


@pytest.fixture(params=BACKENDS)
def database_0007(request, tmp_path):
    with migrated_database(request.param, tmp_path, "0007") as url:
        yield url


def test_existing_rows_are_numbered_per_mapping(database_0007):
    engine = sa.create_engine(database_0007)
    meta = sa.MetaData()
    meta.reflect(engine)
    mappings, attempts, loops = (meta.tables[t] for t in ("mappings", "attempts", "loops"))
    assert "number" not in attempts.columns
    with engine.begin() as conn:
        for i, name in ((1, "Distance"), (2, "Rotation")):
            conn.execute(mappings.insert().values(**row_values(mappings, id=i, name=name, **MAPPING)))
        # attempts of the two mappings interleaved, as a cell makes them
        for aid, mid in ((1, 1), (2, 2), (3, 1), (4, 1), (5, 2)):
            conn.execute(attempts.insert().values(**row_values(attempts, id=aid, mapping_id=mid)))
        for lid in (1, 2):
            conn.execute(loops.insert().values(**row_values(loops, id=lid, mapping_id=2)))
    command.upgrade(alembic_config(database_0007), "head")

    with engine.connect() as conn:
        got = dict(conn.execute(sa.text("SELECT id, number FROM attempts")).all())
        assert got == {1: 1, 2: 1, 3: 2, 4: 3, 5: 2}
        assert dict(conn.execute(sa.text("SELECT id, number FROM loops")).all()) == {1: 1, 2: 2}
        counters = {r[0]: (r[1], r[2]) for r in conn.execute(sa.text(
            "SELECT id, attempts_started, loops_started FROM mappings"))}
        assert counters == {1: (3, 0), 2: (2, 2)}
    # the numbers are unique within a mapping
    with pytest.raises(sa.exc.IntegrityError), engine.begin() as conn:
        conn.execute(sa.text("UPDATE attempts SET number = 1 WHERE id = 3"))
    engine.dispose()


def test_it_downgrades_to_0007(tmp_path):
    tables = tables_after_downgrade(tmp_path, "0007")
    assert "number" not in tables["attempts"]
    assert "number" not in tables["loops"]
    assert "attempts_started" not in tables["mappings"]
