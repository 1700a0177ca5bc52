"""The estimate attempt (paper §3.2, Case 1) as a pure state machine.

The controller read ``s_act``, got ``x_est`` and moved to ``p_ref + x_est``. Whether that
position is right is checked by a second sensor or a person; a wrong estimate is followed by an
automatic search or by manual guidance to the true position, which yields the tuple
``(found_x, s_act)`` (the signal did not change meanwhile). State diagram::

    awaiting_check --check(right)----------------------------------------------> learned
        |
        check(wrong, guidance)
        v
    awaiting_guidance --report_position [search, no confirmation required]-----> learned
        |    |
        |    +--report_position [manual, or confirmation required]--> awaiting_confirmation
        |                                                                  |
        +--guided / confirm [manual: a person guided the robot]           confirm
        v                                                                  v
    awaiting_position --report_position------------------------------------> learned

    any non-terminal state --reject--> rejected,  --cancel--> cancelled

``learned``, ``rejected`` and ``cancelled`` are terminal. Every transition returns a new
:class:`Attempt` or raises :class:`TransitionError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum

from .errors import TransitionError


class AttemptState(StrEnum):
    AWAITING_CHECK = "awaiting_check"
    AWAITING_GUIDANCE = "awaiting_guidance"
    AWAITING_POSITION = "awaiting_position"
    AWAITING_CONFIRMATION = "awaiting_confirmation"
    LEARNED = "learned"
    REJECTED = "rejected"
    CANCELLED = "cancelled"


TERMINAL = frozenset({AttemptState.LEARNED, AttemptState.REJECTED, AttemptState.CANCELLED})


class Guidance(StrEnum):
    """How the true position is found after a wrong estimate."""

    SEARCH = "search"
    MANUAL = "manual"


class TupleSource(StrEnum):
    """Where a tuple came from."""

    CONFIRMED_ESTIMATE = "confirmed_estimate"
    SEARCH = "search"
    MANUAL_GUIDANCE = "manual_guidance"
    CORRECTIVE_LOOP = "corrective_loop"
    SEED = "seed"


#: Fit weight of a tuple by its source. Every source weighs 1: a confirmed estimate's x is the
#: estimate itself, known only to within the tolerance, and that uncertainty is carried by the
#: tuple's ``x_uncertainty`` (the fit treats it as interval-censored), not by a lower weight.
SOURCE_WEIGHTS: dict[TupleSource, float] = {
    TupleSource.CONFIRMED_ESTIMATE: 1.0,
    TupleSource.SEARCH: 1.0,
    TupleSource.MANUAL_GUIDANCE: 1.0,
    TupleSource.CORRECTIVE_LOOP: 1.0,
    TupleSource.SEED: 1.0,
}


def source_weight(source: str) -> float:
    """The fit weight of a tuple from ``source`` (1 for a source not listed)."""
    try:
        return SOURCE_WEIGHTS[TupleSource(source)]
    except ValueError:
        return 1.0


@dataclass(frozen=True)
class Attempt:
    """One estimate attempt: the estimate ``x_est`` for the signal ``s_act`` and its outcome.

    ``found_x`` is the true displacement found by search or guidance; ``right_first_time`` is
    set by the check; ``measured_offset`` is the remaining offset ``x_true - x_est`` a
    controller measured after a right guess (``None``: not measured), ``offset_uncertainty``
    the half-width of the window it is known in (0: exact); ``reason`` explains a
    rejection or cancellation; ``check_by_person`` says the check is answered by a person in
    the browser (not by a second sensor).
    """

    state: AttemptState
    x_est: float
    s_act: float
    guidance: Guidance | None = None
    found_x: float | None = None
    right_first_time: bool | None = None
    reason: str | None = None
    check_by_person: bool = False
    measured_offset: float | None = None
    offset_uncertainty: float = 0.0

    @property
    def learned_tuple(self) -> tuple[float, float, TupleSource] | None:
        """The tuple (x, s, source) a learned attempt yields; None in every other state.

        A right guess yields ``(x_est, s_act)``, or ``(x_est + measured_offset, s_act)`` when
        the offset was measured; either way its source is a confirmed estimate."""
        if self.state is not AttemptState.LEARNED:
            return None
        if self.right_first_time:
            x = self.x_est + (self.measured_offset or 0.0)
            return x, self.s_act, TupleSource.CONFIRMED_ESTIMATE
        assert self.found_x is not None
        source = (
            TupleSource.MANUAL_GUIDANCE if self.guidance is Guidance.MANUAL else TupleSource.SEARCH
        )
        return self.found_x, self.s_act, source

    @property
    def censored(self) -> bool:
        """True when the learned tuple is interval information: a right guess without a
        measured offset says only that the truth was within the tolerance of ``x_est``."""
        return bool(self.right_first_time) and self.measured_offset is None

    def x_uncertainty(self, tolerance: float) -> float:
        """The half-width of the window the learned tuple's x is known in: the tolerance for
        a right guess, the measured offset's own uncertainty where one was measured, 0 (exact)
        for a found position."""
        if self.censored:
            return float(tolerance)
        if self.right_first_time:
            return self.offset_uncertainty
        return 0.0

    @property
    def pending_person(self) -> bool:
        """True while the attempt waits for a person (check, guidance or confirmation)."""
        return (
            self.state is AttemptState.AWAITING_CONFIRMATION
            or (self.state is AttemptState.AWAITING_GUIDANCE and self.guidance is Guidance.MANUAL)
            or (self.state is AttemptState.AWAITING_CHECK and self.check_by_person)
        )


def _finite(value: float, name: str) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return number


def _require(att: Attempt, action: str, *states: AttemptState) -> None:
    if att.state not in states:
        raise TransitionError(att.state, action, subject="attempt")


def start_attempt(x_est: float, s_act: float, *, check_by_person: bool = False) -> Attempt:
    """A new attempt awaiting the check of the position ``p_ref + x_est``."""
    return Attempt(
        AttemptState.AWAITING_CHECK, _finite(x_est, "x_est"), _finite(s_act, "s_act"),
        check_by_person=check_by_person,
    )


def check(att: Attempt, *, right: bool, guidance: Guidance | None = None,
          measured_offset: float | None = None, tolerance: float | None = None,
          offset_uncertainty: float = 0.0) -> Attempt:
    """The check's answer: right -> learned; wrong -> awaiting guidance (default: search).

    With a right answer the controller may report the remaining offset it measured
    (``x_true - x_est``), known within ± ``offset_uncertainty`` (0: exactly); with
    ``tolerance`` given it must lie within ``±tolerance`` (a larger offset contradicts
    "right")."""
    _require(att, "check", AttemptState.AWAITING_CHECK)
    if right:
        if guidance is not None:
            raise ValueError("guidance applies only to a wrong estimate")
        offset = None
        if measured_offset is not None:
            offset = _finite(measured_offset, "measured_offset")
            if tolerance is not None and abs(offset) > tolerance:
                raise ValueError(f"measured_offset {offset:g} is larger than the tolerance "
                                 f"±{tolerance:g}: then the estimate was not right (report it "
                                 "wrong and the position found)")
        spread = _finite(offset_uncertainty, "offset_uncertainty")
        if spread < 0:
            raise ValueError(f"offset_uncertainty must be >= 0, got {spread:g}")
        return replace(att, state=AttemptState.LEARNED, right_first_time=True,
                       measured_offset=offset,
                       offset_uncertainty=spread if offset is not None else 0.0)
    if measured_offset is not None:
        raise ValueError("measured_offset applies only to a right estimate")
    return replace(
        att, state=AttemptState.AWAITING_GUIDANCE, right_first_time=False,
        guidance=Guidance(guidance) if guidance is not None else Guidance.SEARCH,
    )


def guided(att: Attempt) -> Attempt:
    """A person has guided the robot onto the part: the controller must report the position."""
    if att.state is AttemptState.AWAITING_GUIDANCE and att.guidance is not Guidance.MANUAL:
        raise TransitionError(
            att.state, "confirm guidance", subject="attempt", detail="by search, not by a person"
        )
    _require(att, "confirm guidance", AttemptState.AWAITING_GUIDANCE)
    return replace(att, state=AttemptState.AWAITING_POSITION)


def report_position(att: Attempt, found_x: float, *, confirm_required: bool) -> Attempt:
    """The controller reports the true displacement found by search or guidance.

    From awaiting_guidance: awaiting_confirmation when ``confirm_required`` or the guidance is
    manual, else learned. From awaiting_position (a person already confirmed): learned.
    """
    _require(
        att, "report a position", AttemptState.AWAITING_GUIDANCE, AttemptState.AWAITING_POSITION
    )
    found = _finite(found_x, "found_x")
    if att.state is AttemptState.AWAITING_GUIDANCE and (
        confirm_required or att.guidance is Guidance.MANUAL
    ):
        return replace(att, state=AttemptState.AWAITING_CONFIRMATION, found_x=found)
    return replace(att, state=AttemptState.LEARNED, found_x=found)


def confirm(att: Attempt) -> Attempt:
    """A person confirms: the found position (-> learned) or the manual guidance (= guided)."""
    if att.state is AttemptState.AWAITING_GUIDANCE and att.guidance is Guidance.MANUAL:
        return guided(att)
    _require(att, "confirm", AttemptState.AWAITING_CONFIRMATION)
    return replace(att, state=AttemptState.LEARNED)


def reject(att: Attempt, reason: str) -> Attempt:
    """End a non-terminal attempt without a tuple: the result was wrong."""
    if att.state in TERMINAL:
        raise TransitionError(att.state, "reject", subject="attempt")
    return replace(att, state=AttemptState.REJECTED, reason=reason)


def cancel(att: Attempt, reason: str) -> Attempt:
    """End a non-terminal attempt without a tuple: it was abandoned."""
    if att.state in TERMINAL:
        raise TransitionError(att.state, "cancel", subject="attempt")
    return replace(att, state=AttemptState.CANCELLED, reason=reason)
