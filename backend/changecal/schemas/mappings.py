"""Mappings and their references: what comes in to create or change one, what goes out."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, Field, field_validator

from changecal.schemas.common import (
    DEFAULT_ESTIMATOR,
    DEFAULT_SIGNAL_UNIT,
    Bool,
    CellName,
    CheckBy,
    Coordinate,
    DriftHalfLife,
    DriftPolicyName,
    DriftWindow,
    DriftWindowAge,
    EstimatorName,
    LoopSteps,
    Name,
    NoiseBand,
    Number,
    Readings,
    SignalText,
    SignalUnit,
    Slope,
    Strict_,
    Text,
    Tolerance,
    UnitText,
)
from changecal.schemas.drift import DriftEpisodePublic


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
