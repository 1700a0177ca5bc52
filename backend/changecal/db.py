"""Engines and sessions.

SQLite runs in WAL mode with foreign keys on. Its write transactions start with
``BEGIN IMMEDIATE`` (a second engine on the same file), so that two writers queue on the busy
timeout instead of failing on a lock upgrade; reads use plain deferred transactions and never
block in WAL. On PostgreSQL both engines are one.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

SQLITE_BUSY_TIMEOUT_MS = 15_000


class WriterQueueTimeout(Exception):
    """A writer waited longer than the busy timeout for its turn in this process."""


class FairLock:
    """A first-come, first-served lock with a timeout.

    SQLite lets one writer at a time; its busy handler lets waiting writers poll with growing
    sleeps, so under 50 concurrent controllers some wait seconds while newer ones get in (the
    soak's p99 was 10 s for a 5 ms transaction). Writers of one process therefore queue here
    in arrival order, and only the winner of each process touches SQLite's lock.
    """

    def __init__(self) -> None:
        self._mutex = threading.Lock()
        self._waiters: deque[threading.Event] = deque()
        self._held = False

    def acquire(self, timeout: float) -> None:
        with self._mutex:
            if not self._held and not self._waiters:
                self._held = True
                return
            turn = threading.Event()
            self._waiters.append(turn)
        if turn.wait(timeout):
            return
        with self._mutex:
            if turn.is_set():          # handed over just as the wait ended
                return
            self._waiters.remove(turn)
        raise WriterQueueTimeout(f"no turn to write within {timeout:.0f} s")

    def release(self) -> None:
        with self._mutex:
            if self._waiters:
                self._waiters.popleft().set()   # ownership passes on, _held stays True
            else:
                self._held = False

    @property
    def queued(self) -> int:
        return len(self._waiters)


def _sqlite_engine(url: str, *, begin: str, busy_timeout_ms: int) -> Engine:
    parsed = make_url(url)
    if parsed.database and parsed.database != ":memory:":
        Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        url,
        connect_args={"check_same_thread": False, "timeout": busy_timeout_ms / 1000},
        pool_size=8,
        max_overflow=32,
    )

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection, _record) -> None:  # noqa: ANN001
        dbapi_connection.isolation_level = None  # we emit BEGIN ourselves
        cur = dbapi_connection.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn) -> None:  # noqa: ANN001
        conn.exec_driver_sql(begin)

    return engine


def make_engine(url: str, *, write: bool = False,
                busy_timeout_ms: int = SQLITE_BUSY_TIMEOUT_MS) -> Engine:
    """An engine for ``url``; ``write`` selects ``BEGIN IMMEDIATE`` on SQLite, whose writers
    wait ``busy_timeout_ms`` for the lock (then the request is a 503)."""
    if url.startswith("sqlite"):
        return _sqlite_engine(url, begin="BEGIN IMMEDIATE" if write else "BEGIN",
                              busy_timeout_ms=busy_timeout_ms)
    return create_engine(url, pool_size=10, max_overflow=20, pool_pre_ping=True)


@dataclass
class Database:
    """The service's database: a session factory for reads and one for writes."""

    url: str
    read_engine: Engine
    write_engine: Engine
    busy_timeout_ms: int = SQLITE_BUSY_TIMEOUT_MS
    _gate: FairLock | None = field(default=None, repr=False)

    @classmethod
    def connect(cls, url: str, *, busy_timeout_ms: int = SQLITE_BUSY_TIMEOUT_MS) -> Database:
        read = make_engine(url, busy_timeout_ms=busy_timeout_ms)
        write = (make_engine(url, write=True, busy_timeout_ms=busy_timeout_ms)
                 if url.startswith("sqlite") else read)
        return cls(url=url, read_engine=read, write_engine=write, busy_timeout_ms=busy_timeout_ms)

    def __post_init__(self) -> None:
        self._read = sessionmaker(self.read_engine, expire_on_commit=False)
        self._write = sessionmaker(self.write_engine, expire_on_commit=False)
        if self.url.startswith("sqlite") and self._gate is None:
            self._gate = FairLock()

    @contextmanager
    def read(self) -> Iterator[Session]:
        with self._read() as session:
            yield session

    @contextmanager
    def write(self) -> Iterator[Session]:
        """One transaction: committed when the block ends, rolled back on any error.

        On SQLite, this process's writers take turns first (:class:`FairLock`); a writer that
        waits longer than the busy timeout gets :class:`WriterQueueTimeout` (a 503)."""
        gate = self._gate
        if gate is None:
            with self._write() as session, session.begin():
                yield session
            return
        gate.acquire(self.busy_timeout_ms / 1000)
        try:
            with self._write() as session, session.begin():
                yield session
        finally:
            gate.release()

    @property
    def dialect(self) -> str:
        return self.write_engine.dialect.name

    def dispose(self) -> None:
        self.read_engine.dispose()
        if self.write_engine is not self.read_engine:
            self.write_engine.dispose()
