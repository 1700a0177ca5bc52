"""Corrective loops (Case 2): readings after a move, the loop, its steps and unwinding."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, Field

from changecal.schemas.common import AppliedOffsets, IgnoredChannels, Readings, Strict_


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
