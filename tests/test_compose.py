"""docker-compose.yml has the shapes the README promises (no Docker engine is needed to check
that; `tests/faults/test_replicas.py` runs the same two-replica shape without containers)."""

from __future__ import annotations

from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def load() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_default_service_on_sqlite_with_a_healthcheck():
    svc = load()["services"]["changecal"]
    assert "profiles" not in svc
    assert "/api/v1/health" in " ".join(svc["healthcheck"]["test"])


def test_postgres_profile_runs_two_replicas_on_one_database_after_one_migration():
    services = load()["services"]
    pg = [name for name, s in services.items() if "postgres" in s.get("profiles", [])]
    assert set(pg) == {"postgres", "migrate-pg", "changecal-pg", "changecal-pg-2"}
    assert "pg_isready" in " ".join(services["postgres"]["healthcheck"]["test"])
    assert services["migrate-pg"]["command"] == ["changecal", "migrate"]
    replicas = [services["changecal-pg"], services["changecal-pg-2"]]
    urls = {r["environment"]["DATABASE_URL"] for r in replicas}
    assert urls == {services["migrate-pg"]["environment"]["DATABASE_URL"]}
    assert len({r["ports"][0] for r in replicas}) == 2
    for r in replicas:
        assert r["environment"]["CHANGECAL_MIGRATE_ON_START"] == "false"
        assert r["depends_on"]["postgres"]["condition"] == "service_healthy"
        assert r["depends_on"]["migrate-pg"]["condition"] == "service_completed_successfully"
        assert "/api/v1/health" in " ".join(r["healthcheck"]["test"])
