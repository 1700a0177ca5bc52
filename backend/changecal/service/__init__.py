"""The calibration service: every operation the API offers, one transaction each.

Routes only translate HTTP; this module does the work, with the method core
(``changecal.method``) for all numerics and ``repository`` for all queries. Every write runs
in one transaction together with its event-log entries and, when the request carried an
``Idempotency-Key``, the stored answer that a retry gets back.
"""

from __future__ import annotations

import hashlib
import math
import secrets
from collections.abc import Callable, Sequence
from dataclasses import replace
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from changecal import method, names
from changecal import models as m
from changecal import repository as repo
from changecal import schemas as sc
from changecal.config import Settings
from changecal.db import Database
from changecal.errors import Conflict, Invalid, NotFound
from changecal.events import Notifier
from changecal.method import drift as md
from changecal.method import readings as mr
from changecal.method import verdict as mverdict
from changecal.method.stats import success_rates
from changecal.models import utcnow
from changecal.service.caches import Fits, FunctionCache, TupleColumnsCache
from changecal.service.common import (
    CONFIG_FIELDS,
    Seen,
    band_warning,
    combine,
    config_of,
    expression,
    finite,
    fit,
    fit_noise_sigma,
    fmt,
    learn_noise,
    noise_sigma,
    readings_advice,
    require_case,
    require_reference,
    signal_of,
)
from changecal.service.episodes import episode_action, episode_public, since_at, watch_from_now
from changecal.service.learning import add_tuple, relearn, retire
from changecal.service.offsets import Applied, applied_offsets, reference_shift, snapshot, tracks
from changecal.service.sensor_effects import SensorEffects
from changecal.service.sensors import Sensors
from changecal.service.uow import IdempotencyKey, UnitOfWork

__all__ = ["CalibrationService", "FunctionCache", "IdempotencyKey", "TupleColumnsCache",
           "hash_token"]

DRIFT_QUIET_TO_RESOLVE = 10   # learned tuples without an alarm that resolve an episode
DRIFT_OLD_WEIGHT = 0.1        # weight of pre-drift tuples while a shape drift is open
DRIFT_RETIRE_Z = 3.0          # pre-drift tuples further off than this (in σ) are retired


class CalibrationService:
    def __init__(self, db: Database, settings: Settings, notifier: Notifier) -> None:
        self.db = db
        self.settings = settings
        self.notifier = notifier
        self.uow = UnitOfWork(db, settings, notifier)
        self.fits = Fits(db, settings)
        self.cache = self.fits.cache
        self.columns = self.fits.columns
        # the newest raw readings a controller sent per mapping (for "record the reference")
        self.seen = Seen()
        # the sensors of the cells and their tracked offsets
        self.sensor_effects = SensorEffects(self.uow, self.fits, settings)
        self.sensors = Sensors(self.uow, self.fits, self.sensor_effects, settings)
        # several writes as one (changecal.cellfile): UnitOfWork.transaction
        self.transaction = self.uow.transaction

    # ------------------------------------------------------------------ helpers

    def latest_readings(self, mapping_id: int) -> sc.LatestReadings:
        """The newest readings a controller sent for this mapping (this process, else stored)."""
        def work(session: Session) -> sc.LatestReadings:
            mapping = repo.get_mapping(session, mapping_id=mapping_id)
            seen = self.seen.get(mapping.id)
            stored = repo.latest_stored_readings(session, mapping_id=mapping.id)
            if stored is not None and (seen is None or stored[1] > seen.at):
                seen = sc.LatestReadings(mapping_id=mapping.id, readings=stored[0],
                                         at=stored[1], source=stored[2])
            if seen is None:
                raise NotFound(f"no controller has sent readings for '{mapping.name}' yet: "
                               "let the cell run one estimate first", field="mapping_id")
            return seen

        return self.uow.read(work)

    # ------------------------------------------------------------------ drift

    def _watch_drift(self, session: Session, *, mapping: m.Mapping,
                     fn_before: method.FittedFunction, tuple_row: m.CalibrationTuple,
                     informative: bool, at: datetime, actor: str) -> None:
        """Feed the drift monitor one learned tuple's residual against the function it was
        learned with; on an alarm open (or escalate) a drift episode and act per the policy;
        after enough quiet tuples resolve the open episode. Runs in the learning transaction,
        after the revision bump (which locks the mapping's row on PostgreSQL)."""
        session.refresh(mapping, ["drift_monitor"])
        r = md.residual(fn_before, tuple_row.x, tuple_row.s, noise_band=mapping.noise_band,
                        lo=mapping.range_lo, hi=mapping.range_hi, informative=informative)
        monitor, alarm = md.monitor_step(md.Monitor.from_dict(mapping.drift_monitor), r,
                                         tuple_row.id)
        mapping.drift_monitor = monitor.to_dict()
        episode = repo.open_drift_episode(session, mapping_id=mapping.id)
        if alarm is not None:
            if episode is None:
                self._open_episode(session, mapping=mapping, alarm=alarm, fn=fn_before, at=at,
                                   actor=actor)
            else:
                self._escalate_episode(session, mapping=mapping, episode=episode, alarm=alarm,
                                       fn=fn_before, at=at, actor=actor)
        elif episode is not None:
            # only tuples learned after the episode's last change count (never its copies)
            episode.quiet = md.quiet_step(episode.quiet, tuple_id=tuple_row.id,
                                          watch_from=episode.watch_from_tuple_id, alarmed=False)
            if episode.proposal is None and episode.quiet >= DRIFT_QUIET_TO_RESOLVE:
                self._resolve_episode(session, mapping=mapping, episode=episode, at=at,
                                      actor=actor)

    def _open_episode(self, session: Session, *, mapping: m.Mapping, alarm: md.DriftAlarm,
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
        if mapping.drift_policy == "auto":
            self._correct(session, mapping=mapping, episode=ep, alarm=alarm, fn=fn, at=at,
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

    def _correct(self, session: Session, *, mapping: m.Mapping, episode: m.DriftEpisode,
                 alarm: md.DriftAlarm, fn: method.FittedFunction, at: datetime, actor: str,
                 readings: dict[str, float] | None = None, source: str = "residuals") -> bool:
        """``auto``'s answer to an alarm: re-reference for an offset of the signal; for a
        shift of the position (``kind`` shift) also move the tuples from before the drift.

        Only within the bounds (:func:`method.drift.auto_re_reference`): never a Case 2
        mapping from its own residuals, never more than a few noise bands. Otherwise nothing
        changes and the episode waits for an operator with the re-reference as its proposal.
        True when it re-referenced."""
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
        self._re_reference(session, mapping=mapping, episode=episode, offset_s=offset_s,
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

    def apply_drift(self, episode_id: int, reason: str, *, actor: str,
                    idem: IdempotencyKey | None = None) -> sc.DriftEpisodePublic:
        """An operator applies the re-reference an episode proposes (one ``auto`` did not make
        by itself). The episode stays open and resolves on tuples learned afterwards."""
        def work(session: Session, now: datetime) -> sc.DriftEpisodePublic:
            ep = repo.get_drift_episode(session, episode_id=episode_id)
            mapping = repo.get_mapping(session, mapping_id=ep.mapping_id, for_update=True)
            if ep.status != "open":
                raise Conflict(f"drift episode {ep.id} is {ep.status} already")
            if ep.proposal is None:
                raise Conflict(f"drift episode {ep.id} proposes nothing to apply")
            prop = dict(ep.proposal)
            if prop.get("source") == "sensor":   # a sensor's offset: for the whole cell
                self.sensor_effects.apply_proposal(session, episode=ep, mapping=mapping,
                                                   reason=reason, at=now, actor=actor)
                self.uow.event(session, at=now, actor=actor, kind="drift.applied",
                               mapping_id=mapping.id, subject="drift", subject_id=ep.id,
                               offset_s=prop["offset_s"], x_shift=None, reason=reason,
                               cell=prop.get("cell"), channel=prop.get("channel"))
                return episode_public(ep, mapping.unit)
            ep.proposal = None
            if prop.get("x_shift") is not None:
                ep.kind = "shift"
            self._re_reference(session, mapping=mapping, episode=ep,
                               offset_s=float(prop["offset_s"]),
                               since_id=prop.get("since_tuple_id"), at=now, actor=actor,
                               readings=prop.get("readings"), x_shift=prop.get("x_shift"))
            episode_action(ep, now, "applied",
                           f"applied by {actor}" + (f": {reason}" if reason else ""))
            mapping.drift_monitor = md.Monitor().to_dict()
            watch_from_now(session, mapping=mapping, episode=ep)
            self.uow.event(session, at=now, actor=actor, kind="drift.applied",
                           mapping_id=mapping.id, subject="drift", subject_id=ep.id,
                           offset_s=prop["offset_s"], x_shift=prop.get("x_shift"), reason=reason)
            return episode_public(ep, mapping.unit)

        return self.uow.write(actor=actor, idem=idem, out=sc.DriftEpisodePublic, work=work)

    def _re_reference(self, session: Session, *, mapping: m.Mapping, episode: m.DriftEpisode,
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

    def _escalate_episode(self, session: Session, *, mapping: m.Mapping, episode: m.DriftEpisode,
                          alarm: md.DriftAlarm, fn: method.FittedFunction, at: datetime,
                          actor: str) -> None:
        """Another alarm while an episode is open: the change goes on (a warm-up) or the
        curve itself changed. Under ``auto``: re-reference by the new offset and let the
        tuples learned since the drift began outweigh the older ones until they agree."""
        episode.alarms += 1
        episode.statistic = max(episode.statistic, alarm.statistic)
        if episode.reference_after_id is None:
            # nothing was re-referenced: this alarm measured the same offset again
            episode.offset_s, episode.offset_x = alarm.offset_s, alarm.offset_x
        else:
            episode.offset_s += alarm.offset_s
            episode.offset_x += alarm.offset_x
        if mapping.drift_policy == "auto":
            applied = self._correct(session, mapping=mapping, episode=episode, alarm=alarm,
                                    fn=fn, at=at, actor=actor)
            # waiting for an operator: nothing else changes by itself either
            if (applied and episode.old_before is None
                    and episode.since_tuple_id is not None):
                episode.kind = "shape"
                episode.old_before = episode.since_tuple_id
                episode.old_weight = DRIFT_OLD_WEIGHT
                episode.escalated_at = at
                episode_action(
                    episode, at, "down_weighted",
                    f"the offset did not explain it: tuples learned before the drift weigh "
                    f"{DRIFT_OLD_WEIGHT:g} until newer ones agree with them")
                repo.bump_revision(session, mapping=mapping, at=at)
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

    def _resolve_episode(self, session: Session, *, mapping: m.Mapping, episode: m.DriftEpisode,
                         at: datetime, actor: str) -> None:
        """The monitor stayed quiet: the contradiction is gone. Tuples from before the drift
        that still contradict the function are retired (with the reason), the rest count
        fully again."""
        retired = 0
        if episode.old_before is not None:
            # judged by the tuples learned after the episode's last change only, never by the
            # copies it made or the tuples it re-weighted
            _, x, s, w, u = repo.active_tuple_columns(
                session, mapping_id=mapping.id, after_id=episode.watch_from_tuple_id or 0)
            fn = fit(x, s, w, kind=mapping.estimator, initial_slope=mapping.initial_slope,
                     domain=(mapping.range_lo, mapping.range_hi), x_uncertainty=u,
                     noise_sigma=fit_noise_sigma(mapping))
            for row in repo.active_tuples_before(session, mapping_id=mapping.id,
                                                 before_id=episode.old_before):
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
        episode.resolution = (f"{DRIFT_QUIET_TO_RESOLVE} learned tuples in a row agreed with the "
                              "function" + (f"; {retired} older tuple(s) that still contradicted "
                                            "it were retired" if episode.old_before else ""))
        episode_action(episode, at, "resolved", episode.resolution)
        repo.bump_revision(session, mapping=mapping, at=at)
        self.uow.event(session, at=at, actor=actor, kind="drift.resolved", mapping_id=mapping.id,
                       subject="drift", subject_id=episode.id, retired=retired,
                       message=episode.resolution)

    def list_drift_episodes(self, mapping_id: int, *, limit: int = 100,
                            offset: int = 0) -> list[sc.DriftEpisodePublic]:
        def work(session: Session) -> list[sc.DriftEpisodePublic]:
            mapping = repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            return [episode_public(ep, mapping.unit)
                    for ep in repo.list_drift_episodes(session, mapping_id=mapping.id,
                                                       limit=limit, offset=offset)]

        return self.uow.read(work)

    def dismiss_drift(self, episode_id: int, reason: str, *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.DriftEpisodePublic:
        """A person says the episode needs nothing more; the monitor starts afresh."""
        def work(session: Session, now: datetime) -> sc.DriftEpisodePublic:
            ep = repo.get_drift_episode(session, episode_id=episode_id)
            mapping = repo.get_mapping(session, mapping_id=ep.mapping_id, include_deleted=True)
            if ep.status != "open":
                raise Conflict(f"drift episode {ep.id} is {ep.status} already")
            sensor_proposal = (ep.proposal if (ep.proposal or {}).get("source") == "sensor"
                               else None)
            ep.status, ep.resolved_at = "dismissed", now
            ep.proposal = None
            ep.resolution = reason or "dismissed by a person"
            episode_action(ep, now, "dismissed", ep.resolution)
            mapping.drift_monitor = md.Monitor().to_dict()
            if ep.old_before is not None:
                repo.bump_tuples_epoch(session, mapping=mapping)
            repo.bump_revision(session, mapping=mapping, at=now)
            self.uow.event(session, at=now, actor=actor, kind="drift.dismissed",
                           mapping_id=mapping.id, subject="drift", subject_id=ep.id, reason=reason)
            if sensor_proposal is not None:
                self.sensor_effects.dismissed(session, proposal=sensor_proposal, episode_id=ep.id,
                                              reason=reason, at=now, actor=actor)
            return episode_public(ep, mapping.unit)

        return self.uow.write(actor=actor, idem=idem, out=sc.DriftEpisodePublic, work=work)

    def check_reference(self, mapping_id: int, raw_readings: dict[str, Any], *, actor: str,
                        idem: IdempotencyKey | None = None) -> sc.ReferenceCheckPublic:
        """The part is at the reference (x = 0): the signal should be s_ref within the noise
        band. If it is not, that is drift (an offset, measured exactly): an episode is opened
        and, under ``auto``, the reference is recorded again from these readings."""
        self.fits.warm(mapping_id=mapping_id)

        def work(session: Session, now: datetime) -> sc.ReferenceCheckPublic:
            mapping = repo.get_mapping(session, mapping_id=mapping_id, for_update=True)
            combined, s_raw = combine(mapping, raw_readings)
            readings = combined.values
            _, s_ref = require_reference(mapping)
            applied = applied_offsets(session, mapping)
            offset = finite(s_raw - applied.offset_s - s_ref, "readings")
            fn = self.fits.fitted(session, mapping)
            offset_x = md.size_in_task_units(fn, offset, lo=mapping.range_lo, hi=mapping.range_hi)
            within = abs(offset) <= mapping.noise_band
            episode = None
            re_referenced = False
            self.uow.event(session, at=now, actor=actor, kind="reference.checked",
                           mapping_id=mapping.id, subject="mapping", subject_id=mapping.id,
                           s_raw=s_raw, s_ref=s_ref, offset=offset, within_noise_band=within,
                           readings_used=combined.used)
            if not within:
                open_ep = repo.open_drift_episode(session, mapping_id=mapping.id)
                monitor = md.Monitor.from_dict(mapping.drift_monitor)
                run = monitor.up if monitor.up.g >= monitor.down.g else monitor.down
                alarm = md.DriftAlarm(direction=1 if offset_x > 0 else -1,
                                      since=run.since if run.g > 0 else None, offset_s=offset,
                                      offset_x=offset_x, count=0,
                                      statistic=round(abs(offset) / mapping.noise_band, 6))
                if open_ep is None:
                    ep = self._open_episode(session, mapping=mapping, alarm=alarm, fn=fn, at=now,
                                            actor=actor, source="reference_check",
                                            readings=readings)
                else:
                    ep = open_ep
                    ep.alarms += 1
                    ep.offset_s += offset
                    if alarm.since is None and ep.reference_after_id is None:
                        # nothing was changed since the drift began: every tuple learned
                        # since its change point was measured under the offset
                        alarm = replace(alarm, since=ep.since_tuple_id)
                    if mapping.drift_policy == "auto":
                        self._correct(session, mapping=mapping, episode=ep, alarm=alarm, fn=fn,
                                      at=now, actor=actor, readings=readings,
                                      source="reference_check")
                    else:
                        repo.bump_revision(session, mapping=mapping, at=now)
                    watch_from_now(session, mapping=mapping, episode=ep)
                # auto either re-referenced or left the re-reference as the episode's proposal
                re_referenced = mapping.drift_policy == "auto" and ep.proposal is None
                if re_referenced:
                    mapping.drift_monitor = md.Monitor().to_dict()
                episode = episode_public(ep, mapping.unit)
            learn_noise(session, mapping, combined, at=now, from_request=False)
            return sc.ReferenceCheckPublic(
                mapping_id=mapping.id, s_raw=s_raw, s_ref=s_ref, offset=offset, offset_x=offset_x,
                within_noise_band=within, re_referenced=re_referenced,
                readings_used=combined.used, episode=episode, **applied.public())

        return self.uow.write(actor=actor, idem=idem, out=sc.ReferenceCheckPublic, work=work)

    # ------------------------------------------------------------------ mappings

    def _mapping_public(self, session: Session, rows: Sequence[m.Mapping]) -> list[sc.MappingPublic]:
        ids = [r.id for r in rows]
        tuples = repo.count_active_tuples(session, mapping_ids=ids)
        pending = repo.count_pending_steps(session, mapping_ids=ids)
        drifts = repo.open_drift_episodes(session, mapping_ids=ids)
        out = []
        for r in rows:
            ep = drifts.get(r.id)
            ref = repo.get_reference(session, reference_id=r.reference_id) if r.reference_id else None
            sigma, sigma_source = noise_sigma(r)
            out.append(sc.MappingPublic(
                **{f: getattr(r, f) for f in CONFIG_FIELDS},
                id=r.id,
                channels=list(expression(r.signal).channels),
                case="corrective_loop" if r.motion_alters_signal else "estimate",
                reference=sc.ReferencePublic.model_validate(ref, from_attributes=True) if ref else None,
                revision=r.revision, active_tuples=tuples.get(r.id, 0),
                pending_steps=pending.get(r.id, 0), created_at=r.created_at,
                updated_at=r.updated_at, deleted_at=r.deleted_at,
                drift=episode_public(ep, r.unit) if ep is not None else None,
                drift_statistic=round(md.Monitor.from_dict(r.drift_monitor).statistic, 3),
                tolerance_source=r.tolerance_source,
                noise_sigma=sigma, noise_sigma_source=sigma_source,
            ))
        return out

    @staticmethod
    def _check_range(lo: float, hi: float) -> None:
        if not lo < hi:
            raise Invalid(f"range_hi ({hi}) must be greater than range_lo ({lo})",
                          field="range_hi")
        if not lo <= 0 <= hi:
            raise Invalid(f"the range [{lo}, {hi}] must contain 0 (no change)", field="range_lo")

    @staticmethod
    def _check_tolerance(tolerance: float, lo: float, hi: float) -> None:
        if not 0 < tolerance <= hi - lo:
            raise Invalid(f"the tolerance ±{tolerance:g} must be greater than 0 and at most the "
                          f"range span {hi - lo:g}", field="tolerance")

    @staticmethod
    def _derived_tolerance(row: m.Mapping | sc.MappingBase) -> float:
        return mr.derived_tolerance(row.noise_band, row.initial_slope, row.range_lo,
                                    row.range_hi)

    def create_mapping(self, body: sc.MappingCreate, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.MappingPublic:
        self._check_range(body.range_lo, body.range_hi)
        if body.tolerance is not None:
            self._check_tolerance(body.tolerance, body.range_lo, body.range_hi)

        def work(session: Session, now: datetime) -> sc.MappingPublic:
            if repo.mapping_name_taken(session, name=body.name):
                raise Conflict(f"a mapping named '{body.name}' exists already", field="name")
            self._refuse_lookalikes(session, name=body.name, cell=body.cell,
                                    task_frame=body.task_frame)
            data = body.model_dump()
            data["unit"] = data["unit"] or body.coordinate.default_unit
            if body.tolerance is None:
                data["tolerance"], data["tolerance_source"] = self._derived_tolerance(body), "derived"
            else:
                data["tolerance_source"] = "set"
            row = m.Mapping(**data, revision=1, created_at=now, updated_at=now)
            session.add(row)
            session.flush()
            session.add(m.MappingVersion(mapping_id=row.id, at=now, config=config_of(row)))
            self.uow.event(session, at=now, actor=actor, kind="mapping.created", mapping_id=row.id,
                           subject="mapping", subject_id=row.id, config=config_of(row))
            return self._mapping_public(session, [row])[0]

        return self.uow.write(actor=actor, idem=idem, out=sc.MappingPublic, work=work)

    @staticmethod
    def _refuse_lookalikes(session: Session, *, except_id: int | None = None,
                           **given: str | None) -> None:
        """409 for a mapping name, cell or task frame that reads as one in use but is spelt
        otherwise (``names.key``): it would be taken for the other one."""
        in_use = dict(zip(("name", "cell", "task_frame"),
                          repo.mapping_names(session, except_id=except_id), strict=True))
        kinds = {"name": "mapping", "cell": "cell", "task_frame": "task frame"}
        for field, value in given.items():
            other = names.lookalike(value, in_use[field]) if value is not None else None
            if other is not None:
                raise Conflict(
                    f"{field} '{value}' looks like the existing {kinds[field]} '{other}': names "
                    "that differ only in case, width or compatibility forms, invisible "
                    f"characters or spacing are taken for one another; use '{other}' itself "
                    "or a name that reads differently", field=field)

    def list_mappings(self, *, include_deleted: bool = False, name: str | None = None,
                      cell: str | None = None, limit: int | None = None,
                      offset: int = 0) -> list[sc.MappingPublic]:
        return self.uow.read(lambda s: self._mapping_public(
            s, repo.list_mappings(s, include_deleted=include_deleted, name=name, cell=cell,
                                  limit=limit, offset=offset)))

    def require_mapping(self, mapping_id: int) -> None:
        """A NotFound unless the mapping exists (deleted ones included: history)."""
        self.uow.read(lambda s: repo.get_mapping(s, mapping_id=mapping_id, include_deleted=True))

    def get_mapping(self, mapping_id: int) -> sc.MappingPublic:
        return self.uow.read(lambda s: self._mapping_public(
            s, [repo.get_mapping(s, mapping_id=mapping_id)])[0])

    def update_mapping(self, mapping_id: int, body: sc.MappingUpdate, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.MappingPublic:
        changes = body.model_dump(exclude_unset=True)

        def work(session: Session, now: datetime) -> sc.MappingPublic:
            row = repo.get_mapping(session, mapping_id=mapping_id, for_update=True)
            if "name" in changes and repo.mapping_name_taken(session, name=changes["name"],
                                                             except_id=row.id):
                raise Conflict(f"a mapping named '{changes['name']}' exists already", field="name")
            self._refuse_lookalikes(session, except_id=row.id, name=changes.get("name"),
                                    cell=changes.get("cell"), task_frame=changes.get("task_frame"))
            self._check_range(changes.get("range_lo", row.range_lo),
                              changes.get("range_hi", row.range_hi))
            if "signal" in changes and changes["signal"] != row.signal and row.reference_id:
                new_channels = expression(changes["signal"]).channels
                ref = repo.get_reference(session, reference_id=row.reference_id)
                assert ref is not None
                if set(new_channels) - set(ref.readings):
                    raise Conflict("the new signal reads channels the reference has no readings "
                                   "for: record the reference again after the change",
                                   field="signal")
            before = config_of(row)
            if "coordinate" in changes and "unit" not in changes:
                changes["unit"] = sc.Coordinate(changes["coordinate"]).default_unit
            for key, value in changes.items():
                setattr(row, key, value)
            if "tolerance" in changes:
                row.tolerance_source = "set"
            elif row.tolerance_source == "derived":
                row.tolerance = self._derived_tolerance(row)
            self._check_tolerance(row.tolerance, row.range_lo, row.range_hi)
            if "signal" in changes and row.reference_id:
                ref = repo.get_reference(session, reference_id=row.reference_id)
                assert ref is not None
                row.s_ref = signal_of(row, {c: ref.readings[c] for c in
                                            expression(row.signal).channels})
            if before["cell"] != row.cell and row.reference_id:
                self._moved_cell(session, row, before["cell"], now=now, actor=actor)
            after = config_of(row)
            diff = {k: {"from": before[k], "to": after[k]} for k in after if before[k] != after[k]}
            ended: dict[str, list[int]] = {}
            pinned = [k for k in ("signal", "cell") if k in diff]
            if pinned:
                # what running loops and open attempts read their signal through has changed
                ended = self._end_open_work(
                    session, mapping=row, reason=f"{pinned[0]}_changed", at=now, actor=actor,
                    message=f"the mapping's {' and '.join(pinned)} changed while this was open "
                            f"({pinned[0]}: {diff[pinned[0]]['from']!r} → "
                            f"{diff[pinned[0]]['to']!r}); start again")
            if diff:
                repo.bump_revision(session, mapping=row, at=now)
                session.add(m.MappingVersion(mapping_id=row.id, at=now, config=after))
                self.uow.event(session, at=now, actor=actor, kind="mapping.updated",
                               mapping_id=row.id, subject="mapping", subject_id=row.id, changes=diff,
                               **ended)
            return self._mapping_public(session, [row])[0]

        return self.uow.write(actor=actor, idem=idem, out=sc.MappingPublic, work=work)

    def _moved_cell(self, session: Session, row: m.Mapping, old_cell: str, *, now: datetime,
                    actor: str) -> None:
        """The mapping's channels name another cell's sensors now: its reference goes on (same
        position and s_ref, derived, no readings) relative to the new cell's offsets as they
        stand, so only their later changes apply."""
        ref = m.Reference(mapping_id=row.id, position=row.p_ref, readings={}, s_ref=row.s_ref,
                          offsets=snapshot(session, row.cell),
                          note=f"the mapping moved from cell '{old_cell}' to '{row.cell}' "
                               "(derived, no readings)", actor=actor, recorded_at=now)
        session.add(ref)
        session.flush()
        row.reference_id = ref.id
        self.uow.event(session, at=now, actor=actor, kind="reference.recorded", mapping_id=row.id,
                       subject="reference", subject_id=ref.id, position=ref.position,
                       s_ref=ref.s_ref, offsets=ref.offsets, moved_from_cell=old_cell)

    def _end_open_work(self, session: Session, *, mapping: m.Mapping, reason: str,
                       message: str, at: datetime, actor: str) -> dict[str, list[int]]:
        """End the mapping's running corrective loops and open attempts, because what they
        started with no longer holds (the signal changed, the mapping was deleted): a loop would
        combine another signal with its pinned reference, an attempt would learn a tuple in the
        old signal's terms. Their guidance steps leave the queue. Returns the ids ended."""
        loops = repo.running_loops(session, mapping_id=mapping.id)
        for lp in loops:
            state = method.abort(method.LoopState.from_dict(lp.state), reason=reason)
            lp.state = state.to_dict()
            lp.status, lp.reason, lp.message = state.status, state.reason, message
            lp.next_move = None
            lp.updated_at = lp.finished_at = at
            self.uow.event(session, at=at, actor=actor, kind="loop.aborted", mapping_id=mapping.id,
                           subject="loop", subject_id=lp.id, reason=reason, message=message)
        attempts = repo.open_attempts(session, mapping_id=mapping.id)
        for att in attempts:
            self._cancel_open_attempt(session, mapping=mapping, row=att, message=message, at=at,
                                      actor=actor)
        return {"loops_ended": [lp.id for lp in loops],
                "attempts_cancelled": [att.id for att in attempts]}

    def _cancel_open_attempt(self, session: Session, *, mapping: m.Mapping, row: m.Attempt,
                             message: str, at: datetime, actor: str, **event_data: Any) -> None:
        before = self._pure_attempt(row)
        after = method.cancel(before, message)
        for st in row.steps:
            if st.status == "pending":
                st.answer, st.answered_by = "cancelled", actor
        row.state, row.reason = after.state, after.reason
        row.updated_at = row.finished_at = at
        self._open_steps(session, mapping=mapping, row=row, pure=after, at=at)
        self.uow.event(session, at=at, actor=actor, kind="attempt.cancelled", mapping_id=mapping.id,
                       subject="attempt", subject_id=row.id, state_from=before.state,
                       state_to=after.state, reason=message, **event_data)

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
                self._cancel_open_attempt(
                    session, mapping=mapping, row=row, at=at, actor="changecal",
                    message=f"timed out: no step for {hours:g} h (attempt_timeout_hours)",
                    timed_out=True)
            return [row.id for row in rows]

        return self.uow.sweep(work)

    def delete_mapping(self, mapping_id: int, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.MappingPublic:
        def work(session: Session, now: datetime) -> sc.MappingPublic:
            row = repo.get_mapping(session, mapping_id=mapping_id, for_update=True)
            ended = self._end_open_work(
                session, mapping=row, reason="mapping_deleted", at=now, actor=actor,
                message=f"the mapping '{row.name}' was deleted while this was open")
            row.deleted_at = now
            repo.bump_revision(session, mapping=row, at=now)
            self.uow.event(session, at=now, actor=actor, kind="mapping.deleted", mapping_id=row.id,
                           subject="mapping", subject_id=row.id, name=row.name, **ended)
            return self._mapping_public(session, [row])[0]

        return self.uow.write(actor=actor, idem=idem, out=sc.MappingPublic, work=work)

    def record_reference(self, mapping_id: int, body: sc.ReferenceCreate, *, actor: str,
                         idem: IdempotencyKey | None = None) -> sc.MappingPublic:
        def work(session: Session, now: datetime) -> sc.MappingPublic:
            row = repo.get_mapping(session, mapping_id=mapping_id, for_update=True)
            lo, hi = row.range_lo, row.range_hi
            combined, s_ref = combine(row, body.readings)
            ref = m.Reference(mapping_id=row.id, position=body.position,
                              readings=combined.values, readings_used=combined.used,
                              noise_sigma=combined.sigma_one, s_ref=s_ref,
                              offsets=snapshot(session, row.cell), note=body.note,
                              actor=actor, recorded_at=now)
            session.add(ref)
            session.flush()
            previous = {"position": row.p_ref, "s_ref": row.s_ref}
            row.p_ref, row.s_ref, row.reference_id = body.position, s_ref, ref.id
            repo.bump_revision(session, mapping=row, at=now)
            self.uow.event(session, at=now, actor=actor, kind="reference.recorded",
                           mapping_id=row.id, subject="reference", subject_id=ref.id,
                           position=body.position, s_ref=s_ref, readings=combined.values,
                           readings_used=combined.used, noise_sigma=combined.sigma_one,
                           previous=previous, range=[lo, hi])
            learn_noise(session, row, combined, at=now, from_request=False)
            return self._mapping_public(session, [row])[0]

        return self.uow.write(actor=actor, idem=idem, out=sc.MappingPublic, work=work)

    def list_references(self, mapping_id: int, *, limit: int | None = None,
                        offset: int = 0) -> list[sc.ReferencePublic]:
        def work(session: Session) -> list[sc.ReferencePublic]:
            repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            return [sc.ReferencePublic.model_validate(r, from_attributes=True)
                    for r in repo.list_references(session, mapping_id=mapping_id, limit=limit,
                                                  offset=offset)]

        return self.uow.read(work)

    # ------------------------------------------------------------------ estimates

    def _estimate(self, session: Session, mapping: m.Mapping, readings: dict[str, Any],
                  source: str = "estimate") -> tuple[sc.EstimatePublic, mr.CombinedReadings]:
        combined, s_raw = combine(mapping, readings)
        self.seen.saw(mapping, combined.values, source)  # also before the first reference exists
        p_ref, s_ref = require_reference(mapping)
        applied = applied_offsets(session, mapping)
        s = finite(s_raw - applied.offset_s - s_ref, "readings")
        fn = self.fits.fitted(session, mapping)
        est = method.estimate(fn, s, noise_band=mapping.noise_band, lo=mapping.range_lo,
                              hi=mapping.range_hi)
        advice = readings_advice(mapping, fn, est.x_est, combined)
        return sc.EstimatePublic(
            mapping_id=mapping.id, s_raw=s_raw, s=s, change_detected=est.change_detected,
            x_est=est.x_est, p_est=p_ref + est.x_est, clamped=est.clamped,
            expected_error=est.expected_error, unit=mapping.unit,
            estimator=fn.kind, tuples_used=fn.n_tuples,
            revision=mapping.revision, tolerance=mapping.tolerance,
            readings_used=combined.used, readings_advised=advice.advised, advice=advice.message,
            ignored_channels=list(combined.ignored), **applied.public(),
        ), combined

    def estimate(self, mapping_id: int, readings: dict[str, Any]) -> sc.EstimatePublic:
        return self.uow.read(lambda s: self._estimate(
            s, repo.get_mapping(s, mapping_id=mapping_id), readings)[0])

    # ------------------------------------------------------------------ attempts (Case 1)

    @staticmethod
    def _pure_attempt(row: m.Attempt) -> method.Attempt:
        return method.Attempt(
            state=method.AttemptState(row.state), x_est=row.x_est, s_act=row.s_act,
            guidance=method.Guidance(row.guidance) if row.guidance else None,
            found_x=row.found_x, right_first_time=row.right_first_time, reason=row.reason,
            check_by_person=row.check_by == "person", measured_offset=row.measured_offset,
        )

    def _attempt_public(self, session: Session, row: m.Attempt) -> sc.AttemptPublic:
        ref = repo.get_reference(session, reference_id=row.reference_id) if row.reference_id else None
        p_ref = ref.position if ref else 0.0
        tuple_id = repo.attempt_tuple_ids(session, attempt_ids=[row.id]).get(row.id)
        pure = self._pure_attempt(row)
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
            steps=[sc.GuidanceStepPublic.model_validate(st, from_attributes=True)
                   for st in row.steps],
            actor=row.actor, created_at=row.created_at, updated_at=row.updated_at,
            finished_at=row.finished_at,
        )

    def start_attempt(self, mapping_id: int, readings: dict[str, Any], *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        self.fits.warm(mapping_id=mapping_id)

        def work(session: Session, now: datetime) -> sc.AttemptPublic:
            mapping = repo.get_mapping(session, mapping_id=mapping_id)
            require_case(mapping, loop=False)
            est, combined = self._estimate(session, mapping, readings, "attempt")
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
                created_at=now, updated_at=now,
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
            session.flush()
            session.refresh(row)
            return self._attempt_public(session, row).model_copy(
                update={"ignored_channels": list(combined.ignored)})

        return self.uow.write(actor=actor, idem=idem, out=sc.AttemptPublic, work=work)

    def get_attempt(self, attempt_id: int) -> sc.AttemptPublic:
        return self.uow.read(lambda s: self._attempt_public(
            s, repo.get_attempt(s, attempt_id=attempt_id)))

    def list_attempts(self, mapping_id: int, *, state: str | None, limit: int,
                      offset: int) -> list[sc.AttemptPublic]:
        def work(session: Session) -> list[sc.AttemptPublic]:
            repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            rows = repo.list_attempts(session, mapping_id=mapping_id, state=state, limit=limit,
                                      offset=offset)
            return [self._attempt_public(session, r) for r in rows]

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
            session.add(m.GuidanceStep(attempt_id=row.id, mapping_id=mapping.id, kind=kind,
                                       prompt=prompt, status="pending", created_at=at))

    def _attempt_transition(
        self, attempt_id: int, *, actor: str, idem: IdempotencyKey | None, kind: str,
        action: Callable[[m.Mapping, m.Attempt, method.Attempt, float], method.Attempt],
        answer: str, **event_data: Any,
    ) -> sc.AttemptPublic:
        self.fits.warm(attempt_id=attempt_id)

        def work(session: Session, now: datetime) -> sc.AttemptPublic:
            row = repo.get_attempt(session, attempt_id=attempt_id, for_update=True)
            mapping = repo.get_mapping(session, mapping_id=row.mapping_id, include_deleted=True)
            before = self._pure_attempt(row)
            ref = repo.get_reference(session, reference_id=row.reference_id) if row.reference_id else None
            try:
                after = action(mapping, row, before, ref.position if ref else 0.0)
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
                           state_to=after.state, **event_data)
            learned = after.learned_tuple
            if learned is not None and before.learned_tuple is None:
                x, s, source = learned
                if mapping.deleted_at is not None:
                    raise Conflict(f"mapping {mapping.id} was deleted; nothing can be learned")
                problem = method.outside_range(x, mapping.range_lo, mapping.range_hi)
                if problem is not None:
                    raise Invalid(f"x_est {fmt(row.x_est, mapping.unit)} with the measured "
                                  f"offset: {problem}", field="measured_offset")
                fn_before = self.fits.fitted(session, mapping)
                # a right guess without a measured offset is interval information: the truth
                # lay within the tolerance of x_est (no self-confirmation as an exact point)
                uncertainty = mapping.tolerance if after.censored else 0.0
                t = add_tuple(session, mapping=mapping, x=x, s=s, source=source, at=now,
                              actor=actor, attempt_id=row.id, measured_with=ref,
                              x_uncertainty=uncertainty)
                session.flush()
                repo.bump_revision(session, mapping=mapping, at=now)
                self.uow.event(session, at=now, actor=actor, kind="tuple.added",
                               mapping_id=mapping.id, subject="tuple", subject_id=t.id, x=t.x,
                               s=t.s, x_uncertainty=t.x_uncertainty, source=source,
                               attempt_id=row.id)
                self._watch_drift(session, mapping=mapping, fn_before=fn_before, tuple_row=t,
                                  informative=not after.censored, at=now, actor=actor)
            session.flush()
            session.refresh(row)
            return self._attempt_public(session, row)

        return self.uow.write(actor=actor, idem=idem, out=sc.AttemptPublic, work=work)

    def check_attempt(self, attempt_id: int, body: sc.AttemptCheck, *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        guidance = method.Guidance(body.guidance) if body.guidance else None
        if body.right and guidance is not None:
            raise Invalid("guidance only applies when the estimate was wrong", field="guidance")

        def action(mapping: m.Mapping, _r: m.Attempt, a: method.Attempt,
                   _p: float) -> method.Attempt:
            # the method core refuses an offset on a wrong answer or beyond the tolerance
            try:
                return method.check(a, right=body.right, guidance=guidance,
                                    measured_offset=body.measured_offset,
                                    tolerance=mapping.tolerance)
            except ValueError as exc:
                raise Invalid(str(exc), field="measured_offset") from None

        extra = {} if body.measured_offset is None else {"measured_offset": body.measured_offset}
        return self._attempt_transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.checked", action=action,
            answer="right" if body.right else "wrong", right=body.right,
            guidance=body.guidance, **extra,
        )

    def report_position(self, attempt_id: int, body: sc.AttemptPosition, *, actor: str,
                        idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        def action(mapping: m.Mapping, row: m.Attempt, a: method.Attempt,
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

        return self._attempt_transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.position_reported",
            action=action, answer="position", position=body.position)

    def confirm_attempt(self, attempt_id: int, *, actor: str,
                        idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        return self._attempt_transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.confirmed",
            action=lambda _m, _r, a, _p: method.confirm(a), answer="confirmed")

    def reject_attempt(self, attempt_id: int, reason: str, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        return self._attempt_transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.rejected",
            action=lambda _m, _r, a, _p: method.reject(a, reason or "no reason given"),
            answer="rejected", reason=reason)

    def cancel_attempt(self, attempt_id: int, reason: str, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        return self._attempt_transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.cancelled",
            action=lambda _m, _r, a, _p: method.cancel(a, reason or "cancelled by the controller"),
            answer="cancelled", reason=reason)

    def pending_steps(self, mapping_id: int | None, *, limit: int | None = None,
                      offset: int = 0) -> list[sc.GuidanceStepPublic]:
        return self.uow.read(lambda s: [
            sc.GuidanceStepPublic.model_validate(st, from_attributes=True)
            for st in repo.pending_steps(s, mapping_id=mapping_id, limit=limit, offset=offset)])

    # ------------------------------------------------------------------ corrective loops (Case 2)

    @staticmethod
    def _loop_config(mapping: m.Mapping) -> method.LoopConfig:
        return method.LoopConfig(noise_band=mapping.noise_band, lo=mapping.range_lo,
                                 hi=mapping.range_hi, max_steps=mapping.max_loop_steps)

    def _loop_public(self, session: Session, row: m.CorrectiveLoop) -> sc.LoopPublic:
        learned = repo.loop_tuple_counts(session, loop_ids=[row.id]).get(row.id, 0)
        applied = sum(st.move or 0.0 for st in row.steps)
        return sc.LoopPublic(
            id=row.id, number=row.number, mapping_id=row.mapping_id, status=row.status,
            reason=row.reason,
            message=row.message, move=row.next_move,
            move_number=row.moves + 1 if row.next_move is not None else None,
            correction=applied, moves=row.moves,
            steps=[sc.LoopStepPublic.model_validate(st, from_attributes=True) for st in row.steps],
            tuples_learned=learned,
            unwinding=(sc.LoopUnwinding.model_validate(row.unwinding)
                       if row.unwinding is not None else None),
            tuples_dropped=len((row.unwinding or {}).get("dropped") or ()),
            drift_episode_id=row.drift_episode_id,
            **Applied.from_json(row.offsets, row.reference_id).public(),
            actor=row.actor, created_at=row.created_at,
            updated_at=row.updated_at, finished_at=row.finished_at,
        )

    def _apply_loop_step(self, session: Session, *, mapping: m.Mapping, row: m.CorrectiveLoop,
                         step: method.LoopStep, s: float, readings: dict[str, float],
                         correction: float, at: datetime, actor: str,
                         readings_used: int = 1) -> None:
        state = step.state
        row.state = state.to_dict()
        row.status = state.status
        row.reason = state.reason
        row.message = state.message
        row.next_move = step.move
        row.updated_at = at
        k = len(row.steps)
        session.add(m.LoopStep(loop_id=row.id, k=k, correction=correction, reading=s,
                               readings=readings, readings_used=readings_used, move=step.move,
                               method=step.method, at=at))
        if state.status != method.LoopStatus.RUNNING:
            row.finished_at = at
            self.uow.event(session, at=at, actor=actor, kind=f"loop.{state.status}",
                           mapping_id=mapping.id, subject="loop", subject_id=row.id,
                           moves=row.moves, reason=state.reason, message=state.message)
        if state.status == method.LoopStatus.ALIGNED:
            # the residual f_est⁻¹(s_k) of the final reading corrects C (the f_est the loop
            # used); the initial line is a guess, not an estimate: no correction from it
            fn_before = self.fits.fitted(session, mapping)
            # the unwinding bounds the residual correction and drops tuples outside the range
            unwound = method.unwind(state, self._loop_config(mapping),
                                    None if fn_before.initial else self.fits.inverse(session, mapping))
            row.unwinding = unwound.to_dict()
            ref = repo.get_reference(session, reference_id=row.reference_id) if row.reference_id else None
            added = [add_tuple(session, mapping=mapping, x=x, s=s_j,
                               source="corrective_loop", at=at, actor=actor,
                               loop_id=row.id, measured_with=ref)
                     for x, s_j in unwound.tuples]
            self.uow.event(session, at=at, actor=actor, kind="loop.unwound", mapping_id=mapping.id,
                           subject="loop", subject_id=row.id, root=unwound.root,
                           root_method=unwound.root_method, root_reason=unwound.root_reason,
                           residual=unwound.residual, tuples=len(unwound.tuples),
                           dropped=len(unwound.dropped),
                           dropped_reasons=[d.reason for d in unwound.dropped])
            if added:
                session.flush()
                repo.bump_revision(session, mapping=mapping, at=at)
                self.uow.event(session, at=at, actor=actor, kind="tuple.added",
                               mapping_id=mapping.id, subject="loop", subject_id=row.id,
                               source="corrective_loop", count=len(added),
                               tuples=[[t.x, t.s] for t in added])
                # one residual per loop: its tuples share one root, they are not independent
                self._watch_drift(session, mapping=mapping, fn_before=fn_before,
                                  tuple_row=added[0], informative=True, at=at, actor=actor)
        if state.status != method.LoopStatus.RUNNING:
            # a loop that ended while a drift episode was open is no clean success (/stats)
            open_ep = repo.open_drift_episode(session, mapping_id=mapping.id)
            row.drift_episode_id = open_ep.id if open_ep is not None else None

    def start_loop(self, mapping_id: int, raw_readings: dict[str, Any], *, actor: str,
                   idem: IdempotencyKey | None = None) -> sc.LoopPublic:
        self.fits.warm(mapping_id=mapping_id)

        def work(session: Session, now: datetime) -> sc.LoopPublic:
            mapping = repo.get_mapping(session, mapping_id=mapping_id)
            require_case(mapping, loop=True)
            combined, s_raw = combine(mapping, raw_readings)
            readings = combined.values
            self.seen.saw(mapping, readings, "corrective_loop")
            _, s_ref = require_reference(mapping)
            # the offsets are pinned for the whole loop: its Secant steps see one signal
            applied = applied_offsets(session, mapping)
            s0 = finite(s_raw - applied.offset_s - s_ref, "readings")
            step = method.start_loop(s0, self.fits.inverse(session, mapping),
                                     self._loop_config(mapping))
            row = m.CorrectiveLoop(mapping_id=mapping.id, status=step.state.status, state={},
                                   number=repo.next_number(session, mapping_id=mapping.id,
                                                           kind="loop"),
                                   moves=0, reference_id=mapping.reference_id,
                                   offsets=applied.to_json(), actor=actor, created_at=now,
                                   updated_at=now)
            session.add(row)
            session.flush()
            self.uow.event(session, at=now, actor=actor, kind="loop.started", mapping_id=mapping.id,
                           subject="loop", subject_id=row.id, s=s0, move=step.move)
            self._apply_loop_step(session, mapping=mapping, row=row, step=step, s=s0,
                                  readings=readings, correction=0.0, at=now, actor=actor,
                                  readings_used=combined.used)
            learn_noise(session, mapping, combined, at=now)
            session.flush()
            session.refresh(row)
            return self._loop_public(session, row).model_copy(
                update={"ignored_channels": list(combined.ignored)})

        return self.uow.write(actor=actor, idem=idem, out=sc.LoopPublic, work=work)

    def observe_loop(self, loop_id: int, raw_readings: dict[str, Any], *, after_move: int,
                     actor: str, idem: IdempotencyKey | None = None) -> sc.LoopPublic:
        self.fits.warm(loop_id=loop_id)

        def work(session: Session, now: datetime) -> sc.LoopPublic:
            row = repo.get_loop(session, loop_id=loop_id, for_update=True)
            mapping = repo.get_mapping(session, mapping_id=row.mapping_id, include_deleted=True)
            if row.status != method.LoopStatus.RUNNING:
                raise Conflict(f"corrective loop {row.id} has ended ({row.status}: {row.reason}); "
                               "start a new loop")
            if after_move != row.moves + 1:
                raise Conflict(
                    f"these readings follow move {after_move}, but corrective loop {row.id} has "
                    f"answered move {row.moves} already and waits for the readings after move "
                    f"{row.moves + 1}: another post answered move {after_move} (send each "
                    "reading once, or retry with the same Idempotency-Key)"
                    if after_move <= row.moves else
                    f"these readings follow move {after_move}, but corrective loop {row.id} has "
                    f"given only {row.moves + 1} moves: send the readings after move "
                    f"{row.moves + 1}", field="after_move")
            ref = repo.get_reference(session, reference_id=row.reference_id) if row.reference_id else None
            s_ref = ref.s_ref if ref else 0.0
            combined, s_raw = combine(mapping, raw_readings)
            readings = combined.values
            offset_s = Applied.from_json(row.offsets, row.reference_id).offset_s
            s = finite(s_raw - offset_s - s_ref, "readings")
            self.seen.saw(mapping, readings, "corrective_loop")
            correction = sum(st.move or 0.0 for st in row.steps)
            state = method.LoopState.from_dict(row.state)
            try:
                step = method.observe(state, s, self.fits.inverse(session, mapping),
                                      self._loop_config(mapping))
            except method.TransitionError as exc:
                raise Conflict(str(exc)) from None
            row.moves += 1
            self._apply_loop_step(session, mapping=mapping, row=row, step=step, s=s,
                                  readings=readings, correction=correction, at=now, actor=actor,
                                  readings_used=combined.used)
            if mapping.deleted_at is None:
                learn_noise(session, mapping, combined, at=now)
            session.flush()
            session.refresh(row)
            return self._loop_public(session, row).model_copy(
                update={"ignored_channels": list(combined.ignored)})

        return self.uow.write(actor=actor, idem=idem, out=sc.LoopPublic, work=work)

    def abort_loop(self, loop_id: int, reason: str, *, actor: str,
                   idem: IdempotencyKey | None = None) -> sc.LoopPublic:
        def work(session: Session, now: datetime) -> sc.LoopPublic:
            row = repo.get_loop(session, loop_id=loop_id, for_update=True)
            if row.status != method.LoopStatus.RUNNING:
                raise Conflict(f"corrective loop {row.id} has ended already ({row.status})")
            state = method.abort(method.LoopState.from_dict(row.state),
                                 reason="aborted_by_controller")
            row.state = state.to_dict()
            row.status, row.reason = state.status, state.reason
            row.message = reason or state.message
            row.next_move = None
            row.updated_at = row.finished_at = now
            self.uow.event(session, at=now, actor=actor, kind="loop.aborted",
                           mapping_id=row.mapping_id, subject="loop", subject_id=row.id,
                           reason=reason)
            session.flush()
            session.refresh(row)
            return self._loop_public(session, row)

        return self.uow.write(actor=actor, idem=idem, out=sc.LoopPublic, work=work)

    def get_loop(self, loop_id: int) -> sc.LoopPublic:
        return self.uow.read(lambda s: self._loop_public(s, repo.get_loop(s, loop_id=loop_id)))

    def list_loops(self, mapping_id: int, *, status: str | None, limit: int,
                   offset: int) -> list[sc.LoopPublic]:
        def work(session: Session) -> list[sc.LoopPublic]:
            repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            rows = repo.list_loops(session, mapping_id=mapping_id, status=status, limit=limit,
                                   offset=offset)
            return [self._loop_public(session, r) for r in rows]

        return self.uow.read(work)

    # ------------------------------------------------------------------ tuples

    def list_tuples(self, mapping_id: int, *, source: str | None, active: bool | None,
                    since: datetime | None, until: datetime | None, limit: int,
                    offset: int) -> list[sc.TuplePublic]:
        def work(session: Session) -> list[sc.TuplePublic]:
            repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            rows = repo.list_tuples(session, mapping_id=mapping_id, source=source,
                                    active=active, since=since, until=until, limit=limit,
                                    offset=offset)
            return [sc.TuplePublic.model_validate(r, from_attributes=True) for r in rows]

        return self.uow.read(work)

    def import_tuples(self, mapping_id: int, body: sc.TupleImport, *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.TupleImportResult:
        def work(session: Session, now: datetime) -> sc.TupleImportResult:
            mapping = repo.get_mapping(session, mapping_id=mapping_id, for_update=True)
            values: list[tuple[float, float, float, str]] = []
            errors: list[tuple[str, str]] = []
            applied = applied_offsets(session, mapping)   # the same for every tuple
            for i, item in enumerate(body.tuples):
                try:
                    values.append(self._seed_value(mapping, item, f"tuples.{i}", applied))
                except Invalid as exc:
                    errors.extend(exc.errors)
            if errors:
                raise Invalid(f"{len(errors)} of {len(body.tuples)} tuples are invalid; nothing "
                              "was imported", errors=errors)
            if body.dry_run:
                stored = {(round(x, 9), round(s, 9))
                          for x, s in repo.active_tuple_points(session, mapping_id=mapping.id)}
                preview = [sc.TuplePreview(x=x, s=s, x_uncertainty=u, note=note,
                                           already_stored=(round(x, 9), round(s, 9)) in stored)
                           for x, s, u, note in values]
                return sc.TupleImportResult(imported=0, dry_run=True, tuples=[], preview=preview)
            rows = [add_tuple(session, mapping=mapping, x=x, s=s, source="seed", at=now,
                              actor=actor, note=note, x_uncertainty=u)
                    for x, s, u, note in values]
            session.flush()
            out = [sc.TuplePublic.model_validate(r, from_attributes=True) for r in rows]
            repo.bump_revision(session, mapping=mapping, at=now)
            self.uow.event(session, at=now, actor=actor, kind="tuple.imported",
                           mapping_id=mapping.id, subject="mapping", subject_id=mapping.id,
                           count=len(rows), ids=[r.id for r in rows])
            return sc.TupleImportResult(imported=len(rows), dry_run=False, tuples=out)

        return self.uow.write(actor=actor, idem=idem, out=sc.TupleImportResult, work=work)

    def _seed_value(self, mapping: m.Mapping, item: sc.TupleCreate, where: str,
                    applied: Applied) -> tuple[float, float, float, str]:
        """(x, s, x_uncertainty, note) of one seed tuple, or Invalid naming the field."""
        if (item.s is None) == (item.readings is None):
            raise Invalid("give either s (relative signal) or readings, not both or neither",
                          field=f"{where}.s")
        if not mapping.range_lo <= item.x <= mapping.range_hi:
            raise Invalid(f"{item.x:g} {mapping.unit} lies outside the mapping's range, "
                          f"{mapping.range_lo:g} to {mapping.range_hi:g} {mapping.unit}",
                          field=f"{where}.x")
        if item.readings is not None:
            if mapping.s_ref is None:
                raise Invalid("raw readings need a recorded reference; give s instead",
                              field=f"{where}.readings")
            s = (combine(mapping, item.readings, f"{where}.readings")[1]
                 - applied.offset_s - mapping.s_ref)
        else:
            assert item.s is not None
            s = item.s
        span = mapping.range_hi - mapping.range_lo
        if item.x_uncertainty > span:
            raise Invalid(f"x_uncertainty {item.x_uncertainty:g} is larger than the range span "
                          f"{span:g}", field=f"{where}.x_uncertainty")
        return item.x, finite(s, f"{where}.s"), item.x_uncertainty, item.note

    def set_tuple_active(self, tuple_id: int, *, active: bool, reason: str, actor: str,
                         idem: IdempotencyKey | None = None) -> sc.TuplePublic:
        def work(session: Session, now: datetime) -> sc.TuplePublic:
            row = repo.get_tuple(session, tuple_id=tuple_id)
            mapping = repo.get_mapping(session, mapping_id=row.mapping_id, for_update=True)
            if row.active == active:
                raise Conflict(f"tuple {row.id} is {'active' if active else 'discarded'} already")
            row.active = active
            row.discard_reason = None if active else (reason or "discarded by a person")
            session.add(m.TupleStatusChange(tuple_id=row.id, at=now, active=active,
                                            reason=reason, actor=actor))
            repo.bump_tuples_epoch(session, mapping=mapping)
            repo.bump_revision(session, mapping=mapping, at=now)
            self.uow.event(session, at=now, actor=actor,
                           kind="tuple.restored" if active else "tuple.discarded",
                           mapping_id=mapping.id, subject="tuple", subject_id=row.id,
                           x=row.x, s=row.s, source=row.source, reason=reason)
            return sc.TuplePublic.model_validate(row, from_attributes=True)

        return self.uow.write(actor=actor, idem=idem, out=sc.TuplePublic, work=work)

    # ------------------------------------------------------------------ the change function

    def change_function(self, mapping_id: int, *, at: datetime | None,
                        points: int) -> sc.ChangeFunctionPublic:
        def work(session: Session) -> sc.ChangeFunctionPublic:
            mapping = repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            if at is None:
                when = utcnow()
                cfg = config_of(mapping)
                fn = self.fits.fitted(session, mapping)
            else:
                when = at
                cfg = repo.config_at(session, mapping_id=mapping.id, at=at)
                if cfg is None:
                    raise NotFound(f"mapping {mapping.id} did not exist at {at.isoformat()}",
                                   field="at")
                xs, ss, sources, ids, us = repo.tuple_arrays_at(session, mapping_id=mapping.id,
                                                                at=at)
                old_before, old_weight = repo.drift_weighting_at(session, mapping_id=mapping.id,
                                                                 at=at)
                id_arr = np.asarray(ids, dtype=np.int64)
                weights = (np.array([method.source_weight(src) for src in sources], dtype=float)
                           * md.policy_weights(
                               id_arr, policy=cfg.get("drift_policy", "none"),  # older versions
                               window=cfg.get("drift_window"),                  # have no policy
                               half_life=cfg.get("drift_half_life"), old_before=old_before,
                               old_weight=old_weight))
                fn = fit(xs, ss, weights, kind=cfg["estimator"],
                         initial_slope=cfg["initial_slope"],
                         domain=(cfg["range_lo"], cfg["range_hi"]), x_uncertainty=us,
                         noise_sigma=fit_noise_sigma(mapping))
            lo, hi = cfg["range_lo"], cfg["range_hi"]
            curve = method.sample(fn, lo, hi, points)
            err = method.expected_error_in_range(fn, curve["s_inv"], cfg["noise_band"], lo, hi)
            cover = method.band_coverage(fn, lo, hi, cfg["noise_band"])
            unit = cfg.get("unit") or mapping.unit
            return sc.ChangeFunctionPublic(
                mapping_id=mapping.id, at=when, estimator=cfg["estimator"], kind=fn.kind,
                cv_error=fn.cv_error, candidates=fn.candidates or {}, initial=fn.initial,
                increasing=fn.increasing, tuples_used=fn.n_tuples, noise_band=cfg["noise_band"],
                range_lo=lo, range_hi=hi, unit=unit,
                knots=sc.Curve(x=fn.x_knots.tolist(), s=fn.s_knots.tolist()),
                curve=sc.Curve(x=curve["x"].tolist(), s=curve["s"].tolist()),
                inverse=sc.Curve(x=curve["x_inv"].tolist(), s=curve["s_inv"].tolist()),
                expected_error=sc.Curve(x=np.asarray(err, float).tolist(),
                                        s=curve["s_inv"].tolist()),
                signal_span=cover.span,
                noise_band_share=cover.share if math.isfinite(cover.share) else None,
                no_change=cover.no_change, warning=band_warning(cover, cfg["noise_band"], unit),
            )

        return self.uow.read(work)

    # ------------------------------------------------------------------ history

    def events(self, *, mapping_id: int | None, after_id: int, kind: str | None, limit: int,
               newest_first: bool = False, tokens: bool = False) -> list[sc.EventPublic]:
        """The event log; ``tokens``: with the API tokens' events (names, roles: admins')."""
        def work(session: Session) -> list[sc.EventPublic]:
            if mapping_id is not None:
                repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            rows = repo.list_events(session, mapping_id=mapping_id, after_id=after_id,
                                    kind=kind, limit=limit, newest_first=newest_first,
                                    tokens=tokens)
            return [sc.EventPublic.model_validate(r, from_attributes=True) for r in rows]

        return self.uow.read(work)

    def last_event_id(self) -> int:
        return self.uow.read(lambda s: repo.last_event_id(s))  # type: ignore[arg-type,return-value]

    def _verdict(self, session: Session, mapping: m.Mapping, kind: str,
                 success: list[bool]) -> sc.VerdictPublic:
        """Is the mapping good enough (method/verdict.py): its function as it stands now, the
        last attempt's readings advice, an open drift episode."""
        lo, hi = mapping.range_lo, mapping.range_hi
        fn = self.fits.fitted(session, mapping)
        cover = method.band_coverage(fn, lo, hi, mapping.noise_band)
        used = advised = None
        if kind == "attempt":
            last = repo.list_attempts(session, mapping_id=mapping.id, limit=1, offset=0)
            if last:
                used, advised = last[0].readings_used, last[0].readings_advised
        drift = repo.open_drift_episode(session, mapping_id=mapping.id)
        v = mverdict.verdict(
            kind="loop" if kind == "loop" else "attempt", outcomes=success,
            tolerance=mapping.tolerance, unit=mapping.unit,
            expected_error=mverdict.typical_expected_error(fn, lo, hi, mapping.noise_band),
            noise_band=mapping.noise_band,
            noise_band_share=cover.share if math.isfinite(cover.share) else None,
            readings_used=used, readings_advised=advised, drift_open=drift is not None,
            tolerance_derived=mapping.tolerance_source == "derived")
        return sc.VerdictPublic(
            ready=v.ready, headline=v.headline, within_means=v.within_means, window=v.window,
            judged=v.judged, within=v.within, needed=v.needed, expected_error=v.expected_error,
            tolerance=v.tolerance, unit=mapping.unit,
            advice=[sc.VerdictAdvice(code=a.code, message=a.message) for a in v.advice])

    def stats(self, mapping_id: int) -> sc.StatsPublic:
        def work(session: Session) -> sc.StatsPublic:
            mapping = repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            rows: list[tuple[int, datetime, bool, int, bool]]
            if mapping.motion_alters_signal:
                kind: str = "loop"
                rows = repo.finished_loop_outcomes(session, mapping_id=mapping.id)
                means = ("the corrective loop aligned with at most one motion (clean: and no "
                         "unwound tuple was dropped and no drift episode was open)")
            else:
                kind = "attempt"
                rows = [(*r, 0, False) for r in
                        repo.finished_attempt_outcomes(session, mapping_id=mapping.id)]
                means = "the first estimate was right (no search or guidance needed)"
            success = np.array([r[2] for r in rows], dtype=float)
            overall, last20 = success_rates(success)
            outcomes = [
                sc.ExecutionOutcome(n=i + 1, kind=kind, id=r[0], at=r[1], success=r[2],
                                    overall_rate=float(overall[i]), last20_rate=float(last20[i]),
                                    clean=r[2] and r[3] == 0 and not r[4], under_drift=r[4],
                                    tuples_dropped=r[3])
                for i, r in enumerate(rows)
            ]
            return sc.StatsPublic(
                mapping_id=mapping.id, kind=kind, success_means=means, executions=len(rows),
                successes=int(success.sum()),
                overall_rate=float(overall[-1]) if rows else None,
                last20_rate=float(last20[-1]) if rows else None,
                clean_successes=sum(o.clean for o in outcomes),
                successes_under_drift=sum(o.success and o.under_drift for o in outcomes),
                successes_with_dropped_tuples=sum(o.success and o.tuples_dropped > 0
                                                  for o in outcomes),
                outcomes=outcomes,
                verdict=self._verdict(session, mapping, kind, [o.success for o in outcomes]),
            )

        return self.uow.read(work)

    # ------------------------------------------------------------------ tokens

    def create_token(self, body: sc.TokenCreate, *, actor: str) -> sc.TokenCreated:
        plain = "cc_" + secrets.token_urlsafe(32)

        def work(session: Session, now: datetime) -> sc.TokenCreated:
            other = names.lookalike(body.name, repo.active_token_names(session))
            if other is not None:
                raise Conflict(f"name '{body.name}' looks like the name of the active token "
                               f"'{other}' (names that differ only in case, width, invisible "
                               "characters or spacing are taken for one another): name it "
                               f"'{other}' exactly, or distinctly", field="name")
            row = m.ApiToken(name=body.name, role=body.role, token_hash=hash_token(plain),
                             created_at=now)
            session.add(row)
            session.flush()
            self.uow.event(session, at=now, actor=actor, kind="token.created", mapping_id=None,
                           subject="token", subject_id=row.id, name=row.name, role=row.role)
            return sc.TokenCreated(id=row.id, name=row.name, role=row.role,
                                   created_at=row.created_at, revoked_at=None, token=plain)

        return self.uow.write(actor=actor, idem=None, out=sc.TokenCreated, work=work)

    def list_tokens(self, *, limit: int | None = None, offset: int = 0) -> list[sc.TokenPublic]:
        return self.uow.read(lambda s: [sc.TokenPublic.model_validate(t, from_attributes=True)
                                        for t in repo.list_tokens(s, limit=limit, offset=offset)])

    def revoke_token(self, token_id: int, *, actor: str) -> sc.TokenPublic:
        def work(session: Session, now: datetime) -> sc.TokenPublic:
            row = session.get(m.ApiToken, token_id)
            if row is None:
                raise NotFound(f"token {token_id} does not exist", field="token_id")
            if row.revoked_at is None:
                row.revoked_at = now
                self.uow.event(session, at=now, actor=actor, kind="token.revoked", mapping_id=None,
                               subject="token", subject_id=row.id, name=row.name)
            return sc.TokenPublic.model_validate(row, from_attributes=True)

        return self.uow.write(actor=actor, idem=None, out=sc.TokenPublic, work=work)

    def authenticate(self, token: str) -> m.ApiToken | None:
        def work(session: Session) -> m.ApiToken | None:
            row = repo.find_token(session, token_hash=hash_token(token))
            return row if row is not None and row.revoked_at is None else None

        return self.uow.read(work)  # type: ignore[arg-type,return-value]

    def active_token_count(self) -> int:
        return self.uow.read(lambda s: repo.count_active_tokens(s))  # type: ignore[arg-type,return-value]


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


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
