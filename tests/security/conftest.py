"""Fixtures of the attacker's tests: the service with its default rules (loopback host names
only, no CORS origins) in open mode, attempts that wait for a person's confirmation, and a
real uvicorn server that requires tokens.

SQLite only: these are about what reaches the routes, which the database does not change (the
database tests cover PostgreSQL)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from fastapi.testclient import TestClient

from changecal.config import Settings
from changecal.main import create_app
from tests.api.conftest import S_REF, distance_signal
from tests.conftest import TABLE2_DISTANCE, LiveServer, make_tokens, migrated_sqlite, ok

API = "/api/v1"
# the service's own address as the in-process client names it (a loopback name: allowed)
OWN = "http://127.0.0.1:8000"


@pytest.fixture(scope="session")
def database_url(tmp_path_factory: pytest.TempPathFactory) -> str:
    return migrated_sqlite(tmp_path_factory, "security-db")


@pytest.fixture
def default_settings(settings: Settings) -> Settings:
    """The suite's settings without its "testserver" host: the service's default rules."""
    return settings.model_copy(update={"allowed_hosts": []})


def client_for(settings: Settings) -> TestClient:
    return TestClient(create_app(settings), base_url=OWN, raise_server_exceptions=False)


@pytest.fixture
def open_client(default_settings: Settings) -> Iterator[TestClient]:
    """Open mode (loopback, no tokens), Host 127.0.0.1:8000."""
    assert not default_settings.tokens_required
    with client_for(default_settings) as c:
        yield c


@dataclass
class Waiting:
    """Two attempts that wait for a person: one found position to confirm, one manual guidance."""

    mapping_id: int
    confirmation: int   # awaiting_confirmation: confirm learns the found position
    guidance: int       # awaiting_guidance (manual): confirm says the robot has been guided

    @property
    def ids(self) -> tuple[int, int]:
        return self.confirmation, self.guidance


def make_waiting(c) -> Waiting:
    """Two attempts waiting for a person, made through ``c`` (an httpx or test client whose
    base URL is the service's root)."""
    m = ok(c.post(f"{API}/mappings", json={**TABLE2_DISTANCE, "confirm_positions": True}))
    ok(c.post(f"{API}/mappings/{m['id']}/reference",
              json={"position": 100.0, "readings": {"sensor1": S_REF}}))
    first = ok(c.post(f"{API}/mappings/{m['id']}/attempts",
                      json={"readings": {"sensor1": distance_signal(30.0)}}))
    ok(c.post(f"{API}/attempts/{first['id']}/check", json={"right": False}))
    first = ok(c.post(f"{API}/attempts/{first['id']}/position", json={"position": 130.0}))
    assert first["state"] == "awaiting_confirmation", first
    second = ok(c.post(f"{API}/mappings/{m['id']}/attempts",
                       json={"readings": {"sensor1": distance_signal(-80.0)}}))
    second = ok(c.post(f"{API}/attempts/{second['id']}/check",
                       json={"right": False, "guidance": "manual"}))
    assert second["state"] == "awaiting_guidance", second
    return Waiting(m["id"], first["id"], second["id"])


def states(c, waiting: Waiting) -> dict[int, str]:
    return {i: ok(c.get(f"{API}/attempts/{i}"))["state"] for i in waiting.ids}


UNCONFIRMED = ("awaiting_confirmation", "awaiting_guidance")


@pytest.fixture
def waiting(open_client: TestClient) -> Waiting:
    return make_waiting(open_client)


@pytest.fixture
def secured_settings(default_settings: Settings) -> Settings:
    return default_settings.model_copy(update={"auth": "required"})


@pytest.fixture
def secured_client(secured_settings: Settings) -> Iterator[tuple[TestClient, dict[str, str]]]:
    tokens = make_tokens(secured_settings)
    with client_for(secured_settings) as c:
        yield c, tokens


@pytest.fixture
def secured_server(secured_settings: Settings) -> Iterator[tuple[LiveServer, dict[str, str]]]:
    """A real uvicorn server (in a thread) that requires tokens."""
    tokens = make_tokens(secured_settings)
    with LiveServer(secured_settings) as server:
        yield server, tokens


@pytest.fixture
def open_server(default_settings: Settings) -> Iterator[LiveServer]:
    """A real uvicorn server (in a thread), open mode."""
    with LiveServer(default_settings) as server:
        yield server

