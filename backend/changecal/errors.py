"""Domain errors raised by the service; the API turns each into one HTTP status."""

from __future__ import annotations


class ChangeCalError(Exception):
    status_code = 400

    def __init__(self, message: str, *, field: str | None = None,
                 errors: list[tuple[str, str]] | None = None,
                 extra: dict[str, object] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
        # (field, message) pairs; one error names its own field
        self.errors = errors if errors is not None else ([(field, message)] if field else [])
        # more members of the JSON body beside detail and errors (a 410's deleted_at, …)
        self.extra = extra or {}


class BadRequest(ChangeCalError):
    """A request the service will not look at (a ``Host`` it does not answer to, …)."""

    status_code = 400


class NotFound(ChangeCalError):
    status_code = 404


class Gone(ChangeCalError):
    """The thing existed and was deleted (a mapping): the body says when (``deleted_at``)."""

    status_code = 410


class Conflict(ChangeCalError):
    """The step does not fit the current state (a reading for a finished loop, …)."""

    status_code = 409


class Invalid(ChangeCalError):
    """Input that is well-formed but wrong; ``field`` names it."""

    status_code = 422


class Forbidden(ChangeCalError):
    status_code = 403


class Unauthorized(ChangeCalError):
    status_code = 401


class PayloadTooLarge(ChangeCalError):
    status_code = 413


class TooManyRequests(ChangeCalError):
    """A cap on open resources (event streams) is reached; retry after one closes."""

    status_code = 429


class Unavailable(ChangeCalError):
    """The database cannot be reached or is locked; retry after a moment."""

    status_code = 503
