"""API tokens: created (the plain token shown once, only its SHA-256 stored), listed, revoked,
and the token of a request authenticated.
"""

from __future__ import annotations

import hashlib
import secrets
from datetime import datetime

from sqlalchemy.orm import Session

from changecal import models as m
from changecal import names
from changecal import repository as repo
from changecal import schemas as sc
from changecal.errors import Conflict, NotFound
from changecal.service.uow import UnitOfWork


class Tokens:
    """API tokens."""

    def __init__(self, uow: UnitOfWork) -> None:
        self.uow = uow

    def create_token(self, body: sc.TokenCreate, *, actor: str) -> sc.TokenCreated:
        plain = "cc_" + secrets.token_urlsafe(32)

        def work(session: Session, now: datetime) -> sc.TokenCreated:
            other = names.lookalike(body.name, repo.active_token_names(session))
            if other is not None:
                raise Conflict(f"name '{body.name}' looks like the name of the active token "
                               f"'{other}' (names that differ only in case, width, invisible "
                               "characters or spacing are taken for one another): name it "
                               f"'{other}' exactly, or distinctly", field="name")
            row = m.ApiToken(name=body.name, role=body.role, token_hash=hash_token(plain),
                             created_at=now)
            session.add(row)
            session.flush()
            self.uow.event(session, at=now, actor=actor, kind="token.created", mapping_id=None,
                           subject="token", subject_id=row.id, name=row.name, role=row.role)
            return sc.TokenCreated(id=row.id, name=row.name, role=row.role,
                                   created_at=row.created_at, revoked_at=None, token=plain)

        return self.uow.write(actor=actor, idem=None, out=sc.TokenCreated, work=work)

    def list_tokens(self, *, limit: int | None = None, offset: int = 0) -> list[sc.TokenPublic]:
        return self.uow.read(lambda s: [sc.TokenPublic.model_validate(t, from_attributes=True)
                                        for t in repo.list_tokens(s, limit=limit, offset=offset)])

    def revoke_token(self, token_id: int, *, actor: str) -> sc.TokenPublic:
        def work(session: Session, now: datetime) -> sc.TokenPublic:
            row = session.get(m.ApiToken, token_id)
            if row is None:
                raise NotFound(f"token {token_id} does not exist", field="token_id")
            if row.revoked_at is None:
                row.revoked_at = now
                self.uow.event(session, at=now, actor=actor, kind="token.revoked", mapping_id=None,
                               subject="token", subject_id=row.id, name=row.name)
            return sc.TokenPublic.model_validate(row, from_attributes=True)

        return self.uow.write(actor=actor, idem=None, out=sc.TokenPublic, work=work)

    def authenticate(self, token: str) -> m.ApiToken | None:
        def work(session: Session) -> m.ApiToken | None:
            row = repo.find_token(session, token_hash=hash_token(token))
            return row if row is not None and row.revoked_at is None else None

        return self.uow.read(work)

    def active_token_count(self) -> int:
        return self.uow.read(lambda s: repo.count_active_tokens(s))


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()
