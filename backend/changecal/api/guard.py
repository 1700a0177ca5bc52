"""The guards in front of the app, as pure ASGI middleware (BaseHTTPMiddleware would buffer the
event stream): what a request must be before any route looks at it.

- ``HostCheck`` (outermost): the ``Host`` header must name a host the service answers to
  (``Settings.allowed_host_names``: the loopback names and the bind host by default), else 400.
  A page on a name its owner controls that resolves to 127.0.0.1 (DNS rebinding) is same-origin
  to the browser, and would otherwise reach every route of an open service.
- ``RequestGuard`` (inside the CORS middleware, so that refusals of allowed origins carry CORS
  headers):
  1. a write (any method but GET, HEAD, OPTIONS) from another site is a 403, in every mode: a
     ``Sec-Fetch-Site`` of ``cross-site`` or ``same-site``, or an ``Origin`` that is neither the
     request's own nor one of ``cors_origins``. Requests without those headers (controllers,
     curl, the SDK) are not a browser's and pass; a browser sends both with every write.
  2. a write to the API is authenticated (``deps.authenticate``, the routes' own check) before
     its body is read: a missing, unknown or revoked token is a 401 without a byte of the body
     read. The caller is left in ``scope["state"]`` for ``deps.get_principal``.
  3. a body above ``max_body_bytes`` is a 413: by ``Content-Length`` before the app runs, and
     while it streams (chunked), cut off once the cap is passed.

Every refusal is a JSON error like the routes' (``errors.error_response``); one of a request
with a body closes the connection, so that the unread body is not read after all.

- ``SecurityHeaders`` (the outermost of these, so that the refusals above carry them too) adds
  to every answer ``X-Content-Type-Options: nosniff``, ``Referrer-Policy: same-origin`` and a
  Content-Security-Policy with ``frame-ancestors 'none'``: for the API (``/api/``,
  ``/openapi.json``) nothing may load or run (it is data, never a page); the browser app may run
  and style with its own files only (no inline script or style, no eval); a page the service
  writes itself (``/docs``, the placeholder at ``/``) may run exactly its own inline scripts and
  styles, each allowed by its SHA-256. ``same-origin``, not ``no-referrer``: no address of the
  service reaches another site either way, and under ``no-referrer`` a browser sends
  ``Origin: null`` with a form post of the service's own page, which the cross-site check
  refuses. It only adds headers to ``http.response.start``: the event stream streams on.
"""

from __future__ import annotations

import base64
import hashlib
import re
from collections.abc import Awaitable, Callable, Iterable, Mapping, MutableMapping
from typing import Any

from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers
from starlette.requests import HTTPConnection

from changecal.api.deps import PRINCIPAL_STATE, authenticate, bearer
from changecal.api.errors import error_response
from changecal.config import Settings, host_name
from changecal.errors import BadRequest, ChangeCalError, Forbidden, PayloadTooLarge

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
API_PREFIX = "/api/"
DEFAULT_PORTS = {"http": "80", "https": "443", "ws": "80", "wss": "443"}


def split_host(value: str) -> tuple[str, str] | None:
    """``Host`` → (name as ``config.host_name`` spells it, port or ""); None when malformed."""
    value = value.strip()
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            return None
        name, rest = value[:end + 1], value[end + 1:]
        if rest and not rest.startswith(":"):
            return None
        port = rest[1:]
    else:
        name, _, port = value.partition(":")
        if not name:
            return None
    if port and not port.isdigit():
        return None
    if any(c.isspace() or c in "/@?#\\" for c in name):
        return None
    return host_name(name), port


def origin_of(scheme: str, host: str) -> str | None:
    """``scheme://host[:port]`` in one spelling: lower case, without the scheme's default port."""
    parts = split_host(host)
    if parts is None:
        return None
    name, port = parts
    if port == DEFAULT_PORTS.get(scheme):
        port = ""
    return f"{scheme}://{name}" + (f":{port}" if port else "")


def normal_origin(origin: str) -> str | None:
    scheme, sep, rest = origin.strip().lower().rstrip("/").partition("://")
    if not sep or not scheme or "/" in rest:
        return None
    return origin_of(scheme, rest)


def _has_body(headers: Headers) -> bool:
    length = headers.get("content-length", "").strip()
    return "transfer-encoding" in headers or (length.isdigit() and int(length) > 0)


async def _refuse(exc: ChangeCalError, scope: Scope, receive: Receive, send: Send) -> None:
    """Answer ``exc``. A refused request's body is not read: the connection is closed after the
    answer (``Connection: close``), or uvicorn would read and discard all of it to reach the
    next request on the connection."""
    response = error_response(exc)
    if _has_body(Headers(scope=scope)):
        response.headers["Connection"] = "close"
    await response(scope, receive, send)


class HostCheck:
    """400 for a request whose ``Host`` is not an allowed host name (None: any is)."""

    def __init__(self, app: ASGIApp, allowed: frozenset[str] | None) -> None:
        self.app = app
        self.allowed = allowed

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or self.allowed is None:
            await self.app(scope, receive, send)
            return
        host = Headers(scope=scope).get("host")
        parts = split_host(host) if host is not None else None
        if parts is None or parts[0] not in self.allowed:
            shown = "missing" if host is None else repr(host[:100])
            message = (f"the Host header is {shown}: this service answers to "
                       f"{', '.join(sorted(self.allowed))} only (setting allowed_hosts)")
            await _refuse(BadRequest(message, field="Host"), scope, receive, send)
            return
        await self.app(scope, receive, send)


class RequestGuard:
    """Cross-site writes (403), writes without valid credentials (401) and bodies over the cap
    (413), all before the body is read; see the module."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings
        self.max_body = settings.max_body_bytes
        self.any_origin = "*" in settings.cors_origins
        self.cors_origins = {o for o in map(normal_origin, settings.cors_origins) if o}

    def cross_site(self, scope: Scope, headers: Headers) -> ChangeCalError | None:
        origin = headers.get("origin")
        if origin is not None and (self.any_origin or normal_origin(origin) in self.cors_origins):
            return None  # an origin the settings let in (cors_origins)
        site = headers.get("sec-fetch-site", "").strip().lower()
        if site in ("cross-site", "same-site"):
            return Forbidden(f"a write from another site is refused (Sec-Fetch-Site: {site}): "
                             "only the service's own pages and origins listed in cors_origins "
                             "may change anything from a browser", field="Sec-Fetch-Site")
        if origin is not None:
            own = origin_of(scope.get("scheme", "http"), headers.get("host", ""))
            if own is None or normal_origin(origin) != own:
                return Forbidden(f"a write from another origin is refused (Origin: {origin[:100]}, "
                                 f"this service is {own}): only the service's own pages and "
                                 "origins listed in cors_origins may change anything from a "
                                 "browser", field="Origin")
        return None

    def too_large(self) -> PayloadTooLarge:
        return PayloadTooLarge(f"the body is larger than {self.max_body} bytes, the most this "
                               "service accepts (setting max_body_bytes)", field="body")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        write = scope["method"] not in SAFE_METHODS
        if write and (refusal := self.cross_site(scope, headers)) is not None:
            await _refuse(refusal, scope, receive, send)
            return
        if write and scope["path"].startswith(API_PREFIX):
            try:
                credentials = await bearer(HTTPConnection(scope))  # as the routes read it
                principal = await run_in_threadpool(
                    authenticate, scope["app"].state.service, self.settings, credentials, headers)
            except ChangeCalError as exc:
                await _refuse(exc, scope, receive, send)
                return
            scope.setdefault("state", {})[PRINCIPAL_STATE] = principal
        if self.max_body:
            length = headers.get("content-length", "").strip()
            if length.isdigit() and int(length) > self.max_body:
                await _refuse(self.too_large(), scope, receive, send)
                return
            receive, send = self._capped(scope, receive, send)
        await self.app(scope, receive, send)

    def _capped(self, scope: Scope, receive: Receive, send: Send) -> tuple[Receive, Send]:
        """``receive`` that counts the body and, once it passes the cap, answers 413 (unless the
        app has begun its answer) and tells the app the client is gone; ``send`` that drops
        what the app answers after that."""
        received = 0
        refused = False
        started = False

        async def capped_send(message: Message) -> None:
            nonlocal started
            if refused:
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        async def capped_receive() -> Message:
            nonlocal received, refused
            if refused:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body:
                    if not started:
                        await _refuse(self.too_large(), scope, _nothing, send)
                    refused = True
                    return {"type": "http.disconnect"}
            return message

        return capped_receive, capped_send


async def _nothing() -> Message:
    return {"type": "http.disconnect"}


# ------------------------------------------------------------------ security headers

#: The API's answers are data, never a page: nothing may load, run or frame them.
DATA_POLICY = "default-src 'none'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
DATA_PATHS = ("/openapi.json",)


def page_policy(scripts: Iterable[str] = (), styles: Iterable[str] = (),
                connect: Iterable[str] = ()) -> str:
    """A page's Content-Security-Policy: its own files, plus the given inline scripts and styles
    (by their SHA-256) and the given ``connect-src`` sources; images also as ``data:`` (the
    app's icon, Swagger UI's CSS icons); no plugins, no ``<base>``, no framing."""
    def sources(extra: Iterable[str]) -> str:
        return " ".join(["'self'", *extra])

    return "; ".join([
        "default-src 'self'",
        f"script-src {sources(map(sha256_source, scripts))}",
        f"style-src {sources(map(sha256_source, styles))}",
        "img-src 'self' data:",
        f"connect-src {sources(connect)}",
        "object-src 'none'",
        "base-uri 'none'",
        "form-action 'self'",
        "frame-ancestors 'none'",
    ])


def sha256_source(text: str) -> str:
    """The CSP source that allows exactly the inline element whose text is ``text``."""
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode()).digest()).decode() + "'"


def inline_elements(tag: str, html: str) -> list[str]:
    """The text of every inline ``<script>`` or ``<style>`` of ``html`` (a script with ``src`` is
    not inline)."""
    return [m.group(2) for m in re.finditer(rf"<{tag}(\s[^>]*)?>(.*?)</{tag}\s*>", html,
                                            re.S | re.I)
            if not re.search(r"\ssrc\s*=", m.group(1) or "", re.I)]


def own_page_policy(html: str) -> str:
    """The policy of a page the service writes itself: exactly its inline scripts and styles."""
    return page_policy(scripts=inline_elements("script", html),
                       styles=inline_elements("style", html))


#: The built browser app: its own files only. It probes the simulated cell's 3D view, whose
#: address is a run-time setting (any host and port, config.ts), so it may connect to any
#: http(s) origin; only its own scripts can run to use that (script-src 'self', no eval).
APP_POLICY = page_policy(connect=("http:", "https:"))


class SecurityHeaders:
    """``nosniff``, ``Referrer-Policy: same-origin`` and a Content-Security-Policy on every
    answer (see the module); ``pages`` maps the path of a page the service writes itself to its
    HTML, whose inline scripts and styles are then allowed by hash. A header the app set is
    kept."""

    def __init__(self, app: ASGIApp, pages: Mapping[str, str] | None = None) -> None:
        self.app = app
        self.pages = {path: own_page_policy(html) for path, html in (pages or {}).items()}

    def policy(self, path: str) -> str:
        if path in self.pages:
            return self.pages[path]
        if path.startswith(API_PREFIX) or path in DATA_PATHS:
            return DATA_POLICY
        return APP_POLICY

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        extra = [(b"content-security-policy", self.policy(scope["path"]).encode()),
                 (b"x-content-type-options", b"nosniff"),
                 (b"referrer-policy", b"same-origin")]

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {bytes(name).lower() for name, _ in headers}
                headers += [h for h in extra if h[0] not in present]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)
