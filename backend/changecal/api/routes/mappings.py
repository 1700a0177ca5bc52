"""Mappings, their references, and estimates."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query, Response, status
from pydantic import AfterValidator

from changecal import names
from changecal.api.deps import Controller, IdemKey, Operator, ServiceDep, Viewer
from changecal.api.routes import ERRORS, Limit, MappingUpdateBody, Offset, ReasonBody, as_json
from changecal.schemas import (
    DriftEpisodePublic,
    EstimatePublic,
    LatestReadings,
    MappingCreate,
    MappingPublic,
    ReadingsIn,
    ReferenceCheckIn,
    ReferenceCheckPublic,
    ReferenceCreate,
    ReferencePublic,
)

router = APIRouter(prefix="/mappings", tags=["mappings"], responses=ERRORS)
MappingId = Path(ge=1, le=2**62, description="The mapping's id.")


@router.post("", status_code=status.HTTP_201_CREATED, name="create_mapping")
def create_mapping(body: MappingCreate, svc: ServiceDep, who: Operator,
                   idem: IdemKey) -> MappingPublic:
    """Configure a new mapping (the paper's Table 2)."""
    return svc.create_mapping(body, actor=who.actor, idem=idem)


@router.get("", name="list_mappings")
def list_mappings(
    svc: ServiceDep, _who: Viewer, include_deleted: bool = False,
    name: Annotated[str | None, Query(min_length=1, max_length=names.MAX_LENGTH, description=
        "Only the mapping of this name, exactly as stored (case included; surrounding spaces "
        "and Unicode normalisation as when it was named)."), AfterValidator(names.normal)] = None,
    cell: Annotated[str | None, Query(min_length=1, max_length=names.MAX_LENGTH, description=
        "Only the mappings of this cell, exactly as stored."), AfterValidator(names.normal)
    ] = None,
    limit: Limit = 100, offset: Offset = 0,
) -> list[MappingPublic]:
    """Mappings by id, oldest first; page with `limit` and `offset` (a page shorter than
    `limit` is the last)."""
    return svc.list_mappings(include_deleted=include_deleted, name=name, cell=cell, limit=limit,
                             offset=offset)


@router.get("/{mapping_id}", name="get_mapping", response_model=MappingPublic)
def get_mapping(svc: ServiceDep, _who: Viewer, mapping_id: int = MappingId) -> Response:
    return as_json(svc.get_mapping(mapping_id))


@router.patch("/{mapping_id}", name="update_mapping")
def update_mapping(body: MappingUpdateBody, svc: ServiceDep, who: Operator, idem: IdemKey,
                   mapping_id: int = MappingId) -> MappingPublic:
    """Change some parameters; the change is versioned and in the history."""
    return svc.update_mapping(mapping_id, body, actor=who.actor, idem=idem)


@router.delete("/{mapping_id}", name="delete_mapping")
def delete_mapping(svc: ServiceDep, who: Operator, idem: IdemKey,
                   mapping_id: int = MappingId) -> MappingPublic:
    """Soft delete: the mapping and its history stay readable, nothing new is learned."""
    return svc.delete_mapping(mapping_id, actor=who.actor, idem=idem)


@router.post("/{mapping_id}/reference", name="record_reference")
def record_reference(body: ReferenceCreate, svc: ServiceDep, who: Operator, idem: IdemKey,
                     mapping_id: int = MappingId) -> MappingPublic:
    """Record p_ref and the raw readings at it (s_ref follows from the signal expression)."""
    return svc.record_reference(mapping_id, body, actor=who.actor, idem=idem)


@router.get("/{mapping_id}/references", name="list_references")
def list_references(svc: ServiceDep, _who: Viewer, mapping_id: int = MappingId,
                    limit: Limit = 100, offset: Offset = 0) -> list[ReferencePublic]:
    """Every reference recorded for the mapping, oldest first."""
    return svc.list_references(mapping_id, limit=limit, offset=offset)


@router.post("/{mapping_id}/reference/check", name="check_reference")
def check_reference(body: ReferenceCheckIn, svc: ServiceDep, who: Controller, idem: IdemKey,
                    mapping_id: int = MappingId) -> ReferenceCheckPublic:
    """Readings taken with the part at the reference: an offset beyond the noise band is
    drift; under the `auto` policy the reference is recorded again from these readings."""
    return svc.check_reference(mapping_id, body.readings, actor=who.actor, idem=idem)


@router.get("/{mapping_id}/drift", name="list_drift_episodes")
def list_drift_episodes(svc: ServiceDep, _who: Viewer, mapping_id: int = MappingId,
                        limit: Limit = 100, offset: Offset = 0) -> list[DriftEpisodePublic]:
    """Every detected drift of the mapping, newest first: when, how large, what was done."""
    return svc.list_drift_episodes(mapping_id, limit=limit, offset=offset)


drift_router = APIRouter(prefix="/drift", tags=["mappings"], responses=ERRORS)


@drift_router.post("/{episode_id}/dismiss", name="dismiss_drift")
def dismiss_drift(body: ReasonBody, svc: ServiceDep, who: Operator, idem: IdemKey,
                  episode_id: int = Path(ge=1, le=2**62, description="The drift episode's id.")
                  ) -> DriftEpisodePublic:
    """A person has looked at the drift and closes the episode; the monitor starts afresh."""
    return svc.dismiss_drift(episode_id, body.reason, actor=who.actor, idem=idem)


@drift_router.post("/{episode_id}/apply", name="apply_drift")
def apply_drift(body: ReasonBody, svc: ServiceDep, who: Operator, idem: IdemKey,
                episode_id: int = Path(ge=1, le=2**62, description="The drift episode's id.")
                ) -> DriftEpisodePublic:
    """A person applies the re-reference the episode proposes (one the `auto` policy does not
    make by itself: a Case 2 mapping's own residuals, or more than a few noise bands). The
    episode stays open and resolves on the tuples learned afterwards. 409 when it proposes
    nothing or is closed."""
    return svc.apply_drift(episode_id, body.reason, actor=who.actor, idem=idem)


@router.post("/{mapping_id}/estimate", name="estimate", response_model=EstimatePublic)
def estimate(body: ReadingsIn, svc: ServiceDep, _who: Controller,
             mapping_id: int = MappingId) -> Response:
    """Readings in: was a change detected, x_est (clamped to the range), expected error."""
    return as_json(svc.estimate(mapping_id, body.readings))


@router.get("/{mapping_id}/readings/latest", name="get_latest_readings")
def get_latest_readings(svc: ServiceDep, _who: Viewer,
                        mapping_id: int = MappingId) -> LatestReadings:
    """The newest raw readings a controller sent for this mapping: what "record the
    reference" takes when the robot stands at p_ref."""
    return svc.latest_readings(mapping_id)
