"""API schemas: what goes over the wire, apart from the table models.

Numbers are strict and finite: a string for a number, a boolean, NaN or an infinity is a 422
naming the field. ``XCreate`` / ``XUpdate`` come in, ``XPublic`` goes out.
"""

from __future__ import annotations

import re
from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainValidator,
    Strict,
    StringConstraints,
    TypeAdapter,
    ValidationError,
    WithJsonSchema,
    field_validator,
)

from changecal import names
from changecal.method import ESTIMATOR_KINDS, ExpressionError, Guidance, parse_expression
from changecal.method.readings import MAX_READINGS  # readings of one channel in one request

MAX_ABS = 1e12  # readings, positions and signals beyond this are not sensor values

Number = Annotated[float, Strict(), AllowInfNan(False), Field(ge=-MAX_ABS, le=MAX_ABS)]
Bool = Annotated[bool, Strict()]
# A user-given name (changecal.names): control and bidirectional control characters and names
# without a visible character are refused, with a message saying which character (the schema's
# pattern says the same); surrounding spaces are removed and the name is stored in NFC.
Name = Annotated[
    str,
    StringConstraints(min_length=1, max_length=names.MAX_LENGTH),
    AfterValidator(names.clean),
    Field(json_schema_extra={"pattern": names.NAME_PATTERN}),
]
Text = Annotated[str, StringConstraints(max_length=2000)]
Channel = Annotated[str, StringConstraints(min_length=1, max_length=64)]
#: A cell's name: like every name (1-200 characters, no control characters, not blank), and
#: without "/" (it is a segment of /cells/{cell}/...).
CELL_PATTERN = names.pattern("/")


def clean_cell(value: str) -> str:
    """A cell's name as stored (and as the path /cells/{cell}/... is read)."""
    return names.clean(value, also_refused="/")


CellName = Annotated[
    str,
    StringConstraints(min_length=1, max_length=names.MAX_LENGTH),
    AfterValidator(clean_cell),
    Field(json_schema_extra={"pattern": CELL_PATTERN}),
    Field(description="The cell whose physical sensors the signal's channels name (e.g. "
          "`cell-3`): a sensor's tracked offset applies to every mapping of its cell that "
          "reads it, and to no other. No \"/\"."),
]
#: A channel as the signal expressions spell it (and the path /cells/{cell}/sensors/{channel}).
CHANNEL_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]{0,63}$"
_NUMBER = TypeAdapter(Number)


def _reading_value(v: Any) -> float | list[float]:
    """One finite number, or a list of 1 to 100 of them (several readings of one channel)."""
    if isinstance(v, list):
        if not 1 <= len(v) <= MAX_READINGS:
            raise ValueError(f"must be a number or a list of 1 to {MAX_READINGS} numbers, "
                             f"got a list of {len(v)}")
        out = []
        for i, item in enumerate(v):
            try:
                out.append(_NUMBER.validate_python(item))
            except ValidationError as exc:
                msg = exc.errors()[0]["msg"]
                raise ValueError(f"reading {i}: {msg}") from None
        return out
    try:
        return _NUMBER.validate_python(v)
    except ValidationError as exc:
        raise ValueError(exc.errors()[0]["msg"] + f" (or a list of 1 to {MAX_READINGS} "
                         "numbers)") from None


_NUMBER_SCHEMA = {"type": "number", "minimum": -MAX_ABS, "maximum": MAX_ABS}
ReadingValue = Annotated[
    float | list[float],
    PlainValidator(_reading_value),
    WithJsonSchema({"anyOf": [_NUMBER_SCHEMA, {"type": "array", "items": _NUMBER_SCHEMA,
                                               "minItems": 1, "maxItems": MAX_READINGS}]}),
]
Readings = Annotated[
    dict[Channel, ReadingValue],
    Field(
        min_length=1,
        max_length=16,
        description="Raw readings by channel name: one number, or a list of 1 to 100 readings "
                    "of the channel (combined robustly by the service), e.g. "
                    "{\"sensor1\": [512, 509, 515], \"sensor2\": 498}.",
        examples=[{"sensor1": 512.0, "sensor2": 498.0}, {"sensor1": [512.0, 509.0, 515.0]}],
    ),
]


_ISO_DATETIME = re.compile(r"\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}")


# "+02:00" in a query string that was not percent-encoded arrives as " 02:00"
_PLUS_AS_SPACE = re.compile(r"\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}(:\d{2}(\.\d+)?)? \d{2}(:?\d{2})?$")


def _iso_datetime(v: Any) -> Any:
    """Only an ISO 8601 date-time, as the schema says (pydantic would take 0.5 as a timestamp)."""
    if isinstance(v, str):
        if not _ISO_DATETIME.match(v):
            raise ValueError("must be an ISO 8601 date-time, e.g. 2024-05-01T12:00:00Z")
        if _PLUS_AS_SPACE.match(v):
            raise ValueError(f"'{v}': the '+' of the time zone arrived as a space; in a query "
                             "string send it as %2B (2024-05-01T12:00:00%2B02:00), or use Z "
                             "for UTC")
    return v


def _with_zone(v: datetime) -> datetime:
    """A date-time names its time zone (RFC 3339, as the schema's format says): without one it
    could be any of 26 hours, and the service will not guess."""
    if v.tzinfo is None or v.utcoffset() is None:
        raise ValueError("must name its time zone: end it with Z (UTC) or an offset such as "
                         "+02:00, e.g. 2024-05-01T12:00:00Z")
    return v


#: A date-time of a query or a body: ISO 8601 with a time zone (Z or ±hh:mm), else a 422.
IsoDateTime = Annotated[datetime, BeforeValidator(_iso_datetime), AfterValidator(_with_zone)]


class Coordinate(StrEnum):
    translation_x = "translation_x"
    translation_y = "translation_y"
    translation_z = "translation_z"
    rotation_x = "rotation_x"
    rotation_y = "rotation_y"
    rotation_z = "rotation_z"

    @property
    def default_unit(self) -> str:
        return "mm" if self.value.startswith("translation") else "deg"


EstimatorName = Literal[ESTIMATOR_KINDS]  # type: ignore[valid-type]
#: New mappings pick their estimator by cross-validated error where the method offers that.
DEFAULT_ESTIMATOR = "auto" if "auto" in ESTIMATOR_KINDS else "rational"


class CheckBy(StrEnum):
    sensor = "sensor"
    person = "person"


GuidanceMode = Guidance  # how the true position is found after a wrong estimate

def _valid_signal(v: str) -> str:
    """The expression in its canonical form (or as typed, when that form would be too long)."""
    try:
        canonical = parse_expression(v).canonical()
    except ExpressionError as exc:
        raise exc.with_traceback(None) from None  # a ValueError: the 422 names its column
    return canonical if len(canonical) <= 500 else v


SignalText = Annotated[
    str,
    StringConstraints(min_length=1, max_length=500),
    AfterValidator(_valid_signal),
    Field(description="Linear combination of sensor channels, e.g. `sensor1 - sensor2`."),
]
NoiseBand = Annotated[
    Number,
    Field(gt=0, description="Smallest change of the signal from the reference that counts as a "
          "change, in the signal's unit (`signal_unit`; the paper's SNR)."),
]
Slope = Annotated[Number, Field(description="Slope of the initial straight line, in signal units "
                                "per task unit; never 0.", json_schema_extra={"not": {"const": 0}})]

Tolerance = Annotated[
    Number,
    Field(gt=0, description="Task tolerance, in task units: how close is close enough (the "
          "±10 mm a vacuum cup forgives, the ±2° an alignment must reach). At most the range "
          "span. Left out: derived from the range and the noise band (`tolerance_source` "
          "says `derived`)."),
]
XUncertainty = Annotated[
    Number,
    Field(ge=0, description="Half-width of the interval the true x lies in, in task units: "
          "0 = x is exact (search, guidance, loop, seed, a measured offset); > 0 = the truth "
          "lies within x ± x_uncertainty (a confirmed estimate: the tolerance at the time)."),
]

UnitText = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=20)]
#: The signal's unit: the unit of the readings, the noise band and the reference signal ("N"
#: for a force sensor, "V", "counts" for an ADC). Like a name (no control characters, not blank),
#: 1 to 20 characters.
SIGNAL_UNIT_MAX = 20
DEFAULT_SIGNAL_UNIT = "counts"
SignalUnit = Annotated[
    str,
    StringConstraints(min_length=1, max_length=SIGNAL_UNIT_MAX),
    AfterValidator(names.clean),
    Field(json_schema_extra={"pattern": names.NAME_PATTERN}),
    Field(description="The signal's unit: what the readings, the noise band and the reference "
          "signal are measured in, e.g. `N` for a force sensor, `V`, `counts` for an ADC (the "
          "default). 1 to 20 characters.", examples=["N"]),
]


def _json_integer(v: Any) -> Any:
    """A JSON integer: 20 or 20.0 (JSON Schema counts both), never true, "20" or 20.5."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError("must be an integer")
    if isinstance(v, float):
        if not v.is_integer():
            raise ValueError("must be an integer")
        return int(v)
    return v


LoopSteps = Annotated[int, Field(ge=1, le=100, description="Most corrective moves one loop may "
                                 "make before it gives up."), BeforeValidator(_json_integer)]


DriftPolicyName = Annotated[
    Literal["none", "window", "forgetting", "auto"],
    Field(description="What happens when the sensor drifts: `none` (the paper: every tuple counts "
          "alike, drift is only reported), `window` (only the newest `drift_window` tuples, "
          "and with `drift_window_age_s` > 0 only those younger than that), `forgetting` "
          "(a tuple's weight halves every `drift_half_life` newer tuples), `auto` (on detected "
          "drift: re-reference for an offset, then newer tuples outweigh older ones until they "
          "agree)."),
]
DriftWindow = Annotated[int, Field(ge=2, le=10_000_000, description="Tuples the `window` policy "
                                   "keeps (the newest)."), BeforeValidator(_json_integer)]
DriftWindowAge = Annotated[Number, Field(ge=0, le=1e9, description="Seconds: the `window` policy "
                                         "also drops tuples older than this; 0 = no age limit.")]
DriftHalfLife = Annotated[Number, Field(gt=0, le=1e9, description="Tuples: under `forgetting` a "
                                        "tuple weighs half as much per this many newer ones.")]


class Strict_(BaseModel):
    model_config = ConfigDict(extra="forbid")


class MappingBase(Strict_):
    name: Name
    description: Text = ""
    task_frame: Name = "world"
    cell: CellName = "default"
    coordinate: Coordinate
    unit: UnitText | None = None
    signal: SignalText
    signal_unit: SignalUnit = DEFAULT_SIGNAL_UNIT
    noise_band: NoiseBand
    motion_alters_signal: Bool
    range_lo: Number
    range_hi: Number
    estimator: EstimatorName = DEFAULT_ESTIMATOR  # type: ignore[assignment]
    initial_slope: Slope = 1.0
    check_by: CheckBy = CheckBy.sensor
    confirm_positions: Bool = False
    max_loop_steps: LoopSteps = 20
    drift_policy: DriftPolicyName = "auto"
    drift_window: DriftWindow = 50
    drift_window_age_s: DriftWindowAge = 0.0
    drift_half_life: DriftHalfLife = 30.0
    tolerance: Tolerance | None = None

    @field_validator("initial_slope")
    @classmethod
    def _slope_nonzero(cls, v: float) -> float:
        if v == 0:
            raise ValueError("must not be 0 (the initial line would have no inverse)")
        return v


class MappingCreate(MappingBase):
    """A new mapping: every parameter of the paper's Table 2, plus how ChangeCal estimates."""


class MappingUpdate(Strict_):
    """Fields to change; the rest stay as they are. ``null`` is not a value: leave a field out.

    (The fields default to None only to tell "left out" apart; the schema does not allow null.)
    """

    name: Name = None  # type: ignore[assignment]
    description: Text = None  # type: ignore[assignment]
    task_frame: Name = None  # type: ignore[assignment]
    cell: CellName = None  # type: ignore[assignment]
    coordinate: Coordinate = None  # type: ignore[assignment]
    unit: UnitText = None  # type: ignore[assignment]
    signal: SignalText = None  # type: ignore[assignment]
    signal_unit: SignalUnit = None  # type: ignore[assignment]
    noise_band: NoiseBand = None  # type: ignore[assignment]
    motion_alters_signal: Bool = None  # type: ignore[assignment]
    range_lo: Number = None  # type: ignore[assignment]
    range_hi: Number = None  # type: ignore[assignment]
    estimator: EstimatorName = None  # type: ignore[assignment]
    initial_slope: Slope = None  # type: ignore[assignment]
    check_by: CheckBy = None  # type: ignore[assignment]
    confirm_positions: Bool = None  # type: ignore[assignment]
    max_loop_steps: LoopSteps = None  # type: ignore[assignment]
    drift_policy: DriftPolicyName = None  # type: ignore[assignment]
    drift_window: DriftWindow = None  # type: ignore[assignment]
    drift_window_age_s: DriftWindowAge = None  # type: ignore[assignment]
    drift_half_life: DriftHalfLife = None  # type: ignore[assignment]
    tolerance: Tolerance = None  # type: ignore[assignment]

    @field_validator("initial_slope")
    @classmethod
    def _slope_nonzero(cls, v: float) -> float:
        if v == 0:
            raise ValueError("must not be 0 (the initial line would have no inverse)")
        return v


class ReferenceCreate(Strict_):
    position: Annotated[Number, Field(description="p_ref: the reference position in the "
                                      "mapping's coordinate (mm or deg).")]
    readings: Readings
    note: Text = ""


class ReferencePublic(BaseModel):
    id: int
    mapping_id: int
    position: float
    readings: dict[str, float] = Field(description="The combined reading of each channel.")
    readings_used: int = Field(default=1, description="Readings per channel it was recorded "
                               "from (the fewest of any channel).")
    noise_sigma: float | None = Field(default=None, description="σ of one reading of the "
                                      "signal, measured from the spread of the readings (at "
                                      "least 3 per channel); null otherwise.")
    s_ref: float
    offsets: dict[str, float] = Field(default={}, description="The applied offset of each "
                                      "tracked sensor of the cell when it was recorded; later "
                                      "answers subtract only what changed since.")
    auto_offset: float | None = Field(default=None, description="null: recorded (or a "
                                      "re-reference accepted) by a person. A number: a "
                                      "re-reference ChangeCal made by itself, and how far it "
                                      "has moved s_ref by itself in all since the last "
                                      "reference a person recorded or accepted (at most "
                                      "drift_auto_max_bands noise bands).")
    note: str
    actor: str
    recorded_at: datetime


class AppliedOffsets(BaseModel):
    """The sensor offsets an answer subtracted from the readings, and the reference they are
    relative to."""

    reference_id: int | None = Field(default=None, description="The reference (its s_ref and "
                                     "its offsets) the signal was taken against.")
    offsets: dict[str, float] = Field(
        default={}, description="Per tracked channel of the signal: its applied offset now "
        "minus the one when the reference was recorded, subtracted from the readings (sensor "
        "units). Empty: no channel of the signal is tracked.")
    offset_s: float = Field(default=0.0, description="What the offsets moved the signal by "
                            "(signal units): Σ coefficient × offset.")


class DriftAction(BaseModel):
    at: datetime
    action: str = Field(description="re_referenced, down_weighted, retired, reported, "
                                    "needs_operator, applied, resolved, dismissed")
    message: str


class DriftProposal(BaseModel):
    """A re-reference that was not made automatically, and why."""

    offset_s: float = Field(description="Move s_ref by this (signal units).")
    offset_x: float = Field(description="Its size at the reference (task units).")
    x_shift: float | None = Field(default=None, description="For a shift: the tuples from "
                                  "before the drift would move by -x_shift (task units).")
    since_tuple_id: int | None = None
    reason: str = Field(description="Why ChangeCal did not apply it by itself.")
    source: str = Field(description="residuals, reference_check, or sensor (a tracked sensor "
                        "offset that moved by more than ChangeCal applies in one update)")
    proposed_at: datetime
    cell: str | None = Field(default=None, description="source sensor: the sensor's cell.")
    channel: str | None = Field(default=None, description="source sensor: its channel.")
    sensor_offset: float | None = Field(default=None, description="source sensor: applying "
                                        "sets the sensor's applied offset to this (its tracked "
                                        "estimate), for every mapping of the cell.")


class DriftEpisodePublic(BaseModel):
    """A detected drift: when, how large (signal and task units), what was done, how it ended."""

    id: int
    mapping_id: int
    status: Literal["open", "resolved", "dismissed"]
    source: Literal["residuals", "reference_check", "sensor"] = Field(
        description="What detected it: a consistent run of residuals of learned tuples, a "
                    "reference check, or a tracked sensor of the cell whose offset moved by "
                    "more than ChangeCal applies in one update.")
    kind: Literal["offset", "shift", "shape"] = Field(
        description="offset: the signal moved by a constant (re-referencing fixes it); shift: "
                    "the part's position moved by a constant (a fixture moved along the "
                    "coordinate: the tuples are shifted and the reference re-recorded); shape: "
                    "neither explained it, the curve itself changed.")
    policy: str
    detected_at: datetime
    since_tuple_id: int | None = Field(description="The first tuple learned after the drift "
                                       "began (the CUSUM's change point).")
    since_at: datetime | None
    direction: int = Field(description="+1: true positions lie above the estimates, -1 below.")
    statistic: float = Field(description="The CUSUM sum that crossed the threshold, in σ.")
    residuals: int = Field(description="Learned tuples in the run that raised the alarm.")
    offset_s: float = Field(description="Median signal residual of the run (signal units).")
    offset_x: float = Field(description="Median position residual of the run (task units).")
    unit: str
    alarms: int
    actions: list[DriftAction]
    message: str
    reference_before_id: int | None
    reference_after_id: int | None
    resolved_at: datetime | None
    resolution: str | None
    needs_operator: bool = Field(
        default=False,
        description="True while the episode waits for an operator: `auto` did not re-reference "
                    "by itself (a Case 2 mapping's own residuals, or an offset of more than a "
                    "few noise bands). Apply the proposal (POST /drift/{id}/apply) or dismiss "
                    "the episode.")
    proposal: DriftProposal | None = Field(
        default=None, description="The re-reference waiting for an operator, if any.")


class ReferenceCheckIn(Strict_):
    """Readings taken with the part at the reference (x = 0): does the sensor still read s_ref?"""

    readings: Readings


class ReferenceCheckPublic(AppliedOffsets):
    mapping_id: int
    s_raw: float
    s_ref: float
    offset: float = Field(description="s_raw - s_ref: 0 when nothing drifted.")
    offset_x: float = Field(description="Where the current function would place the part "
                            "for this offset, in task units (0 when nothing drifted).")
    within_noise_band: bool
    re_referenced: bool
    readings_used: int = Field(default=1, description="Readings per channel combined (the "
                               "fewest of any channel).")
    episode: DriftEpisodePublic | None


class MappingPublic(BaseModel):
    id: int
    name: str
    description: str
    task_frame: str
    cell: str
    coordinate: Coordinate
    unit: str
    signal: str
    signal_unit: str = Field(description="The signal's unit (readings, noise band, "
                             "s_ref), e.g. `N`.")
    channels: list[str]
    noise_band: float
    motion_alters_signal: bool
    case: Literal["estimate", "corrective_loop"]
    range_lo: float
    range_hi: float
    estimator: EstimatorName
    initial_slope: float
    check_by: CheckBy
    confirm_positions: bool
    max_loop_steps: int
    drift_policy: str
    drift_window: int
    drift_window_age_s: float
    drift_half_life: float
    drift: DriftEpisodePublic | None = Field(
        description="The open drift episode, if the sensor drifted and it is not resolved yet.")
    drift_statistic: float = Field(description="The drift monitor's current sum, in σ (it "
                                   "alarms above 6).")
    tolerance: float = Field(description="Task tolerance (task units): how close is close "
                             "enough.")
    tolerance_source: Literal["set", "derived"] = Field(
        description="set: given by the integrator; derived: ChangeCal derived it from the "
                    "range and the noise band (2 · noise band / |initial slope|, within 1 % "
                    "and 10 % of the range span): set it to what the task forgives.")
    noise_sigma: float = Field(description="σ of one reading of the signal (signal units).")
    noise_sigma_source: Literal["reference", "readings", "noise_band"] = Field(
        description="reference: measured from the reference's readings (several per "
                    "channel); readings: from the spread of requests with several readings "
                    "per channel (and the reference's); noise_band: not measured yet, the "
                    "noise band / 3.")
    reference: ReferencePublic | None
    revision: int
    active_tuples: int
    pending_steps: int
    created_at: datetime
    updated_at: datetime
    deleted_at: datetime | None


class LatestReadings(BaseModel):
    mapping_id: int
    readings: dict[str, float]
    at: datetime
    source: str = Field(description="What the controller sent them with (estimate, attempt, "
                        "corrective_loop).")


class ReadingsIn(Strict_):
    readings: Readings


class LoopReadingsIn(Strict_):
    """The readings taken after making one move of a corrective loop."""

    readings: Readings
    after_move: Annotated[int, Field(
        ge=1, le=10_000,
        description="The number of the move these readings were taken after: the loop's "
                    "`move_number` in the answer that gave the move (1 after the first move). "
                    "A reading for a move the loop has moved past (a second post of one reading, "
                    "or a lost answer retried without an Idempotency-Key) is a 409, so that one "
                    "robot move is never counted twice.")]


class IgnoredChannels(BaseModel):
    ignored_channels: list[str] = Field(
        default_factory=list,
        description="Channels in the request's readings that this mapping does not read: "
                    "ignored (so one readings dict of the cell can go to every mapping). Set in "
                    "the answer to the request that sent them.")


class ReadingsAdvice(IgnoredChannels):
    readings_used: int = Field(description="Readings per channel the estimate combined (the "
                               "fewest of any channel).")
    readings_advised: int = Field(description="Readings per channel that make the noise "
                                  "alone move the estimate by at most half the tolerance "
                                  "(3σ/(√m·|slope of f_est at x_est|) ≤ tolerance/2), at most "
                                  "50.")
    advice: str | None = Field(description="When fewer readings were sent than advised: what "
                               "to send and why.")


class EstimatePublic(ReadingsAdvice, AppliedOffsets):
    mapping_id: int
    s_raw: float = Field(description="The signal from the readings as sent, before the "
                         "reference and the sensor offsets.")
    s: float = Field(description="The signal relative to the reference: s_raw - offset_s - "
                     "s_ref.")
    change_detected: bool
    x_est: float = Field(description="Estimated displacement from p_ref, in the mapping's unit.")
    p_est: float = Field(description="p_ref + x_est: where to move.")
    clamped: bool = Field(description="x_est was cut to the mapping's range.")
    expected_error: float = Field(description="Expected error of x_est in the mapping's unit.")
    unit: str
    estimator: str = Field(description="The estimator actually used (with `auto`: the kind "
                           "it chose).")
    tuples_used: int
    revision: int
    tolerance: float


PoseSigma = Annotated[Number, Field(ge=0)]


class ReferenceReadingsIn(Strict_):
    """Raw readings of a cell's sensors taken while the part stood at a known pose: a
    reference moment (in the paper's cell: sensor 1 while the Rotation loop holds the rod at
    p_ref). Each channel's offset is what it reads there more than its baseline."""

    readings: Readings
    mapping: Annotated[int, Field(ge=1, le=2**62)] | None = Field(
        default=None, description="The part stands at this mapping's reference pose (x = 0): "
        "its reference's readings, less the offsets then applied, are each channel's "
        "baseline there. Without it: the sensor's own baseline (the first reference reading "
        "of the channel, taken as offset 0).")
    x_uncertainty: XUncertainty = Field(
        default=0.0, description="How far from that pose the part may be (± in the task units "
        "of `mapping`, e.g. the grasp's own offset in the cup): its effect on each channel the "
        "mapping reads alone is |f'(0)| · x_uncertainty / √3, added to the readings' noise.")
    pose_sigma: dict[Channel, PoseSigma] = Field(
        default={}, max_length=16, description="The pose's own uncertainty per channel, in "
        "sensor units (1 σ), instead of deriving it from x_uncertainty.")
    note: Text = Field(default="", description="Where the part was, in words.")
    measured_at: IsoDateTime | None = Field(
        default=None, description="When the readings were taken, by the controller's clock "
        "(with its time zone); default: when the request arrives. The offset's random walk "
        "runs on these times (a simulated cell sends its simulated clock). At most "
        "`clock_skew_seconds` ahead of the service's clock; one before the sensor's last "
        "update counts as that update's time.")


class SensorUpdatePublic(BaseModel):
    id: int
    at: datetime
    kind: str = Field(description="reading, reset, undo, applied (a proposal an operator "
                      "applied) or dismissed")
    mapping_id: int | None = Field(description="The mapping whose reference pose the reading "
                                   "was taken at.")
    reading: float | None = Field(description="The combined reading.")
    readings_used: int
    observation: float | None = Field(description="The offset it observed: reading − baseline.")
    variance: float | None = Field(description="The observation's variance (σ²/m + pose).")
    z: float | None = Field(description="The innovation in σ; beyond the gate an outlier.")
    weight: float | None
    outlier: bool
    step: bool = Field(description="This reading completed a run of outliers on one side: "
                       "taken as a step of the sensor.")
    estimate: float = Field(description="The tracked offset after it.")
    estimate_sigma: float
    applied_before: float
    applied: float = Field(description="The offset applied to the cell's mappings after it.")
    capped: bool = Field(description="The applied offset followed the estimate only as far "
                         "as ChangeCal changes it by itself (max_step in one update, and from "
                         "the decided offset).")
    note: str
    actor: str


class SensorPublic(BaseModel):
    """A physical sensor of a cell and its tracked offset."""

    id: int
    cell: str
    channel: str
    baseline: float = Field(description="The reading at its reference pose at offset 0.")
    offset: float = Field(description="The offset applied to every mapping of the cell that "
                          "reads this channel (sensor units).")
    decided_offset: float = Field(description="The offset a person last set (a reset) or "
                                  "accepted (a proposal applied); 0 until then. By itself "
                                  "ChangeCal keeps the applied offset within ± `max_step` of "
                                  "it; beyond, an operator decides.")
    estimate: float = Field(description="The tracker's estimate of the offset; the applied "
                            "offset follows it by at most `max_step` per update, and at most "
                            "`max_step` away from `decided_offset`.")
    sigma: float = Field(description="The estimate's standard deviation (sensor units).")
    pending: float = Field(description="estimate − offset: what is not applied (yet).")
    max_step: float | None = Field(description="The most the applied offset changes by itself, "
                                   "in one update and in all from `decided_offset`: "
                                   "drift_auto_max_bands × the smallest noise band "
                                   "per unit of this channel among the mappings that read it; "
                                   "null while no mapping reads it.")
    noise_sigma: float | None = Field(description="σ of one reading, from the spread of "
                                      "reference readings (at least 3 per post).")
    readings: int = Field(description="Reference readings used so far.")
    outliers: int
    steps: int
    mappings: list[int] = Field(description="The cell's mappings that read this channel.")
    needs_operator: bool = Field(description="The estimate lies beyond what ChangeCal applies "
                                 "by itself: the rest waits for an operator on these "
                                 "mappings' drift episodes (apply or dismiss).")
    created_at: datetime
    updated_at: datetime
    last_reading_at: datetime | None
    history: list[SensorUpdatePublic] = Field(description="Its updates, newest first.")


class ReferenceReadingsPublic(BaseModel):
    cell: str
    sensors: list[SensorPublic] = Field(description="The sensors the readings updated, with "
                                        "the update each got first in its history.")


class SensorResetIn(Strict_):
    offset: Number = Field(default=0.0, description="The offset to set (sensor units; 0: the "
                           "baseline again).")
    reason: Annotated[str, StringConstraints(strip_whitespace=True, max_length=2000)] = ""


class GuidanceStepPublic(BaseModel):
    id: int
    attempt_id: int
    attempt_number: int = Field(description="The attempt's number within its mapping (1, 2, …).")
    mapping_id: int
    kind: str
    prompt: str
    status: str
    answer: str | None
    answered_by: str | None
    created_at: datetime
    answered_at: datetime | None


class AttemptPublic(ReadingsAdvice, AppliedOffsets):
    id: int
    number: int = Field(description="The attempt's number within its mapping (1, 2, …), what "
                                    "people read; the API addresses it by `id`.")
    mapping_id: int
    state: str
    next_action: str = Field(description="What the controller (or a person) does next.")
    waiting_for_person: bool
    readings: dict[str, float]
    s_act: float
    x_est: float
    p_est: float
    clamped: bool
    expected_error: float
    check_by: CheckBy
    guidance: GuidanceMode | None
    found_position: float | None
    found_x: float | None
    measured_offset: float | None = Field(description="The remaining offset the controller "
                                          "measured after a right guess (task units).")
    right_first_time: bool | None
    reason: str | None
    tuple_id: int | None
    steps: list[GuidanceStepPublic]
    actor: str
    created_at: datetime
    updated_at: datetime
    finished_at: datetime | None


class AttemptCheck(Strict_):
    right: Bool = Field(description="Was the robot at the part when it moved to p_est?")
    guidance: GuidanceMode | None = Field(
        default=None, description="When wrong: how the true position is found (default search)."
    )
    measured_offset: Annotated[Number, Field(description=
        "Only with right = true, when the controller can measure it (a second sensor, the "
        "gripper): x_true - x_est, task units, |offset| ≤ the tolerance. The tuple is then "
        "(x_est + measured_offset, s), exact, instead of the interval x_est ± tolerance.")
    ] | None = None


class AttemptPosition(Strict_):
    position: Annotated[Number, Field(description="p_change: where the part really is, in the "
                                      "mapping's coordinate (absolute, like p_ref).")]


class ReasonIn(Strict_):
    reason: Annotated[str, StringConstraints(strip_whitespace=True, max_length=2000)] = ""


#: Which way a corrective loop's move goes (method/loop.py, paper §4.1): ``move`` is the relative
#: change of the coordinate the robot applies, Δ = c_{k+1} − c_k, with the correction c defined
#: by what the signal then reads.
LOOP_MOVE_DESCRIPTION = (
    "A relative move, in the mapping's unit along its coordinate: the change Δ = c_{k+1} − "
    "c_k of the correction c that the robot applies, from where it stands, not a position. "
    "Sign: after the cumulative correction c the signal reads "
    "f(x* − c), x* being the part's displacement from the reference (the x of the tuples) when "
    "the loop began; a move of +Δ takes Δ out of that displacement, so a part displaced by +5 "
    "gets moves that add up to +5. A robot that carries the part back towards the reference "
    "pose (the paper's gripped rod) therefore moves the part by −Δ along the coordinate; one "
    "that moves its tool or sensors to meet the part moves them by +Δ.")
LOOP_CORRECTION_DESCRIPTION = (
    "The cumulative correction c (the sum of the moves, same sign as `move`); once aligned it "
    "is the part's displacement x* from the reference as the loop measured it.")


class LoopStepPublic(BaseModel):
    k: int
    correction: float = Field(description="The cumulative correction c_k at which this "
                              "reading was taken (0 for the first). " + LOOP_CORRECTION_DESCRIPTION)
    reading: float
    readings: dict[str, float]
    readings_used: int = Field(default=1, description="Readings per channel combined (the "
                               "fewest of any channel).")
    move: float | None = Field(description="The move answered after this reading (null: the "
                               "loop ended here). " + LOOP_MOVE_DESCRIPTION)
    method: str | None
    at: datetime


class DroppedTuplePublic(BaseModel):
    x: float
    s: float
    reason: str


class LoopUnwinding(BaseModel):
    """What an aligned loop taught: the root its tuples were unwound at, and what was dropped."""

    root_method: Literal["residual_corrected", "paper", "none"] = Field(
        description="residual_corrected: the root is C' = C + f_est⁻¹(s_k) (the final reading's "
                    "residual was within the noise band's reach and C' inside the range); "
                    "paper: the final correction C itself; none: nothing to unwind.")
    root_reason: str
    correction: float | None = Field(description="The final correction C.")
    root: float | None = Field(description="The root the tuples were unwound at.")
    residual: float | None = Field(description="f_est⁻¹(s_k), when evaluated.")
    tuples: list[list[float]] = Field(description="The (x, s) pairs learned.")
    dropped: list[DroppedTuplePublic] = Field(
        description="Tuples not stored (x outside the mapping's range), with the reason.")
    message: str


class LoopPublic(IgnoredChannels, AppliedOffsets):
    """A corrective loop; its readings are corrected by the sensor offsets as they stood when
    it started (``offsets``), so that every step sees one signal."""

    id: int
    number: int = Field(description="The loop's number within its mapping (1, 2, …), what "
                                    "people read; the API addresses it by `id`.")
    mapping_id: int
    status: str
    reason: str | None
    message: str | None
    move: float | None = Field(description="The relative move to make now; null when done. "
                               + LOOP_MOVE_DESCRIPTION)
    move_number: int | None = Field(
        default=None, description="The number of `move` (1 for the first): send it back as "
                                  "`after_move` with the readings taken after making it; null "
                                  "when done.")
    correction: float = Field(description="Cumulative correction applied once `move` is made. "
                              + LOOP_CORRECTION_DESCRIPTION)
    moves: int
    steps: list[LoopStepPublic]
    tuples_learned: int
    unwinding: LoopUnwinding | None = Field(
        default=None, description="Set once an aligned loop has been unwound into tuples.")
    tuples_dropped: int = Field(default=0, description="Unwound tuples not stored because their "
                                "x lay outside the range (see unwinding.dropped).")
    drift_episode_id: int | None = Field(
        default=None, description="The drift episode that was open on the mapping when the "
                                  "loop ended (its success is then not a clean one).")
    actor: str
    created_at: datetime
    updated_at: datetime
    finished_at: datetime | None


class TupleCreate(Strict_):
    x: Annotated[Number, Field(description="Displacement from p_ref in the mapping's unit.")]
    s: Annotated[Number, Field(description="Signal relative to the reference.")] | None = None
    readings: Readings | None = Field(
        default=None, description="Raw readings instead of s (needs a recorded reference)."
    )
    x_uncertainty: XUncertainty = 0.0
    note: Text = ""


class TupleImport(Strict_):
    tuples: Annotated[list[TupleCreate], Field(min_length=1, max_length=10_000)]
    dry_run: Bool = False


class TuplePublic(BaseModel):
    id: int
    mapping_id: int
    x: float
    s: float
    x_uncertainty: float = Field(description="0: x is exact; > 0: the truth lies within x ± "
                                 "x_uncertainty (a confirmed estimate: the tolerance then).")
    source: str
    attempt_id: int | None
    attempt_number: int | None = Field(
        default=None, description="The number within the mapping of the attempt it was learned by.")
    loop_id: int | None
    loop_number: int | None = Field(
        default=None, description="The number within the mapping of the loop it was learned by.")
    reference_id: int | None
    note: str
    active: bool
    discard_reason: str | None
    created_at: datetime
    actor: str


class TuplePreview(BaseModel):
    x: float
    s: float
    x_uncertainty: float = 0.0
    note: str
    already_stored: bool = Field(
        default=False, description="An active tuple of the mapping has this x and s already "
                                   "(to 1e-9): importing it again would count it twice.")


class TupleImportResult(BaseModel):
    imported: int
    dry_run: bool
    tuples: list[TuplePublic] = Field(description="The stored tuples (empty for a dry run).")
    preview: list[TuplePreview] = Field(default=[], description="A dry run: what would be stored.")


class Curve(BaseModel):
    x: list[float]
    s: list[float]


class ChangeFunctionPublic(BaseModel):
    mapping_id: int
    at: datetime
    estimator: str = Field(description="The mapping's estimator setting (`auto` chooses).")
    kind: str = Field(description="The estimator actually used for this function.")
    cv_error: float | None = Field(description="`auto`: the chosen kind's RMS cross-validated "
                                   "error in task units; null otherwise.")
    candidates: dict[str, float] = Field(description="`auto`: every candidate's RMS "
                                         "cross-validated error in task units.")
    initial: bool = Field(description="No tuples yet: the initial straight line.")
    increasing: bool
    tuples_used: int
    noise_band: float
    range_lo: float
    range_hi: float
    unit: str
    knots: Curve
    curve: Curve = Field(description="f_est sampled over the range: s = f(x).")
    inverse: Curve = Field(description="f_est⁻¹ sampled over the signal: x = f⁻¹(s).")
    expected_error: Curve = Field(description="Expected error of x_est along the inverse's s.")
    signal_span: float = Field(description="|f(range_hi) - f(range_lo)|: how far the signal "
                               "moves over the allowed range (signal units).")
    noise_band_share: float | None = Field(description="2 x noise_band / signal_span: the share "
                                           "of that span the noise band covers (null for a flat "
                                           "function).")
    no_change: tuple[float, float] = Field(description="The displacements (task units, within "
                                           "the range) whose signal reads as no change: the "
                                           "noise band carried through the inverse.")
    warning: str | None = Field(description="Set when the noise band covers more than a third "
                                "of the signal's span: the signal tells too few displacements "
                                "apart from no change (a corrective loop stops anywhere inside "
                                "`no_change`).")


class ExecutionOutcome(BaseModel):
    n: int
    kind: Literal["attempt", "loop"]
    id: int
    at: datetime
    success: bool
    overall_rate: float
    last20_rate: float
    clean: bool = Field(default=True, description="A success without tuples dropped and without "
                        "a drift episode open on the mapping (loops); equal to success for "
                        "attempts.")
    under_drift: bool = Field(default=False, description="A drift episode was open on the "
                              "mapping when it ended.")
    tuples_dropped: int = 0


class VerdictAdvice(BaseModel):
    code: Literal["drift", "more_executions", "expected_error", "noise_band", "readings",
                  "rate", "tolerance"] = Field(description="What the advice is about.")
    message: str


class VerdictPublic(BaseModel):
    """Is the mapping good enough for its task, in task units against its tolerance."""

    ready: bool = Field(description="At least `needed` of the last `window` executions within "
                        "the tolerance, the expected error no larger than the tolerance, and no "
                        "drift episode open.")
    headline: str = Field(description="The verdict in one line, e.g. \"Ready: 20 of the last "
                          "20 right first time (within ±10 mm); expected error ±3.1 mm\".")
    within_means: str = Field(description="What counts as within the tolerance for this "
                              "mapping (Case 1: right first time; Case 2: aligned with one "
                              "move).")
    window: int = Field(description="How many of the newest executions are judged.")
    judged: int = Field(description="Executions in the window (fewer than `window`: not "
                        "judged yet).")
    within: int = Field(description="Of them, within the tolerance.")
    needed: int = Field(description="Within the tolerance needed of a full window.")
    expected_error: float | None = Field(description="The typical expected error of an "
                                         "estimate (median over the signal range; task units).")
    tolerance: float
    unit: str
    advice: list[VerdictAdvice] = Field(description="What to do, when not ready.")


class StatsPublic(BaseModel):
    mapping_id: int
    kind: Literal["attempt", "loop"]
    success_means: str
    executions: int
    successes: int
    overall_rate: float | None
    last20_rate: float | None
    clean_successes: int = Field(default=0, description="Successes that are clean: for loops, "
                                 "aligned with at most one motion, no unwound tuple dropped, and "
                                 "no drift episode open on the mapping.")
    successes_under_drift: int = Field(default=0, description="Successes while a drift episode "
                                       "was open on the mapping (the loop may have aligned on a "
                                       "drifted signal).")
    successes_with_dropped_tuples: int = 0
    outcomes: list[ExecutionOutcome]
    verdict: VerdictPublic = Field(description="Is the mapping good enough for its task? "
                                   "(docs/decisions.md, issue 13)")


class EventPublic(BaseModel):
    id: int
    at: datetime
    actor: str
    kind: str
    mapping_id: int | None
    subject: str
    subject_id: int | None
    data: dict[str, Any]


class Role(StrEnum):
    viewer = "viewer"
    controller = "controller"
    operator = "operator"
    admin = "admin"

    @property
    def rank(self) -> int:
        return list(Role).index(self)


class TokenCreate(Strict_):
    name: Name
    role: Role


class TokenPublic(BaseModel):
    id: int
    name: str
    role: Role
    created_at: datetime
    revoked_at: datetime | None


class TokenCreated(TokenPublic):
    token: str = Field(description="Shown once; only its hash is stored.")


class WhoAmI(BaseModel):
    actor: str
    role: Role
    tokens_required: bool


class ServiceInfo(BaseModel):
    version: str
    tokens_required: bool
    database: str
    view_url: str | None = Field(description="The simulated cell's 3D view, when it runs.")


class ErrorItem(BaseModel):
    field: str
    message: str
    column: int | None = Field(default=None, description="A signal expression's problem: "
                               "where, counted from 1 (absent for other errors).")
    length: int | None = Field(default=None, description="With column: how many characters "
                               "the problem spans.")


class ErrorBody(BaseModel):
    detail: str
    errors: list[ErrorItem] = []
