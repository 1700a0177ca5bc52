"""Drift as learning meets it: each learned tuple's residual feeds the mapping's sequential
test; an alarm opens (or escalates) a drift episode and the mapping's drift policy acts on it
(``auto``: re-reference within the bounds, else a proposal that waits for an operator; then
down-weight the tuples from before the drift); enough quiet tuples resolve the episode. Runs
inside the transaction of the write that learned the tuple (``attempts``, ``loops``) or checked
the reference (``drift``).
"""

from __future__ import annotations

from datetime import datetime

import numpy as np
from sqlalchemy.orm import Session

from changecal import method
from changecal import models as m
from changecal import repository as repo
from changecal.config import Settings
from changecal.method import drift as md
from changecal.service.common import finite, fit, fit_noise_sigma
from changecal.service.episodes import (
    episode_action,
    open_episode,
    set_open,
    since_at,
    watch_from_now,
)
from changecal.service.learning import relearn, retire
from changecal.service.offsets import reference_shift, snapshot, tracks
from changecal.service.uow import UnitOfWork

DRIFT_QUIET_TO_RESOLVE = 10   # learned tuples without an alarm that resolve an episode
DRIFT_OLD_WEIGHT = 0.1        # weight of pre-drift tuples while a shape drift is open
DRIFT_RETIRE_Z = 3.0          # pre-drift tuples further off than this (in σ) are retired


class DriftMonitor:
    """Drift found in what is learned, and what the mapping's policy does about it."""

    def __init__(self, uow: UnitOfWork, settings: Settings) -> None:
        self.uow = uow
        self.settings = settings

    def watch(self, session: Session, *, mapping: m.Mapping,
              fn_before: method.FittedFunction, tuple_row: m.CalibrationTuple,
              informative: bool, at: datetime, actor: str,
              judged_as: tuple[float, float] | None = None) -> m.DriftEpisode | None:
        """Feed the drift monitor one learned tuple's residual against the function it was
        learned with; on an alarm open (or escalate) a drift episode and act per the policy;
        after enough quiet tuples resolve the open episode; returns the open episode after it
        (None: none is open). Runs in the learning transaction, before its revision bump,
        on a mapping read with its row locked (PostgreSQL; SQLite has one writer): the
        monitor's state and the open episode are those the lock holds, and the bump writes
        them with the revision in one UPDATE (``repo.bump_revision``). ``judged_as``: the
        position and window the monitor judges instead of the tuple's (a right guess with a
        measured offset is judged as the plain confirmation it also is: the monitor's
        thresholds rest on those)."""
        x, window = judged_as if judged_as is not None else (tuple_row.x, tuple_row.x_uncertainty)
        r = md.residual(fn_before, x, tuple_row.s, noise_band=mapping.noise_band,
                        lo=mapping.range_lo, hi=mapping.range_hi, informative=informative,
                        tolerance=window)
        monitor, alarm = md.monitor_step(md.Monitor.from_dict(mapping.drift_monitor), r,
                                         tuple_row.id)
        mapping.drift_monitor = monitor.to_dict()
        episode = open_episode(session, mapping)
        after = episode
        if alarm is not None:
            if episode is None:
                after = self.open_episode(session, mapping=mapping, alarm=alarm, fn=fn_before,
                                          at=at, actor=actor)
            else:
                self._escalate(session, mapping=mapping, episode=episode, alarm=alarm,
                               fn=fn_before, at=at, actor=actor)
        elif episode is not None:
            # only tuples learned after the episode's last change count (never its copies)
            episode.quiet = md.quiet_step(episode.quiet, tuple_id=tuple_row.id,
                                          watch_from=episode.watch_from_tuple_id, alarmed=False)
            if episode.proposal is None and episode.quiet >= DRIFT_QUIET_TO_RESOLVE:
                self._resolve(session, mapping=mapping, episode=episode, at=at,
                              actor=actor)
        if after is not None and after.status != "open":   # it ended here
            after = None
        return after

    def open_episode(self, session: Session, *, mapping: m.Mapping, alarm: md.DriftAlarm,
                     fn: method.FittedFunction, at: datetime, actor: str,
                     source: str = "residuals",
                     readings: dict[str, float] | None = None) -> m.DriftEpisode:
        offset_x = alarm.offset_x or md.size_in_task_units(fn, alarm.offset_s,
                                                           lo=mapping.range_lo, hi=mapping.range_hi)
        ep = m.DriftEpisode(
            mapping_id=mapping.id, status="open", source=source, kind=alarm.kind,
            policy=mapping.drift_policy, detected_at=at, since_tuple_id=alarm.since,
            since_at=since_at(session, alarm.since), direction=alarm.direction,
            statistic=alarm.statistic, residuals=alarm.count, offset_s=alarm.offset_s,
            offset_x=offset_x, alarms=1, actions=[], reference_before_id=mapping.reference_id,
            actor=actor,
        )
        session.add(ep)
        session.flush()
        set_open(mapping, ep)
        if mapping.drift_policy == "auto":
            self.correct(session, mapping=mapping, episode=ep, alarm=alarm, fn=fn, at=at,
                         actor=actor, readings=readings, source=source)
        else:
            what = {"none": "nothing changed (policy none, the paper's method): review the "
                            "tuples, record the reference again, or choose a drift policy",
                    "window": f"nothing changed: the window policy keeps only the newest "
                              f"{mapping.drift_window} tuples, so older ones drop out",
                    "forgetting": f"nothing changed: the forgetting policy halves a tuple's "
                                  f"weight every {mapping.drift_half_life:g} newer tuples"}
            episode_action(ep, at, "reported", what.get(mapping.drift_policy, "reported"))
            repo.bump_revision(session, mapping=mapping, at=at)
        watch_from_now(session, mapping=mapping, episode=ep)
        self.uow.event(session, at=at, actor=actor, kind="drift.detected", mapping_id=mapping.id,
                       subject="drift", subject_id=ep.id, source=source, drift_kind=ep.kind,
                       offset_s=ep.offset_s, offset_x=ep.offset_x, unit=mapping.unit,
                       statistic=ep.statistic, residuals=ep.residuals, since_tuple_id=ep.since_tuple_id,
                       policy=ep.policy, action=ep.actions[-1]["action"],
                       message=ep.actions[-1]["message"])
        return ep

    def correct(self, session: Session, *, mapping: m.Mapping, episode: m.DriftEpisode,
                alarm: md.DriftAlarm, fn: method.FittedFunction, at: datetime, actor: str,
                readings: dict[str, float] | None = None, source: str = "residuals") -> bool:
        """``auto``'s answer to an alarm: re-reference for an offset of the signal; for a
        shift of the position (``kind`` shift) also move the tuples from before the drift.

        Only within the bounds (:func:`method.drift.auto_re_reference`): never a Case 2
        mapping from its own residuals, never more than a few noise bands. Otherwise nothing
        changes and the episode waits for an operator with the re-reference as its proposal.
        True when it re-referenced.

        A change of shape (``kind`` shape: the tilt sums) is no offset: nothing is
        re-referenced; the tuples from before it weigh less until newer ones agree."""
        if alarm.kind == "shape":
            self._down_weight(session, mapping=mapping, episode=episode, since_id=alarm.since,
                              at=at, why="the part lay further from the reference than "
                                         "estimated on both sides of it, or nearer on both (the "
                                         "slope changed)")
            return False
        shift: float | None = None
        offset_s = alarm.offset_s
        if alarm.kind == "shift" and alarm.since is not None:
            shift = -alarm.offset_x                 # the part now reads as if it stood here
            offset_s = float(fn.forward(shift))     # the signal at the reference moved by f(Δ)
        current = (repo.get_reference(session, reference_id=mapping.reference_id)
                   if mapping.reference_id else None)
        already = (current.auto_offset or 0.0) if current is not None else 0.0
        # an offset of a tracked sensor is measured by its reference moments, not guessed
        # from residuals (a shift of the position is not what they measure)
        tracked = alarm.kind != "shift" and tracks(session, mapping)
        why = md.auto_re_reference(offset_s, noise_band=mapping.noise_band,
                                   motion_alters_signal=mapping.motion_alters_signal,
                                   source=source, max_bands=self.settings.drift_auto_max_bands,
                                   already=already, tracked=tracked)
        if why is not None:
            offset_x = (alarm.offset_x if shift is None and alarm.offset_x else
                        md.size_in_task_units(fn, offset_s, lo=mapping.range_lo,
                                              hi=mapping.range_hi))
            self._propose(session, mapping=mapping, episode=episode, offset_s=offset_s,
                          offset_x=offset_x, x_shift=shift, since_id=alarm.since, reason=why,
                          source=source, readings=readings, at=at, actor=actor)
            return False
        if shift is not None and episode.alarms == 1:
            episode.kind = "shift"
        episode.proposal = None
        self.re_reference(session, mapping=mapping, episode=episode, offset_s=offset_s,
                          since_id=alarm.since, at=at, actor=actor, readings=readings,
                          x_shift=shift, auto_offset=already + offset_s)
        return True

    def _propose(self, session: Session, *, mapping: m.Mapping, episode: m.DriftEpisode,
                 offset_s: float, offset_x: float, x_shift: float | None, since_id: int | None,
                 reason: str, source: str, readings: dict[str, float] | None, at: datetime,
                 actor: str) -> None:
        """Record a re-reference beyond the bounds as the episode's proposal: it waits for an
        operator (POST /drift/{id}/apply, or dismiss)."""
        if episode.reference_after_id is None and episode.since_tuple_id is not None:
            # nothing was changed since the drift began: every tuple learned since the
            # episode's change point was measured under the offset, not only this run's
            since_id = min(since_id if since_id is not None else episode.since_tuple_id,
                           episode.since_tuple_id)
        episode.proposal = {
            "offset_s": offset_s, "offset_x": offset_x, "x_shift": x_shift,
            "since_tuple_id": since_id, "reason": reason, "source": source,
            "readings": readings, "proposed_at": at.isoformat(),
        }
        episode_action(
            episode, at, "needs_operator",
            f"nothing changed, waiting for an operator: {reason}; proposed: re-reference by "
            f"{offset_s:+.4g} ({offset_x:+.3g} {mapping.unit})"
            + (f" and shift the older tuples by {-x_shift:+.4g} {mapping.unit}"
               if x_shift is not None else ""))
        repo.bump_revision(session, mapping=mapping, at=at)
        self.uow.event(session, at=at, actor=actor, kind="drift.needs_operator",
                       mapping_id=mapping.id, subject="drift", subject_id=episode.id,
                       offset_s=offset_s, offset_x=offset_x, x_shift=x_shift, reason=reason)

    def re_reference(self, session: Session, *, mapping: m.Mapping, episode: m.DriftEpisode,
                     offset_s: float, since_id: int | None, at: datetime, actor: str,
                     readings: dict[str, float] | None = None,
                     x_shift: float | None = None, auto_offset: float | None = None) -> None:
        """A pure offset of the signal: move s_ref by it (a new reference, same position), and
        re-learn the tuples learned under the old reference since the drift began with the
        offset taken out (the originals are retired with the reason, not deleted).
        ``auto_offset``: None when a person applies it, else ChangeCal's own move of the
        reference in all (``models.Reference.auto_offset``)."""
        old = repo.get_reference(session, reference_id=mapping.reference_id) if mapping.reference_id else None
        if old is None or mapping.s_ref is None:
            episode_action(episode, at, "reported", "no reference to move: record one")
            return
        # the sensor offsets it is relative to: the old reference's, so that only the offset
        # measured is added; with readings, the offsets now (and s_ref shifted by what they
        # changed since), so that its readings are those of the pose at the offsets it names
        offsets, shift = dict(old.offsets or {}), 0.0
        if readings:
            offsets = snapshot(session, mapping.cell)
            shift = reference_shift(mapping, old.offsets, offsets)
        new = m.Reference(mapping_id=mapping.id, position=old.position,
                          readings=readings if readings is not None else {},
                          s_ref=finite(old.s_ref + offset_s + shift, "s_ref"), offsets=offsets,
                          auto_offset=auto_offset,
                          note=f"drift episode {episode.id}: s_ref {old.s_ref:.4g} "
                               f"{offset_s:+.4g}" + ("" if readings else " (derived from the "
                                                     "residuals, no readings)"),
                          actor=actor, recorded_at=at)
        session.add(new)
        session.flush()
        mapping.reference_id, mapping.s_ref = new.id, new.s_ref
        moved = []
        if since_id is not None:
            for row in repo.active_tuples_since(session, mapping_id=mapping.id, since_id=since_id,
                                                reference_id=old.id):
                moved.append(relearn(
                    session, mapping=mapping, row=row, x=row.x, s=row.s - offset_s, at=at,
                    actor=actor,
                    reason=f"learned under reference #{old.id} after the drift of episode "
                           f"{episode.id}; re-learned with s {-offset_s:+.4g}",
                    note=f"re-referenced copy of #{row.id} (drift episode {episode.id})"))
        shifted = 0
        if x_shift is not None and since_id is not None:
            # a fixture moved by Δ along the coordinate: a tuple (x, s) from before the drift
            # is (x − Δ, s − f(Δ)) now, relative to the new reference
            for row in repo.active_tuples_before(session, mapping_id=mapping.id,
                                                 before_id=since_id):
                x_new = row.x - x_shift
                copied = relearn(
                    session, mapping=mapping, row=row, x=x_new, s=row.s - offset_s, at=at,
                    actor=actor,
                    reason=f"the fixture moved {x_shift:+.4g} {mapping.unit} (drift episode "
                           f"{episode.id}); re-learned shifted",
                    note=f"shifted copy of #{row.id}: x {-x_shift:+.4g}, s {-offset_s:+.4g} "
                         f"(drift episode {episode.id})",
                    copy=mapping.range_lo <= x_new <= mapping.range_hi)
                shifted += copied is not None
        episode.reference_after_id = new.id
        session.flush()
        repo.bump_tuples_epoch(session, mapping=mapping)
        repo.bump_revision(session, mapping=mapping, at=at)
        episode_action(
            episode, at, "re_referenced",
            f"re-referenced: s_ref {old.s_ref:.4g} → {new.s_ref:.4g} ({offset_s:+.4g}); "
            f"{len(moved)} tuple(s) learned since the drift re-learned with s {-offset_s:+.4g}"
            + (f"; the fixture moved {x_shift:+.4g} {mapping.unit}: {shifted} tuple(s) from "
               f"before the drift re-learned shifted by {-x_shift:+.4g} {mapping.unit}"
               if x_shift is not None else ""))
        self.uow.event(session, at=at, actor=actor, kind="reference.recorded",
                       mapping_id=mapping.id, subject="reference", subject_id=new.id,
                       position=new.position, s_ref=new.s_ref, drift_episode_id=episode.id)

    def _escalate(self, session: Session, *, mapping: m.Mapping, episode: m.DriftEpisode,
                  alarm: md.DriftAlarm, fn: method.FittedFunction, at: datetime,
                  actor: str) -> None:
        """Another alarm while an episode is open: the change goes on (a warm-up) or the
        curve itself changed. Under ``auto``: re-reference by the new offset and let the
        tuples learned since the drift began outweigh the older ones until they agree."""
        episode.alarms += 1
        episode.statistic = max(episode.statistic, alarm.statistic)
        if alarm.kind == "shape":
            pass                    # no offset: residuals of both signs
        elif episode.reference_after_id is None:
            # nothing was re-referenced: this alarm measured the same offset again
            episode.offset_s, episode.offset_x = alarm.offset_s, alarm.offset_x
        else:
            episode.offset_s += alarm.offset_s
            episode.offset_x += alarm.offset_x
        if mapping.drift_policy == "auto":
            applied = self.correct(session, mapping=mapping, episode=episode, alarm=alarm,
                                   fn=fn, at=at, actor=actor)
            # waiting for an operator: nothing else changes by itself either
            if applied:
                self._down_weight(session, mapping=mapping, episode=episode,
                                  since_id=episode.since_tuple_id, at=at,
                                  why="the offset did not explain it")
        else:
            episode_action(episode, at, "reported",
                           f"still drifting ({alarm.offset_s:+.4g} more)")
            repo.bump_revision(session, mapping=mapping, at=at)
        watch_from_now(session, mapping=mapping, episode=episode)
        self.uow.event(session, at=at, actor=actor, kind="drift.escalated", mapping_id=mapping.id,
                       subject="drift", subject_id=episode.id, offset_s=alarm.offset_s,
                       offset_x=alarm.offset_x, unit=mapping.unit, statistic=alarm.statistic,
                       alarms=episode.alarms, kind_now=episode.kind,
                       message=episode.actions[-1]["message"])

    @staticmethod
    def _down_weight(session: Session, *, mapping: m.Mapping, episode: m.DriftEpisode,
                     since_id: int | None, at: datetime, why: str) -> None:
        """The curve itself changed: the tuples learned before ``since_id`` weigh
        ``DRIFT_OLD_WEIGHT`` while the episode is open (once per episode; dismissing it
        restores them, resolving retires those the newer tuples contradict)."""
        if episode.old_before is not None or since_id is None:
            return
        episode.kind = "shape"
        episode.old_before = since_id
        episode.old_weight = DRIFT_OLD_WEIGHT
        episode.escalated_at = at
        episode_action(episode, at, "down_weighted",
                       f"{why}: tuples learned before the drift weigh {DRIFT_OLD_WEIGHT:g} "
                       f"until newer ones agree with them")
        repo.bump_revision(session, mapping=mapping, at=at)

    def _resolve(self, session: Session, *, mapping: m.Mapping, episode: m.DriftEpisode,
                 at: datetime, actor: str) -> None:
        """The monitor stayed quiet: the contradiction is gone. Tuples from before the drift
        that still contradict the function are retired (with the reason), the rest count
        fully again.

        With the older tuples down-weighted, only once the tuples learned since can judge
        them (:func:`method.drift.can_judge`); until then the episode stays open and looks
        again after as many quiet tuples more."""
        retired = 0
        if episode.old_before is not None:
            # judged by the tuples learned after the episode's last change only, never by the
            # copies it made or the tuples it re-weighted
            _, x, s, w, u = repo.active_tuple_columns(
                session, mapping_id=mapping.id, after_id=episode.watch_from_tuple_id or 0)
            fn = fit(x, s, w, kind=mapping.estimator, initial_slope=mapping.initial_slope,
                     domain=(mapping.range_lo, mapping.range_hi), x_uncertainty=u,
                     noise_sigma=fit_noise_sigma(mapping))
            old = repo.active_tuples_before(session, mapping_id=mapping.id,
                                            before_id=episode.old_before)
            errors = fn.expected_error(np.array([row.s for row in old], dtype=float),
                                       mapping.noise_band, censoring=False)
            if not md.can_judge(errors, tolerance=mapping.tolerance):
                episode.quiet = 0
                return
            for row in old:
                r = md.residual(fn, row.x, row.s, noise_band=mapping.noise_band,
                                lo=mapping.range_lo, hi=mapping.range_hi)
                if abs(r.z) > DRIFT_RETIRE_Z:
                    retire(session, row=row, at=at, actor=actor,
                           reason=f"contradicted by the tuples learned after drift episode "
                                        f"{episode.id} ({r.x_residual:+.3g} {mapping.unit})")
                    retired += 1
            repo.bump_tuples_epoch(session, mapping=mapping)
        episode.status = "resolved"
        episode.resolved_at = at
        set_open(mapping, None)
        episode.resolution = (f"{DRIFT_QUIET_TO_RESOLVE} learned tuples in a row agreed with the "
                              "function" + (f"; {retired} older tuple(s) that still contradicted "
                                            "it were retired" if episode.old_before else ""))
        episode_action(episode, at, "resolved", episode.resolution)
        repo.bump_revision(session, mapping=mapping, at=at)
        self.uow.event(session, at=at, actor=actor, kind="drift.resolved", mapping_id=mapping.id,
                       subject="drift", subject_id=episode.id, retired=retired,
                       message=episode.resolution)
