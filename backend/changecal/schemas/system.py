"""The service itself: roles and tokens, who am I, service info, and the error body."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum

from pydantic import BaseModel, Field

from changecal.schemas.common import Name, Strict_


class Role(StrEnum):
    viewer = "viewer"
    controller = "controller"
    operator = "operator"
    admin = "admin"

    @property
    def rank(self) -> int:
        return list(Role).index(self)


class TokenCreate(Strict_):
    name: Name
    role: Role


class TokenPublic(BaseModel):
    id: int
    name: str
    role: Role
    created_at: datetime
    revoked_at: datetime | None


class TokenCreated(TokenPublic):
    token: str = Field(description="Shown once; only its hash is stored.")


class WhoAmI(BaseModel):
    actor: str
    role: Role
    tokens_required: bool


class ServiceInfo(BaseModel):
    version: str
    tokens_required: bool
    database: str
    view_url: str | None = Field(description="The simulated cell's 3D view, when it runs.")


class ErrorItem(BaseModel):
    field: str
    message: str
    column: int | None = Field(default=None, description="A signal expression's problem: "
                               "where, counted from 1 (absent for other errors).")
    length: int | None = Field(default=None, description="With column: how many characters "
                               "the problem spans.")


class ErrorBody(BaseModel):
    detail: str
    errors: list[ErrorItem] = []
