"""Estimate attempts (Case 1) and the guidance steps that wait for a person."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query, status

from changecal.api.deps import Controller, IdemKey, Operator, ServiceDep, Viewer
from changecal.api.routes import ERRORS, ReasonBody
from changecal.schemas import (
    AttemptCheck,
    AttemptPosition,
    AttemptPublic,
    GuidanceStepPublic,
    ReadingsIn,
)

router = APIRouter(tags=["attempts"], responses=ERRORS)
AttemptId = Path(ge=1, le=2**62, description="The attempt's id.")
Limit = Annotated[int, Query(ge=1, le=1000)]
Offset = Annotated[int, Query(ge=0, le=2**31)]
AttemptStateName = Literal["awaiting_check", "awaiting_guidance", "awaiting_position",
                           "awaiting_confirmation", "learned", "rejected", "cancelled"]


@router.post("/mappings/{mapping_id}/attempts", status_code=status.HTTP_201_CREATED,
             name="start_attempt")
def start_attempt(body: ReadingsIn, svc: ServiceDep, who: Controller, idem: IdemKey,
                  mapping_id: Annotated[int, Path(ge=1, le=2**62)]) -> AttemptPublic:
    """Start an attempt: returns x_est and p_est; move there, then report the check."""
    return svc.start_attempt(mapping_id, body.readings, actor=who.actor, idem=idem)


@router.get("/mappings/{mapping_id}/attempts", name="list_attempts")
def list_attempts(svc: ServiceDep, _who: Viewer, mapping_id: Annotated[int, Path(ge=1, le=2**62)],
                  state: AttemptStateName | None = None, limit: Limit = 100,
                  offset: Offset = 0) -> list[AttemptPublic]:
    return svc.list_attempts(mapping_id, state=state, limit=limit, offset=offset)


@router.get("/attempts/{attempt_id}", name="get_attempt")
def get_attempt(svc: ServiceDep, _who: Viewer, attempt_id: int = AttemptId) -> AttemptPublic:
    """Read an attempt; controllers poll this while a person answers."""
    return svc.get_attempt(attempt_id)


@router.post("/attempts/{attempt_id}/check", name="check_attempt")
def check_attempt(body: AttemptCheck, svc: ServiceDep, who: Controller, idem: IdemKey,
                  attempt_id: int = AttemptId) -> AttemptPublic:
    """Report whether the robot was right at p_est (by a second sensor or by a person)."""
    return svc.check_attempt(attempt_id, body, actor=who.actor, idem=idem)


@router.post("/attempts/{attempt_id}/position", name="report_position")
def report_position(body: AttemptPosition, svc: ServiceDep, who: Controller, idem: IdemKey,
                    attempt_id: int = AttemptId) -> AttemptPublic:
    """Report p_change, where the search or the guidance found the part."""
    return svc.report_position(attempt_id, body, actor=who.actor, idem=idem)


@router.post("/attempts/{attempt_id}/confirm", name="confirm_attempt")
def confirm_attempt(svc: ServiceDep, who: Operator, idem: IdemKey,
                    attempt_id: int = AttemptId) -> AttemptPublic:
    """A person confirms: the found position is right, or the robot has been guided."""
    return svc.confirm_attempt(attempt_id, actor=who.actor, idem=idem)


@router.post("/attempts/{attempt_id}/reject", name="reject_attempt")
def reject_attempt(body: ReasonBody, svc: ServiceDep, who: Operator, idem: IdemKey,
                   attempt_id: int = AttemptId) -> AttemptPublic:
    """A person rejects the attempt: nothing is learned from it."""
    return svc.reject_attempt(attempt_id, body.reason, actor=who.actor, idem=idem)


@router.post("/attempts/{attempt_id}/cancel", name="cancel_attempt")
def cancel_attempt(body: ReasonBody, svc: ServiceDep, who: Controller, idem: IdemKey,
                   attempt_id: int = AttemptId) -> AttemptPublic:
    """The controller gives the attempt up (the part left, the cell stopped)."""
    return svc.cancel_attempt(attempt_id, body.reason, actor=who.actor, idem=idem)


@router.get("/guidance", name="list_pending_steps")
def list_pending_steps(svc: ServiceDep, _who: Viewer,
                       mapping_id: Annotated[int | None, Query(ge=1, le=2**62)] = None,
                       limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                       offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
                       ) -> list[GuidanceStepPublic]:
    """Guidance and confirmation steps waiting for a person, oldest first, a page at a time
    (attempts that wait longer than `attempt_timeout_hours` are cancelled and leave it)."""
    return svc.pending_steps(mapping_id, limit=limit, offset=offset)
