"""How uvicorn serves the app: a deadline for each request's head, a connection cap, a short
keep-alive. ``changecal serve`` (and the tests' live servers) take their options from here."""

from __future__ import annotations

import asyncio
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from changecal.config import Settings

try:  # uvicorn's faster parser, when installed (uvicorn[standard]); h11 otherwise
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as _Base
except ImportError:  # pragma: no cover - depends on the environment
    _Base = H11Protocol  # type: ignore[assignment,misc]

KEEP_ALIVE_SECONDS = 5


class HeadDeadlineProtocol(_Base):  # type: ignore[misc,valid-type]
    """uvicorn's HTTP protocol that closes a connection which has not sent a whole request line
    and headers within ``head_timeout`` seconds of connecting or of its last response. Without
    it a client trickling a byte a second holds a connection for as long as it likes (uvicorn's
    keep-alive timer stops at the first byte). Heads received and responses completed are
    counted, so a pipelined request whose head is in is never cut off."""

    head_timeout = 10.0
    _head_timer: asyncio.TimerHandle | None = None
    _heads = 0
    _responses = 0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_head_deadline()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm_head_deadline()
        super().connection_lost(exc)

    def on_headers_complete(self) -> None:  # httptools' callback: a request's head is in
        self._heads += 1
        self._disarm_head_deadline()
        super().on_headers_complete()

    if _Base is H11Protocol:  # pragma: no cover - httptools is installed here
        def handle_events(self) -> None:  # h11 has no callback: the head is in once it leaves IDLE
            super().handle_events()
            if self.conn.their_state is not h11.IDLE and self._heads == self._responses:
                self._heads += 1
                self._disarm_head_deadline()

    def on_response_complete(self) -> None:
        self._responses += 1
        super().on_response_complete()
        if not self.transport.is_closing() and self._heads == self._responses:
            self._arm_head_deadline()    # the next request's head has a deadline too

    def _arm_head_deadline(self) -> None:
        self._disarm_head_deadline()
        self._head_timer = self.loop.call_later(self.head_timeout, self._head_too_slow)

    def _disarm_head_deadline(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_too_slow(self) -> None:
        self._head_timer = None
        if self._heads == self._responses and not self.transport.is_closing():
            self.transport.close()


def uvicorn_options(settings: Settings) -> dict[str, Any]:
    """The options of ``uvicorn.run`` / ``uvicorn.Config`` besides the app, host and port."""
    protocol = type("ChangeCalHTTPProtocol", (HeadDeadlineProtocol,),
                    {"head_timeout": settings.header_timeout_seconds})
    return {"http": protocol, "limit_concurrency": settings.max_connections,
            "timeout_keep_alive": KEEP_ALIVE_SECONDS}
