"""Mappings and their references: look-ups, lists, names in use, the revision, the
configuration as of a time, and the per-mapping counts a list of mappings shows."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import bindparam, func, inspect, select, update
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value

from changecal import models as m
from changecal.errors import Gone, NotFound


def get_mapping(
    session: Session, *, mapping_id: int, for_update: bool = False, include_deleted: bool = False
) -> m.Mapping:
    stmt = select(m.Mapping).where(m.Mapping.id == mapping_id)
    if not include_deleted:
        stmt = stmt.where(m.Mapping.deleted_at.is_(None))
    if for_update:
        stmt = stmt.with_for_update()
    row = session.scalars(stmt).one_or_none()
    if row is None:
        deleted_at = None if include_deleted else session.scalar(
            select(m.Mapping.deleted_at).where(m.Mapping.id == mapping_id))
        if deleted_at is not None:
            at = deleted_at.replace(tzinfo=UTC) if deleted_at.tzinfo is None else deleted_at
            raise Gone(f"mapping {mapping_id} was deleted at {at.isoformat()}; its history "
                       "stays readable (tuples, loops, attempts, events)", field="mapping_id",
                       extra={"deleted_at": at.isoformat()})
        raise NotFound(f"mapping {mapping_id} does not exist", field="mapping_id")
    return row


#: Built once (the mapping's id a bound parameter): the SELECT every estimate and start runs.
_MAPPING_WITH_OFFSETS = (
    select(m.Mapping, m.Sensor.channel, m.Sensor.offset)
    .outerjoin(m.Sensor, m.Sensor.cell == m.Mapping.cell)
    .where(m.Mapping.id == bindparam("mapping_id"), m.Mapping.deleted_at.is_(None)))


def mapping_with_offsets(session: Session, *, mapping_id: int
                         ) -> tuple[m.Mapping, dict[str, float]]:
    """A mapping (not deleted) and the applied offsets of its cell's tracked sensors
    ({channel: offset}, as ``sensor_offsets``), in one SELECT (the sensors outer-joined)."""
    rows = session.execute(_MAPPING_WITH_OFFSETS, {"mapping_id": mapping_id}).all()
    if not rows:
        get_mapping(session, mapping_id=mapping_id)   # raises: deleted (410) or missing (404)
    return rows[0][0], {r[1]: float(r[2]) for r in rows if r[1] is not None}


#: Built once: one mapping with everything its public view shows, in one SELECT (its reference
#: and open drift episode outer-joined, its active tuples and pending steps counted).
_ACTIVE_TUPLES = (select(func.count()).select_from(m.CalibrationTuple)
                  .where(m.CalibrationTuple.mapping_id == m.Mapping.id,
                         m.CalibrationTuple.active.is_(True))
                  .correlate(m.Mapping).scalar_subquery())
_PENDING_STEPS = (select(func.count()).select_from(m.GuidanceStep)
                  .where(m.GuidanceStep.mapping_id == m.Mapping.id,
                         m.GuidanceStep.status == "pending")
                  .correlate(m.Mapping).scalar_subquery())
_MAPPING_VIEW = (
    select(m.Mapping, m.Reference, m.DriftEpisode, _ACTIVE_TUPLES, _PENDING_STEPS)
    .outerjoin(m.Reference, m.Reference.id == m.Mapping.reference_id)
    .outerjoin(m.DriftEpisode, (m.DriftEpisode.id == m.Mapping.open_drift_episode_id)
               & (m.DriftEpisode.status == "open"))
    .where(m.Mapping.id == bindparam("mapping_id"), m.Mapping.deleted_at.is_(None)))


def mapping_view(session: Session, *, mapping_id: int
                 ) -> tuple[m.Mapping, m.Reference | None, m.DriftEpisode | None, int, int]:
    """A mapping (not deleted), its current reference, its open drift episode, and its
    active tuples and pending guidance steps counted: what its public view shows, in one
    SELECT. A deleted or missing mapping raises as :func:`get_mapping` does."""
    row = session.execute(_MAPPING_VIEW, {"mapping_id": mapping_id}).one_or_none()
    if row is None:
        get_mapping(session, mapping_id=mapping_id)   # raises: deleted (410) or missing (404)
    assert row is not None
    return row[0], row[1], row[2], int(row[3] or 0), int(row[4] or 0)


def next_number(session: Session, *, mapping_id: int, kind: str) -> int:
    """The next attempt's (``kind="attempt"``) or corrective loop's (``"loop"``) number within
    the mapping: 1, 2, … One UPDATE of the mapping's row, which holds its lock to the end of the
    transaction, so two starts at once never get the same number."""
    return session.execute(_NEXT_NUMBER[kind], {"mapping_id": mapping_id}).scalar_one()


def _next_number(counter: Any) -> Any:
    return (update(m.Mapping).where(m.Mapping.id == bindparam("mapping_id"))
            .values({counter: counter + 1}).returning(counter)
            .execution_options(synchronize_session=False))


#: Built once: the UPDATE … RETURNING that numbers an attempt or a loop.
_NEXT_NUMBER = {"attempt": _next_number(m.Mapping.attempts_started),
                "loop": _next_number(m.Mapping.loops_started)}


def list_mappings(session: Session, *, include_deleted: bool = False, name: str | None = None,
                  cell: str | None = None, limit: int | None = None,
                  offset: int = 0) -> Sequence[m.Mapping]:
    """Mappings by id; ``name`` and ``cell`` match exactly (as stored)."""
    stmt = select(m.Mapping).order_by(m.Mapping.id)
    if not include_deleted:
        stmt = stmt.where(m.Mapping.deleted_at.is_(None))
    if name is not None:
        stmt = stmt.where(m.Mapping.name == name)
    if cell is not None:
        stmt = stmt.where(m.Mapping.cell == cell)
    return session.scalars(stmt.limit(limit).offset(offset)).all()


def mapping_names(session: Session, *, except_id: int | None = None
                  ) -> tuple[list[str], list[str], list[str]]:
    """The names, cells and task frames in use by mappings that are not deleted (``except_id``
    left out), and the cells of tracked sensors: what a new name must not look like."""
    stmt = select(m.Mapping.name, m.Mapping.cell, m.Mapping.task_frame).where(
        m.Mapping.deleted_at.is_(None))
    if except_id is not None:
        stmt = stmt.where(m.Mapping.id != except_id)
    rows = session.execute(stmt).all()
    cells = {r.cell for r in rows} | set(session.scalars(select(m.Sensor.cell).distinct()))
    return ([r.name for r in rows], sorted(cells), sorted({r.task_frame for r in rows}))


def mapping_name_taken(session: Session, *, name: str, except_id: int | None = None) -> bool:
    stmt = select(m.Mapping.id).where(m.Mapping.name == name, m.Mapping.deleted_at.is_(None))
    if except_id is not None:
        stmt = stmt.where(m.Mapping.id != except_id)
    return session.scalars(stmt).first() is not None


#: ``session.info`` key: the ids of the mappings whose revision the session's transaction bumped.
BUMPED = "changecal.bumped"


def bump_revision(session: Session, *, mapping: m.Mapping, at: datetime) -> None:
    """Mark the mapping changed: the cached fitted function of every process goes stale.

    One UPDATE … RETURNING (SQLite >= 3.35, PostgreSQL), which also writes the changes made
    to ``mapping`` itself and not flushed yet (the drift monitor's state, the open episode, the
    noise pool, …: no UPDATE of their own). The new revision and ``updated_at`` are set on
    ``mapping`` as loaded, without a SELECT after it. The session's other pending changes are
    flushed first (autoflush)."""
    state = inspect(mapping)
    pending: dict[str, Any] = {}
    if state.persistent:   # the attributes changed since it was loaded or last flushed
        columns = state.mapper.column_attrs
        pending = {key: state.dict[key] for key in state.committed_state
                   if key in columns and key not in ("revision", "updated_at")
                   and key in state.dict}
    for key, value in pending.items():   # written by this UPDATE: nothing left to flush
        set_committed_value(mapping, key, value)
    row = session.execute(
        update(m.Mapping)
        .where(m.Mapping.id == mapping.id)
        .values(revision=m.Mapping.revision + 1, updated_at=at, **pending)
        .returning(m.Mapping.revision, m.Mapping.updated_at)
        .execution_options(synchronize_session=False)
    ).one()
    set_committed_value(mapping, "revision", row[0])
    set_committed_value(mapping, "updated_at", row[1])
    session.info.setdefault(BUMPED, set()).add(mapping.id)


def config_at(session: Session, *, mapping_id: int, at: datetime) -> dict[str, Any] | None:
    return session.scalars(
        select(m.MappingVersion.config)
        .where(m.MappingVersion.mapping_id == mapping_id, m.MappingVersion.at <= at)
        .order_by(m.MappingVersion.at.desc(), m.MappingVersion.id.desc())
        .limit(1)
    ).first()


def count_active_tuples(session: Session, *, mapping_ids: Sequence[int]) -> dict[int, int]:
    rows = session.execute(
        select(m.CalibrationTuple.mapping_id, func.count())
        .where(m.CalibrationTuple.mapping_id.in_(mapping_ids), m.CalibrationTuple.active.is_(True))
        .group_by(m.CalibrationTuple.mapping_id)
    ).all()
    return {r[0]: r[1] for r in rows}


def count_pending_steps(session: Session, *, mapping_ids: Sequence[int]) -> dict[int, int]:
    rows = session.execute(
        select(m.GuidanceStep.mapping_id, func.count())
        .where(m.GuidanceStep.mapping_id.in_(mapping_ids), m.GuidanceStep.status == "pending")
        .group_by(m.GuidanceStep.mapping_id)
    ).all()
    return {r[0]: r[1] for r in rows}


def get_reference(session: Session, *, reference_id: int) -> m.Reference | None:
    return session.get(m.Reference, reference_id)


def references_by_id(session: Session, *, reference_ids: Sequence[int]
                     ) -> Sequence[m.Reference]:
    """References by id, in one SELECT."""
    if not reference_ids:
        return []
    return session.scalars(select(m.Reference).where(m.Reference.id.in_(reference_ids))).all()


def list_references(session: Session, *, mapping_id: int, limit: int | None = None,
                    offset: int = 0) -> Sequence[m.Reference]:
    return session.scalars(
        select(m.Reference).where(m.Reference.mapping_id == mapping_id).order_by(m.Reference.id)
        .limit(limit).offset(offset)
    ).all()


def newest_references(session: Session, *, mapping_id: int, limit: int = 50
                      ) -> Sequence[m.Reference]:
    return session.scalars(
        select(m.Reference).where(m.Reference.mapping_id == mapping_id)
        .order_by(m.Reference.id.desc()).limit(limit)
    ).all()


def mappings_in_cell(session: Session, *, cell: str) -> Sequence[m.Mapping]:
    """The cell's mappings (not deleted), by id."""
    return session.scalars(
        select(m.Mapping).where(m.Mapping.cell == cell, m.Mapping.deleted_at.is_(None))
        .order_by(m.Mapping.id)
    ).all()
