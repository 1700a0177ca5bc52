"""What the service answers, as frozen dataclasses: mappings, references, estimates,
attempts, loops, tuples, the change function, statistics, events and sensors. Built from
the JSON with known fields only (the service may add fields)."""

from __future__ import annotations

from collections.abc import Mapping as _MappingABC
from dataclasses import dataclass, field, fields
from datetime import datetime
from typing import Any, TypeVar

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
