"""Drift: detected episodes, their actions and proposals, and reference checks."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, Field

from changecal.schemas.common import AppliedOffsets, Readings, Strict_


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
    direction: int = Field(description="+1: true positions lie above the estimates, -1 below, "
                                       "0: on both sides of the reference, further from it "
                                       "or nearer (a change of slope: kind shape).")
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
