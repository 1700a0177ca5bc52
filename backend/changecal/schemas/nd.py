"""Mappings of several coordinates (issue 15): n coordinates, m >= n signals, vectors in and
out. What comes in to create or change one, its tuples, estimates, Broyden corrective loops and
the function sampled for plots. A 1-D mapping keeps its own shapes (``schemas.mappings``)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, Field, ValidationInfo, field_validator

from changecal.schemas.common import (
    DEFAULT_SIGNAL_UNIT,
    Bool,
    CellName,
    IgnoredChannels,
    LoopSteps,
    Name,
    NoiseBand,
    Number,
    Readings,
    SignalText,
    SignalUnit,
    Strict_,
    Text,
    Tolerance,
    UnitText,
)

#: At most this many coordinates (a pose has six) and signals (a readings dict has 16 channels).
MAX_COORDINATES = 6
MAX_SIGNALS = 16

#: A coordinate's or a signal's short name, e.g. ``x``, ``theta``, ``Fx``.
ShortName = Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]{0,39}$", description=
                                 "A short name: a letter or _, then letters, digits or _ "
                                 "(at most 40), e.g. `x`, `theta`, `Fx`.")]
Vector = Annotated[list[Number], Field(min_length=1, max_length=MAX_SIGNALS)]
NdTupleSource = Literal["search", "manual_guidance", "seed"]
#: The smallest noise band of an n-D signal: the method weighs signals in band units, and a
#: reading (at most 1e12) over a band stays a number far from overflow.
MIN_BAND = 1e-6


class NdCoordinate(Strict_):
    """One coordinate that changes: its unit, the range of a correction ``[range_lo,
    range_hi]`` (containing 0, the reference) and the task tolerance."""

    name: ShortName
    unit: UnitText
    range_lo: Annotated[Number, Field(le=0, description="The lower end of a correction "
                                      "(<= 0: the range contains the reference).")]
    range_hi: Annotated[Number, Field(ge=0, description="The upper end (>= 0, > range_lo).")]
    tolerance: Tolerance | None = Field(default=None, description=(
        "How close is close enough in this coordinate (task units), at most the range span. "
        "Left out: derived, the coordinate's extent of one noise band through the initial "
        "Jacobian (`tolerance_source` says `derived`)."))

    @field_validator("range_hi")
    @classmethod
    def _hi(cls, v: float, info: ValidationInfo) -> float:
        lo = info.data.get("range_lo")
        if lo is not None and not v > lo:
            raise ValueError(f"must be greater than range_lo ({lo:g})")
        return v

    @field_validator("tolerance")
    @classmethod
    def _tolerance(cls, v: float | None, info: ValidationInfo) -> float | None:
        lo, hi = info.data.get("range_lo"), info.data.get("range_hi")
        if v is not None and lo is not None and hi is not None and v > hi - lo:
            raise ValueError(f"must be at most the range span {hi - lo:g}")
        return v


class NdSignal(Strict_):
    """One signal: a linear combination of sensor channels, its unit and its noise band."""

    name: ShortName | None = Field(default=None, description="Left out: s1, s2, … by position.")
    expression: SignalText
    unit: SignalUnit = DEFAULT_SIGNAL_UNIT
    noise_band: Annotated[NoiseBand, Field(ge=MIN_BAND)]


class NdReferenceIn(Strict_):
    """The reference: the pose (one number per coordinate) and either the raw readings there
    (``readings``; each signal's s_ref follows from its expression) or the signal vector
    itself (``s_ref``, one number per signal)."""

    pose: Annotated[Vector, Field(max_length=MAX_COORDINATES, description="p_ref, one number "
                                  "per coordinate (task units).")]
    readings: Readings | None = None
    s_ref: Vector | None = Field(default=None, validate_default=True, description=(
        "The signal vector at the reference, one number per signal (instead of `readings`)."))
    note: Text = ""

    @field_validator("s_ref")
    @classmethod
    def _one_of(cls, v: list[float] | None, info: ValidationInfo) -> list[float] | None:
        if "readings" in info.data and (info.data["readings"] is None) == (v is None):
            raise ValueError("give either readings or s_ref (exactly one)")
        return v


Jacobian = Annotated[list[Vector], Field(min_length=1, max_length=MAX_SIGNALS, description=
                     "The initial guess of ∂s/∂x: one row per signal, one number per coordinate "
                     "(signal units per task unit); it must see every coordinate (rank n). "
                     "Left out: 1 on the diagonal (signal i moves by 1 per unit of coordinate "
                     "i), 0 elsewhere.")]


class NdMappingCreate(Strict_):
    """A new mapping of n coordinates from m >= n signals."""

    name: Name
    description: Text = ""
    task_frame: Name = "world"
    cell: CellName = "default"
    coordinates: Annotated[list[NdCoordinate], Field(min_length=1, max_length=MAX_COORDINATES)]
    signals: Annotated[list[NdSignal], Field(min_length=1, max_length=MAX_SIGNALS, description=
                       "m >= n signals, each a channel expression with its noise band.")]
    initial_jacobian: Jacobian | None = None
    motion_alters_signal: Bool = True
    max_loop_steps: LoopSteps = 20
    reference: NdReferenceIn | None = None


class NdMappingUpdate(Strict_):
    """Fields to change; the rest stay as they are (``null`` is not a value: leave a field
    out). ``coordinates`` and ``signals`` are replaced as a whole; changing how many there are
    needs a mapping without tuples and, once it has a reference, a new ``reference`` in the
    same request. A change of the signals or the reference ends the mapping's running loops."""

    name: Name = None  # type: ignore[assignment]
    description: Text = None  # type: ignore[assignment]
    task_frame: Name = None  # type: ignore[assignment]
    cell: CellName = None  # type: ignore[assignment]
    coordinates: Annotated[list[NdCoordinate], Field(min_length=1, max_length=MAX_COORDINATES)
                           ] = None  # type: ignore[assignment]
    signals: Annotated[list[NdSignal], Field(min_length=1, max_length=MAX_SIGNALS)
                       ] = None  # type: ignore[assignment]
    initial_jacobian: Jacobian = None  # type: ignore[assignment]
    motion_alters_signal: Bool = None  # type: ignore[assignment]
    max_loop_steps: LoopSteps = None  # type: ignore[assignment]
    reference: NdReferenceIn = None  # type: ignore[assignment]


class NdCoordinatePublic(BaseModel):
    name: str
    unit: str
    range_lo: float
    range_hi: float
    tolerance: float
    tolerance_source: Literal["set", "derived"]


class NdSignalPublic(BaseModel):
    name: str
    expression: str
    unit: str
    noise_band: float
    channels: list[str]


class NdReferencePublic(BaseModel):
    pose: list[float]
    s_ref: list[float]
    readings: dict[str, float] = Field(description="The combined raw readings per channel "
                                       "(empty when s_ref was given directly).")
    readings_used: int
    note: str
    actor: str
    recorded_at: datetime


class NdMappingPublic(BaseModel):
    id: int
    kind: Literal["nd"] = "nd"
    name: str
    description: str
    task_frame: str
    cell: str
    n: int = Field(description="The number of coordinates.")
    m: int = Field(description="The number of signals.")
    coordinates: list[NdCoordinatePublic]
    signals: list[NdSignalPublic]
    initial_jacobian: list[list[float]]
    motion_alters_signal: bool
    case: Literal["corrective_loop", "estimate"]
    max_loop_steps: int
    channels: list[str]
    reference: NdReferencePublic | None
    revision: int
    active_tuples: int
    created_at: datetime
    updated_at: datetime
    deleted_at: datetime | None


class NdTupleIn(Strict_):
    """A known point: the part was ``x`` (one number per coordinate, from the reference pose)
    away when the signals read ``s`` (relative to the reference), or the raw ``readings``
    there (s follows from the reference). A search or a person's guidance found it."""

    x: Annotated[Vector, Field(max_length=MAX_COORDINATES)]
    readings: Readings | None = None
    s: Vector | None = Field(default=None, validate_default=True, description=(
        "The signal vector relative to the reference (instead of `readings`)."))
    source: NdTupleSource = "search"
    note: Text = ""

    @field_validator("s")
    @classmethod
    def _one_of(cls, v: list[float] | None, info: ValidationInfo) -> list[float] | None:
        if "readings" in info.data and (info.data["readings"] is None) == (v is None):
            raise ValueError("give either readings or s (exactly one)")
        return v


class NdTuplesIn(Strict_):
    tuples: Annotated[list[NdTupleIn], Field(min_length=1, max_length=1000)]


class NdTuplePublic(BaseModel):
    id: int
    mapping_id: int
    x: list[float]
    s: list[float]
    source: str = Field(description="How it was learned: corrective_loop (a loop's step, "
                        "unwound), search, manual_guidance, seed.")
    loop_id: int | None
    note: str
    active: bool
    created_at: datetime
    actor: str


class NdTuplesAdded(BaseModel):
    mapping_id: int
    revision: int
    tuples: list[NdTuplePublic]


class NdFitPublic(BaseModel):
    """Which estimate is in use and how well it is known."""

    method: Literal["rbf", "lwlr", "initial"] = Field(description="rbf: a thin-plate RBF "
                                                      "interpolator; lwlr: locally weighted "
                                                      "linear fits; initial: the initial "
                                                      "Jacobian's linear inverse.")
    parameter: float | None
    reason: str
    tuples_used: int
    tuples_needed: int = Field(description="n + 2: fewer tuples than this, the initial guess.")
    enough_tuples: bool
    cv_rms: list[float] | None = Field(description="Out-of-fold RMS error per coordinate "
                                       "(task units); null for the initial guess.")


class NdEstimatePublic(IgnoredChannels):
    mapping_id: int
    coordinates: list[str]
    units: list[str]
    s_raw: list[float]
    s: list[float] = Field(description="The signal vector relative to the reference.")
    change_detected: bool = Field(description="Some signal is outside its noise band.")
    x_est: list[float]
    p_est: list[float] = Field(description="The reference pose plus x_est.")
    clamped: list[bool]
    expected_error: list[float] = Field(description="Per coordinate, task units.")
    within_tolerance: list[bool]
    fit: NdFitPublic
    message: str | None = Field(description="Set while the estimate is the initial guess.")
    revision: int
    readings_used: int


class NdLoopReadingsIn(Strict_):
    readings: Readings
    after_move: Annotated[int, Field(ge=1, le=10_000, description=(
        "The number of the move these readings follow: the loop's `move_number` (a reading for "
        "a move the loop has moved past is a 409)."))]


class NdLoopStepPublic(BaseModel):
    k: int
    correction: list[float] = Field(description="The cumulative correction c_k at which this "
                                    "reading was taken (zeros for the first).")
    signal: list[float] = Field(description="The signal vector read, relative to the "
                                "reference.")
    readings: dict[str, float]
    readings_used: int
    move: list[float] | None
    method: str | None


class NdDroppedTuplePublic(BaseModel):
    x: list[float]
    s: list[float]
    reason: str


class NdLoopUnwinding(BaseModel):
    root_method: Literal["residual_corrected", "paper", "none"]
    root_reason: str
    correction: list[float] | None
    root: list[float] | None
    residual: list[float] | None
    tuples: list[list[list[float]]] = Field(description="The (x, s) pairs unwound and kept.")
    dropped: list[NdDroppedTuplePublic] = Field(description="Unwound tuples not stored (a "
                                                "coordinate outside its range), with why.")
    message: str


class NdLoopPublic(IgnoredChannels):
    """An n-D corrective loop (Broyden). ``move``: the relative move vector to make now, signed
    as in 1-D (a move of +Δ takes Δ out of the displacement); ``steps`` are the loop's path."""

    id: int
    number: int
    mapping_id: int
    status: str
    reason: str | None
    message: str | None
    move: list[float] | None
    move_number: int | None
    correction: list[float] = Field(description="The cumulative correction once `move` is "
                                    "made; aligned, the part's displacement as measured.")
    moves: int
    coordinates: list[str]
    steps: list[NdLoopStepPublic]
    jacobian: list[list[float]] = Field(description="Broyden's estimate of ∂s/∂x now.")
    initial_jacobian: list[list[float]] = Field(description="J_0 the loop started from.")
    jacobian_source: Literal["estimate", "initial"] = Field(description="estimate: J_0 from "
                                                            "the learned estimate at s_0; "
                                                            "initial: the mapping's guess.")
    unseen: list[float] | None = Field(description="A loop that gave up `singular`: the "
                                       "direction the signals do not see.")
    tuples_learned: int
    tuples_dropped: int
    unwinding: NdLoopUnwinding | None
    actor: str
    created_at: datetime
    updated_at: datetime
    finished_at: datetime | None


class NdSlice(BaseModel):
    """The estimate along one coordinate, the others at the reference (0)."""

    coordinate: str
    x: list[float]
    signals: list[list[float | None]] = Field(description="Per signal, s at each x (null where "
                                              "the estimate has no inverse there).")
    expected_error: list[list[float | None]] = Field(description="Per coordinate, at each x.")


class NdGrid(BaseModel):
    """For n = 2: the estimate over the plane of the two coordinates, for contours."""

    x: list[float] = Field(description="The first coordinate's grid (columns).")
    y: list[float] = Field(description="The second coordinate's grid (rows).")
    signals: list[list[list[float | None]]] = Field(description="Per signal, rows (y) of "
                                                    "columns (x).")
    expected_error: list[list[list[float | None]]] = Field(description="Per coordinate, rows "
                                                           "of columns.")


class NdFunctionPublic(BaseModel):
    mapping_id: int
    revision: int
    coordinates: list[NdCoordinatePublic]
    signals: list[NdSignalPublic]
    fit: NdFitPublic
    slices: list[NdSlice]
    grid: NdGrid | None
    tuples: list[NdTuplePublic]
    note: str = Field(description="How the slices are made.")

