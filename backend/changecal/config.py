"""Service settings, read from the environment (prefix ``CHANGECAL_``) and validated at start.

``get_settings()`` is cached so that every part of the service sees one object; tests clear the
cache (``get_settings.cache_clear()``) or override the FastAPI dependency to change it.
"""

from __future__ import annotations

import ipaddress
from functools import lru_cache
from pathlib import Path

from pydantic import AliasChoices, Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

PROJECT_ROOT = Path(__file__).resolve().parents[2]


def is_loopback(host: str) -> bool:
    """True for addresses that only this machine can reach (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


WILDCARD_HOSTS = ("0.0.0.0", "::", "")  # a bind to every address of the machine
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "[::1]")
MIB = 1024 * 1024


def host_name(value: str) -> str:
    """A host name as the ``Host`` header carries it, without the port: lower case, no trailing
    dot, an IPv6 address in brackets (``::1`` and ``[::1]`` are both ``[::1]``)."""
    name = value.strip().lower()
    if ":" in name and not name.startswith("["):
        name = f"[{name}]"
    return name[:-1] if name.endswith(".") else name


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CHANGECAL_", extra="ignore")

    # DATABASE_URL (no prefix) is the conventional name; CHANGECAL_DATABASE_URL works too.
    database_url: str = Field(
        default="",
        validation_alias=AliasChoices("DATABASE_URL", "CHANGECAL_DATABASE_URL", "database_url"),
        description="SQLAlchemy URL; empty means SQLite under data_dir.",
    )
    data_dir: Path = PROJECT_ROOT / "data"
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    # "auto": tokens are required unless the service is bound to a loopback address.
    auth: str = Field(default="auto", pattern="^(auto|required|open)$")
    cors_origins: list[str] = []
    # Host header names the service answers to, besides the loopback names and the bind host
    # (any other is a 400: DNS rebinding). "*": any. Bound to every address (0.0.0.0, ::),
    # where tokens are always required, any name is answered until this names some.
    allowed_hosts: list[str] = []
    # the largest request body in bytes (413 above it; 0: no limit). 4 MiB holds the largest
    # import (10 000 tuples) with readings and notes; see docs/decisions.md
    max_body_bytes: int = Field(default=4 * MIB, ge=0)
    # how far ahead of the service's clock a controller's `measured_at` may be (a simulated
    # cell running faster than real time is ahead by its lead; a wrong clock beyond is refused)
    clock_skew_seconds: float = Field(default=86400.0, ge=0)
    # a connection that has not sent a whole request head this long after connecting (or after
    # its last answer) is closed; open connections (event streams included) are capped (503)
    header_timeout_seconds: float = Field(default=10.0, gt=0, le=600)
    max_connections: int = Field(default=1000, ge=1, le=100_000)
    frontend_dir: Path = PROJECT_ROOT / "frontend" / "dist"
    idempotency_ttl_hours: float = Field(default=24.0, gt=0)
    fit_cache_size: int = Field(default=256, ge=1)
    # an attempt with no step for this long is cancelled (it leaves the guidance queue)
    attempt_timeout_hours: float = Field(default=12.0, gt=0, le=24 * 365)
    sse_poll_seconds: float = Field(default=0.5, gt=0, le=10)
    # a comment line on an idle event stream this often, so that proxies keep it open
    sse_heartbeat_seconds: float = Field(default=15.0, gt=0, le=300)
    # open event streams: at most this many per credential (an API token; in open mode every
    # caller without a token is one credential) and in total; one more is a 429
    sse_max_streams_per_credential: int = Field(default=16, ge=1, le=10_000)
    sse_max_streams: int = Field(default=256, ge=1, le=100_000)
    # how long a SQLite writer waits for the lock before the request is a 503
    sqlite_busy_timeout_ms: int = Field(default=15_000, ge=0, le=600_000)
    migrate_on_start: bool = True
    # the largest re-reference the `auto` drift policy makes by itself, in noise bands; a
    # larger one waits for an operator (method.drift.AUTO_RE_REFERENCE_MAX_BANDS)
    drift_auto_max_bands: float = Field(default=3.0, gt=0, le=100)
    # where the simulated cell's 3D view runs, for the browser app's link ("" when none)
    view_url: str = ""

    @field_validator("database_url", mode="before")
    @classmethod
    def _strip(cls, v: object) -> object:
        return v.strip() if isinstance(v, str) else v

    @field_validator("allowed_hosts")
    @classmethod
    def _host_names(cls, v: list[str]) -> list[str]:
        names = []
        for entry in v:
            name = host_name(entry)
            bare = name[1:-1] if name.startswith("[") and name.endswith("]") else name
            if name != "*" and (not bare or any(c in bare for c in "/@?#[] ")
                                or (":" in bare and not _is_ip(bare))):
                raise ValueError(f"{entry!r} is not a host name: give the name alone, without "
                                 "scheme or port (cell-pc.local, 192.0.2.7, [::1]) or *")
            names.append(name)
        return names

    @model_validator(mode="after")
    def _default_sqlite(self) -> Settings:
        if not self.database_url:
            self.database_url = f"sqlite:///{self.data_dir / 'changecal.sqlite3'}"
        if self.auth == "open" and not is_loopback(self.host):
            raise ValueError(
                f"auth=open is refused on {self.host}: only a loopback address may run without tokens"
            )
        return self

    @property
    def tokens_required(self) -> bool:
        if self.auth == "required":
            return True
        if self.auth == "open":
            return False
        return not is_loopback(self.host)

    @property
    def allowed_host_names(self) -> frozenset[str] | None:
        """The names a request's ``Host`` may carry (without port); None: any."""
        if "*" in self.allowed_hosts or (not self.allowed_hosts and self.host in WILDCARD_HOSTS):
            return None
        names = {*LOOPBACK_NAMES, *self.allowed_hosts}
        if self.host not in WILDCARD_HOSTS:
            names.add(host_name(self.host))
        return frozenset(names)

    @property
    def is_sqlite(self) -> bool:
        return self.database_url.startswith("sqlite")


def _is_ip(value: str) -> bool:
    try:
        ipaddress.ip_address(value)
    except ValueError:
        return False
    return True


@lru_cache
def get_settings() -> Settings:
    return Settings()
