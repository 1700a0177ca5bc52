"""Mappings of several coordinates (issue 15): n coordinates from m >= n signals; their
references, tuples, estimates (vectors), Broyden corrective loops (move vectors) and the
function sampled as slices for plots."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Body, Path, Query, status

from changecal.api.deps import Controller, IdemKey, Operator, ServiceDep, Viewer
from changecal.api.routes import ERRORS, Limit, Offset, ReasonBody
from changecal.schemas import (
    NdEstimatePublic,
    NdFunctionPublic,
    NdLoopPublic,
    NdLoopReadingsIn,
    NdMappingCreate,
    NdMappingPublic,
    NdMappingUpdate,
    NdReferenceIn,
    NdTuplePublic,
    NdTuplesAdded,
    NdTuplesIn,
    ReadingsIn,
)

router = APIRouter(tags=["mappings of several coordinates"], responses=ERRORS)
MappingId = Annotated[int, Path(ge=1, le=2**62, description="The n-D mapping's id.")]
LoopId = Annotated[int, Path(ge=1, le=2**62, description="The n-D corrective loop's id.")]
NdMappingUpdateBody = Annotated[NdMappingUpdate, Body(default_factory=NdMappingUpdate)]


@router.post("/nd-mappings", status_code=status.HTTP_201_CREATED, name="create_nd_mapping")
def create_nd_mapping(body: NdMappingCreate, svc: ServiceDep, who: Operator,
                      idem: IdemKey) -> NdMappingPublic:
    """Configure a mapping of n coordinates (each with unit, range and tolerance) from m >= n
    signals (each a channel expression with its noise band), optionally with its reference."""
    return svc.create_nd_mapping(body, actor=who.actor, idem=idem)


@router.get("/nd-mappings", name="list_nd_mappings")
def list_nd_mappings(svc: ServiceDep, _who: Viewer, include_deleted: bool = False,
                     limit: Limit = 100, offset: Offset = 0) -> list[NdMappingPublic]:
    """n-D mappings by id, oldest first."""
    return svc.list_nd_mappings(include_deleted=include_deleted, limit=limit, offset=offset)


@router.get("/nd-mappings/{mapping_id}", name="get_nd_mapping")
def get_nd_mapping(svc: ServiceDep, _who: Viewer, mapping_id: MappingId) -> NdMappingPublic:
    return svc.get_nd_mapping(mapping_id)


@router.patch("/nd-mappings/{mapping_id}", name="update_nd_mapping")
def update_nd_mapping(body: NdMappingUpdateBody, svc: ServiceDep, who: Operator, idem: IdemKey,
                      mapping_id: MappingId) -> NdMappingPublic:
    """Change some settings; `coordinates` and `signals` are replaced as a whole."""
    return svc.update_nd_mapping(mapping_id, body, actor=who.actor, idem=idem)


@router.delete("/nd-mappings/{mapping_id}", name="delete_nd_mapping")
def delete_nd_mapping(svc: ServiceDep, who: Operator, idem: IdemKey,
                      mapping_id: MappingId) -> NdMappingPublic:
    """Soft delete: the mapping, its tuples and loops stay readable; running loops end."""
    return svc.delete_nd_mapping(mapping_id, actor=who.actor, idem=idem)


@router.post("/nd-mappings/{mapping_id}/reference", name="record_nd_reference")
def record_nd_reference(body: NdReferenceIn, svc: ServiceDep, who: Operator, idem: IdemKey,
                        mapping_id: MappingId) -> NdMappingPublic:
    """Record the reference pose and the readings (or the signal vector) there; running loops
    end."""
    return svc.record_nd_reference(mapping_id, body, actor=who.actor, idem=idem)


@router.get("/nd-mappings/{mapping_id}/tuples", name="list_nd_tuples")
def list_nd_tuples(svc: ServiceDep, _who: Viewer, mapping_id: MappingId,
                   source: Literal["corrective_loop", "search", "manual_guidance", "seed"]
                   | None = None, include_inactive: bool = False,
                   limit: Limit = 100, offset: Offset = 0) -> list[NdTuplePublic]:
    """The tuples (x, s), oldest first, with how each was learned (`source`, `loop_id`)."""
    return svc.list_nd_tuples(mapping_id, source=source, include_inactive=include_inactive,
                              limit=limit, offset=offset)


@router.post("/nd-mappings/{mapping_id}/tuples", status_code=status.HTTP_201_CREATED,
             name="add_nd_tuples")
def add_nd_tuples(body: NdTuplesIn, svc: ServiceDep, who: Operator, idem: IdemKey,
                  mapping_id: MappingId) -> NdTuplesAdded:
    """Positions found by a search or a person's guidance (or seeds): x inside the range box,
    with s or the raw readings there."""
    return svc.add_nd_tuples(mapping_id, body, actor=who.actor, idem=idem)


@router.post("/nd-mappings/{mapping_id}/estimate", name="estimate_nd")
def estimate_nd(body: ReadingsIn, svc: ServiceDep, _who: Controller,
                mapping_id: MappingId) -> NdEstimatePublic:
    """Readings in (one number or a list per channel); the estimate vector out, with the
    expected error per coordinate and which fit was used. Nothing is stored."""
    return svc.estimate_nd(mapping_id, body.readings)


@router.get("/nd-mappings/{mapping_id}/function", name="get_nd_function")
def get_nd_function(
    svc: ServiceDep, _who: Viewer, mapping_id: MappingId,
    points: Annotated[int, Query(ge=3, le=201, description="Points per slice.")] = 41,
    grid: Annotated[int, Query(ge=3, le=61, description="Points per side of the plane's "
                               "grid (n = 2).")] = 21,
) -> NdFunctionPublic:
    """The estimate sampled for plots: per coordinate a slice (each signal against that
    coordinate, the others at the reference, with the expected error), for n = 2 a grid over
    the plane for contours, the tuples and the fit in use."""
    return svc.nd_function(mapping_id, points=points, grid=grid)


@router.post("/nd-mappings/{mapping_id}/loops", status_code=status.HTTP_201_CREATED,
             name="start_nd_loop")
def start_nd_loop(body: ReadingsIn, svc: ServiceDep, who: Controller, idem: IdemKey,
                  mapping_id: MappingId) -> NdLoopPublic:
    """Start a Broyden corrective loop with the first readings; returns the first relative
    move vector (or aligned). Signs as in 1-D: a move of +Δ takes Δ out of the displacement."""
    return svc.start_nd_loop(mapping_id, body.readings, actor=who.actor, idem=idem)


@router.get("/nd-mappings/{mapping_id}/loops", name="list_nd_loops")
def list_nd_loops(svc: ServiceDep, _who: Viewer, mapping_id: MappingId,
                  status_: Annotated[Literal["running", "aligned", "gave_up", "aborted"] | None,
                                     Query(alias="status")] = None,
                  limit: Limit = 100, offset: Offset = 0) -> list[NdLoopPublic]:
    return svc.list_nd_loops(mapping_id, status=status_, limit=limit, offset=offset)


@router.get("/nd-loops/{loop_id}", name="get_nd_loop")
def get_nd_loop(svc: ServiceDep, _who: Viewer, loop_id: LoopId) -> NdLoopPublic:
    """The loop with its steps: its path in the coordinates' space."""
    return svc.get_nd_loop(loop_id)


@router.post("/nd-loops/{loop_id}/readings", name="observe_nd_loop")
def observe_nd_loop(body: NdLoopReadingsIn, svc: ServiceDep, who: Controller, idem: IdemKey,
                    loop_id: LoopId) -> NdLoopPublic:
    """The readings after move `after_move`; returns the next move vector, or the end."""
    return svc.observe_nd_loop(loop_id, body.readings, after_move=body.after_move,
                               actor=who.actor, idem=idem)


@router.post("/nd-loops/{loop_id}/abort", name="abort_nd_loop")
def abort_nd_loop(body: ReasonBody, svc: ServiceDep, who: Controller, idem: IdemKey,
                  loop_id: LoopId) -> NdLoopPublic:
    """End a running loop; nothing is learned."""
    return svc.abort_nd_loop(loop_id, body.reason, actor=who.actor, idem=idem)
