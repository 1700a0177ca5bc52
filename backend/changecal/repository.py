"""Persistence functions: every query the service makes, with keyword-only arguments."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import Double, case, delete, func, literal, select, update
from sqlalchemy.orm import Session

from changecal import models as m
from changecal.errors import Gone, NotFound
from changecal.method import SOURCE_WEIGHTS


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


def next_number(session: Session, *, mapping_id: int, kind: str) -> int:
    """The next attempt's (``kind="attempt"``) or corrective loop's (``"loop"``) number within
    the mapping: 1, 2, … One UPDATE of the mapping's row, which holds its lock to the end of the
    transaction, so two starts at once never get the same number."""
    counter = {"attempt": m.Mapping.attempts_started, "loop": m.Mapping.loops_started}[kind]
    return session.execute(
        update(m.Mapping).where(m.Mapping.id == mapping_id)
        .values({counter: counter + 1}).returning(counter)
        .execution_options(synchronize_session=False)).scalar_one()


def active_tuple_points(session: Session, *, mapping_id: int) -> list[tuple[float, float]]:
    """(x, s) of every active tuple of a mapping."""
    return [(x, s) for x, s in session.execute(
        select(m.CalibrationTuple.x, m.CalibrationTuple.s).where(
            m.CalibrationTuple.mapping_id == mapping_id, m.CalibrationTuple.active.is_(True)))]


def running_loops(session: Session, *, mapping_id: int) -> Sequence[m.CorrectiveLoop]:
    return session.scalars(select(m.CorrectiveLoop).where(
        m.CorrectiveLoop.mapping_id == mapping_id, m.CorrectiveLoop.status == "running")
        .order_by(m.CorrectiveLoop.id).with_for_update()).all()


def stale_attempts(session: Session, *, before: datetime, limit: int = 1000
                   ) -> Sequence[m.Attempt]:
    """Attempts not ended whose last step was before ``before``, oldest first."""
    return session.scalars(select(m.Attempt).where(
        m.Attempt.updated_at < before,
        m.Attempt.state.not_in(("learned", "rejected", "cancelled")))
        .order_by(m.Attempt.updated_at, m.Attempt.id).limit(limit).with_for_update()).all()


def open_attempts(session: Session, *, mapping_id: int) -> Sequence[m.Attempt]:
    """The attempts of a mapping that have not ended (learned, rejected, cancelled)."""
    return session.scalars(select(m.Attempt).where(
        m.Attempt.mapping_id == mapping_id,
        m.Attempt.state.not_in(("learned", "rejected", "cancelled")))
        .order_by(m.Attempt.id).with_for_update()).all()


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


def bump_revision(session: Session, *, mapping: m.Mapping, at: datetime) -> None:
    """Mark the mapping changed: the cached fitted function of every process goes stale."""
    session.execute(
        update(m.Mapping)
        .where(m.Mapping.id == mapping.id)
        .values(revision=m.Mapping.revision + 1, updated_at=at)
    )
    session.refresh(mapping, ["revision", "updated_at"])


def _weight_case() -> Any:
    """The fit weight of a tuple's source, computed by the database (``SOURCE_WEIGHTS``)."""
    whens = [(m.CalibrationTuple.source == str(src), w) for src, w in SOURCE_WEIGHTS.items()
             if w != 1.0]
    return case(*whens, else_=1.0) if whens else literal(1.0, Double())


def active_tuple_columns(
    session: Session, *, mapping_id: int, after_id: int = 0,
    created_since: datetime | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """ids, x, s, source weights and x uncertainties (each shape (n,), ordered by id) of the
    mapping's active tuples with an id above ``after_id`` (and created at or after
    ``created_since``)."""
    stmt = select(m.CalibrationTuple.id, m.CalibrationTuple.x, m.CalibrationTuple.s,
                  _weight_case(), m.CalibrationTuple.x_uncertainty).where(
        m.CalibrationTuple.mapping_id == mapping_id, m.CalibrationTuple.active.is_(True),
        m.CalibrationTuple.id > after_id).order_by(m.CalibrationTuple.id)
    if created_since is not None:
        stmt = stmt.where(m.CalibrationTuple.created_at >= created_since)
    rows = session.execute(stmt).all()
    if not rows:
        empty = np.zeros(0)
        return np.zeros(0, dtype=np.int64), empty, empty.copy(), empty.copy(), empty.copy()
    arr = np.array(rows, dtype=float)
    return (arr[:, 0].astype(np.int64), arr[:, 1].copy(), arr[:, 2].copy(), arr[:, 3].copy(),
            arr[:, 4].copy())


def bump_tuples_epoch(session: Session, *, mapping: m.Mapping) -> None:
    """Tuples were retired, restored or re-weighted: cached tuple arrays must be read afresh."""
    session.execute(update(m.Mapping).where(m.Mapping.id == mapping.id)
                    .values(tuples_epoch=m.Mapping.tuples_epoch + 1))
    session.refresh(mapping, ["tuples_epoch"])


def open_drift_episode(session: Session, *, mapping_id: int) -> m.DriftEpisode | None:
    return session.scalars(
        select(m.DriftEpisode).where(m.DriftEpisode.mapping_id == mapping_id,
                                     m.DriftEpisode.status == "open")
        .order_by(m.DriftEpisode.id.desc()).limit(1)
    ).first()


def open_drift_episodes(session: Session, *, mapping_ids: Sequence[int]) -> dict[int, m.DriftEpisode]:
    rows = session.scalars(
        select(m.DriftEpisode).where(m.DriftEpisode.mapping_id.in_(mapping_ids),
                                     m.DriftEpisode.status == "open")
        .order_by(m.DriftEpisode.id)
    ).all()
    return {r.mapping_id: r for r in rows}


def get_drift_episode(session: Session, *, episode_id: int) -> m.DriftEpisode:
    row = session.get(m.DriftEpisode, episode_id)
    if row is None:
        raise NotFound(f"drift episode {episode_id} does not exist", field="episode_id")
    return row


def list_drift_episodes(session: Session, *, mapping_id: int, limit: int = 100, offset: int = 0
                        ) -> Sequence[m.DriftEpisode]:
    return session.scalars(
        select(m.DriftEpisode).where(m.DriftEpisode.mapping_id == mapping_id)
        .order_by(m.DriftEpisode.id.desc()).limit(limit).offset(offset)
    ).all()


def drift_weighting_at(session: Session, *, mapping_id: int, at: datetime
                       ) -> tuple[int | None, float]:
    """(old_before, old_weight) of the episode whose down-weighting was in force at ``at``."""
    row = session.scalars(
        select(m.DriftEpisode).where(
            m.DriftEpisode.mapping_id == mapping_id, m.DriftEpisode.escalated_at.is_not(None),
            m.DriftEpisode.escalated_at <= at,
            (m.DriftEpisode.resolved_at.is_(None)) | (m.DriftEpisode.resolved_at > at))
        .order_by(m.DriftEpisode.id.desc()).limit(1)
    ).first()
    return (row.old_before, row.old_weight) if row is not None else (None, 1.0)


def active_tuples_before(session: Session, *, mapping_id: int, before_id: int
                         ) -> Sequence[m.CalibrationTuple]:
    return session.scalars(
        select(m.CalibrationTuple).where(
            m.CalibrationTuple.mapping_id == mapping_id, m.CalibrationTuple.active.is_(True),
            m.CalibrationTuple.id < before_id).order_by(m.CalibrationTuple.id)
    ).all()


def newest_tuple_id(session: Session, *, mapping_id: int) -> int | None:
    """The id of the mapping's newest tuple (active or not), None when it has none."""
    return session.scalar(select(func.max(m.CalibrationTuple.id))
                          .where(m.CalibrationTuple.mapping_id == mapping_id))


def active_tuples_since(session: Session, *, mapping_id: int, since_id: int,
                        reference_id: int | None) -> Sequence[m.CalibrationTuple]:
    """Active tuples with ``id >= since_id`` learned under the reference ``reference_id``."""
    return session.scalars(
        select(m.CalibrationTuple).where(
            m.CalibrationTuple.mapping_id == mapping_id, m.CalibrationTuple.active.is_(True),
            m.CalibrationTuple.id >= since_id,
            m.CalibrationTuple.reference_id == reference_id if reference_id is not None
            else m.CalibrationTuple.reference_id.is_(None)).order_by(m.CalibrationTuple.id)
    ).all()


def tuple_arrays_at(
    session: Session, *, mapping_id: int, at: datetime
) -> tuple[list[float], list[float], list[str], list[int], list[float]]:
    """x, s, source, id and x uncertainty of the tuples that were active at ``at``: created by
    then, and not discarded at that time."""
    rows = session.execute(
        select(m.CalibrationTuple.id, m.CalibrationTuple.x, m.CalibrationTuple.s,
               m.CalibrationTuple.source, m.CalibrationTuple.x_uncertainty).where(
            m.CalibrationTuple.mapping_id == mapping_id, m.CalibrationTuple.created_at <= at
        )
    ).all()
    changes = session.execute(
        select(m.TupleStatusChange.tuple_id, m.TupleStatusChange.active)
        .join(m.CalibrationTuple, m.CalibrationTuple.id == m.TupleStatusChange.tuple_id)
        .where(m.CalibrationTuple.mapping_id == mapping_id, m.TupleStatusChange.at <= at)
        .order_by(m.TupleStatusChange.at, m.TupleStatusChange.id)
    ).all()
    active = {r[0]: True for r in rows}
    for tuple_id, is_active in changes:
        if tuple_id in active:
            active[tuple_id] = is_active
    kept = [r for r in rows if active[r[0]]]
    return ([r[1] for r in kept], [r[2] for r in kept], [r[3] for r in kept],
            [r[0] for r in kept], [r[4] for r in kept])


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


def list_references(session: Session, *, mapping_id: int, limit: int | None = None,
                    offset: int = 0) -> Sequence[m.Reference]:
    return session.scalars(
        select(m.Reference).where(m.Reference.mapping_id == mapping_id).order_by(m.Reference.id)
        .limit(limit).offset(offset)
    ).all()


def get_attempt(session: Session, *, attempt_id: int, for_update: bool = False) -> m.Attempt:
    stmt = select(m.Attempt).where(m.Attempt.id == attempt_id)
    if for_update:
        stmt = stmt.with_for_update()
    row = session.scalars(stmt).one_or_none()
    if row is None:
        raise NotFound(f"attempt {attempt_id} does not exist", field="attempt_id")
    return row


def list_attempts(
    session: Session, *, mapping_id: int, state: str | None = None, limit: int, offset: int
) -> Sequence[m.Attempt]:
    stmt = select(m.Attempt).where(m.Attempt.mapping_id == mapping_id)
    if state is not None:
        stmt = stmt.where(m.Attempt.state == state)
    return session.scalars(stmt.order_by(m.Attempt.id.desc()).limit(limit).offset(offset)).all()


def attempt_tuple_ids(session: Session, *, attempt_ids: Sequence[int]) -> dict[int, int]:
    rows = session.execute(
        select(m.CalibrationTuple.attempt_id, m.CalibrationTuple.id).where(
            m.CalibrationTuple.attempt_id.in_(attempt_ids)
        )
    ).all()
    return {r[0]: r[1] for r in rows}


def get_loop(session: Session, *, loop_id: int, for_update: bool = False) -> m.CorrectiveLoop:
    stmt = select(m.CorrectiveLoop).where(m.CorrectiveLoop.id == loop_id)
    if for_update:
        stmt = stmt.with_for_update()
    row = session.scalars(stmt).one_or_none()
    if row is None:
        raise NotFound(f"corrective loop {loop_id} does not exist", field="loop_id")
    return row


def list_loops(
    session: Session, *, mapping_id: int, status: str | None = None, limit: int, offset: int
) -> Sequence[m.CorrectiveLoop]:
    stmt = select(m.CorrectiveLoop).where(m.CorrectiveLoop.mapping_id == mapping_id)
    if status is not None:
        stmt = stmt.where(m.CorrectiveLoop.status == status)
    return session.scalars(
        stmt.order_by(m.CorrectiveLoop.id.desc()).limit(limit).offset(offset)
    ).all()


def loop_tuple_counts(session: Session, *, loop_ids: Sequence[int]) -> dict[int, int]:
    rows = session.execute(
        select(m.CalibrationTuple.loop_id, func.count())
        .where(m.CalibrationTuple.loop_id.in_(loop_ids))
        .group_by(m.CalibrationTuple.loop_id)
    ).all()
    return {r[0]: r[1] for r in rows}


def latest_stored_readings(
    session: Session, *, mapping_id: int
) -> tuple[dict[str, Any], datetime, str] | None:
    """The newest raw readings stored with an attempt or a loop step of the mapping."""
    attempt = session.execute(
        select(m.Attempt.readings, m.Attempt.created_at)
        .where(m.Attempt.mapping_id == mapping_id)
        .order_by(m.Attempt.id.desc()).limit(1)
    ).first()
    step = session.execute(
        select(m.LoopStep.readings, m.LoopStep.at)
        .join(m.CorrectiveLoop, m.CorrectiveLoop.id == m.LoopStep.loop_id)
        .where(m.CorrectiveLoop.mapping_id == mapping_id)
        .order_by(m.LoopStep.id.desc()).limit(1)
    ).first()
    found = [(r[0], r[1], src) for r, src in ((attempt, "attempt"), (step, "corrective_loop"))
             if r is not None]
    return max(found, key=lambda f: f[1]) if found else None


def get_tuple(session: Session, *, tuple_id: int) -> m.CalibrationTuple:
    row = session.get(m.CalibrationTuple, tuple_id)
    if row is None:
        raise NotFound(f"tuple {tuple_id} does not exist", field="tuple_id")
    return row


def list_tuples(
    session: Session,
    *,
    mapping_id: int,
    source: str | None,
    active: bool | None,
    since: datetime | None,
    until: datetime | None,
    limit: int,
    offset: int,
) -> Sequence[m.CalibrationTuple]:
    stmt = select(m.CalibrationTuple).where(m.CalibrationTuple.mapping_id == mapping_id)
    if source is not None:
        stmt = stmt.where(m.CalibrationTuple.source == source)
    if active is not None:
        stmt = stmt.where(m.CalibrationTuple.active.is_(active))
    if since is not None:
        stmt = stmt.where(m.CalibrationTuple.created_at >= since)
    if until is not None:
        stmt = stmt.where(m.CalibrationTuple.created_at <= until)
    stmt = stmt.order_by(m.CalibrationTuple.id).limit(limit).offset(offset)
    return session.scalars(stmt).all()


def pending_steps(session: Session, *, mapping_id: int | None, limit: int | None = None,
                  offset: int = 0) -> Sequence[m.GuidanceStep]:
    stmt = select(m.GuidanceStep).where(m.GuidanceStep.status == "pending")
    if mapping_id is not None:
        stmt = stmt.where(m.GuidanceStep.mapping_id == mapping_id)
    stmt = stmt.order_by(m.GuidanceStep.id).offset(offset)
    return session.scalars(stmt if limit is None else stmt.limit(limit)).all()


def finished_attempt_outcomes(
    session: Session, *, mapping_id: int
) -> list[tuple[int, datetime, bool]]:
    rows = session.execute(
        select(m.Attempt.id, m.Attempt.finished_at, m.Attempt.right_first_time)
        .where(m.Attempt.mapping_id == mapping_id, m.Attempt.state.in_(("learned", "rejected")))
        .order_by(m.Attempt.finished_at, m.Attempt.id)
    ).all()
    return [(r[0], r[1], bool(r[2])) for r in rows]


def finished_loop_outcomes(
    session: Session, *, mapping_id: int
) -> list[tuple[int, datetime, bool, int, bool]]:
    """(id, finished_at, success, tuples dropped, drift episode open) of each ended loop."""
    rows = session.execute(
        select(m.CorrectiveLoop.id, m.CorrectiveLoop.finished_at, m.CorrectiveLoop.status,
               m.CorrectiveLoop.moves, m.CorrectiveLoop.unwinding,
               m.CorrectiveLoop.drift_episode_id)
        .where(m.CorrectiveLoop.mapping_id == mapping_id,
               m.CorrectiveLoop.status.in_(("aligned", "gave_up")))
        .order_by(m.CorrectiveLoop.finished_at, m.CorrectiveLoop.id)
    ).all()
    return [(r[0], r[1], r[2] == "aligned" and r[3] <= 1,
             len((r[4] or {}).get("dropped") or ()), r[5] is not None) for r in rows]


def add_event(
    session: Session,
    *,
    at: datetime,
    actor: str,
    kind: str,
    mapping_id: int | None,
    subject: str,
    subject_id: int | None,
    data: dict[str, Any],
) -> m.Event:
    ev = m.Event(at=at, actor=actor, kind=kind, mapping_id=mapping_id, subject=subject,
                 subject_id=subject_id, data=data)
    session.add(ev)
    return ev


def list_events(
    session: Session,
    *,
    mapping_id: int | None,
    after_id: int = 0,
    kind: str | None = None,
    limit: int,
    newest_first: bool = False,
    tokens: bool = False,
) -> Sequence[m.Event]:
    stmt = select(m.Event).where(m.Event.id > after_id)
    if not tokens:
        stmt = stmt.where(m.Event.subject != "token")
    if mapping_id is not None:
        stmt = stmt.where(m.Event.mapping_id == mapping_id)
    if kind is not None:
        stmt = stmt.where(m.Event.kind == kind)
    order = m.Event.id.desc() if newest_first else m.Event.id
    return session.scalars(stmt.order_by(order).limit(limit)).all()


def last_event_id(session: Session) -> int:
    return session.scalar(select(func.max(m.Event.id))) or 0


def get_idempotency(session: Session, *, actor: str, key: str) -> m.IdempotencyRecord | None:
    return session.scalars(
        select(m.IdempotencyRecord).where(
            m.IdempotencyRecord.actor == actor, m.IdempotencyRecord.key == key
        )
    ).one_or_none()


def delete_idempotency_before(session: Session, *, before: datetime) -> None:
    session.execute(delete(m.IdempotencyRecord).where(m.IdempotencyRecord.created_at < before))


def find_token(session: Session, *, token_hash: str) -> m.ApiToken | None:
    return session.scalars(
        select(m.ApiToken).where(m.ApiToken.token_hash == token_hash)
    ).one_or_none()


def list_tokens(session: Session, *, limit: int | None = None,
                offset: int = 0) -> Sequence[m.ApiToken]:
    return session.scalars(select(m.ApiToken).order_by(m.ApiToken.id)
                           .limit(limit).offset(offset)).all()


def active_token_names(session: Session) -> list[str]:
    return list(session.scalars(select(m.ApiToken.name).where(m.ApiToken.revoked_at.is_(None))))


def count_active_tokens(session: Session) -> int:
    return session.scalar(
        select(func.count()).select_from(m.ApiToken).where(m.ApiToken.revoked_at.is_(None))
    ) or 0


# ----------------------------------------------------------------------------- sensors


def mappings_in_cell(session: Session, *, cell: str) -> Sequence[m.Mapping]:
    """The cell's mappings (not deleted), by id."""
    return session.scalars(
        select(m.Mapping).where(m.Mapping.cell == cell, m.Mapping.deleted_at.is_(None))
        .order_by(m.Mapping.id)
    ).all()


def get_sensor(session: Session, *, cell: str, channel: str, for_update: bool = False
               ) -> m.Sensor | None:
    stmt = select(m.Sensor).where(m.Sensor.cell == cell, m.Sensor.channel == channel)
    if for_update:
        stmt = stmt.with_for_update()
    return session.scalars(stmt).one_or_none()


def list_sensors(session: Session, *, cell: str) -> Sequence[m.Sensor]:
    return session.scalars(
        select(m.Sensor).where(m.Sensor.cell == cell).order_by(m.Sensor.channel)
    ).all()


def sensor_offsets(session: Session, *, cell: str) -> dict[str, float]:
    """{channel: applied offset} of the cell's tracked sensors."""
    rows = session.execute(select(m.Sensor.channel, m.Sensor.offset)
                           .where(m.Sensor.cell == cell)).all()
    return {r[0]: float(r[1]) for r in rows}


def sensor_history(session: Session, *, sensor_id: int, limit: int
                   ) -> Sequence[m.SensorUpdate]:
    """The sensor's updates, newest first."""
    return session.scalars(
        select(m.SensorUpdate).where(m.SensorUpdate.sensor_id == sensor_id)
        .order_by(m.SensorUpdate.id.desc()).limit(limit)
    ).all()


def sensor_updates_of_kind(session: Session, *, sensor_id: int, kinds: Sequence[str]
                           ) -> Sequence[m.SensorUpdate]:
    return session.scalars(
        select(m.SensorUpdate).where(m.SensorUpdate.sensor_id == sensor_id,
                                     m.SensorUpdate.kind.in_(kinds))
        .order_by(m.SensorUpdate.id.desc())
    ).all()


def newest_references(session: Session, *, mapping_id: int, limit: int = 50
                      ) -> Sequence[m.Reference]:
    return session.scalars(
        select(m.Reference).where(m.Reference.mapping_id == mapping_id)
        .order_by(m.Reference.id.desc()).limit(limit)
    ).all()


def active_attempt_tuples_since(session: Session, *, mapping_id: int, since: datetime
                                ) -> Sequence[m.CalibrationTuple]:
    """Active tuples of attempts (Case 1) learned after ``since``, by id."""
    return session.scalars(
        select(m.CalibrationTuple).where(
            m.CalibrationTuple.mapping_id == mapping_id, m.CalibrationTuple.active.is_(True),
            m.CalibrationTuple.attempt_id.is_not(None), m.CalibrationTuple.created_at > since)
        .order_by(m.CalibrationTuple.id)
    ).all()


def last_inlier_reading(session: Session, *, sensor_id: int, before_id: int
                        ) -> m.SensorUpdate | None:
    """The sensor's newest reference reading before update ``before_id`` that was no outlier."""
    return session.scalars(
        select(m.SensorUpdate).where(m.SensorUpdate.sensor_id == sensor_id,
                                     m.SensorUpdate.kind == "reading",
                                     m.SensorUpdate.outlier.is_(False),
                                     m.SensorUpdate.id < before_id)
        .order_by(m.SensorUpdate.id.desc()).limit(1)
    ).first()
