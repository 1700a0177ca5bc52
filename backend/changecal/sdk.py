"""ChangeCal for robot controllers: a small, synchronous client of the ChangeCal HTTP API.

It mirrors the robot program of Deiterding & Henrich (§3.3, §5): read the sensor, ask for the
correction, move, check, and tell the service what was found; the service learns the change
function from every answer. Only ``httpx`` and the standard library are needed.

Case 1, the robot's motion does not alter the signal (``pickupRod()`` of §5)::

    from changecal.sdk import ChangeCal

    with ChangeCal("http://127.0.0.1:8000", token=None) as cc:
        att = cc.attempt("Distance", {"sensor1": read_sensor1()})
        robot.move_x(att.p_est)                     # p_ref + x_est
        if gripper.grasped():
            att.right()                             # (x_est, s_act) is learned
        else:
            att.wrong(guidance="search")            # or "manual": a person guides the robot
            position = search_belt()
            att.found(position)                     # (p_change - p_ref, s_act) is learned
            # paper style, same effect: cc.update("Distance", position)

    # Manual guidance: a person jogs the robot onto the part and confirms in the browser.
    att.wrong(guidance="manual")
    att.wait(timeout=120)                           # polls; -> "awaiting_position"
    att.found(robot.position_x())                   # -> "learned"
    # (A position reported before the person confirmed waits for the confirmation:
    #  att.found(p); att.wait() -> "learned".)

Case 2, the robot's motion alters the signal (the corrective loop of §4.1)::

    with cc.corrective_loop("Rotation", read_sensors()) as loop:
        for move in loop:                           # relative moves, until aligned
            robot.rotate_z_by(move)                 # the tool turns to meet the part (a
            loop.observe(read_sensors())            # part the robot carries turns by -move)
    print(loop.result)                              # aligned, moves, tuples learned, reason

A read-only estimate, without recording an attempt: ``cc.get_correction("Distance", readings)``.

Several readings per channel: send a list per channel (``{"sensor1": [512, 509, 515]}``, 1 to
100 numbers); the service combines them robustly (a spike does not count) and measures the
noise from their spread. ``att.readings_advised`` / ``att.advice`` say when more readings
would make the estimate good enough for the mapping's ``tolerance``.

Sensor offsets: a mapping's channels are the physical sensors of its ``cell``. Whenever the
part stands at a known pose (a reference moment: e.g. the rod held at ``p_ref`` while the
Rotation loop runs), post the raw readings there; the service tracks each sensor's offset and
applies it to every mapping of the cell that reads it (each answer says which: ``offsets``)::

    cc.reference_readings("cell-3", {"sensor1": readings}, mapping="Distance",
                          x_uncertainty=10.0, note="rod held at p_ref")
    cc.sensors("cell-3")                            # offsets, uncertainty, history

A right guess where the controller can measure the remaining offset (a second sensor, the
gripper): ``att.right(measured_offset=-2.5)`` learns ``x_est - 2.5`` exactly; a plain
``att.right()`` learns "within the tolerance of x_est".

Mappings are named by name (``"Distance"``), id (``3``) or a :class:`Mapping` returned by the
client; names are resolved once and cached. Every failure is a :class:`ChangeCalError`
(``NotFoundError``, ``ConflictError``, ``ValidationError``, ``AuthError``, ``UnavailableError``,
``ConnectionFailed``, ``WaitTimeout``) carrying ``status``, ``detail`` and the per-field
``errors`` of the service.

Retries: every request is retried on connection errors, timeouts and 502/503/504, with
exponential backoff that honours ``Retry-After``. Every POST, PATCH and DELETE carries an
``Idempotency-Key`` generated once per call and reused for each of its retries, so a retry
after a lost answer gets the first answer back and never learns a tuple twice.
"""

from __future__ import annotations

import numbers
import random
import threading
import time
import unicodedata
import uuid
from collections.abc import Iterable, Iterator
from collections.abc import Mapping as _MappingABC
from dataclasses import dataclass, field, fields
from datetime import UTC, datetime
from email.utils import parsedate_to_datetime
from typing import Any, Literal, TypeVar

import httpx

__all__ = [
    "ChangeCal",
    "Attempt",
    "CorrectiveLoop",
    # results
    "Mapping",
    "Reference",
    "DriftEpisode",
    "ReferenceCheck",
    "Estimate",
    "AttemptInfo",
    "GuidanceStep",
    "LoopInfo",
    "LoopStep",
    "LoopResult",
    "CalibrationTuple",
    "ImportResult",
    "Curve",
    "ChangeFunction",
    "Outcome",
    "Stats",
    "Event",
    "Sensor",
    "SensorUpdate",
    # errors
    "ChangeCalError",
    "FieldError",
    "NotFoundError",
    "GoneError",
    "ConflictError",
    "ValidationError",
    "AuthError",
    "UnavailableError",
    "ConnectionFailed",
    "WaitTimeout",
]

API_PREFIX = "/api/v1"
#: Mappings per request when the SDK lists them (the largest page the service answers).
MAPPINGS_PAGE = 1000
USER_AGENT = "changecal-sdk/0.1"
RETRY_STATUSES = frozenset({502, 503, 504})

Readings = _MappingABC[str, Any]   # channel -> one number, or a list of readings
Guidance = Literal["search", "manual"]


# ---------------------------------------------------------------------------- errors


@dataclass(frozen=True)
class FieldError:
    """One entry of an error's ``errors`` list: which field, and what is wrong with it."""

    field: str
    message: str


class ChangeCalError(Exception):
    """Any failure of a ChangeCal call.

    ``status`` is the HTTP status (None when no answer came, or the SDK itself refused),
    ``detail`` the service's sentence, ``errors`` the per-field :class:`FieldError` list.
    """

    def __init__(self, detail: str, *, status: int | None = None,
                 errors: Iterable[FieldError] = (), method: str | None = None,
                 url: str | None = None) -> None:
        self.detail = detail
        self.status = status
        self.errors: tuple[FieldError, ...] = tuple(errors)
        self.method = method
        self.url = url
        super().__init__(self._text())

    def _text(self) -> str:
        head = f"{self.status} " if self.status is not None else ""
        where = f" ({self.method} {self.url})" if self.method and self.url else ""
        return f"{head}{self.detail}{where}"

    @property
    def fields(self) -> tuple[str, ...]:
        """The names of the fields the service objected to, e.g. ``("noise_band",)``."""
        return tuple(e.field for e in self.errors)

    def message_for(self, field_name: str) -> str | None:
        """The message for one field, or None."""
        return next((e.message for e in self.errors if e.field == field_name), None)


class NotFoundError(ChangeCalError):
    """404: no mapping, attempt, loop or tuple with that id (or name)."""


class GoneError(NotFoundError):
    """410: the mapping was deleted (``deleted_at``, ISO 8601, says when); a
    :class:`NotFoundError` too, so code that handles a missing mapping handles this."""

    deleted_at: str | None = None


class ConflictError(ChangeCalError):
    """409: the step does not fit the current state (e.g. a check for a finished attempt)."""


class ValidationError(ChangeCalError):
    """422: invalid input; ``errors`` names each field."""


class AuthError(ChangeCalError):
    """401 (no or unknown token) or 403 (the token's role does not allow this)."""


class UnavailableError(ChangeCalError):
    """503 (or 502/504) after every retry: the database or the service is unavailable."""


class ConnectionFailed(ChangeCalError):
    """No answer after every retry: the service could not be reached, or did not answer."""


class WaitTimeout(ChangeCalError, TimeoutError):
    """:meth:`Attempt.wait` ran out of time while a person had not answered yet."""


_BY_STATUS: dict[int, type[ChangeCalError]] = {
    401: AuthError, 403: AuthError, 404: NotFoundError, 409: ConflictError, 410: GoneError,
    422: ValidationError, 502: UnavailableError, 503: UnavailableError, 504: UnavailableError,
}


def _error_from(response: httpx.Response) -> ChangeCalError:
    detail = f"HTTP {response.status_code}"
    errors: list[FieldError] = []
    try:
        body = response.json()
    except ValueError:
        body = None
    if isinstance(body, dict):
        raw = body.get("detail")
        if isinstance(raw, str):
            detail = raw
        elif raw is not None:
            detail = str(raw)
        for item in body.get("errors") or ():
            if isinstance(item, dict):
                errors.append(FieldError(str(item.get("field", "")), str(item.get("message", ""))))
    elif response.text:
        detail = response.text[:500]
    cls = _BY_STATUS.get(response.status_code, ChangeCalError)
    exc = cls(detail, status=response.status_code, errors=errors,
              method=response.request.method, url=str(response.request.url))
    if isinstance(exc, GoneError) and isinstance(body, dict):
        exc.deleted_at = body.get("deleted_at")
    return exc


# ---------------------------------------------------------------------------- results

T = TypeVar("T")


def _dt(value: Any) -> datetime | None:
    if value is None or isinstance(value, datetime):
        return value
    return datetime.fromisoformat(str(value))


def _build(cls: type[T], data: _MappingABC[str, Any], **convert: Any) -> T:
    """``cls`` from a JSON object: known fields only (the service may add fields), timestamps
    parsed, nested objects through ``convert``."""
    kwargs: dict[str, Any] = {}
    for f in fields(cls):  # type: ignore[arg-type]
        if not f.init or f.name not in data:
            continue
        value = data[f.name]
        if f.name in convert:
            value = convert[f.name](value) if value is not None else None
        elif f.name == "at" or f.name.endswith("_at"):
            value = _dt(value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


@dataclass(frozen=True)
class DriftEpisode:
    """A detected drift of a mapping: when, how large, what was done (see ``message``)."""

    id: int
    mapping_id: int
    status: str
    source: str
    kind: str
    policy: str
    message: str
    offset_s: float
    offset_x: float
    unit: str
    detected_at: datetime | None = None
    since_tuple_id: int | None = None
    since_at: datetime | None = None
    direction: int = 0
    statistic: float = 0.0
    residuals: int = 0
    alarms: int = 1
    actions: tuple[dict[str, Any], ...] = ()
    reference_before_id: int | None = None
    reference_after_id: int | None = None
    resolved_at: datetime | None = None
    resolution: str | None = None
    needs_operator: bool = False
    proposal: dict[str, Any] | None = None

    @property
    def open(self) -> bool:
        return self.status == "open"

    @classmethod
    def from_json(cls, data: _MappingABC[str, Any]) -> DriftEpisode:
        return _build(cls, data)


@dataclass(frozen=True)
class ReferenceCheck:
    """The answer to a reference check: the offset from ``s_ref`` and what followed."""

    mapping_id: int
    s_raw: float
    s_ref: float
    offset: float
    offset_x: float
    within_noise_band: bool
    re_referenced: bool
    readings_used: int = 1
    episode: DriftEpisode | None = None
    reference_id: int | None = None
    offsets: dict[str, float] = field(default_factory=dict)
    offset_s: float = 0.0

    @classmethod
    def from_json(cls, data: _MappingABC[str, Any]) -> ReferenceCheck:
        return _build(cls, data, episode=DriftEpisode.from_json)


@dataclass(frozen=True)
class Reference:
    """The reference: position ``p_ref`` and the readings there (``s_ref`` from the signal)."""

    id: int
    mapping_id: int
    position: float
    readings: dict[str, float]
    s_ref: float
    note: str = ""
    actor: str = ""
    recorded_at: datetime | None = None
    readings_used: int = 1
    noise_sigma: float | None = None
    offsets: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Mapping:
    """One learned change function and its configuration (the paper's Table 2)."""

    id: int
    name: str
    coordinate: str
    unit: str
    signal: str
    noise_band: float
    motion_alters_signal: bool
    range_lo: float
    range_hi: float
    case: str = "estimate"
    channels: tuple[str, ...] = ()
    signal_unit: str = "counts"  # the signal's unit (noise band, s_ref, readings), e.g. "N"
    description: str = ""
    task_frame: str = "world"
    cell: str = "default"
    estimator: str = "pchip"
    initial_slope: float = 1.0
    check_by: str = "sensor"
    confirm_positions: bool = False
    max_loop_steps: int = 20
    drift_policy: str = "auto"
    drift_window: int = 50
    drift_window_age_s: float = 0.0
    drift_half_life: float = 30.0
    drift: DriftEpisode | None = None
    drift_statistic: float = 0.0
    tolerance: float | None = None
    tolerance_source: str = "derived"
    noise_sigma: float | None = None
    noise_sigma_source: str = "noise_band"
    reference: Reference | None = None
    revision: int = 0
    active_tuples: int = 0
    pending_steps: int = 0
    created_at: datetime | None = None
    updated_at: datetime | None = None
    deleted_at: datetime | None = None

    @property
    def p_ref(self) -> float | None:
        return self.reference.position if self.reference else None

    @property
    def s_ref(self) -> float | None:
        return self.reference.s_ref if self.reference else None

    @classmethod
    def from_json(cls, data: _MappingABC[str, Any]) -> Mapping:
        return _build(cls, data, reference=lambda r: _build(Reference, r),
                      drift=DriftEpisode.from_json)


@dataclass(frozen=True)
class Estimate:
    """The correction for one set of readings: move to ``p_est`` (= ``p_ref + x_est``)."""

    mapping_id: int
    x_est: float
    p_est: float
    change_detected: bool
    clamped: bool
    expected_error: float
    s: float
    s_raw: float
    unit: str = ""
    estimator: str = ""
    tuples_used: int = 0
    revision: int = 0
    tolerance: float | None = None
    readings_used: int = 1
    readings_advised: int = 1
    advice: str | None = None
    reference_id: int | None = None
    offsets: dict[str, float] = field(default_factory=dict)
    offset_s: float = 0.0


@dataclass(frozen=True)
class GuidanceStep:
    """A question to a person (check, guide, confirm) and, once given, the answer."""

    id: int
    attempt_id: int
    mapping_id: int
    kind: str
    prompt: str
    status: str
    answer: str | None = None
    answered_by: str | None = None
    created_at: datetime | None = None
    answered_at: datetime | None = None
    attempt_number: int = 0  # the attempt's number within its mapping (0: an older service)


@dataclass(frozen=True)
class AttemptInfo:
    """An estimate attempt (Case 1) as the service last reported it."""

    id: int
    mapping_id: int
    state: str
    next_action: str
    waiting_for_person: bool
    s_act: float
    x_est: float
    p_est: float
    clamped: bool
    expected_error: float
    readings: dict[str, float] = field(default_factory=dict)
    number: int = 0  # 1, 2, … within the mapping, what people read (0: an older service)
    check_by: str = "sensor"
    guidance: str | None = None
    found_position: float | None = None
    found_x: float | None = None
    measured_offset: float | None = None
    readings_used: int = 1
    readings_advised: int = 1
    advice: str | None = None
    right_first_time: bool | None = None
    reason: str | None = None
    tuple_id: int | None = None
    reference_id: int | None = None
    offsets: dict[str, float] = field(default_factory=dict)
    offset_s: float = 0.0
    steps: tuple[GuidanceStep, ...] = ()
    actor: str = ""
    created_at: datetime | None = None
    updated_at: datetime | None = None
    finished_at: datetime | None = None

    @property
    def done(self) -> bool:
        return self.state in ("learned", "rejected", "cancelled")

    @classmethod
    def from_json(cls, data: _MappingABC[str, Any]) -> AttemptInfo:
        return _build(cls, data,
                      steps=lambda xs: tuple(_build(GuidanceStep, s) for s in xs))


@dataclass(frozen=True)
class LoopStep:
    """One reading of a corrective loop: at cumulative ``correction`` the signal was ``reading``;
    ``move`` is the relative move computed from it (``method``: estimate, secant, …)."""

    k: int
    correction: float
    reading: float
    readings: dict[str, float] = field(default_factory=dict)
    readings_used: int = 1
    move: float | None = None
    method: str | None = None
    at: datetime | None = None


@dataclass(frozen=True)
class LoopInfo:
    """A corrective loop (Case 2) as the service last reported it."""

    id: int
    mapping_id: int
    status: str
    move: float | None
    correction: float
    moves: int
    tuples_learned: int
    reason: str | None = None
    message: str | None = None
    move_number: int | None = None
    number: int = 0  # 1, 2, … within the mapping, what people read (0: an older service)
    reference_id: int | None = None
    offsets: dict[str, float] = field(default_factory=dict)
    offset_s: float = 0.0
    steps: tuple[LoopStep, ...] = ()
    actor: str = ""
    created_at: datetime | None = None
    updated_at: datetime | None = None
    finished_at: datetime | None = None

    @classmethod
    def from_json(cls, data: _MappingABC[str, Any]) -> LoopInfo:
        return _build(cls, data, steps=lambda xs: tuple(_build(LoopStep, s) for s in xs))


@dataclass(frozen=True)
class SensorUpdate:
    """One change of a sensor's tracked offset (a reference reading, a reset, …)."""

    id: int
    at: datetime | None
    kind: str
    estimate: float
    estimate_sigma: float
    applied_before: float
    applied: float
    capped: bool = False
    mapping_id: int | None = None
    reading: float | None = None
    readings_used: int = 0
    observation: float | None = None
    variance: float | None = None
    z: float | None = None
    weight: float | None = None
    outlier: bool = False
    step: bool = False
    note: str = ""
    actor: str = ""


@dataclass(frozen=True)
class Sensor:
    """A physical sensor of a cell: the offset applied to the cell's mappings that read it,
    the tracker's estimate (``estimate`` ± ``sigma``) and its history (newest first)."""

    id: int
    cell: str
    channel: str
    baseline: float
    offset: float
    estimate: float
    sigma: float
    pending: float = 0.0
    decided_offset: float = 0.0
    max_step: float | None = None
    noise_sigma: float | None = None
    readings: int = 0
    outliers: int = 0
    steps: int = 0
    mappings: tuple[int, ...] = ()
    needs_operator: bool = False
    created_at: datetime | None = None
    updated_at: datetime | None = None
    last_reading_at: datetime | None = None
    history: tuple[SensorUpdate, ...] = ()

    @classmethod
    def from_json(cls, data: _MappingABC[str, Any]) -> Sensor:
        return _build(cls, data, history=lambda xs: tuple(_build(SensorUpdate, u) for u in xs))


@dataclass(frozen=True)
class LoopResult:
    """How a corrective loop ended (or stands): ``aligned`` and after how many ``moves``."""

    loop_id: int
    status: str
    aligned: bool
    moves: int
    correction: float
    tuples_learned: int
    reason: str | None
    message: str | None

    @property
    def finished(self) -> bool:
        return self.status != "running"


@dataclass(frozen=True)
class CalibrationTuple:
    """One known point ``(x, s)`` of the change function."""

    id: int
    mapping_id: int
    x: float
    s: float
    source: str
    active: bool
    x_uncertainty: float = 0.0
    attempt_id: int | None = None
    loop_id: int | None = None
    reference_id: int | None = None
    note: str = ""
    discard_reason: str | None = None
    created_at: datetime | None = None
    actor: str = ""


@dataclass(frozen=True)
class ImportResult:
    imported: int
    dry_run: bool
    tuples: tuple[CalibrationTuple, ...] = ()


@dataclass(frozen=True)
class Curve:
    x: tuple[float, ...]
    s: tuple[float, ...]


@dataclass(frozen=True)
class ChangeFunction:
    """``f_est`` sampled for plots (``curve``: s = f(x); ``inverse``: x = f⁻¹(s))."""

    mapping_id: int
    at: datetime | None
    estimator: str
    initial: bool
    increasing: bool
    tuples_used: int
    noise_band: float
    range_lo: float
    range_hi: float
    unit: str
    knots: Curve
    curve: Curve
    inverse: Curve
    expected_error: Curve

    @classmethod
    def from_json(cls, data: _MappingABC[str, Any]) -> ChangeFunction:
        c = lambda v: Curve(tuple(v["x"]), tuple(v["s"]))  # noqa: E731
        return _build(cls, data, knots=c, curve=c, inverse=c, expected_error=c)


@dataclass(frozen=True)
class Outcome:
    n: int
    kind: str
    id: int
    at: datetime | None
    success: bool
    overall_rate: float
    last20_rate: float


@dataclass(frozen=True)
class Stats:
    """Success per execution, the running rate and the rate over the last 20 (Figures 8–9)."""

    mapping_id: int
    kind: str
    success_means: str
    executions: int
    successes: int
    overall_rate: float | None
    last20_rate: float | None
    outcomes: tuple[Outcome, ...] = ()

    @classmethod
    def from_json(cls, data: _MappingABC[str, Any]) -> Stats:
        return _build(cls, data, outcomes=lambda xs: tuple(_build(Outcome, o) for o in xs))


@dataclass(frozen=True)
class Event:
    id: int
    at: datetime | None
    actor: str
    kind: str
    mapping_id: int | None
    subject: str
    subject_id: int | None
    data: dict[str, Any] = field(default_factory=dict)


MappingRef = int | str | Mapping


# ---------------------------------------------------------------------------- handles


class Attempt:
    """A live estimate attempt (Case 1). Move to :attr:`p_est`, then report the check.

    Every method sends one request and updates :attr:`info`; they return ``self`` so that the
    current state is at hand (``att.right().state == "learned"``).
    """

    def __init__(self, client: ChangeCal, info: AttemptInfo) -> None:
        self._client = client
        self._info = info
        self._lock = threading.Lock()

    # the service's view
    @property
    def info(self) -> AttemptInfo:
        return self._info

    @property
    def id(self) -> int:
        return self._info.id

    @property
    def mapping_id(self) -> int:
        return self._info.mapping_id

    @property
    def state(self) -> str:
        return self._info.state

    @property
    def x_est(self) -> float:
        return self._info.x_est

    @property
    def p_est(self) -> float:
        return self._info.p_est

    @property
    def s_act(self) -> float:
        return self._info.s_act

    @property
    def clamped(self) -> bool:
        return self._info.clamped

    @property
    def expected_error(self) -> float:
        return self._info.expected_error

    @property
    def readings_advised(self) -> int:
        """Readings per channel the mapping's tolerance asks for at this estimate."""
        return self._info.readings_advised

    @property
    def advice(self) -> str | None:
        """What to send next time, when fewer readings were sent than advised."""
        return self._info.advice

    @property
    def offsets(self) -> dict[str, float]:
        """The tracked sensor offsets taken out of the readings (since the reference)."""
        return dict(self._info.offsets)

    @property
    def next_action(self) -> str:
        return self._info.next_action

    @property
    def waiting_for_person(self) -> bool:
        return self._info.waiting_for_person

    @property
    def done(self) -> bool:
        return self._info.done

    @property
    def learned(self) -> bool:
        return self._info.state == "learned"

    def __repr__(self) -> str:
        i = self._info
        return (f"<Attempt {i.id} mapping={i.mapping_id} state={i.state} "
                f"x_est={i.x_est:+.3f} p_est={i.p_est:+.3f}>")

    def _post(self, action: str, body: dict[str, Any] | None) -> Attempt:
        data = self._client._request("POST", f"/attempts/{self.id}/{action}", json=body)
        self._set(AttemptInfo.from_json(data))
        return self

    def _set(self, info: AttemptInfo) -> None:
        with self._lock:
            self._info = info

    # the controller's answers
    def right(self, measured_offset: float | None = None) -> Attempt:
        """The robot was right at ``p_est``: the part was within the tolerance of ``x_est``
        (learned as that interval). With ``measured_offset`` (``x_true - x_est`` in task
        units, at most the tolerance), when the controller can measure it, the exact point
        ``(x_est + measured_offset, s_act)`` is learned instead."""
        body: dict[str, Any] = {"right": True}
        if measured_offset is not None:
            body["measured_offset"] = _num(measured_offset)
        return self._post("check", body)

    def wrong(self, guidance: Guidance = "search") -> Attempt:
        """The robot was not at the part. ``"search"``: the controller searches and reports
        :meth:`found`; ``"manual"``: a person guides the robot (then :meth:`wait`)."""
        if guidance not in ("search", "manual"):
            raise ValidationError(f"guidance must be 'search' or 'manual', not {guidance!r}",
                                  errors=[FieldError("guidance", "must be search or manual")])
        return self._post("check", {"right": False, "guidance": guidance})

    def check(self, right: bool, guidance: Guidance | None = None,
              measured_offset: float | None = None) -> Attempt:
        """:meth:`right` or :meth:`wrong` from a boolean."""
        return self.right(measured_offset) if right else self.wrong(guidance or "search")

    def found(self, position: float) -> Attempt:
        """Report ``p_change``, the absolute position where the part was found (like ``p_ref``)."""
        return self._post("position", {"position": _num(position)})

    def confirm(self) -> Attempt:
        """A person's confirmation (needs the operator role); normally given in the browser."""
        return self._post("confirm", None)

    def reject(self, reason: str = "") -> Attempt:
        """A person's rejection: nothing is learned (operator role)."""
        return self._post("reject", {"reason": reason})

    def cancel(self, reason: str = "") -> Attempt:
        """Give the attempt up (the part left, the cell stopped): nothing is learned."""
        return self._post("cancel", {"reason": reason})

    def refresh(self) -> Attempt:
        self._set(AttemptInfo.from_json(self._client._request("GET", f"/attempts/{self.id}")))
        return self

    def wait(self, timeout: float | None = 60.0, poll: float = 0.5) -> str:
        """Poll until the attempt no longer waits for a person; return its state.

        Returns at once when nobody is being waited for. Raises :class:`WaitTimeout` (also a
        built-in ``TimeoutError``) when ``timeout`` seconds pass first; ``None`` waits forever.
        """
        if poll <= 0:
            raise ValueError("poll must be > 0 seconds")
        deadline = None if timeout is None else time.monotonic() + timeout
        self.refresh()
        while self._info.waiting_for_person:
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise WaitTimeout(
                        f"attempt {self.id} still waits for a person after {timeout:g} s "
                        f"(state {self.state}: {self.next_action})",
                        method="GET", url=self._client._url(f"/attempts/{self.id}"))
                time.sleep(min(poll, left))
            else:
                time.sleep(poll)
            self.refresh()
        return self.state


class CorrectiveLoop:
    """A live corrective loop (Case 2). Iterate for the moves; observe after each move::

        for move in loop:
            robot.move_by(move)
            loop.observe(read_sensors())

    Iteration ends when the loop is aligned or gave up; :attr:`result` says which. Used as a
    context manager, a loop left running by an exception is aborted.
    """

    def __init__(self, client: ChangeCal, info: LoopInfo) -> None:
        self._client = client
        self._info = info
        self._observed = True  # the pending move has not been handed out yet

    @property
    def info(self) -> LoopInfo:
        return self._info

    @property
    def id(self) -> int:
        return self._info.id

    @property
    def status(self) -> str:
        return self._info.status

    @property
    def running(self) -> bool:
        return self._info.status == "running"

    @property
    def move(self) -> float | None:
        """The relative move to make now; None once the loop has ended."""
        return self._info.move

    @property
    def correction(self) -> float:
        return self._info.correction

    @property
    def result(self) -> LoopResult:
        i = self._info
        return LoopResult(loop_id=i.id, status=i.status, aligned=i.status == "aligned",
                          moves=i.moves, correction=i.correction,
                          tuples_learned=i.tuples_learned, reason=i.reason, message=i.message)

    def __repr__(self) -> str:
        return f"<CorrectiveLoop {self.id} status={self.status} moves={self._info.moves}>"

    def __iter__(self) -> Iterator[float]:
        while self.running:
            if not self._observed:
                raise ConflictError(
                    f"corrective loop {self.id}: call loop.observe(readings) after each move "
                    "before asking for the next one")
            move = self._info.move
            if move is None:  # the service always gives a move while running
                return
            self._observed = False
            yield move

    def observe(self, readings: Readings) -> LoopInfo:
        """The readings after the last move; the service answers the next move, or the end.

        The readings name the move they follow (``after_move``), so a second call for one move
        is a :class:`ConflictError` instead of a second step of the loop."""
        data = self._client._request("POST", f"/loops/{self.id}/readings",
                                     json={"readings": _readings(readings),
                                           "after_move": self._info.moves + 1})
        self._info = LoopInfo.from_json(data)
        self._observed = True
        return self._info

    def abort(self, reason: str = "") -> LoopResult:
        """Stop the loop (nothing is learned); a no-op for a loop that has ended."""
        if self.running:
            try:
                data = self._client._request("POST", f"/loops/{self.id}/abort",
                                             json={"reason": reason})
                self._info = LoopInfo.from_json(data)
            except ConflictError:
                self.refresh()
        return self.result

    def refresh(self) -> LoopInfo:
        self._info = LoopInfo.from_json(self._client._request("GET", f"/loops/{self.id}"))
        return self._info

    def run(self, move: Any, read: Any) -> LoopResult:
        """Drive the whole loop with two callables: ``move(delta)`` and ``read() -> readings``."""
        for delta in self:
            move(delta)
            self.observe(read())
        return self.result

    def __enter__(self) -> CorrectiveLoop:
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if exc_type is not None and self.running:
            try:
                self.abort(f"controller error: {exc_type.__name__}")
            except ChangeCalError:
                pass


def _readings(readings: Readings) -> dict[str, Any]:
    """Channel -> a number, or a list of numbers (any sequence or numpy array: several
    readings of the channel, combined by the service)."""
    if not isinstance(readings, _MappingABC):
        raise ValidationError("readings must be a mapping of channel name to number",
                              errors=[FieldError("readings", "must be a dict")])
    return {str(k): _reading(v) for k, v in readings.items()}


def _reading(value: Any) -> Any:
    if isinstance(value, str | bytes | _MappingABC):
        return value
    if hasattr(value, "tolist") and not isinstance(value, numbers.Real):   # numpy arrays
        value = value.tolist()
    if isinstance(value, Iterable):
        return [_num(v) for v in value]
    return _num(value)


def _num(value: Any) -> Any:
    """A plain float for any real number (numpy scalars included); anything else is sent as
    it is, so that the service names the offending field in its 422."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return float(value)
    return value


# ---------------------------------------------------------------------------- the client


class ChangeCal:
    """Client of one ChangeCal service.

    ``base_url``: e.g. ``http://127.0.0.1:8000`` (``/api/v1`` is added). ``token``: an API
    token (``cc_…``), needed unless the service runs open on loopback. ``timeout``: seconds per
    request. ``retries``: further tries after a connection error, timeout or 502/503/504.
    ``backoff``: the first pause in seconds, doubled each retry (with jitter) up to
    ``max_backoff``. ``transport``: an ``httpx`` transport (tests, proxies, unix sockets).

    Thread-safe: one client may serve several threads.
    """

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

    def __enter__(self) -> ChangeCal:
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

    def mappings(self, *, include_deleted: bool = False, cell: str | None = None
                 ) -> list[Mapping]:
        """Every mapping (of ``cell``, if given), by id: fetched a page at a time."""
        data: list[dict[str, Any]] = []
        seen: set[int] = set()
        while True:
            page = self._request("GET", "/mappings", params={
                "include_deleted": include_deleted, "cell": cell, "limit": MAPPINGS_PAGE,
                "offset": len(data)})
            fresh = [d for d in page if d["id"] not in seen]
            data.extend(fresh)
            seen.update(d["id"] for d in fresh)
            # a short page is the last; a service without paging answers all of them at once
            if len(page) != MAPPINGS_PAGE or len(fresh) < len(page):
                break
        out = [Mapping.from_json(d) for d in data]
        with self._lock:
            for m in out:
                if m.deleted_at is None:
                    self._ids[m.name] = m.id
        return out

    def mapping(self, mapping: MappingRef) -> Mapping:
        """The mapping by name, id or Mapping (fresh from the service); the id is cached."""
        if isinstance(mapping, str) and mapping not in self._ids:
            return self._resolve(mapping)
        return self._remember(self._on_mapping(
            mapping, lambda mid: Mapping.from_json(self._request("GET", f"/mappings/{mid}"))))

    def create_mapping(self, **params: Any) -> Mapping:
        """A new mapping: ``name, coordinate, signal, noise_band, motion_alters_signal,
        range_lo, range_hi`` and optionally ``task_frame, unit, description, estimator,
        initial_slope, check_by, confirm_positions, max_loop_steps``."""
        return self._remember(Mapping.from_json(self._request("POST", "/mappings", json=params)))

    def ensure_mapping(self, **params: Any) -> Mapping:
        """The mapping named ``params["name"]``, created with ``params`` if it does not exist
        (an existing one is returned as it is, not changed)."""
        try:
            return self.mapping(str(params["name"]))
        except NotFoundError:
            pass
        try:
            return self.create_mapping(**params)
        except ConflictError as exc:
            if "name" not in exc.fields:
                raise
            return self.mapping(str(params["name"]))

    def update_mapping(self, mapping: MappingRef, **changes: Any) -> Mapping:
        """Change some parameters (versioned; the history keeps the old ones)."""
        old_name = mapping if isinstance(mapping, str) else None
        m = self._on_mapping(mapping, lambda mid: Mapping.from_json(
            self._request("PATCH", f"/mappings/{mid}", json=changes)))
        if old_name is not None and old_name != m.name:
            with self._lock:
                self._ids.pop(old_name, None)
        return self._remember(m)

    def delete_mapping(self, mapping: MappingRef) -> Mapping:
        """Soft delete: history stays readable, nothing new is learned."""
        m = self._on_mapping(mapping, lambda mid: Mapping.from_json(
            self._request("DELETE", f"/mappings/{mid}")))
        with self._lock:
            self._ids.pop(m.name, None)
        return m

    def export_mappings(self, *, cell: str | None = None,
                        names: Iterable[str] = ()) -> str:
        """The settings of every mapping that is not deleted (of ``cell``; of these ``names``)
        as the YAML file :meth:`apply_mappings` and ``changecal apply`` take."""
        return self._request("GET", "/mappings-file", text=True,
                             params={"cell": cell, "mapping": list(names) or None})

    def apply_mappings(self, file: str, *, dry_run: bool = True, prune: bool = False,
                       mapping: MappingRef | None = None, plan: str | None = None
                       ) -> dict[str, Any]:
        """Show the difference a file of mappings makes (``dry_run``, the default) or apply it,
        whole or not at all: ``{"dry_run", "applied", "plan", "steps", "summary"}``. ``plan``:
        the dry run's, so that a difference that changed meanwhile is refused (409).
        ``mapping``: apply the file's one mapping to this one (a rename, say). A file with
        problems is a :class:`ValidationError` naming each (``mappings[2].noise_band``)."""
        body: dict[str, Any] = {"file": file, "dry_run": dry_run, "prune": prune, "plan": plan}
        if mapping is not None:
            body["mapping_id"] = self._mapping_id(mapping)
        return self._request("POST", "/mappings-file", json=body)

    def record_reference(self, mapping: MappingRef, position: float, readings: Readings,
                         note: str = "") -> Mapping:
        """Record ``p_ref`` and the raw readings there, together (``s_ref`` follows)."""
        body = {"position": _num(position), "readings": _readings(readings), "note": note}
        return self._remember(self._on_mapping(mapping, lambda mid: Mapping.from_json(
            self._request("POST", f"/mappings/{mid}/reference", json=body))))

    def check_reference(self, mapping: MappingRef, readings: Readings) -> ReferenceCheck:
        """Readings taken with the part at the reference: is the sensor still at ``s_ref``?
        An offset beyond the noise band is drift (re-referenced under the ``auto`` policy)."""
        return ReferenceCheck.from_json(self._on_mapping(mapping, lambda mid: self._request(
            "POST", f"/mappings/{mid}/reference/check", json={"readings": _readings(readings)})))

    def drift_episodes(self, mapping: MappingRef) -> list[DriftEpisode]:
        """Every detected drift of the mapping, newest first."""
        data = self._on_mapping(mapping, lambda mid: self._request("GET", f"/mappings/{mid}/drift"))
        return [DriftEpisode.from_json(d) for d in data]

    def _drift_action(self, episode: DriftEpisode | int, action: str, reason: str
                      ) -> DriftEpisode:
        eid = episode.id if isinstance(episode, DriftEpisode) else int(episode)
        return DriftEpisode.from_json(
            self._request("POST", f"/drift/{eid}/{action}", json={"reason": reason}))

    def dismiss_drift(self, episode: DriftEpisode | int, reason: str = "") -> DriftEpisode:
        """Close an open drift episode (an operator's token); the monitor starts afresh."""
        return self._drift_action(episode, "dismiss", reason)

    def apply_drift(self, episode: DriftEpisode | int, reason: str = "") -> DriftEpisode:
        """Apply what an open drift episode proposes (an operator's token): a re-reference, or
        a sensor's tracked offset for the whole cell."""
        return self._drift_action(episode, "apply", reason)

    # ------------------------------------------------------------------ sensors of a cell

    def reference_readings(self, cell: str, readings: Readings, *,
                           mapping: MappingRef | None = None, x_uncertainty: float = 0.0,
                           pose_sigma: _MappingABC[str, float] | None = None,
                           note: str = "", measured_at: datetime | None = None) -> list[Sensor]:
        """Raw readings of ``cell``'s sensors taken while the part stood at a known pose (a
        reference moment): ``mapping``'s reference pose (its reference readings are each
        channel's baseline there), within ``± x_uncertainty`` in its task units, or with the
        pose's own σ per channel (``pose_sigma``, sensor units). Each channel's tracked offset
        is updated and applied to every mapping of the cell that reads it; returns the
        sensors as they stand now. ``measured_at`` (with a time zone): when the readings were
        taken by the controller's clock, if not when the request arrives."""
        body: dict[str, Any] = {"readings": _readings(readings), "note": note}
        if measured_at is not None:
            if measured_at.tzinfo is None:
                raise ValueError("measured_at needs a time zone (e.g. datetime.now(UTC))")
            body["measured_at"] = measured_at.isoformat()
        if mapping is not None:
            body["mapping"] = self._mapping_id(mapping)
        if x_uncertainty:
            body["x_uncertainty"] = _num(x_uncertainty)
        if pose_sigma:
            body["pose_sigma"] = {k: _num(v) for k, v in pose_sigma.items()}
        data = self._request("POST", f"/cells/{cell}/reference-readings", json=body)
        return [Sensor.from_json(d) for d in data["sensors"]]

    def sensors(self, cell: str, *, history: int = 50) -> list[Sensor]:
        """The cell's tracked sensors, with their last ``history`` updates."""
        data = self._request("GET", f"/cells/{cell}/sensors", params={"history": history})
        return [Sensor.from_json(d) for d in data]

    def reset_sensor(self, cell: str, channel: str, offset: float = 0.0,
                     reason: str = "") -> Sensor:
        """Set a sensor's offset (an operator's token; 0: its baseline again); undoable."""
        return Sensor.from_json(self._request(
            "POST", f"/cells/{cell}/sensors/{channel}/reset",
            json={"offset": _num(offset), "reason": reason}))

    def undo_sensor_reset(self, cell: str, channel: str, reason: str = "") -> Sensor:
        return Sensor.from_json(self._request(
            "POST", f"/cells/{cell}/sensors/{channel}/reset/undo", json={"reason": reason}))

    def references(self, mapping: MappingRef) -> list[Reference]:
        data = self._on_mapping(mapping,
                                lambda mid: self._request("GET", f"/mappings/{mid}/references"))
        return [_build(Reference, d) for d in data]

    # ------------------------------------------------------------------ Case 1

    def get_correction(self, mapping: MappingRef, readings: Readings) -> Estimate:
        """The estimate for these readings, without recording an attempt (nothing is learned)."""
        body = {"readings": _readings(readings)}
        return _build(Estimate, self._on_mapping(
            mapping, lambda mid: self._request("POST", f"/mappings/{mid}/estimate", json=body)))

    estimate = get_correction

    def attempt(self, mapping: MappingRef, readings: Readings) -> Attempt:
        """Start an estimate attempt: move to ``att.p_est``, then ``att.right()`` /
        ``att.wrong()``. It becomes this client's most recent attempt on the mapping."""
        body = {"readings": _readings(readings)}
        info = AttemptInfo.from_json(self._on_mapping(
            mapping, lambda mid: self._request("POST", f"/mappings/{mid}/attempts", json=body)))
        att = Attempt(self, info)
        with self._lock:
            self._last_attempt[info.mapping_id] = att
        return att

    def get_attempt(self, attempt_id: int) -> Attempt:
        return Attempt(self, AttemptInfo.from_json(
            self._request("GET", f"/attempts/{attempt_id}")))

    def last_attempt(self, mapping: MappingRef) -> Attempt | None:
        """This client's most recent attempt on the mapping, or None."""
        mid = self._mapping_id(mapping)
        with self._lock:
            return self._last_attempt.get(mid)

    def update(self, mapping: MappingRef, position: float) -> Attempt:
        """The paper's ``update(mapping, position)``: the part was found at ``position`` for
        this client's most recent attempt on ``mapping``.

        If that attempt still awaits its check, it is first reported wrong (guidance by
        search), as the paper's program calls ``update`` only after a failed grasp.
        """
        att = self.last_attempt(mapping)
        if att is None:
            raise ConflictError(f"update({mapping!r}): this client has made no attempt on that "
                                "mapping; start one with attempt()")
        if att.state == "awaiting_check":
            att.wrong(guidance="search")
        return att.found(position)

    def attempts(self, mapping: MappingRef, *, state: str | None = None, limit: int = 100,
                 offset: int = 0) -> list[AttemptInfo]:
        params = {"state": state, "limit": limit, "offset": offset}
        data = self._on_mapping(mapping, lambda mid: self._request(
            "GET", f"/mappings/{mid}/attempts", params=params))
        return [AttemptInfo.from_json(d) for d in data]

    def pending_steps(self, mapping: MappingRef | None = None) -> list[GuidanceStep]:
        """Questions waiting for a person, oldest first."""
        params = {"mapping_id": self._mapping_id(mapping) if mapping is not None else None}
        return [_build(GuidanceStep, d)
                for d in self._request("GET", "/guidance", params=params)]

    # ------------------------------------------------------------------ Case 2

    def corrective_loop(self, mapping: MappingRef, readings: Readings) -> CorrectiveLoop:
        """Start a corrective loop with the first readings; iterate it for the moves."""
        body = {"readings": _readings(readings)}
        return CorrectiveLoop(self, LoopInfo.from_json(self._on_mapping(
            mapping, lambda mid: self._request("POST", f"/mappings/{mid}/loops", json=body))))

    def get_loop(self, loop_id: int) -> CorrectiveLoop:
        loop = CorrectiveLoop(self, LoopInfo.from_json(self._request("GET", f"/loops/{loop_id}")))
        return loop

    def loops(self, mapping: MappingRef, *, status: str | None = None, limit: int = 100,
              offset: int = 0) -> list[LoopInfo]:
        params = {"status": status, "limit": limit, "offset": offset}
        data = self._on_mapping(mapping, lambda mid: self._request(
            "GET", f"/mappings/{mid}/loops", params=params))
        return [LoopInfo.from_json(d) for d in data]

    # ------------------------------------------------------------------ tuples, function, stats

    def tuples(self, mapping: MappingRef, *, source: str | None = None,
               active: bool | None = None, since: datetime | None = None,
               until: datetime | None = None, limit: int = 10_000,
               offset: int = 0) -> list[CalibrationTuple]:
        """The mapping's tuples in the order they were learned."""
        params = {"source": source, "active": active, "since": since, "until": until,
                  "limit": limit, "offset": offset}
        data = self._on_mapping(mapping, lambda mid: self._request(
            "GET", f"/mappings/{mid}/tuples", params=params))
        return [_build(CalibrationTuple, d) for d in data]

    def add_tuple(self, mapping: MappingRef, x: float, s: float | None = None, *,
                  readings: Readings | None = None, note: str = "",
                  x_uncertainty: float = 0.0) -> CalibrationTuple:
        """Add one tuple by hand (source ``seed``): ``x`` and either ``s`` or raw readings;
        ``x_uncertainty`` > 0 when x is known only to within ``± x_uncertainty``."""
        body = _tuple_body(x, s, readings, note)
        if x_uncertainty:
            body["x_uncertainty"] = _num(x_uncertainty)
        return _build(CalibrationTuple, self._on_mapping(mapping, lambda mid: self._request(
            "POST", f"/mappings/{mid}/tuples", json=body)))

    def import_tuples(self, mapping: MappingRef, tuples: Iterable[Any], *,
                      dry_run: bool = False, chunk_size: int = 10_000) -> ImportResult:
        """Seed tuples: ``(x, s)`` pairs or dicts ``{"x", "s" | "readings", "x_uncertainty",
        "note"}``.

        Sent in chunks of at most ``chunk_size`` (the service's limit is 10,000); each chunk
        is all or nothing, and a failed chunk stops the import with the earlier ones kept.
        """
        if not 1 <= chunk_size <= 10_000:
            raise ValueError("chunk_size must be between 1 and 10000")
        mid = self._mapping_id(mapping)
        items = [_tuple_item(t) for t in tuples]
        imported, out = 0, []
        for start in range(0, len(items), chunk_size):
            body = {"tuples": items[start:start + chunk_size], "dry_run": dry_run}
            res = self._request("POST", f"/mappings/{mid}/tuples/import", json=body)
            imported += res["imported"]
            out.extend(_build(CalibrationTuple, d) for d in res["tuples"])
        return ImportResult(imported=imported, dry_run=dry_run, tuples=tuple(out))

    def discard_tuple(self, tuple_id: int, reason: str = "") -> CalibrationTuple:
        return _build(CalibrationTuple, self._request(
            "POST", f"/tuples/{tuple_id}/discard", json={"reason": reason}))

    def restore_tuple(self, tuple_id: int, reason: str = "") -> CalibrationTuple:
        return _build(CalibrationTuple, self._request(
            "POST", f"/tuples/{tuple_id}/restore", json={"reason": reason}))

    def change_function(self, mapping: MappingRef, at: datetime | None = None,
                        points: int = 200) -> ChangeFunction:
        """``f_est`` sampled over the range, as it stands now or as it stood ``at``."""
        params = {"at": at, "points": points}
        return ChangeFunction.from_json(self._on_mapping(mapping, lambda mid: self._request(
            "GET", f"/mappings/{mid}/function", params=params)))

    def stats(self, mapping: MappingRef) -> Stats:
        return Stats.from_json(self._on_mapping(
            mapping, lambda mid: self._request("GET", f"/mappings/{mid}/stats")))

    def events(self, mapping: MappingRef | None = None, *, after: int = 0,
               kind: str | None = None, limit: int = 1000) -> list[Event]:
        params = {"after": after, "kind": kind, "limit": limit}
        if mapping is None:
            data = self._request("GET", "/events", params=params)
        else:
            data = self._on_mapping(mapping, lambda mid: self._request(
                "GET", f"/mappings/{mid}/events", params=params))
        return [_build(Event, d) for d in data]

    # ------------------------------------------------------------------ system

    def health(self) -> dict[str, Any]:
        return self._request("GET", "/health")

    def whoami(self) -> dict[str, Any]:
        return self._request("GET", "/whoami")


# ---------------------------------------------------------------------------- helpers


def _param(value: Any) -> Any:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, datetime):
        if value.tzinfo is None:
            value = value.replace(tzinfo=UTC)
        return value.isoformat()
    return value


def _retry_after(value: str | None) -> float | None:
    """Seconds from a Retry-After header (delta-seconds or an HTTP date)."""
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return max(0.0, (when - datetime.now(UTC)).total_seconds())


def _tuple_body(x: float, s: float | None, readings: Readings | None, note: str) -> dict:
    body: dict[str, Any] = {"x": _num(x), "note": note}
    if s is not None:
        body["s"] = _num(s)
    if readings is not None:
        body["readings"] = _readings(readings)
    return body


def _tuple_item(item: Any) -> dict[str, Any]:
    if isinstance(item, _MappingABC):
        return dict(item)
    x, s = item
    return {"x": _num(x), "s": _num(s)}
