"""A cell's tracked sensors: one by cell and channel, a cell's list, their applied offsets,
and their updates."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy import select
from sqlalchemy.orm import Session

from changecal import models as m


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
