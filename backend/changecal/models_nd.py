"""The tables of mappings of several coordinates (issue 15): n coordinates, m >= n signals,
tuples ``(x ∈ Rⁿ, s ∈ Rᵐ)``, Broyden corrective loops and their steps.

Apart from the 1-D tables (``models``) on the same ``Base``: a 1-D mapping's row is a set of
scalar columns that every 1-D path (the lean write path, drift, sensor offsets, the mappings
file) reads; an n-D mapping keeps its coordinates and signals as JSON lists of their settings
and its vectors as JSON lists of numbers (``docs/decisions.md``, "Mappings of several
coordinates"). Times are UTC, as everywhere.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import JSON, Boolean, ForeignKey, Index, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column, relationship

from changecal.models import Base, utcnow


class NdMapping(Base):
    """A mapping of n coordinates from m >= n signals, and its reference.

    ``coordinates``: ``[{name, unit, range_lo, range_hi, tolerance, tolerance_source}]``;
    ``signals``: ``[{name, expression, unit, noise_band}]``; ``initial_jacobian``: m rows of n
    numbers (∂s/∂x of the initial guess); ``reference``: ``{pose, s_ref, readings,
    readings_used, note, actor, recorded_at}`` or None until recorded.
    """

    __tablename__ = "nd_mappings"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    description: Mapped[str] = mapped_column(Text, default="")
    task_frame: Mapped[str] = mapped_column(String(200))
    cell: Mapped[str] = mapped_column(String(200), default="default")
    coordinates: Mapped[list[Any]] = mapped_column(JSON)
    signals: Mapped[list[Any]] = mapped_column(JSON)
    initial_jacobian: Mapped[list[Any]] = mapped_column(JSON)
    motion_alters_signal: Mapped[bool] = mapped_column(Boolean)
    max_loop_steps: Mapped[int] = mapped_column(Integer)
    reference: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    # Bumped by every change to the mapping or its tuples: the key of the cached fit.
    revision: Mapped[int] = mapped_column(Integer, default=1)
    loops_started: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    deleted_at: Mapped[datetime | None]

    __table_args__ = (Index("ix_nd_mappings_name", "name"),)


class NdTuple(Base):
    """One known point ``(x, s)`` of an n-D change function: x (n numbers), s (m numbers)."""

    __tablename__ = "nd_tuples"

    id: Mapped[int] = mapped_column(primary_key=True)
    mapping_id: Mapped[int] = mapped_column(ForeignKey("nd_mappings.id"))
    x: Mapped[list[Any]] = mapped_column(JSON)
    s: Mapped[list[Any]] = mapped_column(JSON)
    source: Mapped[str] = mapped_column(String(40))
    loop_id: Mapped[int | None] = mapped_column(ForeignKey("nd_loops.id"))
    note: Mapped[str] = mapped_column(Text, default="")
    active: Mapped[bool] = mapped_column(Boolean, default=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    actor: Mapped[str] = mapped_column(String(200))

    __table_args__ = (Index("ix_nd_tuples_mapping_active", "mapping_id", "active"),)


class NdLoop(Base):
    """An n-D corrective loop (Case 2, Broyden). ``state``: ``NdLoopState.to_dict``;
    ``config``: what it was started with and keeps (``lo``, ``hi``, ``bands``, ``max_steps``,
    ``s_ref``, ``pose``, the revision it started at); ``unwinding``: ``NdUnwinding.to_dict``."""

    __tablename__ = "nd_loops"

    id: Mapped[int] = mapped_column(primary_key=True)
    mapping_id: Mapped[int] = mapped_column(ForeignKey("nd_mappings.id"), index=True)
    number: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(20))
    reason: Mapped[str | None] = mapped_column(String(60))
    message: Mapped[str | None] = mapped_column(Text)
    state: Mapped[dict[str, Any]]
    config: Mapped[dict[str, Any]]
    moves: Mapped[int] = mapped_column(Integer, default=0)
    next_move: Mapped[list[Any] | None] = mapped_column(JSON)
    unwinding: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    actor: Mapped[str] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[datetime | None]
    version: Mapped[int] = mapped_column(Integer, default=1)

    steps: Mapped[list[NdLoopStep]] = relationship(
        back_populates="loop", order_by="NdLoopStep.k", lazy="selectin")

    __mapper_args__ = {"version_id_col": version}
    __table_args__ = (UniqueConstraint("mapping_id", "number", name="uq_nd_loops_mapping_number"),)


class NdLoopStep(Base):
    """One reading of an n-D corrective loop (s, m numbers, at the correction c, n numbers) and
    the move (n numbers) that followed it."""

    __tablename__ = "nd_loop_steps"

    id: Mapped[int] = mapped_column(primary_key=True)
    loop_id: Mapped[int] = mapped_column(ForeignKey("nd_loops.id"), index=True)
    k: Mapped[int] = mapped_column(Integer)
    correction: Mapped[list[Any]] = mapped_column(JSON)
    signal: Mapped[list[Any]] = mapped_column(JSON)
    readings: Mapped[dict[str, Any]]
    readings_used: Mapped[int] = mapped_column(Integer, default=1)
    move: Mapped[list[Any] | None] = mapped_column(JSON)
    method: Mapped[str | None] = mapped_column(String(40))
    at: Mapped[datetime] = mapped_column(default=utcnow)

    loop: Mapped[NdLoop] = relationship(back_populates="steps")

    __table_args__ = (UniqueConstraint("loop_id", "k", name="uq_nd_loop_steps_loop_k"),)
