"""The fuzz harness's own parts: finding tracebacks in a service's log (``bench/fuzz.py``) and
catching them from the loggers of a service in this process (the bounded fuzz test)."""

from __future__ import annotations

import gc
import json
import logging
import threading
from types import SimpleNamespace

import pytest
import uvicorn
from fastapi import FastAPI

from tests.fuzz import harness

LOG = """INFO:     Started server process [1]
ERROR:changecal:unexpected error on GET /api/v1/mappings/1/function
Traceback (most recent call last):
  File "/x/service.py", line 10, in function
    return fit(points)
  File "/x/method/fit.py", line 3, in fit
    raise KeyError("a")
KeyError: 'a'

During handling of the above exception, another exception occurred:

Traceback (most recent call last):
  File "/x/errors.py", line 5, in _unexpected
    raise ValueError("b")
ValueError: b
INFO:     127.0.0.1:1 - "GET /api/v1/mappings/1/function HTTP/1.1" 500
ERROR:    Exception in ASGI application
Traceback (most recent call last):
  File "/x/method/fit.py", line 3, in fit
    raise KeyError("a")
KeyError: 'a'
INFO:     127.0.0.1:1 - "GET /api/v1/health HTTP/1.1" 200
ERROR:    Exception in ASGI application
Traceback (most recent call last):
  File "/x/method/fit.py", line 3, in fit
    raise KeyError("a")
KeyError: 'c'
"""


def test_tracebacks_are_found_with_the_line_that_logged_them() -> None:
    found = harness.tracebacks(LOG)
    assert len(found) == 3  # the chained pair is one
    assert found[0].startswith("ERROR:changecal:unexpected error on GET /api/v1/mappings/1/")
    assert found[0].endswith("ValueError: b")
    assert found[1].startswith("ERROR:    Exception in ASGI application")
    assert found[1].endswith("KeyError: 'a'")
    assert "200" not in found[1]


def test_distinct_tracebacks_group_by_last_frame_and_type() -> None:
    distinct = harness.distinct_tracebacks(harness.tracebacks(LOG))
    assert [n for _, n in distinct] == [2, 1]
    assert distinct[0][0].endswith("KeyError: 'a'")
    assert harness.tracebacks("INFO all well\nno trace here\n") == []


class Finaliser:
    def __del__(self) -> None:
        raise OSError("closing")


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_logged_tracebacks_are_caught_from_changecal_uvicorn_and_threads() -> None:
    uvicorn.Config(FastAPI(), log_level="warning")  # uvicorn's logging, as the live server has
    with harness.LoggedTracebacks() as logged:
        logging.getLogger("changecal").info("fine")
        logging.getLogger("uvicorn.access").warning("fine too")
        for name in ("changecal", "uvicorn.error"):
            try:
                raise RuntimeError(f"boom in {name}")
            except RuntimeError:
                logging.getLogger(name).exception("unexpected error on GET /x")
        t = threading.Thread(target=lambda: 1 / 0, name="worker")
        t.start()
        t.join()
        Finaliser()
        gc.collect()
    logging.getLogger("changecal").exception("after: not caught")
    assert len(logged.found) == 4, logged.found
    assert "RuntimeError: boom in changecal" in logged.found[0]
    assert "RuntimeError: boom in uvicorn.error" in logged.found[1]
    assert "ZeroDivisionError" in logged.found[2] and "worker" in logged.found[2]
    assert "Exception ignored in" in logged.found[3] and "OSError: closing" in logged.found[3]
    assert "4 (3 distinct)" in logged.summary()  # the two RuntimeErrors: same line, same type


def _response(status: int, url: str, detail: str) -> SimpleNamespace:
    return SimpleNamespace(status_code=status, request=SimpleNamespace(url=url),
                           content=json.dumps({"detail": detail, "errors": []}).encode())


def test_only_the_no_readings_yet_404_is_by_design() -> None:
    latest = "http://127.0.0.1:1/api/v1/mappings/5/readings/latest"
    no_readings = "no controller has sent readings for 'x' yet: let the cell run one estimate"
    check = "ensure_resource_availability"
    assert harness._by_design(check, _response(404, latest, no_readings))
    assert not harness._by_design("use_after_free", _response(404, latest, no_readings))
    assert not harness._by_design(check, _response(404, latest, "mapping 5 not found"))
    assert not harness._by_design(check, _response(404, latest.replace("/readings/latest", ""),
                                                   no_readings))
    assert not harness._by_design(check, _response(200, latest, no_readings))
    assert not harness._by_design(check, None)
