"""Wake-ups for the server-sent event stream.

The event log in the database is the source of every streamed event, so a stream sees the
writes of every service process on the same database (it polls). Writes made by this process
also wake its streams at once through the ``Notifier``, so locally nothing waits for a poll.
One ``EventHub`` per event loop polls for all of its streams.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import anyio

log = logging.getLogger("changecal")


class Notifier:
    """Lets synchronous writers (in worker threads) wake asynchronous stream readers."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._waiters: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()

    def subscribe(self) -> tuple[asyncio.AbstractEventLoop, asyncio.Event]:
        entry = (asyncio.get_running_loop(), asyncio.Event())
        with self._lock:
            self._waiters.add(entry)
        return entry

    def unsubscribe(self, entry: tuple[asyncio.AbstractEventLoop, asyncio.Event]) -> None:
        with self._lock:
            self._waiters.discard(entry)

    def notify(self) -> None:
        with self._lock:
            waiters = list(self._waiters)
        for loop, event in waiters:
            try:
                loop.call_soon_threadsafe(event.set)
            except RuntimeError:  # the loop has closed
                self.unsubscribe((loop, event))

    @property
    def subscribers(self) -> int:
        return len(self._waiters)


class TooManyStreams(Exception):
    """Opening one more stream would pass a cap (``scope`` says which: credential or total)."""

    def __init__(self, scope: str, cap: int) -> None:
        super().__init__(scope)
        self.scope, self.cap = scope, cap


@dataclass(eq=False)
class Subscription:
    """One open event stream: what it wants, and the queue the hub fills for it.

    ``upto`` is the hub's cursor when the stream joined: the hub delivers every event after it,
    the stream reads what came before from the database itself. ``ended`` is set (with a reason)
    when the hub ends the stream: its token was revoked, or it fell too far behind."""

    credential: str
    token_id: int | None
    mapping_id: int | None
    admin: bool
    queue: asyncio.Queue[Any]
    upto: int = 0
    ended: str | None = None

    def wants(self, event: Any) -> bool:
        if self.mapping_id is not None and event.mapping_id != self.mapping_id:
            return False
        return self.admin or event.subject != "token"


class EventHub:
    """One poller for every event stream of one event loop, instead of one per stream.

    It reads the event log after its cursor (when a write of this process notifies, else every
    ``poll_seconds``, so writes of other processes arrive too) and hands each event to the
    queues of the streams that want it. A ``token.revoked`` event ends that token's streams at
    once. Streams are capped per credential and in total; a stream whose queue is full (a
    client that stopped reading) is ended, and it resumes with ``Last-Event-ID``.

    ``fetch(after_id, limit)`` and ``last_id()`` are blocking reads (run in a worker thread).
    """

    def __init__(self, *, fetch: Callable[[int, int], list[Any]], last_id: Callable[[], int],
                 notifier: Notifier, poll_seconds: float, per_credential: int, total: int,
                 queue_size: int = 10_000, batch: int = 500) -> None:
        self._fetch, self._last_id, self._notifier = fetch, last_id, notifier
        self.poll_seconds = poll_seconds
        self.per_credential, self.total = per_credential, total
        self.queue_size, self.batch = queue_size, batch
        self._subs: set[Subscription] = set()
        self._cursor: int | None = None
        self._wanted = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self.polls = 0  # database reads of the event log, for tests and benchmarks

    @property
    def streams(self) -> int:
        return len(self._subs)

    def count(self, credential: str) -> int:
        return sum(1 for s in self._subs if s.credential == credential)

    def check_room(self, credential: str) -> None:
        """Raise ``TooManyStreams`` when one more stream of this credential passes a cap."""
        if len(self._subs) >= self.total:
            raise TooManyStreams("total", self.total)
        if self.count(credential) >= self.per_credential:
            raise TooManyStreams("credential", self.per_credential)

    async def join(self, *, credential: str, token_id: int | None, mapping_id: int | None,
                   admin: bool) -> Subscription:
        self.check_room(credential)
        if self._cursor is None:
            last = await anyio.to_thread.run_sync(self._last_id)
            if self._cursor is None:
                self._cursor = last
        self.check_room(credential)  # others may have joined while the cursor was read
        sub = Subscription(credential=credential, token_id=token_id, mapping_id=mapping_id,
                           admin=admin, queue=asyncio.Queue(self.queue_size), upto=self._cursor)
        self._subs.add(sub)
        self._wanted.set()
        if self._task is None or self._task.done():
            self._task = asyncio.get_running_loop().create_task(self._run())
        return sub

    def leave(self, sub: Subscription) -> None:
        self._subs.discard(sub)

    def _end(self, sub: Subscription, reason: str) -> None:
        sub.ended = reason
        self._subs.discard(sub)
        while True:  # make room for the wake-up even in a full queue
            try:
                sub.queue.put_nowait(None)
                return
            except asyncio.QueueFull:
                sub.queue.get_nowait()

    def _deliver(self, events: list[Any]) -> None:
        for ev in events:
            self._cursor = ev.id
            if ev.kind == "token.revoked":
                for sub in [s for s in self._subs if s.token_id == ev.subject_id]:
                    self._end(sub, "the stream's API token was revoked")
            for sub in list(self._subs):
                if not sub.wants(ev):
                    continue
                try:
                    sub.queue.put_nowait(ev)
                except asyncio.QueueFull:
                    self._end(sub, f"the client fell {self.queue_size} events behind")

    async def _run(self) -> None:
        entry = self._notifier.subscribe()
        _, wake = entry
        try:
            while True:
                if not self._subs:
                    # nobody listens: no polling; a new stream reads the cursor afresh
                    self._cursor = None
                    self._wanted.clear()
                    await self._wanted.wait()
                    continue
                cursor = self._cursor or 0
                self.polls += 1
                try:
                    events = await anyio.to_thread.run_sync(self._fetch, cursor, self.batch)
                except Exception:  # the database is away: the streams wait (heartbeats go on)
                    log.warning("the event stream could not read the event log; retrying",
                                exc_info=True)
                    await asyncio.sleep(self.poll_seconds)
                    continue
                self._deliver(events)
                if len(events) >= self.batch:
                    continue
                wake.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(wake.wait(), timeout=self.poll_seconds)
        finally:
            self._notifier.unsubscribe(entry)
