"""Access: the role matrix against every endpoint, with no, wrong and revoked tokens."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from changecal.config import Settings
from changecal.db import Database
from changecal.events import Notifier
from changecal.main import create_app
from changecal.schemas import Role, TokenCreate
from changecal.service import CalibrationService
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION

API = "/api/v1"
ROLES = ["viewer", "controller", "operator", "admin"]

# The least role each endpoint needs; None: open to anyone. Every route must be listed here.
MATRIX: dict[tuple[str, str], str | None] = {
    ("GET", "/health"): None,
    ("GET", "/ping"): None,
    ("GET", "/info"): None,
    ("GET", "/whoami"): "viewer",
    ("GET", "/mappings"): "viewer",
    ("POST", "/mappings"): "operator",
    ("GET", "/mappings/{mapping_id}"): "viewer",
    ("PATCH", "/mappings/{mapping_id}"): "operator",
    ("DELETE", "/mappings/{mapping_id}"): "operator",
    ("POST", "/mappings/{mapping_id}/reference"): "operator",
    ("GET", "/mappings/{mapping_id}/references"): "viewer",
    ("GET", "/mappings/{mapping_id}/readings/latest"): "viewer",
    ("GET", "/mappings/{mapping_id}/settings"): "viewer",
    ("GET", "/mappings-file"): "viewer",
    ("POST", "/mappings-file"): "operator",
    ("POST", "/mappings/{mapping_id}/reference/check"): "controller",
    ("GET", "/mappings/{mapping_id}/drift"): "viewer",
    ("POST", "/drift/{episode_id}/dismiss"): "operator",
    ("POST", "/drift/{episode_id}/apply"): "operator",
    ("POST", "/mappings/{mapping_id}/estimate"): "controller",
    ("POST", "/mappings/{mapping_id}/attempts"): "controller",
    ("GET", "/mappings/{mapping_id}/attempts"): "viewer",
    ("GET", "/attempts/{attempt_id}"): "viewer",
    ("POST", "/attempts/{attempt_id}/check"): "controller",
    ("POST", "/attempts/{attempt_id}/position"): "controller",
    ("POST", "/attempts/{attempt_id}/confirm"): "operator",
    ("POST", "/attempts/{attempt_id}/reject"): "operator",
    ("POST", "/attempts/{attempt_id}/cancel"): "controller",
    ("GET", "/guidance"): "viewer",
    ("POST", "/mappings/{mapping_id}/loops"): "controller",
    ("GET", "/mappings/{mapping_id}/loops"): "viewer",
    ("GET", "/loops/{loop_id}"): "viewer",
    ("POST", "/loops/{loop_id}/readings"): "controller",
    ("POST", "/loops/{loop_id}/abort"): "controller",
    ("GET", "/mappings/{mapping_id}/tuples"): "viewer",
    ("POST", "/mappings/{mapping_id}/tuples"): "operator",
    ("POST", "/mappings/{mapping_id}/tuples/import"): "operator",
    ("POST", "/tuples/{tuple_id}/discard"): "operator",
    ("POST", "/tuples/{tuple_id}/restore"): "operator",
    ("GET", "/mappings/{mapping_id}/function"): "viewer",
    ("GET", "/mappings/{mapping_id}/events"): "viewer",
    ("GET", "/events"): "viewer",
    ("GET", "/mappings/{mapping_id}/stats"): "viewer",
    ("GET", "/events/stream"): "viewer",
    ("POST", "/cells/{cell}/reference-readings"): "controller",
    ("GET", "/cells/{cell}/sensors"): "viewer",
    ("POST", "/cells/{cell}/sensors/{channel}/reset"): "operator",
    ("POST", "/cells/{cell}/sensors/{channel}/reset/undo"): "operator",
    ("GET", "/tokens"): "admin",
    ("POST", "/tokens"): "admin",
    ("DELETE", "/tokens/{token_id}"): "admin",
    # mappings of several coordinates (issue 15)
    ("GET", "/nd-mappings"): "viewer",
    ("POST", "/nd-mappings"): "operator",
    ("GET", "/nd-mappings/{mapping_id}"): "viewer",
    ("PATCH", "/nd-mappings/{mapping_id}"): "operator",
    ("DELETE", "/nd-mappings/{mapping_id}"): "operator",
    ("POST", "/nd-mappings/{mapping_id}/reference"): "operator",
    ("GET", "/nd-mappings/{mapping_id}/tuples"): "viewer",
    ("POST", "/nd-mappings/{mapping_id}/tuples"): "operator",
    ("POST", "/nd-mappings/{mapping_id}/estimate"): "controller",
    ("GET", "/nd-mappings/{mapping_id}/function"): "viewer",
    ("POST", "/nd-mappings/{mapping_id}/loops"): "controller",
    ("GET", "/nd-mappings/{mapping_id}/loops"): "viewer",
    ("GET", "/nd-loops/{loop_id}"): "viewer",
    ("POST", "/nd-loops/{loop_id}/readings"): "controller",
    ("POST", "/nd-loops/{loop_id}/abort"): "controller",
}

BODIES = {
    "/mappings-file": {"file": "changecal: 1\nkind: mappings\nmappings: []\n"},
    "/mappings": {**TABLE2_DISTANCE, "name": "matrix"},
    "/reference": {"position": 0.0, "readings": {"sensor1": 1.0}},
    "/reference/check": {"readings": {"sensor1": 1.0}},
    "/estimate": {"readings": {"sensor1": 1.0}},
    "/attempts": {"readings": {"sensor1": 1.0}},
    "/check": {"right": True},
    "/position": {"position": 1.0},
    "/loops": {"readings": {"sensor1": 1.0, "sensor2": 0.0}},
    "/readings": {"readings": {"sensor1": 1.0, "sensor2": 0.0}},
    "/tuples": {"x": 1.0, "s": 1.0},
    "/import": {"tuples": [{"x": 1.0, "s": 1.0}]},
    "/tokens": {"name": "t", "role": "viewer"},
    "/reference-readings": {"readings": {"sensor1": 1.0}},
    "/reset": {"offset": 0.0},
    "/undo": {},
}


@pytest.fixture
def secured(settings: Settings):
    s = settings.model_copy(update={"auth": "required"})
    db = Database.connect(s.database_url)
    svc = CalibrationService(db, s, Notifier())  # tokens exist before the service starts
    tokens = {r: svc.create_token(TokenCreate(name=r, role=Role(r)), actor="test").token
              for r in ROLES}
    revoked = svc.create_token(TokenCreate(name="old", role=Role.admin), actor="test")
    svc.revoke_token(revoked.id, actor="test")
    db.dispose()
    tokens["revoked"] = revoked.token
    tokens["wrong"] = "cc_not-a-token"
    app = create_app(s)
    with TestClient(app, raise_server_exceptions=False) as client:
        yield app, client, tokens


def _headers(token: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


def test_every_route_is_in_the_matrix(secured):
    app, _, _ = secured
    routes = {(method.upper(), path.removeprefix(API))
              for path, item in app.openapi()["paths"].items() for method in item}
    assert routes == set(MATRIX)


def _concrete(path: str, ids: dict[str, int]) -> str:
    for name, value in ids.items():
        path = path.replace("{" + name + "}", str(value))
    return API + path


def test_role_matrix(secured):
    _, client, tokens = secured
    admin = _headers(tokens["admin"])
    d = client.post(f"{API}/mappings", json=TABLE2_DISTANCE, headers=admin).json()
    rot = client.post(f"{API}/mappings", json=TABLE2_ROTATION, headers=admin).json()
    client.post(f"{API}/mappings/{d['id']}/reference", json=BODIES["/reference"], headers=admin)
    attempt = client.post(f"{API}/mappings/{d['id']}/attempts", json=BODIES["/attempts"],
                          headers=admin).json()
    tup = client.post(f"{API}/mappings/{d['id']}/tuples", json=BODIES["/tuples"],
                      headers=admin).json()
    ids = {"mapping_id": d["id"], "attempt_id": attempt["id"], "loop_id": 999,
           "tuple_id": tup["id"], "token_id": 999, "episode_id": 999,
           "cell": d["cell"], "channel": "sensor1"}
    unauthorized_successes = []
    for (method, path), least in MATRIX.items():
        if path == "/events/stream":
            continue  # a stream never ends; its access is checked in test_stream_needs_a_token
        if "/loops" in path and "mapping_id" in path:
            url = _concrete(path, {**ids, "mapping_id": rot["id"]})
        else:
            url = _concrete(path, ids)
        body = next((b for suffix, b in BODIES.items() if path.endswith(suffix)), {})
        for who in [None, "wrong", "revoked", *ROLES]:
            r = client.request(method, url, headers=_headers(tokens.get(who or "")),
                               json=body if method in ("POST", "PATCH") else None)
            allowed = least is None or (who in ROLES and ROLES.index(who) >= ROLES.index(least))
            if allowed:
                assert r.status_code not in (401, 403), (method, path, who, r.text)
            else:
                expected = 403 if who in ROLES else 401
                if r.status_code != expected:
                    unauthorized_successes.append((method, path, who, r.status_code))
    assert unauthorized_successes == []


def test_stream_needs_a_token(secured):
    _, client, tokens = secured
    assert client.get(f"{API}/events/stream").status_code == 401
    assert client.get(f"{API}/events/stream", headers=_headers(tokens["wrong"])).status_code == 401


def test_tokens_are_stored_hashed(secured):
    app, client, tokens = secured
    from sqlalchemy import select

    from changecal.models import ApiToken

    with app.state.service.db.read() as session:
        hashes = session.scalars(select(ApiToken.token_hash)).all()
    assert hashes and not set(tokens.values()) & set(hashes)
    who = client.get(f"{API}/whoami", headers=_headers(tokens["viewer"])).json()
    assert who["role"] == "viewer" and who["tokens_required"] is True


def test_open_on_loopback_without_tokens(client):
    who = client.get(f"{API}/whoami").json()
    assert who == {"actor": "local", "role": "admin", "tokens_required": False}


def test_settings_refuse_open_auth_on_other_addresses():
    with pytest.raises(ValueError, match="loopback"):
        Settings(host="0.0.0.0", auth="open")
    assert Settings(host="0.0.0.0").tokens_required
    assert not Settings(host="127.0.0.1").tokens_required


def test_service_refuses_to_start_without_tokens_on_another_address(settings):
    from changecal.main import TokensMissing

    s = settings.model_copy(update={"host": "0.0.0.0"})
    with pytest.raises(TokensMissing, match="tokens create"):
        with TestClient(create_app(s)):
            pass
