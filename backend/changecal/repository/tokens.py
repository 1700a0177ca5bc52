"""API tokens: by hash, listed, the active ones' names and count."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from changecal import models as m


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
