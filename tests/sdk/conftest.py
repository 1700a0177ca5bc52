"""The SDK's suites: a client of the live service (tests/conftest.py's ``live_server``)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from changecal.sdk import ChangeCal


@pytest.fixture
def cc(live_server) -> Iterator[ChangeCal]:
    with ChangeCal(live_server.url, timeout=5.0, retries=2, backoff=0.01) as client:
        yield client
