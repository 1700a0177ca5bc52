"""Every failure of a ChangeCal call: :class:`ChangeCalError` and its kinds by HTTP status,
and the error built from an answer."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import httpx


@dataclass(frozen=True)
class FieldError:
    """One entry of an error's ``errors`` list: which field, and what is wrong with it."""

    field: str
    message: str


class ChangeCalError(Exception):
    """Any failure of a ChangeCal call.

    ``status`` is the HTTP status (None when no answer came, or the SDK itself refused),
    ``detail`` the service's sentence, ``errors`` the per-field :class:`FieldError` list.
    """

    def __init__(self, detail: str, *, status: int | None = None,
                 errors: Iterable[FieldError] = (), method: str | None = None,
                 url: str | None = None) -> None:
        self.detail = detail
        self.status = status
        self.errors: tuple[FieldError, ...] = tuple(errors)
        self.method = method
        self.url = url
        super().__init__(self._text())

    def _text(self) -> str:
        head = f"{self.status} " if self.status is not None else ""
        where = f" ({self.method} {self.url})" if self.method and self.url else ""
        return f"{head}{self.detail}{where}"

    @property
    def fields(self) -> tuple[str, ...]:
        """The names of the fields the service objected to, e.g. ``("noise_band",)``."""
        return tuple(e.field for e in self.errors)

    def message_for(self, field_name: str) -> str | None:
        """The message for one field, or None."""
        return next((e.message for e in self.errors if e.field == field_name), None)


class NotFoundError(ChangeCalError):
    """404: no mapping, attempt, loop or tuple with that id (or name)."""


class GoneError(NotFoundError):
    """410: the mapping was deleted (``deleted_at``, ISO 8601, says when); a
    :class:`NotFoundError` too, so code that handles a missing mapping handles this."""

    deleted_at: str | None = None


class ConflictError(ChangeCalError):
    """409: the step does not fit the current state (e.g. a check for a finished attempt)."""


class ValidationError(ChangeCalError):
    """422: invalid input; ``errors`` names each field."""


class AuthError(ChangeCalError):
    """401 (no or unknown token) or 403 (the token's role does not allow this)."""


class UnavailableError(ChangeCalError):
    """503 (or 502/504) after every retry: the database or the service is unavailable."""


class ConnectionFailed(ChangeCalError):
    """No answer after every retry: the service could not be reached, or did not answer."""


class WaitTimeout(ChangeCalError, TimeoutError):
    """:meth:`Attempt.wait` ran out of time while a person had not answered yet."""


_BY_STATUS: dict[int, type[ChangeCalError]] = {
    401: AuthError, 403: AuthError, 404: NotFoundError, 409: ConflictError, 410: GoneError,
    422: ValidationError, 502: UnavailableError, 503: UnavailableError, 504: UnavailableError,
}


def _error_from(response: httpx.Response) -> ChangeCalError:
    detail = f"HTTP {response.status_code}"
    errors: list[FieldError] = []
    try:
        body = response.json()
    except ValueError:
        body = None
    if isinstance(body, dict):
        raw = body.get("detail")
        if isinstance(raw, str):
            detail = raw
        elif raw is not None:
            detail = str(raw)
        for item in body.get("errors") or ():
            if isinstance(item, dict):
                errors.append(FieldError(str(item.get("field", "")), str(item.get("message", ""))))
    elif response.text:
        detail = response.text[:500]
    cls = _BY_STATUS.get(response.status_code, ChangeCalError)
    exc = cls(detail, status=response.status_code, errors=errors,
              method=response.request.method, url=str(response.request.url))
    if isinstance(exc, GoneError) and isinstance(body, dict):
        exc.deleted_at = body.get("deleted_at")
    return exc
