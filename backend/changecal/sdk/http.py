"""The client's HTTP side: one connection, retries on connection errors, timeouts and
502/503/504 with exponential backoff that honours ``Retry-After``, one ``Idempotency-Key``
per call for all its retries, and mapping names resolved once and cached."""

from __future__ import annotations

import random
import threading
import time
import unicodedata
import uuid
from collections.abc import Mapping as _MappingABC
from typing import Any, Self

import httpx

from changecal.sdk.errors import (
    ChangeCalError,
    ConnectionFailed,
    FieldError,
    NotFoundError,
    ValidationError,
    _error_from,
)
from changecal.sdk.handles import Attempt
from changecal.sdk.results import Mapping, MappingRef
from changecal.sdk.wire import _param, _retry_after, non_finite

API_PREFIX = "/api/v1"
USER_AGENT = "changecal-sdk/0.1"
RETRY_STATUSES = frozenset({502, 503, 504})


class HttpClient:
    """The client's HTTP side, which every group of calls of :class:`changecal.sdk.ChangeCal`
    builds on: the connection, retries with backoff, the ``Idempotency-Key`` of each call,
    errors from answers, and the cache of mapping names."""

    def __init__(self, base_url: str = "http://127.0.0.1:8000", *, token: str | None = None,
                 timeout: float = 5.0, retries: int = 3, backoff: float = 0.2,
                 max_backoff: float = 5.0, transport: httpx.BaseTransport | None = None,
                 headers: _MappingABC[str, str] | None = None) -> None:
        if retries < 0:
            raise ValueError("retries must be >= 0")
        base = base_url.rstrip("/")
        if base.endswith(API_PREFIX):
            base = base[: -len(API_PREFIX)]
        self.base_url = base
        self.retries = retries
        self.backoff = backoff
        self.max_backoff = max_backoff
        hdrs = {"User-Agent": USER_AGENT, "Accept": "application/json"}
        if token:
            hdrs["Authorization"] = f"Bearer {token}"
        hdrs.update(headers or {})
        self._http = httpx.Client(base_url=base + API_PREFIX, timeout=timeout, headers=hdrs,
                                  transport=transport)
        self._ids: dict[str, int] = {}
        self._last_attempt: dict[int, Attempt] = {}
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<ChangeCal {self.base_url}>"

    # ------------------------------------------------------------------ HTTP

    def _url(self, path: str) -> str:
        return f"{self.base_url}{API_PREFIX}{path}"

    def _pause(self, attempt: int, response: httpx.Response | None) -> float:
        if response is not None:
            after = _retry_after(response.headers.get("Retry-After"))
            if after is not None:
                return min(after, max(self.max_backoff, 60.0))
        base = min(self.max_backoff, self.backoff * (2 ** attempt))
        return base * (0.5 + random.random() / 2)  # jitter: spread retrying controllers

    def _request(self, method: str, path: str, *, json: Any = None,
                 params: dict[str, Any] | None = None, text: bool = False) -> Any:
        """One API call with retries; returns the decoded JSON (the body's text with ``text``)
        or raises ChangeCalError."""
        bad = non_finite(json)
        if bad is not None:    # JSON has no NaN: say which field, as the service's 422 would
            field, value = bad
            raise ValidationError(f"{field}: {value!r} is not a finite number",
                                  errors=[FieldError(field, "must be a finite number")])
        headers: dict[str, str] = {}
        if method != "GET":
            # One key per call, the same for all its retries: the service replays the answer.
            headers["Idempotency-Key"] = uuid.uuid4().hex
        if params:
            params = {k: _param(v) for k, v in params.items() if v is not None}
        last_exc: Exception | None = None
        for attempt in range(self.retries + 1):
            response: httpx.Response | None = None
            try:
                response = self._http.request(method, path, json=json, params=params,
                                              headers=headers)
            except (httpx.TransportError, httpx.TimeoutException) as exc:
                last_exc = exc
            else:
                if response.status_code < 400:
                    if text:
                        return response.text
                    return response.json() if response.content else None
                if response.status_code not in RETRY_STATUSES:
                    raise _error_from(response)
                last_exc = _error_from(response)
            if attempt == self.retries:
                break
            time.sleep(self._pause(attempt, response))
        if isinstance(last_exc, ChangeCalError):
            raise last_exc
        tries = self.retries + 1
        raise ConnectionFailed(
            f"no answer after {tries} tr{'y' if tries == 1 else 'ies'}: "
            f"{type(last_exc).__name__}: {last_exc}",
            method=method, url=self._url(path)) from last_exc

    # ------------------------------------------------------------------ mappings

    def _mapping_id(self, mapping: MappingRef) -> int:
        if isinstance(mapping, Mapping):
            return mapping.id
        if isinstance(mapping, bool):
            raise TypeError("a mapping is named by id, name or Mapping, not a bool")
        if isinstance(mapping, int):
            return mapping
        if not isinstance(mapping, str):
            raise TypeError(f"a mapping is named by id, name or Mapping, not {type(mapping)}")
        with self._lock:
            cached = self._ids.get(mapping)
        if cached is not None:
            return cached
        return self._resolve(mapping).id

    def _resolve(self, name: str) -> Mapping:
        # as the service stores names: without surrounding spaces, in Unicode NFC
        wanted = unicodedata.normalize("NFC", name.strip())
        data = self._request("GET", "/mappings", params={"name": wanted})
        found = [Mapping.from_json(d) for d in data if d["name"] == wanted]
        if not found:
            raise NotFoundError(f"no mapping named '{name}'", status=None,
                                errors=[FieldError("name", "unknown mapping")])
        with self._lock:
            self._ids[name] = found[0].id
        return self._remember(found[0])

    def _remember(self, mapping: Mapping) -> Mapping:
        with self._lock:
            self._ids[mapping.name] = mapping.id
        return mapping

    def _on_mapping(self, mapping: MappingRef, call: Any) -> Any:
        """Run ``call(mapping_id)``; a cached name that went stale (404) is resolved again."""
        mid = self._mapping_id(mapping)
        try:
            return call(mid)
        except NotFoundError:
            if not isinstance(mapping, str):
                raise
            with self._lock:
                stale = self._ids.pop(mapping, None)
            if stale is None:
                raise
            fresh = self._resolve(mapping).id
            if fresh == stale:
                raise
            return call(fresh)
