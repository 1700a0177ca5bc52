"""Tuples: the active ones as points or columns (with their fit weights), as of a time,
before or since a tuple, one by id, a filtered list, and the epoch of the cached arrays."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import Double, case, func, literal, select, update
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value

from changecal import models as m
from changecal.errors import NotFound
from changecal.method import SOURCE_WEIGHTS


def active_tuple_points(session: Session, *, mapping_id: int) -> list[tuple[float, float]]:
    """(x, s) of every active tuple of a mapping."""
    return [(x, s) for x, s in session.execute(
        select(m.CalibrationTuple.x, m.CalibrationTuple.s).where(
            m.CalibrationTuple.mapping_id == mapping_id, m.CalibrationTuple.active.is_(True)))]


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
    epoch = session.execute(update(m.Mapping).where(m.Mapping.id == mapping.id)
                            .values(tuples_epoch=m.Mapping.tuples_epoch + 1)
                            .returning(m.Mapping.tuples_epoch)
                            .execution_options(synchronize_session=False)).scalar_one()
    set_committed_value(mapping, "tuples_epoch", epoch)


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


def active_attempt_tuples_since(session: Session, *, mapping_id: int, since: datetime
                                ) -> Sequence[m.CalibrationTuple]:
    """Active tuples of attempts (Case 1) learned after ``since``, by id."""
    return session.scalars(
        select(m.CalibrationTuple).where(
            m.CalibrationTuple.mapping_id == mapping_id, m.CalibrationTuple.active.is_(True),
            m.CalibrationTuple.attempt_id.is_not(None), m.CalibrationTuple.created_at > since)
        .order_by(m.CalibrationTuple.id)
    ).all()
