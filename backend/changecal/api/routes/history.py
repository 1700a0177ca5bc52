"""History: the event log, success statistics, and the live event stream (SSE)."""

from __future__ import annotations

import asyncio
import json
import weakref
from collections.abc import AsyncIterator
from typing import Annotated

import anyio
from fastapi import APIRouter, Header, Path, Query, Request
from fastapi.responses import StreamingResponse

from changecal.api.deps import ServiceDep, Viewer
from changecal.api.routes import ERRORS
from changecal.errors import TooManyRequests
from changecal.events import EventHub, TooManyStreams
from changecal.schemas import ErrorBody, EventPublic, Role, StatsPublic
from changecal.service import CalibrationService

router = APIRouter(tags=["history"], responses=ERRORS)
MappingId = Annotated[int, Path(ge=1, le=2**62, description="The mapping's id.")]


@router.get("/mappings/{mapping_id}/events", name="list_mapping_events")
def list_mapping_events(
    svc: ServiceDep, who: Viewer, mapping_id: MappingId,
    after: Annotated[int, Query(ge=0, le=2**62)] = 0, kind: str | None = None,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000, newest_first: bool = False,
) -> list[EventPublic]:
    """Everything that changed on this mapping: who, when, what."""
    return svc.events(mapping_id=mapping_id, after_id=after, kind=kind, limit=limit,
                      newest_first=newest_first, tokens=who.role.rank >= Role.admin.rank)


@router.get("/events", name="list_events")
def list_events(
    svc: ServiceDep, who: Viewer,
    after: Annotated[int, Query(ge=0, le=2**62)] = 0, kind: str | None = None,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000, newest_first: bool = False,
) -> list[EventPublic]:
    """Everything that changed, on every mapping; the API tokens' events (their names and
    roles) are shown to admins only."""
    return svc.events(mapping_id=None, after_id=after, kind=kind, limit=limit,
                      newest_first=newest_first, tokens=who.role.rank >= Role.admin.rank)


@router.get("/mappings/{mapping_id}/stats", name="get_stats")
def get_stats(svc: ServiceDep, _who: Viewer, mapping_id: MappingId) -> StatsPublic:
    """Success per execution, the running rate and the rate over the last 20 (Figures 8–9)."""
    return svc.stats(mapping_id)


def _hub(request: Request, svc: CalibrationService) -> EventHub:
    """The event hub of this event loop (one per loop: a test client runs its own)."""
    hubs: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, EventHub] = \
        request.app.state.event_hubs
    loop = asyncio.get_running_loop()
    hub = hubs.get(loop)
    if hub is None:
        settings = request.app.state.settings
        hub = EventHub(
            fetch=lambda after_id, limit: svc.events(mapping_id=None, after_id=after_id,
                                                      kind=None, limit=limit, tokens=True),
            last_id=svc.last_event_id, notifier=svc.notifier,
            poll_seconds=settings.sse_poll_seconds,
            per_credential=settings.sse_max_streams_per_credential,
            total=settings.sse_max_streams)
        hubs[loop] = hub
    return hub


def _frame(ev: EventPublic) -> str:
    return f"id: {ev.id}\nevent: {ev.kind}\ndata: {json.dumps(ev.model_dump(mode='json'))}\n\n"


@router.get(
    "/events/stream",
    name="stream_events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}},
                     "description": "`id:` is the event id, `event:` its kind, `data:` the event"},
               404: {"model": ErrorBody, "description": "No mapping with that `mapping_id`"},
               429: {"model": ErrorBody,
                     "description": "Too many open streams for this credential, or in all"}},
)
async def stream_events(
    request: Request, svc: ServiceDep, who: Viewer,
    mapping_id: Annotated[int | None, Query(ge=1, le=2**62)] = None,
    after: Annotated[int | None, Query(ge=0, le=2**62,
                                       description="Start after this event id (default: now).")] = None,
    last_event_id: Annotated[str | None, Header(alias="Last-Event-ID", max_length=40)] = None,
) -> StreamingResponse:
    """Server-sent events of every change, as they are written (by any service process).

    One poller per process reads the event log for all streams. A stream ends when its API
    token is revoked (reconnecting then is a 401) or when the client falls far behind (it
    resumes with `Last-Event-ID`). Token events are streamed to admins only."""
    if mapping_id is not None:  # a 404 now, not a 200 that aborts
        await anyio.to_thread.run_sync(lambda: svc.require_mapping(mapping_id))
    start = after
    if last_event_id is not None and last_event_id.isdigit():
        start = int(last_event_id)
    hub = _hub(request, svc)
    admin = who.role.rank >= Role.admin.rank
    try:
        sub = await hub.join(credential=who.credential, token_id=who.token_id,
                             mapping_id=mapping_id, admin=admin)
    except TooManyStreams as exc:
        whose = "this credential has" if exc.scope == "credential" else "the service has"
        raise TooManyRequests(f"{whose} {exc.cap} event streams open already (the cap); close "
                              "one, or raise sse_max_streams_per_credential / sse_max_streams",
                              field="stream") from None
    cursor = sub.upto if start is None else start
    heartbeat = request.app.state.settings.sse_heartbeat_seconds

    async def generate() -> AsyncIterator[str]:
        sent = cursor
        try:
            yield f"retry: 2000\n: connected after event {sent}\n\n"
            # what came before the stream joined the hub, from the log itself
            while sent < sub.upto:
                events = await anyio.to_thread.run_sync(
                    lambda after_id=sent: svc.events(mapping_id=mapping_id, after_id=after_id,
                                                     kind=None, limit=500, tokens=admin))
                events = [ev for ev in events if ev.id <= sub.upto]
                for ev in events:
                    yield _frame(ev)
                sent = events[-1].id if events else sub.upto
            while not await request.is_disconnected():
                try:
                    ev = await asyncio.wait_for(sub.queue.get(), timeout=heartbeat)
                except TimeoutError:
                    yield ": heartbeat\n\n"
                    continue
                if ev is None:  # the hub ended this stream
                    yield f": ended: {sub.ended}\n\n"
                    return
                if ev.id > sent:
                    sent = ev.id
                    yield _frame(ev)
        finally:
            hub.leave(sub)

    return StreamingResponse(generate(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
