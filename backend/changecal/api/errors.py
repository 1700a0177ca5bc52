"""Every error as a JSON body that says what was wrong and names the field:
``{"detail": "...", "errors": [{"field": "noise_band", "message": "..."}]}``."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Mount

from changecal.errors import ChangeCalError, TooManyRequests, Unavailable
from changecal.method import ExpressionError

log = logging.getLogger("changecal")


def _field(loc: tuple | list) -> str:
    parts = [str(p) for p in loc]
    if parts and parts[0] == "body":
        parts = parts[1:]
    return ".".join(parts) or "body"


def _json_error(err: dict, doc: object) -> str:
    """FastAPI's ``json_invalid`` error (``loc`` ``["body", <character offset>]``) in words: what
    is wrong, at which line and column, and a little of the text there."""
    loc = err.get("loc", ())
    pos = loc[1] if len(loc) > 1 and isinstance(loc[1], int) else None
    why = str((err.get("ctx") or {}).get("error") or "invalid JSON")
    if pos is None:
        return f"not valid JSON: {why}"
    text = doc.decode("utf-8", "replace") if isinstance(doc, bytes) else doc
    where = f"character {pos + 1}"
    near = ""
    if isinstance(text, str) and 0 <= pos <= len(text):
        line = text.count("\n", 0, pos) + 1
        column = pos - (text.rfind("\n", 0, pos) + 1) + 1
        where = f"line {line}, column {column} (character {pos + 1})"
        shown = text[max(0, pos - 20):pos + 20]
        near = f" near {shown!r}" if shown.strip() else " (at the end of the body)"
    return f"not valid JSON: {why} at {where}{near}"


def _body(detail: str, errors: list[dict[str, str]]) -> dict:
    return {"detail": detail, "errors": errors}


# The methods an ``Allow`` header may list (RFC 9110 section 9; CONNECT and TRACE are never served).
_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def allowed_methods(request: Request) -> list[str]:
    """Every method some route serves at this request's path. Starlette's 405 names only the
    methods of the first route whose path matches (``PUT /mappings`` said ``Allow: POST``, not
    ``GET, POST``); this asks every route, with a fresh scope per method so that the request's
    own scope is left alone. Mounts (the browser app's static files) are left out: they match
    any method at any path below them."""
    allowed = []
    for method in _METHODS:
        probe = {"type": "http", "method": method, "path": request.scope["path"],
                 "root_path": request.scope.get("root_path", ""), "headers": [],
                 "query_string": b""}
        for route in request.app.router.routes:
            if isinstance(route, Mount):
                continue
            try:
                match, _ = route.matches(dict(probe))
            except Exception:  # a route that cannot judge a bare scope serves nothing here
                continue
            if match is Match.FULL:
                allowed.append(method)
                break
    return allowed


def error_response(exc: ChangeCalError) -> JSONResponse:
    """The answer to a domain error; also what the guards in front of the app send."""
    errors = [{"field": f, "message": msg} for f, msg in exc.errors]
    headers = {"Retry-After": "1"} if isinstance(exc, Unavailable) else None
    if isinstance(exc, TooManyRequests):
        headers = {"Retry-After": "5"}
    if exc.status_code == 401:
        headers = {"WWW-Authenticate": "Bearer"}
    return JSONResponse({**_body(exc.message, errors), **exc.extra},
                        status_code=exc.status_code, headers=headers)


def install(app: FastAPI) -> None:
    @app.exception_handler(ChangeCalError)
    async def _domain(_request: Request, exc: ChangeCalError) -> JSONResponse:
        return error_response(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(_request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = []
        for err in exc.errors():
            if err.get("type") == "json_invalid":
                errors.append({"field": "body", "message": _json_error(err, exc.body)})
                continue
            msg = str(err.get("msg", "invalid"))
            msg = msg.removeprefix("Value error, ")
            item: dict = {"field": _field(err.get("loc", ())), "message": msg}
            cause = (err.get("ctx") or {}).get("error")
            if isinstance(cause, ExpressionError):  # where in the signal, for a caret
                item.update(column=cause.column, length=cause.length)
            errors.append(item)
        summary = "; ".join(f"{e['field']}: {e['message']}" for e in errors[:5])
        return JSONResponse(_body(f"invalid request: {summary}", errors), status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400 and "parsing the body" in str(exc.detail):
            message = "the body is not valid JSON"
            return JSONResponse(_body(message, [{"field": "body", "message": message}]),
                                status_code=422)
        headers = dict(getattr(exc, "headers", None) or {})
        methods: list[str] = []
        if exc.status_code in (404, 405):
            methods = allowed_methods(request)
        # With the browser app mounted at "/", the mount matches an API path for any method and
        # answers 404 (``GET /api/v1/attempts/1/check``): the path is ours, the method is not.
        if exc.status_code == 405 or (exc.status_code == 404 and methods
                                      and request.method not in methods):
            # RFC 9110 15.5.6: a 405 lists the methods the resource supports, all of them.
            methods = methods or [m.strip() for m in headers.get("Allow", "").split(",")
                                  if m.strip()]
            headers["Allow"] = ", ".join(methods)
            message = (f"method {request.method} is not allowed on {request.url.path}; allowed: "
                       f"{headers['Allow'] or 'none'}")
            return JSONResponse(_body(message, [{"field": "method", "message": message}]),
                                status_code=405, headers=headers)
        return JSONResponse(_body(str(exc.detail), []), status_code=exc.status_code,
                            headers=headers or None)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error on %s %s", request.method, request.url.path)
        return JSONResponse(_body("internal error: the service logged it", []), status_code=500)
