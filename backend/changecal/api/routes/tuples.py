"""Tuples: list, add by hand, import seeds, discard and restore; the change function."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query, status

from changecal.api.deps import IdemKey, Operator, ServiceDep, Viewer
from changecal.api.routes import ERRORS, ReasonBody
from changecal.method import TupleSource
from changecal.schemas import (
    ChangeFunctionPublic,
    IsoDateTime,
    TupleCreate,
    TupleImport,
    TupleImportResult,
    TuplePublic,
)

router = APIRouter(tags=["tuples"], responses=ERRORS)
MappingId = Annotated[int, Path(ge=1, le=2**62, description="The mapping's id.")]
TupleId = Annotated[int, Path(ge=1, le=2**62, description="The tuple's id.")]


@router.get("/mappings/{mapping_id}/tuples", name="list_tuples")
def list_tuples(
    svc: ServiceDep, _who: Viewer, mapping_id: MappingId,
    source: TupleSource | None = None, active: bool | None = None,
    since: Annotated[IsoDateTime | None, Query(description="Learned at or after this time, "
                                               "with its time zone (…Z or …%2B02:00).")] = None,
    until: Annotated[IsoDateTime | None, Query(description="Learned at or before this time, "
                                               "with its time zone.")] = None,
    limit: Annotated[int, Query(ge=1, le=100_000)] = 10_000,
    offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
) -> list[TuplePublic]:
    """Tuples in the order they were learned; filter by source, active, time."""
    return svc.list_tuples(mapping_id, source=source, active=active, since=since, until=until,
                           limit=limit, offset=offset)


@router.post("/mappings/{mapping_id}/tuples", status_code=status.HTTP_201_CREATED,
             name="add_tuple")
def add_tuple(body: TupleCreate, svc: ServiceDep, who: Operator, idem: IdemKey,
              mapping_id: MappingId) -> TuplePublic:
    """Add one tuple by hand (source `seed`): x and either s or raw readings."""
    result = svc.import_tuples(mapping_id, TupleImport(tuples=[body]), actor=who.actor, idem=idem)
    return result.tuples[0]


@router.post("/mappings/{mapping_id}/tuples/import", name="import_tuples")
def import_tuples(body: TupleImport, svc: ServiceDep, who: Operator, idem: IdemKey,
                  mapping_id: MappingId) -> TupleImportResult:
    """Seed tuples, e.g. read off a datasheet; all or nothing. `dry_run` only validates."""
    return svc.import_tuples(mapping_id, body, actor=who.actor, idem=idem)


@router.post("/tuples/{tuple_id}/discard", name="discard_tuple")
def discard_tuple(body: ReasonBody, svc: ServiceDep, who: Operator, idem: IdemKey,
                  tuple_id: TupleId) -> TuplePublic:
    """Stop using a tuple (it is kept, and can be restored)."""
    return svc.set_tuple_active(tuple_id, active=False, reason=body.reason, actor=who.actor,
                                idem=idem)


@router.post("/tuples/{tuple_id}/restore", name="restore_tuple")
def restore_tuple(body: ReasonBody, svc: ServiceDep, who: Operator, idem: IdemKey,
                  tuple_id: TupleId) -> TuplePublic:
    return svc.set_tuple_active(tuple_id, active=True, reason=body.reason, actor=who.actor,
                                idem=idem)


@router.get("/mappings/{mapping_id}/function", name="get_change_function")
def get_change_function(
    svc: ServiceDep, _who: Viewer, mapping_id: MappingId,
    at: Annotated[IsoDateTime | None, Query(description="As it stood then (default: now); "
                                            "with its time zone, e.g. 2024-05-01T12:00:00Z.")
                  ] = None,
    points: Annotated[int, Query(ge=2, le=5000)] = 200,
) -> ChangeFunctionPublic:
    """The change function sampled for plots: s = f(x) over the range, and its inverse."""
    return svc.change_function(mapping_id, at=at, points=points)

