"""The tests of a migration: a database migrated up to an older Alembic revision (SQLite in a
folder of the test, PostgreSQL in a fresh schema of TEST_POSTGRES_URL dropped afterwards), rows
written into the old schema by hand, then the service on the upgraded database."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

import pytest
import sqlalchemy as sa
from alembic import command
from fastapi.testclient import TestClient

from changecal.config import Settings
from changecal.main import create_app
from changecal.migrate import alembic_config
from tests.conftest import POSTGRES_URL, TEST_CLIENT_HOST, _postgres_schema_url


@contextmanager
def migrated_database(backend: str, directory: Path, revision: str) -> Iterator[str]:
    """The URL of a new database (``backend`` sqlite or postgres) migrated up to
    ``revision``; PostgreSQL is skipped without TEST_POSTGRES_URL."""
    if backend == "sqlite":
        url = f"sqlite:///{directory / 'old.sqlite3'}"
        command.upgrade(alembic_config(url), revision)
        yield url
        return
    if not POSTGRES_URL:
        pytest.skip("TEST_POSTGRES_URL is not set")
    schema = f"cc_mig_{uuid.uuid4().hex[:10]}"
    admin = sa.create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sa.text(f'CREATE SCHEMA "{schema}"'))
    url = _postgres_schema_url(POSTGRES_URL, schema)
    try:
        command.upgrade(alembic_config(url), revision)
        yield url
    finally:
        with admin.connect() as conn:
            conn.execute(sa.text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


@contextmanager
def service_on(url: str, directory: Path) -> Iterator[TestClient]:
    """A client of the service on the (upgraded) database ``url``, which it does not migrate."""
    settings = Settings(database_url=url, migrate_on_start=False, data_dir=directory,
                        frontend_dir=directory / "no-frontend", allowed_hosts=[TEST_CLIENT_HOST])
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        yield client


def row_values(table: sa.Table, **values):
    """Values for every NOT NULL column without a server default (the rest as given)."""
    now = datetime.now(UTC).replace(tzinfo=None)
    for col in table.columns:
        if col.name in values or col.nullable or col.server_default is not None or col.primary_key:
            continue
        try:
            kind = col.type.python_type
        except NotImplementedError:
            kind = dict
        values[col.name] = {str: "x", int: 1, float: 1.0, bool: False, datetime: now,
                            dict: {}}.get(kind, "x")
    return values


def tables_after_downgrade(directory: Path, revision: str) -> dict[str, set[str]]:
    """A fresh SQLite database migrated to head and back down to ``revision``: its tables and
    their column names."""
    url = f"sqlite:///{directory / 'down.sqlite3'}"
    command.upgrade(alembic_config(url), "head")
    command.downgrade(alembic_config(url), revision)
    engine = sa.create_engine(url)
    try:
        meta = sa.MetaData()
        meta.reflect(engine)
        return {name: {c.name for c in t.columns} for name, t in meta.tables.items()}
    finally:
        engine.dispose()
