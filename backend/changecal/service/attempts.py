"""Attempts (the paper's Case 1: the robot's motion does not alter the signal): estimate,
move, check; a right guess is learned as its tolerance window, a wrong one is searched for or
guided by a person and the found position learned (after a person confirms, where the mapping
asks for it). Each step one transaction; the steps that wait for a person are the guidance
queue; attempts nobody answers time out.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy.orm import Session

from changecal import method
from changecal import models as m
from changecal import repository as repo
from changecal import schemas as sc
from changecal.config import Settings
from changecal.errors import Conflict, Invalid
from changecal.method.readings import NOISE_ERROR_SIGMAS
from changecal.service.caches import Fits
from changecal.service.common import (
    combine,
    error_band,
    finite,
    fmt,
    learn_noise,
    require_case,
)
from changecal.service.drift_monitor import DriftMonitor
from changecal.service.estimates import Estimates, relative_signal
from changecal.service.learning import add_tuple
from changecal.service.offsets import Applied
from changecal.service.uow import IdempotencyKey, UnitOfWork


class Attempts:
    """Estimate attempts of the mappings whose motion does not alter the signal."""

    def __init__(self, uow: UnitOfWork, fits: Fits, estimates: Estimates, monitor: DriftMonitor,
                 settings: Settings) -> None:
        self.uow = uow
        self.fits = fits
        self.estimates = estimates
        self.monitor = monitor
        self.settings = settings

    def public(self, session: Session, row: m.Attempt, *, known: tuple[float, int | None] |
               None = None) -> sc.AttemptPublic:
        """The attempt as the API shows it. A write passes what it has in hand as ``known``:
        (the position of the attempt's reference, 0 without one; the id of its tuple, None
        if it has none), so that nothing it just wrote is read back."""
        if known is None:
            ref = (repo.get_reference(session, reference_id=row.reference_id)
                   if row.reference_id else None)
            p_ref = ref.position if ref else 0.0
            tuple_id = repo.attempt_tuple_ids(session, attempt_ids=[row.id]).get(row.id)
        else:
            p_ref, tuple_id = known
        pure = pure_attempt(row)
        return sc.AttemptPublic(
            id=row.id, number=row.number, mapping_id=row.mapping_id, state=row.state,
            next_action=_next_action(pure), waiting_for_person=pure.pending_person,
            readings=row.readings, s_act=row.s_act, x_est=row.x_est, p_est=p_ref + row.x_est,
            clamped=row.clamped, expected_error=row.expected_error, check_by=row.check_by,
            guidance=row.guidance, found_position=row.found_position, found_x=row.found_x,
            measured_offset=row.measured_offset, readings_used=row.readings_used,
            readings_advised=row.readings_advised, advice=row.advice,
            right_first_time=row.right_first_time, reason=row.reason, tuple_id=tuple_id,
            **Applied.from_json(row.offsets, row.reference_id).public(),
            steps=[step_public(st, row.number) for st in row.steps],
            actor=row.actor, created_at=row.created_at, updated_at=row.updated_at,
            finished_at=row.finished_at,
        )

    def start_attempt(self, mapping_id: int, readings: dict[str, Any], *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        # no warm-up read first: the fit for the revision read here is cached, or the write
        # ends before it fits (uow.RefitFirst) and runs again after a read that fits
        def work(session: Session, now: datetime) -> sc.AttemptPublic:
            mapping, sensors = repo.mapping_with_offsets(session, mapping_id=mapping_id)
            require_case(mapping, loop=False)
            est, combined = self.estimates.estimate_for(session, mapping, readings, "attempt",
                                                        sensors)
            pure = method.start_attempt(est.x_est, est.s,
                                        check_by_person=mapping.check_by == "person")
            row = m.Attempt(
                mapping_id=mapping.id, state=pure.state, readings=combined.values,
                number=repo.next_number(session, mapping_id=mapping.id, kind="attempt"),
                readings_used=est.readings_used, readings_advised=est.readings_advised,
                advice=est.advice, s_act=est.s,
                x_est=est.x_est, clamped=est.clamped, expected_error=est.expected_error,
                check_by=mapping.check_by, reference_id=mapping.reference_id,
                offsets={"offsets": est.offsets, "offset_s": est.offset_s}, actor=actor,
                created_at=now, updated_at=now, steps=[],
            )
            session.add(row)
            session.flush()
            self._open_steps(session, mapping=mapping, row=row, pure=pure, at=now)
            self.uow.event(session, at=now, actor=actor, kind="attempt.started",
                           mapping_id=mapping.id, subject="attempt", subject_id=row.id,
                           x_est=est.x_est, s=est.s, clamped=est.clamped,
                           change_detected=est.change_detected, readings_used=est.readings_used,
                           readings_advised=est.readings_advised)
            learn_noise(session, mapping, combined, at=now)
            session.flush()   # the new step's id; the view is built from the rows in hand
            p_ref = mapping.p_ref if row.reference_id is not None else None
            return self.public(session, row, known=(p_ref or 0.0, None)).model_copy(
                update={"ignored_channels": list(combined.ignored)})

        return self.uow.write(actor=actor, idem=idem, out=sc.AttemptPublic, work=work)

    def get_attempt(self, attempt_id: int) -> sc.AttemptPublic:
        return self.uow.read(lambda s: self.public(
            s, repo.get_attempt(s, attempt_id=attempt_id)))

    def list_attempts(self, mapping_id: int, *, state: str | None, limit: int,
                      offset: int) -> list[sc.AttemptPublic]:
        def work(session: Session) -> list[sc.AttemptPublic]:
            repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            rows = repo.list_attempts(session, mapping_id=mapping_id, state=state, limit=limit,
                                      offset=offset)
            return [self.public(session, r) for r in rows]

        return self.uow.read(work)

    def _open_steps(self, session: Session, *, mapping: m.Mapping, row: m.Attempt,
                    pure: method.Attempt, at: datetime) -> None:
        """Close the steps that the new state answered; open the one it waits for, if any."""
        prompt = _person_prompt(mapping, row, pure)
        kind = _step_kind(pure)
        for st in row.steps:
            if st.status == "pending" and st.kind != kind:
                st.status = "cancelled" if pure.state == method.AttemptState.CANCELLED else "answered"
                st.answered_at = at
        if kind is not None and not any(st.status == "pending" and st.kind == kind
                                         for st in row.steps):
            row.steps.append(m.GuidanceStep(attempt_id=row.id, mapping_id=mapping.id, kind=kind,
                                            prompt=prompt, status="pending", created_at=at))

    def _transition(
        self, attempt_id: int, *, actor: str, idem: IdempotencyKey | None, kind: str,
        action: Callable[[Session, m.Mapping, m.Attempt, method.Attempt, float],
                         method.Attempt],
        answer: str, learns: bool = True, extra: dict[str, Any] | None = None,
        **event_data: Any,
    ) -> sc.AttemptPublic:
        """``extra``: more of the event's data, as the action left it (read after it ran)."""
        def work(session: Session, now: datetime) -> sc.AttemptPublic:
            # the mapping's row locked too where the step may learn: the drift monitor's
            # state read with it is the one the lock holds (PostgreSQL; SQLite: one writer)
            row, mapping, ref = repo.attempt_with_mapping(session, attempt_id=attempt_id,
                                                          for_update=True, lock_mapping=learns)
            before = pure_attempt(row)
            try:
                after = action(session, mapping, row, before, ref.position if ref else 0.0)
            except method.TransitionError as exc:
                raise Conflict(str(exc)) from None
            for st in row.steps:
                if st.status == "pending":
                    st.answer, st.answered_by = answer, actor
            row.state = after.state
            row.guidance = after.guidance
            row.found_x = after.found_x
            row.measured_offset = after.measured_offset
            row.right_first_time = after.right_first_time
            row.reason = after.reason
            row.updated_at = now
            if after.state in method.TERMINAL:
                row.finished_at = now
            self._open_steps(session, mapping=mapping, row=row, pure=after, at=now)
            self.uow.event(session, at=now, actor=actor, kind=kind, mapping_id=mapping.id,
                           subject="attempt", subject_id=row.id, state_from=before.state,
                           state_to=after.state, **event_data, **(extra or {}))
            learned = after.learned_tuple
            tuple_id: int | None = None   # an attempt not learned before has no tuple yet
            if learned is not None and before.learned_tuple is None:
                if not learns:   # the monitor's state must be the one the row lock holds
                    raise RuntimeError(f"{kind} learned on a mapping read without its lock")
                x, s, source = learned
                if mapping.deleted_at is not None:
                    raise Conflict(f"mapping {mapping.id} was deleted; nothing can be learned")
                problem = method.outside_range(x, mapping.range_lo, mapping.range_hi)
                if problem is not None:
                    raise Invalid(f"x_est {fmt(row.x_est, mapping.unit)} with the measured "
                                  f"offset: {problem}", field="measured_offset")
                fn_before = self.fits.fitted(session, mapping)
                base = (mapping.revision, mapping.tuples_epoch)
                # a right guess without a measured offset is interval information: the truth
                # lay within the tolerance of x_est (no self-confirmation as an exact point)
                # (a measured offset: its own window; a found position: exact)
                uncertainty = after.x_uncertainty(mapping.tolerance)
                t = add_tuple(session, mapping=mapping, x=x, s=s, source=source, at=now,
                              actor=actor, attempt_id=row.id, measured_with=ref,
                              x_uncertainty=uncertainty)
                session.flush()
                self.uow.event(session, at=now, actor=actor, kind="tuple.added",
                               mapping_id=mapping.id, subject="tuple", subject_id=t.id, x=t.x,
                               s=t.s, x_uncertainty=t.x_uncertainty, source=source,
                               attempt_id=row.id)
                # an offset read at the reference (a window of its own, narrower) is judged
                # as the plain confirmation it also is: it would hide a slip's tilt
                confirmed = bool(after.right_first_time) and after.offset_uncertainty > 0
                self.monitor.watch(session, mapping=mapping, fn_before=fn_before, tuple_row=t,
                                   informative=uncertainty == 0.0 and not confirmed, at=now,
                                   actor=actor,
                                   judged_as=(row.x_est, mapping.tolerance) if confirmed else None)
                # one UPDATE of the mapping's row: the revision and the monitor's state
                repo.bump_revision(session, mapping=mapping, at=now)
                self.fits.learned(session, mapping, base=base, tuples=[t])
                tuple_id = t.id
            session.flush()   # new steps' ids; the view is built from the rows in hand
            if before.learned_tuple is not None:   # its tuple was learned before: read it
                return self.public(session, row)
            return self.public(session, row, known=(ref.position if ref else 0.0, tuple_id))

        return self.uow.write(actor=actor, idem=idem, out=sc.AttemptPublic, work=work)

    def check_attempt(self, attempt_id: int, body: sc.AttemptCheck, *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        guidance = method.Guidance(body.guidance) if body.guidance else None
        if body.right and guidance is not None:
            raise Invalid("guidance only applies when the estimate was wrong", field="guidance")
        if body.offset_readings is not None and not body.right:
            raise Invalid("offset_readings apply only to a right estimate",
                          field="offset_readings")
        if body.offset_readings is not None and body.measured_offset is not None:
            raise Invalid("send measured_offset or offset_readings, not both",
                          field="offset_readings")
        extra: dict[str, Any] = ({} if body.measured_offset is None
                                 else {"measured_offset": body.measured_offset})

        def action(session: Session, mapping: m.Mapping, _r: m.Attempt, a: method.Attempt,
                   _p: float) -> method.Attempt:
            offset, spread = body.measured_offset, 0.0
            if body.offset_readings is not None:
                measured = self._offset_at_reference(session, mapping, body.offset_readings,
                                                     x_est=a.x_est)
                offset, spread = measured.offset, measured.uncertainty
                extra.update(offset_measured=measured.offset, offset_note=measured.reason,
                             offset_uncertainty=measured.uncertainty)
            # the method core refuses an offset on a wrong answer or beyond the tolerance
            try:
                return method.check(a, right=body.right, guidance=guidance,
                                    measured_offset=offset, tolerance=mapping.tolerance,
                                    offset_uncertainty=spread)
            except ValueError as exc:
                raise Invalid(str(exc), field="measured_offset") from None

        return self._transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.checked", action=action,
            answer="right" if body.right else "wrong", right=body.right,
            learns=body.right,   # a wrong estimate waits for guidance: nothing learned yet
            guidance=body.guidance, extra=extra,
        )

    def _offset_at_reference(self, session: Session, mapping: m.Mapping,
                             readings: dict[str, Any], *, x_est: float
                             ) -> method.MeasuredOffset:
        """The remaining offset a right guess's part shows at the reference pose, from the
        function as it stands before the guess is learned (:func:`method.offset_at_reference`)."""
        combined, s_raw = combine(mapping, readings, field="offset_readings")
        s, _ = relative_signal(session, mapping, s_raw, field="offset_readings")
        sigma = error_band(mapping, max(1, combined.used), combined.sigma_one) / NOISE_ERROR_SIGMAS
        return method.offset_at_reference(self.fits.fitted(session, mapping), s, sigma,
                                          tolerance=mapping.tolerance, x_est=x_est,
                                          lo=mapping.range_lo,
                                          hi=mapping.range_hi)

    def report_position(self, attempt_id: int, body: sc.AttemptPosition, *, actor: str,
                        idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        def action(_s: Session, mapping: m.Mapping, row: m.Attempt, a: method.Attempt,
                   p_ref: float) -> method.Attempt:
            found_x = finite(body.position - p_ref, "position")
            if not mapping.range_lo <= found_x <= mapping.range_hi:
                raise Invalid(
                    f"position {body.position} is {fmt(found_x, mapping.unit)} from the "
                    f"reference, outside the range [{mapping.range_lo}, {mapping.range_hi}]",
                    field="position")
            new = method.report_position(a, found_x, confirm_required=mapping.confirm_positions)
            row.found_position = body.position
            return new

        return self._transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.position_reported",
            action=action, answer="position", position=body.position)

    def confirm_attempt(self, attempt_id: int, *, actor: str,
                        idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        return self._transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.confirmed",
            action=lambda _s, _m, _r, a, _p: method.confirm(a), answer="confirmed")

    def reject_attempt(self, attempt_id: int, reason: str, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        return self._transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.rejected", learns=False,
            action=lambda _s, _m, _r, a, _p: method.reject(a, reason or "no reason given"),
            answer="rejected", reason=reason)

    def cancel_attempt(self, attempt_id: int, reason: str, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        return self._transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.cancelled", learns=False,
            action=lambda _s, _m, _r, a, _p: method.cancel(a, reason or "cancelled by the controller"),
            answer="cancelled", reason=reason)

    def pending_steps(self, mapping_id: int | None, *, limit: int | None = None,
                      offset: int = 0) -> list[sc.GuidanceStepPublic]:
        return self.uow.read(lambda s: [
            sc.GuidanceStepPublic.model_validate(st, from_attributes=True)
            for st in repo.pending_steps(s, mapping_id=mapping_id, limit=limit, offset=offset)])

    def cancel_open(self, session: Session, *, mapping: m.Mapping, row: m.Attempt,
                    message: str, at: datetime, actor: str, **event_data: Any) -> None:
        """Cancel an open attempt in the caller's transaction (its mapping changed or was
        deleted, or it timed out): its steps leave the guidance queue."""
        before = pure_attempt(row)
        after = method.cancel(before, message)
        for st in row.steps:
            if st.status == "pending":
                st.answer, st.answered_by = "cancelled", actor
        row.state, row.reason = after.state, after.reason
        row.updated_at = row.finished_at = at
        self._open_steps(session, mapping=mapping, row=row, pure=after, at=at)
        self.uow.event(session, at=at, actor=actor, kind="attempt.cancelled",
                       mapping_id=mapping.id, subject="attempt", subject_id=row.id,
                       state_from=before.state, state_to=after.state, reason=message,
                       **event_data)

    def expire_attempts(self, *, now: datetime | None = None) -> list[int]:
        """Cancel the attempts that have waited longer than ``attempt_timeout_hours`` since
        their last step (a controller that crashed, a step nobody answers): they leave the
        guidance queue. Returns the ids cancelled. The service runs this every minute."""
        hours = self.settings.attempt_timeout_hours

        def work(session: Session, at: datetime) -> list[int]:
            at = now or at
            rows = repo.stale_attempts(session, before=at - timedelta(hours=hours))
            mappings: dict[int, m.Mapping] = {}
            for row in rows:
                mapping = mappings.get(row.mapping_id) or repo.get_mapping(
                    session, mapping_id=row.mapping_id, include_deleted=True)
                mappings[row.mapping_id] = mapping
                self.cancel_open(
                    session, mapping=mapping, row=row, at=at, actor="changecal",
                    message=f"timed out: no step for {hours:g} h (attempt_timeout_hours)",
                    timed_out=True)
            return [row.id for row in rows]

        return self.uow.sweep(work)


def step_public(st: m.GuidanceStep, attempt_number: int) -> sc.GuidanceStepPublic:
    """A guidance step as the API shows it, with its attempt's number as given (a step just
    written has its number expired, a column_property: not read back for it)."""
    return sc.GuidanceStepPublic(
        id=st.id, attempt_id=st.attempt_id, attempt_number=attempt_number,
        mapping_id=st.mapping_id, kind=st.kind, prompt=st.prompt, status=st.status,
        answer=st.answer, answered_by=st.answered_by, created_at=st.created_at,
        answered_at=st.answered_at)


def pure_attempt(row: m.Attempt) -> method.Attempt:
    """The stored attempt as the method core's state machine sees it."""
    return method.Attempt(
        state=method.AttemptState(row.state), x_est=row.x_est, s_act=row.s_act,
        guidance=method.Guidance(row.guidance) if row.guidance else None,
        found_x=row.found_x, right_first_time=row.right_first_time, reason=row.reason,
        check_by_person=row.check_by == "person", measured_offset=row.measured_offset,
    )


def _step_kind(a: method.Attempt) -> str | None:
    S = method.AttemptState
    if a.state == S.AWAITING_CHECK and a.check_by_person:
        return "check"
    if a.state == S.AWAITING_GUIDANCE and a.guidance == method.Guidance.MANUAL:
        return "guide"
    if a.state == S.AWAITING_CONFIRMATION:
        return "confirm"
    return None


def _person_prompt(mapping: m.Mapping, row: m.Attempt, a: method.Attempt) -> str:
    unit = mapping.unit
    kind = _step_kind(a)
    if kind == "check":
        return (f"{mapping.name}: the robot moved to the estimated position "
                f"({fmt(row.x_est, unit)} from the reference). Is the gripper over the part? "
                "Answer Yes, or No to guide it by hand.")
    if kind == "guide":
        return (f"{mapping.name}: the estimate was wrong. Jog the robot onto the part, then "
                "press Confirm.")
    if kind == "confirm":
        where = fmt(a.found_x or 0.0, unit)
        return (f"{mapping.name}: the robot reports the part at {where} from the reference. "
                "Is the gripper over the part? Confirm to learn it, or Reject.")
    return ""


def _next_action(a: method.Attempt) -> str:
    S = method.AttemptState
    if a.state == S.AWAITING_CHECK:
        if a.check_by_person:
            return "wait: a person checks whether the robot is at the part"
        return "move to p_est, check whether the part is there, then report right or wrong"
    if a.state == S.AWAITING_GUIDANCE:
        if a.guidance == method.Guidance.MANUAL:
            return "wait: a person guides the robot onto the part"
        return "search for the part, then report the position where it was found"
    if a.state == S.AWAITING_POSITION:
        return "report the robot's current position (a person guided it onto the part)"
    if a.state == S.AWAITING_CONFIRMATION:
        return "wait: a person confirms the found position"
    return "done"
