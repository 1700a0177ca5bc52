"""A bounded schemathesis run (about half a minute) against a live service on SQLite: every
check in every phase; no server error, every 4xx body names what was wrong, and nothing the
service logged carries a traceback (an exception caught and answered with a 4xx is still a
bug). ``make fuzz`` runs the long one (``bench/fuzz.py``). What is excluded, and why, is in
``tests/fuzz/harness.py``."""

from __future__ import annotations

import pytest

from tests.fuzz import harness


def test_schemathesis_finds_nothing(live_server, database_url: str) -> None:
    if not database_url.startswith("sqlite"):
        pytest.skip("the bounded fuzz runs on SQLite; the API layer is the same on PostgreSQL")
    # The live server is uvicorn in a thread of this process: its log is this process's
    # logging, not a file, so the tracebacks are caught from the loggers.
    with harness.LoggedTracebacks() as logged:
        report = harness.run(live_server.url, max_examples=12, seed=20240501, max_time=50)
    summary = f"{report.summary()}\n{logged.summary()}"
    print(summary)
    assert report.requests >= 1000, summary
    assert not report.errors, summary
    assert report.server_errors == 0, summary
    assert not report.failures, summary
    assert not logged.found, summary
