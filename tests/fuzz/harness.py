"""Schemathesis against a running ChangeCal service: every check, in every phase, and our own
rule that each 4xx body says what was wrong. Shared by ``tests/fuzz`` (a bounded run) and
``bench/fuzz.py`` (``make fuzz``, the long one).

Excluded, with the reason:

- ``/api/v1/events/stream``: an endless SSE response; ``tests/api/test_stream.py`` covers it.
- ``use_after_free``: it expects every URL under a deleted resource to answer 404 once the
  DELETE succeeded. Deleting a mapping is soft by design (docs/decisions.md: "it disappears
  from lists, its history stays readable"), so its tuples, attempts, loops, change function,
  stats and events stay readable after ``DELETE /mappings/{id}``; that is not a dangling
  reference. Every other check, ``ensure_resource_availability`` among them, still runs.
- ``positive_data_acceptance`` failures that are a 422 naming only a field in
  ``SEMANTIC_FIELDS``: rules a JSON schema cannot express (a signal expression must parse and
  name a channel; ``range_lo < range_hi``; guidance only when the estimate was wrong; ``s`` or
  ``readings`` but not both; readings must name the mapping's channels; a position or an x
  inside the mapping's range; a tolerance at most the range span; a measured offset only
  with a right check, within the tolerance and keeping x inside the range (offset readings
  likewise, and not with a measured offset); a reference
  reading's ``mapping`` must exist, be in the cell and have a reference with a reading of each
  channel, its ``x_uncertainty`` needs such a mapping reading the channel alone, its
  ``pose_sigma`` may name only channels that were sent; a mappings file's ``file`` must be
  YAML of the file format, each of its mappings valid, ``mapping_id`` an existing mapping and
  ``prune`` not with it; an n-D mapping's coordinates, signals, initial Jacobian and
  reference: a range with ``range_lo < range_hi``, parsing expressions, m >= n signals, an
  m x n Jacobian that sees every coordinate, a pose and ``s_ref`` of the mapping's lengths,
  ``readings`` or ``s_ref`` but not both); and
  ``Idempotency-Key`` reused for a different request, which is a 422 by the IETF
  idempotency-key draft (the fuzzer reuses its example key). They are counted apart as
  ``semantic``, not hidden.
- ``ensure_resource_availability`` failures that are the 404 of
  ``GET /mappings/{id}/readings/latest`` before a controller sent readings for the new
  mapping: the check takes any 404 after a create as "the created resource is missing", but
  here the mapping exists and its latest readings do not yet (by design: the browser app shows
  that 404's message; ``tests/api/test_mappings.py``). Counted apart as ``by design``.
"""

from __future__ import annotations

import json
import logging
import re
import sys
import threading
import traceback
from collections import Counter
from dataclasses import dataclass, field

import schemathesis
from schemathesis.config._checks import (
    POSITIVE_DATA_ACCEPTANCE_EXPECTED_STATUSES,
    PositiveDataAcceptanceConfig,
)
from schemathesis.engine import Status, events, from_schema

STREAM_PATH = "/api/v1/events/stream"
EXCLUDED_CHECKS = ["use_after_free"]  # soft delete: see the module docstring
SEMANTIC_FIELDS = {"signal", "range_lo", "range_hi", "guidance", "s", "readings", "x", "position",
                   "tuples", "tolerance", "measured_offset", "Idempotency-Key", "mapping",
                   "x_uncertainty", "pose_sigma", "file", "changecal", "kind", "cells",
                   "mappings", "mapping_id", "prune",
                   # n-D mappings: each coordinate's range_lo < range_hi and tolerance, each
                   # signal's expression, m >= n, the Jacobian's shape and rank, a pose and
                   # s_ref of the mapping's lengths, a reference's readings or s_ref
                   "coordinates", "signals", "initial_jacobian", "reference", "s_ref",
                   # the n-D reference route's own body (its pose of the mapping's length);
                   # offset readings only with a right check, not with measured_offset
                   "pose", "offset_readings"}


def _error_fields(body: object) -> list[str]:
    if not isinstance(body, dict):
        return []
    return [str(e.get("field", "")) for e in body.get("errors", []) if isinstance(e, dict)]


def _json(content: bytes) -> object:
    try:
        return json.loads(content)
    except ValueError:
        return None


def body_problem(status: int, content: bytes) -> str | None:
    """Why a 4xx body does not say what was wrong, or None when it does."""
    body = _json(content)
    if not isinstance(body, dict):
        return f"{status}: the body is not a JSON object: {content[:200]!r}"
    detail = body.get("detail")
    if not isinstance(detail, str) or not detail.strip():
        return f"{status}: no non-empty 'detail': {body}"
    if status == 422:
        fields = _error_fields(body)
        if not fields or not all(fields):
            return f"422: 'errors' does not name the fields: {body}"
    return None


@schemathesis.check
def error_body_names_problem(ctx: schemathesis.CheckContext, response: schemathesis.Response,
                             case: schemathesis.Case) -> bool | None:
    """Every 4xx is ``{"detail": "...", "errors": [{"field", "message"}]}`` (422: fields named)."""
    if 400 <= response.status_code < 500:
        problem = body_problem(response.status_code, response.content)
        if problem:
            raise AssertionError(problem)
    return True


def _by_design(check_name: str, response: object) -> bool:
    """The 404 of the latest readings of a mapping no controller has sent readings for yet."""
    if check_name != "ensure_resource_availability" or response is None:
        return False
    if getattr(response, "status_code", None) != 404:
        return False
    url = str(getattr(getattr(response, "request", None), "url", "") or "")
    body = _json(response.content)
    return (url.split("?")[0].endswith("/readings/latest") and isinstance(body, dict)
            and str(body.get("detail", "")).startswith("no controller has sent readings"))


def _semantic(failure_info: object, response: object) -> bool:
    if response is None or getattr(response, "status_code", None) != 422:
        return False
    fields = _error_fields(_json(response.content))
    return bool(fields) and all(re.split(r"[.\[]", f)[0] in SEMANTIC_FIELDS for f in fields)


@dataclass
class Report:
    requests: int = 0
    server_errors: int = 0
    statuses: Counter = field(default_factory=Counter)
    failures: Counter = field(default_factory=Counter)  # by check name
    semantic: int = 0  # positive_data_acceptance on rules a JSON schema cannot express
    by_design: int = 0  # ensure_resource_availability on "no readings yet" (see above)
    examples: list[str] = field(default_factory=list)  # the first failures, readable
    errors: list[str] = field(default_factory=list)  # engine errors (not failures)
    seconds: float = 0.0

    def summary(self) -> str:
        lines = [f"requests made:   {self.requests}",
                 f"server errors:   {self.server_errors}",
                 f"statuses:        {dict(sorted(self.statuses.items()))}",
                 f"semantic 422s:   {self.semantic} (schema-valid, refused by a rule JSON schema "
                 "cannot express; excluded)",
                 f"by design:       {self.by_design} (404: no readings yet for a new mapping; "
                 "excluded)",
                 "failures by check: " + (", ".join(f"{k}={v}" for k, v in
                                                    self.failures.most_common()) or "none"),
                 f"engine errors:   {len(self.errors)}",
                 f"time:            {self.seconds:.1f} s"]
        lines += [f"  e.g. {e}" for e in self.examples[:10]]
        lines += [f"  engine error: {e}" for e in self.errors[:5]]
        return "\n".join(lines)


def run(base_url: str, *, max_examples: int, seed: int | None = None,
        max_time: float | None = None, phases: list[str] | None = None) -> Report:
    """Run every phase (examples, coverage, fuzzing, stateful) and every check once."""
    config = schemathesis.Config()
    config.update(seed=seed, max_time=max_time, max_failures=None)
    project = config.projects.override
    if phases:
        project.phases.update(phases=phases)
    project.checks.update(included_check_names=["all"], excluded_check_names=EXCLUDED_CHECKS)
    # a schema-valid request for a deleted mapping is a 410 (as one for an unknown id is a 404,
    # which schemathesis accepts already): the state, not the data, refuses it
    project.checks.positive_data_acceptance = PositiveDataAcceptanceConfig(
        expected_statuses=[*POSITIVE_DATA_ACCEPTANCE_EXPECTED_STATUSES, "410"])
    project.generation.update(max_examples=max_examples, database="none")
    schema = schemathesis.openapi.from_url(f"{base_url}/openapi.json", config=config)
    schema = schema.exclude(path=STREAM_PATH)

    report = Report()
    for event in from_schema(schema).execute():
        if isinstance(event, events.ScenarioFinished):
            rec = event.recorder
            for interaction in rec.interactions.values():
                resp = interaction.response
                report.requests += 1
                if resp is None:
                    continue
                report.statuses[resp.status_code] += 1
                if resp.status_code >= 500:
                    report.server_errors += 1
            for case_id, checks in rec.checks.items():
                resp = rec.interactions[case_id].response if case_id in rec.interactions else None
                seen: set[str] = set()
                for check in checks:
                    if check.status != Status.FAILURE or check.name in seen:
                        continue
                    seen.add(check.name)
                    if check.name == "positive_data_acceptance" and _semantic(check.failure_info,
                                                                                resp):
                        report.semantic += 1
                        continue
                    if _by_design(check.name, resp):
                        report.by_design += 1
                        continue
                    report.failures[check.name] += 1
                    if len(report.examples) < 20 and check.failure_info is not None:
                        f = check.failure_info.failure
                        got = resp.content[:300].decode(errors="replace") if resp is not None else ""
                        report.examples.append(f"{check.name}: {f.title} | got {got} | "
                                               f"{check.failure_info.code_sample[:600]}")
        elif isinstance(event, events.NonFatalError):
            report.errors.append(str(getattr(event, "info", event))[:500])
        elif isinstance(event, events.FatalError):
            report.errors.append(f"fatal: {getattr(event, 'exception', event)}")
        elif isinstance(event, events.EngineFinished):
            report.seconds = event.running_time
    return report


_CHAIN = ("During handling of the above exception", "The above exception was the direct cause")


def tracebacks(log: str) -> list[str]:
    """Each Python traceback in a service log, with the log line before it (which says where it
    was logged, e.g. ``unexpected error on GET /api/v1/...``); a chain of exceptions is one."""
    lines = log.splitlines()
    found: list[str] = []
    i = 0
    while i < len(lines):
        if not lines[i].lstrip().startswith("Traceback (most recent call last):"):
            i += 1
            continue
        start = i - 1 if i > 0 and lines[i - 1].strip() else i
        i += 1
        while i < len(lines):
            line = lines[i]
            if line[:1] in (" ", "\t", "") and not line.startswith("Traceback"):
                i += 1
                continue
            # the exception line ends this traceback, unless a chained one follows
            i += 1
            rest = [x for x in lines[i:i + 3] if x.strip()]
            if rest and rest[0].startswith(_CHAIN):
                while i < len(lines) and not lines[i].startswith("Traceback"):
                    i += 1
                i += 1
                continue
            break
        found.append("\n".join(lines[start:i]))
    return found


def _signature(tb: str) -> str:
    """Where it was raised (the last frame) and what (the exception's type)."""
    frames = re.findall(r'^\s*File "([^"]+)", line (\d+), in (\S+)', tb, re.M)
    last = lines[-1] if (lines := tb.splitlines()) else ""
    return f"{frames[-1] if frames else ''} {last.split(':')[0]}"


def distinct_tracebacks(found: list[str]) -> list[tuple[str, int]]:
    """The distinct tracebacks (by last frame and exception type), most frequent first, each with
    how often it occurred."""
    counts: Counter = Counter()
    first: dict[str, str] = {}
    for tb in found:
        sig = _signature(tb)
        counts[sig] += 1
        first.setdefault(sig, tb)
    return [(first[sig], n) for sig, n in counts.most_common()]


class LoggedTracebacks(logging.Handler):
    """While in use, every log record of the service that carries a traceback or is an error
    (``changecal``'s "unexpected error on ...", uvicorn's "Exception in ASGI application"),
    every exception that ends a thread, and every "Exception ignored in ..." (an error in a
    finaliser, e.g. a connection collected in another thread), as text. For a service in
    this process (the tests' live server); ``bench/fuzz.py`` reads its subprocess's log.
    uvicorn's loggers do not propagate to the root logger, so the handler sits on both."""

    LOGGERS = ("", "uvicorn")

    def __init__(self) -> None:
        super().__init__(level=logging.ERROR)
        self.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        self.found: list[str] = []
        self._hook = threading.excepthook
        self._unraisable = sys.unraisablehook

    def emit(self, record: logging.LogRecord) -> None:
        text = self.format(record)
        if "Traceback (most recent call last):" not in text:
            text += "\nTraceback (most recent call last):\n  (no traceback logged)\n" \
                    f"{record.levelname}: {record.getMessage()}"
        self.found.append(text)

    def _thread_died(self, args: threading.ExceptHookArgs) -> None:
        tb = "".join(traceback.format_exception(args.exc_type, args.exc_value, args.exc_traceback))
        self.found.append(f"thread {getattr(args.thread, 'name', '?')} died\n{tb.rstrip()}")
        self._hook(args)

    def _ignored(self, args: sys.UnraisableHookArgs) -> None:
        tb = "".join(traceback.format_exception(args.exc_type, args.exc_value, args.exc_traceback))
        self.found.append(f"Exception ignored in: {args.object!r} {args.err_msg or ''}\n"
                          f"{tb.rstrip()}")
        self._unraisable(args)

    def __enter__(self) -> LoggedTracebacks:
        for name in self.LOGGERS:
            logging.getLogger(name).addHandler(self)
        self._hook, self._unraisable = threading.excepthook, sys.unraisablehook
        threading.excepthook = self._thread_died
        sys.unraisablehook = self._ignored
        return self

    def __exit__(self, *exc: object) -> None:
        threading.excepthook = self._hook
        sys.unraisablehook = self._unraisable
        for name in self.LOGGERS:
            logging.getLogger(name).removeHandler(self)

    def summary(self, limit: int = 5) -> str:
        distinct = distinct_tracebacks(self.found)
        lines = [f"tracebacks in the service log: {len(self.found)} ({len(distinct)} distinct)"]
        lines += [f"--- {n}x ---\n{tb}" for tb, n in distinct[:limit]]
        return "\n".join(lines)
