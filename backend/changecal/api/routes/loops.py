"""Corrective loops (Case 2): the Secant steps towards the reference signal."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query, status

from changecal.api.deps import Controller, IdemKey, ServiceDep, Viewer
from changecal.api.routes import ERRORS, ReasonBody
from changecal.schemas import LoopPublic, LoopReadingsIn, ReadingsIn

router = APIRouter(tags=["corrective loops"], responses=ERRORS)
LoopId = Path(ge=1, le=2**62, description="The corrective loop's id.")


@router.post("/mappings/{mapping_id}/loops", status_code=status.HTTP_201_CREATED,
             name="start_loop")
def start_loop(body: ReadingsIn, svc: ServiceDep, who: Controller, idem: IdemKey,
               mapping_id: Annotated[int, Path(ge=1, le=2**62)]) -> LoopPublic:
    """Start with the first readings; returns the first relative move (or done).

    `move` is relative and signed like the displacement it corrects: after the cumulative
    correction c (`correction`) the signal reads f(x* − c), x* being the part's displacement
    from the reference; a move of +Δ takes Δ out of it. A robot carrying the part back (the
    paper's gripped rod) moves the part by −`move`; one moving its tool to meet the part moves
    it by +`move`. Aligned, `correction` ≈ x*."""
    return svc.start_loop(mapping_id, body.readings, actor=who.actor, idem=idem)


@router.get("/mappings/{mapping_id}/loops", name="list_loops")
def list_loops(svc: ServiceDep, _who: Viewer, mapping_id: Annotated[int, Path(ge=1, le=2**62)],
               status_: Annotated[Literal["running", "aligned", "gave_up", "aborted"] | None,
                                  Query(alias="status")] = None,
               limit: Annotated[int, Query(ge=1, le=1000)] = 100,
               offset: Annotated[int, Query(ge=0, le=2**31)] = 0) -> list[LoopPublic]:
    return svc.list_loops(mapping_id, status=status_, limit=limit, offset=offset)


@router.get("/loops/{loop_id}", name="get_loop")
def get_loop(svc: ServiceDep, _who: Viewer, loop_id: int = LoopId) -> LoopPublic:
    return svc.get_loop(loop_id)


@router.post("/loops/{loop_id}/readings", name="observe_loop")
def observe_loop(body: LoopReadingsIn, svc: ServiceDep, who: Controller, idem: IdemKey,
                 loop_id: int = LoopId) -> LoopPublic:
    """The readings after move `after_move`; returns the next relative move, or done."""
    return svc.observe_loop(loop_id, body.readings, after_move=body.after_move,
                            actor=who.actor, idem=idem)


@router.post("/loops/{loop_id}/abort", name="abort_loop")
def abort_loop(body: ReasonBody, svc: ServiceDep, who: Controller, idem: IdemKey,
               loop_id: int = LoopId) -> LoopPublic:
    return svc.abort_loop(loop_id, body.reason, actor=who.actor, idem=idem)
