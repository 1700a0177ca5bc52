"""Drift episodes: the open one(s), one by id, a mapping's list, and the down-weighting in
force at a time."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from changecal import models as m
from changecal.errors import NotFound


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
