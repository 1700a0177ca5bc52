"""Health, who am I, and API tokens (admin)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request, status

from changecal import __version__
from changecal.api.deps import Admin, ServiceDep, Viewer, tokens_required_for
from changecal.api.routes import ERRORS, Limit, Offset
from changecal.schemas import ServiceInfo, TokenCreate, TokenCreated, TokenPublic, WhoAmI

router = APIRouter(tags=["system"], responses=ERRORS)


@router.get("/health", name="health")
def health(svc: ServiceDep) -> dict[str, str]:
    """Liveness and database reachability (no token needed)."""
    svc.last_event_id()
    return {"status": "ok", "database": svc.db.dialect}


@router.get("/info", name="get_info")
def get_info(request: Request) -> ServiceInfo:
    """What the browser app needs before sign-in: whether tokens are required, where the
    simulated cell's 3D view runs (no token needed, and no database query)."""
    settings = request.app.state.settings
    return ServiceInfo(version=__version__,
                       tokens_required=tokens_required_for(settings, request.headers),
                       database=request.app.state.service.db.dialect,
                       view_url=settings.view_url or None)


@router.get("/whoami", name="whoami")
def whoami(request: Request, who: Viewer) -> WhoAmI:
    return WhoAmI(actor=who.actor, role=who.role,
                  tokens_required=tokens_required_for(request.app.state.settings, request.headers))


@router.get("/tokens", name="list_tokens")
def list_tokens(svc: ServiceDep, _who: Admin, limit: Limit = 100,
                offset: Offset = 0) -> list[TokenPublic]:
    """Every token, revoked ones included, oldest first."""
    return svc.list_tokens(limit=limit, offset=offset)


@router.post("/tokens", status_code=status.HTTP_201_CREATED, name="create_token")
def create_token(body: TokenCreate, svc: ServiceDep, who: Admin) -> TokenCreated:
    """Create a token; its value is shown once."""
    return svc.create_token(body, actor=who.actor)


@router.delete("/tokens/{token_id}", name="revoke_token")
def revoke_token(svc: ServiceDep, who: Admin,
                 token_id: Annotated[int, Path(ge=1, le=2**62)]) -> TokenPublic:
    return svc.revoke_token(token_id, actor=who.actor)


@router.get("/ping", name="ping")
def ping() -> dict[str, bool]:
    """A bare endpoint (no database, no token): the baseline of the benchmarks."""
    return {"pong": True}
