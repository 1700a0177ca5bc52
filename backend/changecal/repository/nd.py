"""Mappings of several coordinates: look-ups, lists, names in use, their tuples and Broyden
corrective loops (``models_nd``)."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from changecal import models as m
from changecal import models_nd as nd
from changecal.errors import Gone, NotFound


def get_nd_mapping(session: Session, *, mapping_id: int, for_update: bool = False,
                   include_deleted: bool = False) -> nd.NdMapping:
    """The n-D mapping; a NotFound (404) or, deleted, a Gone (410) naming ``mapping_id``."""
    stmt = select(nd.NdMapping).where(nd.NdMapping.id == mapping_id)
    if for_update:
        stmt = stmt.with_for_update()
    row = session.scalars(stmt).one_or_none()
    if row is None:
        raise NotFound(f"n-D mapping {mapping_id} does not exist", field="mapping_id")
    if row.deleted_at is not None and not include_deleted:
        at = row.deleted_at.astimezone(UTC).isoformat()
        raise Gone(f"n-D mapping {mapping_id} was deleted at {at}; its history stays readable",
                   field="mapping_id", extra={"deleted_at": at})
    return row


def list_nd_mappings(session: Session, *, include_deleted: bool = False, limit: int = 100,
                     offset: int = 0) -> Sequence[nd.NdMapping]:
    stmt = select(nd.NdMapping).order_by(nd.NdMapping.id)
    if not include_deleted:
        stmt = stmt.where(nd.NdMapping.deleted_at.is_(None))
    return session.scalars(stmt.limit(limit).offset(offset)).all()


def any_mapping_name_taken(session: Session, *, name: str, except_nd_id: int | None = None
                           ) -> bool:
    """Whether a mapping that is not deleted, 1-D or n-D (but ``except_nd_id``), has the name."""
    if session.scalars(select(m.Mapping.id).where(
            m.Mapping.name == name, m.Mapping.deleted_at.is_(None))).first() is not None:
        return True
    stmt = select(nd.NdMapping.id).where(nd.NdMapping.name == name,
                                         nd.NdMapping.deleted_at.is_(None))
    if except_nd_id is not None:
        stmt = stmt.where(nd.NdMapping.id != except_nd_id)
    return session.scalars(stmt).first() is not None


def bump_nd_revision(session: Session, *, mapping: nd.NdMapping, at: datetime) -> None:
    """Mark the mapping changed (its cached fit goes stale)."""
    mapping.revision = (mapping.revision or 0) + 1
    mapping.updated_at = at


def next_nd_loop_number(session: Session, *, mapping_id: int) -> int:
    """The next loop's number within the mapping (one UPDATE … RETURNING of its row)."""
    return session.execute(
        update(nd.NdMapping).where(nd.NdMapping.id == mapping_id)
        .values(loops_started=nd.NdMapping.loops_started + 1)
        .returning(nd.NdMapping.loops_started)
        .execution_options(synchronize_session=False)).scalar_one()


def active_nd_tuples(session: Session, *, mapping_id: int) -> Sequence[nd.NdTuple]:
    """The mapping's active tuples, by id."""
    return session.scalars(select(nd.NdTuple).where(
        nd.NdTuple.mapping_id == mapping_id, nd.NdTuple.active.is_(True))
        .order_by(nd.NdTuple.id)).all()


def list_nd_tuples(session: Session, *, mapping_id: int, source: str | None = None,
                   include_inactive: bool = False, limit: int = 100, offset: int = 0
                   ) -> Sequence[nd.NdTuple]:
    stmt = select(nd.NdTuple).where(nd.NdTuple.mapping_id == mapping_id)
    if not include_inactive:
        stmt = stmt.where(nd.NdTuple.active.is_(True))
    if source is not None:
        stmt = stmt.where(nd.NdTuple.source == source)
    return session.scalars(stmt.order_by(nd.NdTuple.id).limit(limit).offset(offset)).all()


def count_active_nd_tuples(session: Session, *, mapping_ids: Sequence[int]) -> dict[int, int]:
    if not mapping_ids:
        return {}
    rows = session.execute(
        select(nd.NdTuple.mapping_id, func.count()).where(
            nd.NdTuple.mapping_id.in_(mapping_ids), nd.NdTuple.active.is_(True))
        .group_by(nd.NdTuple.mapping_id)).all()
    return {mid: int(c) for mid, c in rows}


def get_nd_loop(session: Session, *, loop_id: int, for_update: bool = False) -> nd.NdLoop:
    stmt = select(nd.NdLoop).where(nd.NdLoop.id == loop_id)
    if for_update:
        stmt = stmt.with_for_update()
    row = session.scalars(stmt).one_or_none()
    if row is None:
        raise NotFound(f"n-D corrective loop {loop_id} does not exist", field="loop_id")
    return row


def list_nd_loops(session: Session, *, mapping_id: int, status: str | None = None,
                  limit: int = 100, offset: int = 0) -> Sequence[nd.NdLoop]:
    stmt = select(nd.NdLoop).where(nd.NdLoop.mapping_id == mapping_id)
    if status is not None:
        stmt = stmt.where(nd.NdLoop.status == status)
    return session.scalars(stmt.order_by(nd.NdLoop.id).limit(limit).offset(offset)).all()


def running_nd_loops(session: Session, *, mapping_id: int) -> Sequence[nd.NdLoop]:
    return session.scalars(select(nd.NdLoop).where(
        nd.NdLoop.mapping_id == mapping_id, nd.NdLoop.status == "running")
        .order_by(nd.NdLoop.id).with_for_update()).all()


def nd_loop_tuple_counts(session: Session, *, loop_ids: Sequence[int]) -> dict[int, int]:
    if not loop_ids:
        return {}
    rows = session.execute(
        select(nd.NdTuple.loop_id, func.count()).where(nd.NdTuple.loop_id.in_(loop_ids))
        .group_by(nd.NdTuple.loop_id)).all()
    return {lid: int(c) for lid, c in rows}
