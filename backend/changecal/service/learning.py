"""Learning and retiring tuples: the one place a tuple is stored (within the mapping's
range, relative to its current reference), taken out of the fit with its reason, and learned
again as a corrected copy."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy.orm import Session

from changecal import method
from changecal import models as m
from changecal import repository as repo
from changecal.errors import Invalid
from changecal.service.common import finite
from changecal.service.offsets import reference_shift


def add_tuple(session: Session, *, mapping: m.Mapping, x: float, s: float,
              source: str, at: datetime, actor: str, attempt_id: int | None = None,
              loop_id: int | None = None, note: str = "",
              measured_with: m.Reference | None = None,
              x_uncertainty: float = 0.0) -> m.CalibrationTuple:
    """Store one tuple, relative to the mapping's current reference; ``x_uncertainty`` > 0
    makes it interval-censored (the truth lies within ``x ± x_uncertainty``).

    ``measured_with`` is the reference the signal ``s`` was taken against (an attempt's or
    a loop's, recorded when it started); if the mapping was re-referenced at the same
    position since, ``s`` is converted to the current reference."""
    # the one place a tuple is stored: none outside the mapping's range, ever (callers
    # check first and answer with their own field; this is the invariant's last guard)
    problem = method.outside_range(x, mapping.range_lo, mapping.range_hi)
    if problem is not None:
        raise Invalid(f"{problem}: no tuple outside the mapping's range is stored", field="x")
    if (measured_with is not None and mapping.s_ref is not None
            and measured_with.id != mapping.reference_id
            and measured_with.position == mapping.p_ref):
        current = repo.get_reference(session, reference_id=mapping.reference_id)
        s = s + measured_with.s_ref - mapping.s_ref + (
            reference_shift(mapping, measured_with.offsets, current.offsets)
            if current is not None else 0.0)
        note = (note + " " if note else "") + (
            f"s converted from reference #{measured_with.id} to #{mapping.reference_id}")
    row = m.CalibrationTuple(
        mapping_id=mapping.id, x=finite(x, "x"), s=finite(s, "s"),
        x_uncertainty=max(0.0, finite(x_uncertainty, "x_uncertainty")), source=source,
        attempt_id=attempt_id, loop_id=loop_id, reference_id=mapping.reference_id,
        note=note, active=True, created_at=at, actor=actor,
    )
    session.add(row)
    return row


def retire(session: Session, *, row: m.CalibrationTuple, reason: str, at: datetime,
           actor: str) -> None:
    """Take a tuple out of the fit, with the reason in its history (it can be restored)."""
    row.active = False
    row.discard_reason = reason
    session.add(m.TupleStatusChange(tuple_id=row.id, at=at, active=False, reason=reason,
                                    actor=actor))


def relearn(session: Session, *, mapping: m.Mapping, row: m.CalibrationTuple,
            x: float, s: float, at: datetime, actor: str, reason: str, note: str,
            copy: bool = True) -> m.CalibrationTuple | None:
    """Retire ``row`` and, if ``copy``, learn it again as ``(x, s)`` with its provenance."""
    retire(session, row=row, reason=reason, at=at, actor=actor)
    if not copy or method.outside_range(x, mapping.range_lo, mapping.range_hi) is not None:
        return None
    return add_tuple(session, mapping=mapping, x=x, s=s, source=row.source, at=at,
                     actor=actor, attempt_id=row.attempt_id, loop_id=row.loop_id,
                     note=note, x_uncertainty=row.x_uncertainty)
