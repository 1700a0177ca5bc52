"""A cell's physical sensors: reference readings in, tracked offsets and their history out."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from pydantic import BaseModel, Field, StringConstraints

from changecal.schemas.common import Channel, IsoDateTime, Number, Readings, Strict_, Text, XUncertainty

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
