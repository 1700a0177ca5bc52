"""Estimates and attempts (Case 1): readings advice, the estimate, an attempt, its guidance
steps and the controller's answers."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from pydantic import BaseModel, Field

from changecal.schemas.common import (
    AppliedOffsets,
    Bool,
    CheckBy,
    GuidanceMode,
    IgnoredChannels,
    Number,
    Readings,
    Strict_,
)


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
    expected_error: float = Field(description="Expected error of x_est in the mapping's unit "
                                  "(about 9 of 10 errors within it), with the noise of the "
                                  "readings sent: several readings per channel narrow it.")
    unit: str
    estimator: str = Field(description="The estimator actually used (with `auto`: the kind "
                           "it chose).")
    tuples_used: int
    revision: int
    tolerance: float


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
    offset_readings: Readings | None = Field(default=None, description=
        "Only with right = true, instead of measured_offset: readings per channel of the part "
        "held at the reference pose after the grasp (it sits there at x_true - x_est). The "
        "service measures the offset from them with the function before this tuple (no change "
        "detection), and learns (x_est + offset, s) within ± √3 σ of that offset when σ is "
        "below the tolerance window's (tolerance / √3); otherwise the interval, as without.")


class AttemptPosition(Strict_):
    position: Annotated[Number, Field(description="p_change: where the part really is, in the "
                                      "mapping's coordinate (absolute, like p_ref).")]
