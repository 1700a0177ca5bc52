"""The sensors of a cell and their tracked offsets: the service's operations around
``method.offset`` (``CalibrationService.sensors``; one transaction each, as there).

A mapping's channels name physical sensors of its cell (``mappings.cell``). Reference readings
(the part at a known pose) update each sensor's tracker; the *applied* offset follows the
tracker's estimate by at most ``drift_auto_max_bands`` noise bands per update (the smallest
band per unit of the channel among the cell's mappings that read it), and never further than
that from the offset a person last set or accepted (``sensors.decided_offset``; 0 until then),
and is subtracted from the
readings of every mapping of the cell that reads the channel, relative to the offset applied
when that mapping's reference was recorded (``mapping_references.offsets``), so s_ref stays
valid. An estimate beyond those bounds opens a drift episode with a proposal on those mappings
(the existing proposal machinery: ``POST /drift/{id}/apply`` or ``/dismiss``) that waits for
an operator: further readings that confirm it do not apply it; only an estimate that comes
back within the bounds ends the wait by itself. Every applied change is an event of each
mapping; an operator can reset a sensor and undo the reset.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING, Any

from sqlalchemy.orm import Session

from changecal import models as m
from changecal import repository as repo
from changecal import schemas as sc
from changecal.errors import Conflict, Invalid, NotFound
from changecal.method import drift as md
from changecal.method import offset as mo
from changecal.method import readings as mr

if TYPE_CHECKING:
    from changecal.service import CalibrationService, IdempotencyKey

#: The random walk of an offset's level: about one σ of a reading per this many seconds
#: (``q = σ² / DRIFT_SECONDS`` per second); a warm-up is the rate's, a knock a step's.
DRIFT_SECONDS = 120.0
#: The offset's rate (a warm-up): typically up to one σ of a reading per this many seconds,
#: lasting about RATE_TIME seconds (0: no rate, the level alone).
RATE_SECONDS = 60.0
RATE_TIME = 600.0
HISTORY = 50   # updates listed per sensor by default


@dataclass(frozen=True)
class Applied:
    """The sensor offsets subtracted from one mapping's readings: per channel (the applied
    offset now minus the one when ``reference_id`` was recorded) and their effect on the
    signal, ``offset_s = Σ c · offset``."""

    reference_id: int | None
    offsets: dict[str, float]
    offset_s: float

    def public(self) -> dict[str, Any]:
        return {"reference_id": self.reference_id, "offsets": dict(self.offsets),
                "offset_s": self.offset_s}

    def to_json(self) -> dict[str, Any]:
        return {"offsets": dict(self.offsets), "offset_s": self.offset_s}

    @classmethod
    def from_json(cls, data: dict[str, Any] | None, reference_id: int | None) -> Applied:
        data = data or {}
        return cls(reference_id, {k: float(v) for k, v in (data.get("offsets") or {}).items()},
                   float(data.get("offset_s", 0.0)))


NONE = Applied(None, {}, 0.0)


def terms(mapping: m.Mapping) -> dict[str, float]:
    """The channels of the mapping's signal and their coefficients (none that is 0)."""
    from changecal.service import _expression

    return {ch: float(c) for ch, c in _expression(mapping.signal).terms}


def reference_shift(mapping: m.Mapping, old: dict[str, Any] | None,
                    new: dict[str, Any] | None) -> float:
    """What converting a signal from a reference recorded at the sensor offsets ``old`` to one
    recorded at ``new`` adds: ``Σ c · (offset at new − offset at old)``."""
    a, b = old or {}, new or {}
    return sum(c * (float(b.get(ch, 0.0)) - float(a.get(ch, 0.0)))
               for ch, c in terms(mapping).items())


def _channel_band(mapping: m.Mapping, coefficient: float) -> float:
    """The mapping's noise band per unit of one channel of its signal."""
    return mapping.noise_band / abs(coefficient)


def _min_band(readers: list[tuple[m.Mapping, float]]) -> float | None:
    """The smallest noise band per unit of the channel among the mappings that read it (None:
    no mapping reads it)."""
    return min((_channel_band(mm, c) for mm, c in readers), default=None)


def _proposes(episode: m.DriftEpisode | None, sensor: m.Sensor) -> bool:
    """Whether ``episode`` waits for an operator on a proposal of this sensor's offset."""
    prop = episode.proposal if episode is not None else None
    return (prop is not None and prop.get("source") == "sensor"
            and prop.get("cell") == sensor.cell and prop.get("channel") == sensor.channel)


class SensorOps:
    """Sensor operations of one :class:`~changecal.service.CalibrationService`."""

    def __init__(self, service: CalibrationService) -> None:
        self.svc = service

    # ------------------------------------------------------------------ used by every answer

    def applied(self, session: Session, mapping: m.Mapping) -> Applied:
        """The offsets to subtract from ``mapping``'s readings now, relative to its current
        reference (none yet: nothing is subtracted). On every estimate: the reference is
        read only when a channel of the signal is tracked."""
        if mapping.reference_id is None:
            return NONE
        coeff = terms(mapping)
        current = {ch: v for ch, v in repo.sensor_offsets(session, cell=mapping.cell).items()
                   if ch in coeff}
        if not current:
            return Applied(mapping.reference_id, {}, 0.0)
        ref = repo.get_reference(session, reference_id=mapping.reference_id)
        if ref is None:
            return NONE
        base = ref.offsets or {}
        out = {ch: current[ch] - float(base.get(ch, 0.0)) for ch in coeff if ch in current}
        return Applied(ref.id, out, float(sum(coeff[ch] * v for ch, v in out.items())))

    @staticmethod
    def tracks(session: Session, mapping: m.Mapping) -> bool:
        """Whether a channel of ``mapping``'s signal is a tracked sensor of its cell (its
        offset is measured from reference moments)."""
        return not terms(mapping).keys().isdisjoint(repo.sensor_offsets(session,
                                                                         cell=mapping.cell))

    @staticmethod
    def snapshot(session: Session, cell: str) -> dict[str, float]:
        """The applied offsets of the cell's sensors now (stored with a new reference)."""
        return repo.sensor_offsets(session, cell=cell)

    # ------------------------------------------------------------------ helpers

    def _readers(self, session: Session, cell: str, channel: str
                 ) -> list[tuple[m.Mapping, float]]:
        """The cell's mappings that read ``channel``, with its coefficient in each."""
        out = []
        for mapping in repo.mappings_in_cell(session, cell=cell):
            c = terms(mapping).get(channel)
            if c:
                out.append((mapping, c))
        return out

    def _cap(self, readers: list[tuple[m.Mapping, float]]) -> float | None:
        """The most the applied offset changes in one update (None: no mapping reads it)."""
        band = _min_band(readers)
        return None if band is None else self.svc.settings.drift_auto_max_bands * band

    def _measured_at(self, body: sc.ReferenceReadingsIn, now: datetime) -> float:
        """The readings' time in seconds: the controller's ``measured_at`` (at most
        ``clock_skew_seconds`` ahead of ``now``), else ``now``."""
        if body.measured_at is None:
            return now.timestamp()
        skew = self.svc.settings.clock_skew_seconds
        ahead = (body.measured_at - now).total_seconds()
        if ahead > skew:
            raise Invalid(f"measured_at is {ahead:.0f} s ahead of the service's clock (at most "
                          f"{skew:g} s, the setting clock_skew_seconds): check the controller's "
                          "clock", field="measured_at")
        return body.measured_at.timestamp()

    @staticmethod
    def _config(sigma: float, readers: list[tuple[m.Mapping, float]]) -> mo.OffsetConfig:
        """The filter for a channel whose readings have noise ``sigma``: the offset's level
        wanders by about one σ in two minutes, its rate (a warm-up) is up to about one σ a
        minute for about ten minutes; it starts known to within the smallest noise band per
        unit of the channel among the mappings that read it (3 σ without any)."""
        var = max(sigma, 1e-9) ** 2
        band = _min_band(readers)
        if band is None:
            band = 3.0 * sigma
        return mo.OffsetConfig(process_var=var / DRIFT_SECONDS, per="second",
                               initial_var=max(var, band ** 2),
                               rate_sigma=(math.sqrt(var) / RATE_SECONDS if RATE_SECONDS else 0.0),
                               rate_time=RATE_TIME)

    @staticmethod
    def _scale(sensor: m.Sensor | None, readers: list[tuple[m.Mapping, float]],
               measured: float | None) -> float:
        """σ of one reading of the channel: measured before, measured now, else a third of the
        smallest noise band per unit of it among the mappings that read it, else 1."""
        if sensor is not None and sensor.noise_sigma:
            return sensor.noise_sigma
        if measured:
            return measured
        band = _min_band(readers)
        return band / 3.0 if band is not None else 1.0

    @staticmethod
    def _pose_value(session: Session, mapping: m.Mapping, channel: str
                    ) -> tuple[float, m.Reference]:
        """What ``channel`` reads at ``mapping``'s reference pose at offset 0 (the newest of
        its references with a reading of the channel, less the offset applied then), and that
        reference."""
        if mapping.reference_id is None:
            raise Invalid(f"mapping '{mapping.name}' has no reference yet: record it first",
                          field="mapping")
        for ref in repo.newest_references(session, mapping_id=mapping.id):
            if channel in (ref.readings or {}):
                return (float(ref.readings[channel])
                        - float((ref.offsets or {}).get(channel, 0.0)), ref)
        raise Invalid(f"mapping '{mapping.name}''s reference has no reading of '{channel}': its "
                      "pose tells nothing about this channel", field=f"readings.{channel}")

    def _pose_var(self, session: Session, body: sc.ReferenceReadingsIn,
                  mapping: m.Mapping | None, channel: str) -> float:
        """The pose's own variance carried to ``channel``'s reading (sensor units²)."""
        if channel in body.pose_sigma:
            return float(body.pose_sigma[channel]) ** 2
        if body.x_uncertainty <= 0 or mapping is None:
            return 0.0
        coeff = terms(mapping)
        if set(coeff) != {channel}:
            raise Invalid(f"mapping '{mapping.name}' reads {', '.join(sorted(coeff))}: its slope "
                          f"does not say how the pose moves '{channel}' alone; give "
                          f"pose_sigma.{channel}", field="x_uncertainty")
        fn = self.svc._fitted(session, mapping)
        slope = float(fn.slope_at(0.0)) / coeff[channel]
        return mo.pose_variance(slope, body.x_uncertainty)

    def _cell_exists(self, session: Session, cell: str) -> None:
        if not repo.list_sensors(session, cell=cell) and not repo.mappings_in_cell(session,
                                                                                   cell=cell):
            raise NotFound(f"cell '{cell}' has no mapping and no sensor", field="cell")

    def _sensor(self, session: Session, cell: str, channel: str) -> m.Sensor:
        row = repo.get_sensor(session, cell=cell, channel=channel, for_update=True)
        if row is None:
            raise NotFound(f"cell '{cell}' has no tracked sensor '{channel}' (post reference "
                           "readings of it first)", field="channel")
        return row

    # ------------------------------------------------------------------ effects of a change

    def _applied_change(self, session: Session, *, sensor: m.Sensor, before: float,
                        readers: list[tuple[m.Mapping, float]], update: m.SensorUpdate,
                        at: datetime, actor: str, kind: str = "sensor.offset_applied") -> None:
        """The applied offset moved from ``before`` to ``sensor.offset``: an event in each
        reading mapping's history; a proposal from residuals or a reference check shrinks by
        what this explains; a monitor whose residuals this explains starts afresh."""
        change = sensor.offset - before
        if change == 0.0:
            return
        for mapping, c in readers or [(None, 1.0)]:
            if mapping is not None:
                self._explain(session, mapping=mapping, moved_s=c * change, at=at, actor=actor,
                              sensor=sensor)
            self.svc._event(session, at=at, actor=actor, kind=kind,
                            mapping_id=None if mapping is None else mapping.id,
                            subject="sensor", subject_id=sensor.id, cell=sensor.cell,
                            channel=sensor.channel, offset_before=before, offset=sensor.offset,
                            change=change, signal_change=c * change,
                            estimate=float(mo.OffsetTracker.from_dict(sensor.tracker).offset),
                            capped=update.capped, update_id=update.id, update_kind=update.kind)

    def _explain(self, session: Session, *, mapping: m.Mapping, moved_s: float, at: datetime,
                 actor: str, sensor: m.Sensor) -> None:
        ep = repo.open_drift_episode(session, mapping_id=mapping.id)
        prop = dict(ep.proposal) if ep is not None and ep.proposal else None
        if ep is not None and prop is not None and prop.get("source") != "sensor":
            left = float(prop["offset_s"]) - moved_s
            if abs(left) <= mapping.noise_band:
                ep.proposal = None
                self.svc._episode_action(
                    ep, at, "withdrawn",
                    f"withdrawn: {sensor.channel}'s tracked offset (cell {sensor.cell}) now "
                    f"takes {moved_s:+.4g} more out of the signal, the proposed "
                    f"{prop['offset_s']:+.4g} is explained")
                self.svc._watch_from_now(session, mapping=mapping, episode=ep)
                repo.bump_revision(session, mapping=mapping, at=at)
            else:
                # what is left to propose (each applied change is an event of its own)
                prop["offset_s"] = left
                ep.proposal = prop
        if abs(moved_s) >= mapping.noise_band:
            # the residuals the monitor has summed were measured under the old offset
            mapping.drift_monitor = md.Monitor().to_dict()

    def _relearn_step(self, session: Session, *, sensor: m.Sensor,
                      readers: list[tuple[m.Mapping, float]], update: m.SensorUpdate,
                      at: datetime, actor: str) -> None:
        """A step was taken: the attempts' tuples learned since the last reading that agreed
        with the old offset may have been measured under an offset that was off by the step.
        Those the step explains (the function places ``s − c · (estimate − offset they were
        corrected by)`` nearer their x than ``s``: learned after the step, not before it) are
        retired (with the reason) and learned again with that signal. Loops' tuples are left:
        a loop aligned on the shifted signal, its tuples are not off by the offset alone."""
        last = repo.last_inlier_reading(session, sensor_id=sensor.id, before_id=update.id)
        since = last.at if last is not None else sensor.created_at
        estimate = float(mo.OffsetTracker.from_dict(sensor.tracker).offset)
        for mapping, c in readers:
            band = mapping.noise_band
            moved = 0
            fn = self.svc._fitted(session, mapping)
            span = mapping.range_hi - mapping.range_lo

            def miss(x: float, s_: float, fn: Any = fn, mapping: m.Mapping = mapping,
                     span: float = span) -> float:
                return abs(x - float(fn.inverse(s_, mapping.range_lo - span,
                                                mapping.range_hi + span)))

            for row in repo.active_attempt_tuples_since(session, mapping_id=mapping.id,
                                                        since=since):
                att = session.get(m.Attempt, row.attempt_id)
                if att is None:
                    continue
                ref = (repo.get_reference(session, reference_id=att.reference_id)
                       if att.reference_id else None)
                used = Applied.from_json(att.offsets, att.reference_id).offsets
                at_then = (float(((ref.offsets if ref else None) or {}).get(sensor.channel, 0.0))
                           + used.get(sensor.channel, 0.0))
                delta = c * (estimate - at_then)
                if abs(delta) < band / 10.0 or miss(row.x, row.s - delta) >= miss(row.x, row.s):
                    continue
                self.svc._relearn(
                    session, mapping=mapping, row=row, x=row.x, s=row.s - delta, at=at,
                    actor=actor,
                    reason=f"learned while {sensor.channel} (cell {sensor.cell}) had stepped by "
                           f"{estimate - at_then:+.4g} more than was taken out; re-learned with s "
                           f"{-delta:+.4g}",
                    note=f"copy of #{row.id}: {sensor.channel}'s step taken out (s {-delta:+.4g})")
                moved += 1
            if moved:
                session.flush()
                repo.bump_tuples_epoch(session, mapping=mapping)
                repo.bump_revision(session, mapping=mapping, at=at)
                self.svc._event(session, at=at, actor=actor, kind="sensor.step_relearned",
                                mapping_id=mapping.id, subject="sensor", subject_id=sensor.id,
                                cell=sensor.cell, channel=sensor.channel, tuples=moved,
                                since=since.isoformat(), estimate=estimate)

    def _sensor_proposals(self, session: Session, *, sensor: m.Sensor,
                          readers: list[tuple[m.Mapping, float]], held: bool, wanted: float,
                          cap: float | None, z: float, at: datetime, actor: str) -> None:
        """An update the bounds held back: every mapping of the cell that reads the sensor gets
        (or keeps) a proposal waiting for an operator. One that was not held back ends the
        waiting: the estimate came back within what ChangeCal applies by itself, and it is
        applied."""
        estimate = float(mo.OffsetTracker.from_dict(sensor.tracker).offset)
        gap = estimate - sensor.offset
        for mapping, c in readers:
            ep = repo.open_drift_episode(session, mapping_id=mapping.id)
            ours = _proposes(ep, sensor)
            if held:
                fn = self.svc._fitted(session, mapping)
                offset_s = c * gap
                offset_x = md.size_in_task_units(fn, offset_s, lo=mapping.range_lo,
                                                 hi=mapping.range_hi)
                reason = (f"{sensor.channel} of cell {sensor.cell} is tracked at {estimate:+.4g}; "
                          f"by itself ChangeCal moves its applied offset at most "
                          f"{cap or 0.0:.4g} ({self.svc.settings.drift_auto_max_bands:g} noise "
                          f"bands) in one update and from the offset a person last decided "
                          f"({sensor.decided_offset:+.4g}); applied {sensor.offset:+.4g}, the "
                          f"rest ({gap:+.4g}) waits for an operator")
                proposal = {"offset_s": offset_s, "offset_x": offset_x, "x_shift": None,
                            "since_tuple_id": None, "reason": reason, "source": "sensor",
                            "readings": None, "proposed_at": at.isoformat(),
                            "cell": sensor.cell, "channel": sensor.channel,
                            "sensor_offset": estimate}
                if ep is None:
                    ep = m.DriftEpisode(
                        mapping_id=mapping.id, status="open", source="sensor", kind="offset",
                        policy=mapping.drift_policy, detected_at=at, since_tuple_id=None,
                        since_at=None, direction=1 if c * wanted > 0 else -1,
                        statistic=round(abs(z), 6), residuals=0, offset_s=c * wanted,
                        offset_x=md.size_in_task_units(fn, c * wanted, lo=mapping.range_lo,
                                                       hi=mapping.range_hi),
                        alarms=1, actions=[], reference_before_id=mapping.reference_id,
                        actor=actor)
                    session.add(ep)
                    session.flush()
                    self.svc._event(session, at=at, actor=actor, kind="drift.detected",
                                    mapping_id=mapping.id, subject="drift", subject_id=ep.id,
                                    source="sensor", drift_kind="offset", offset_s=ep.offset_s,
                                    offset_x=ep.offset_x, unit=mapping.unit,
                                    statistic=ep.statistic, residuals=0, since_tuple_id=None,
                                    policy=ep.policy, action="needs_operator", message=reason,
                                    cell=sensor.cell, channel=sensor.channel)
                replaced = ep.proposal
                if replaced is not None and not ours:
                    self.svc._episode_action(
                        ep, at, "withdrawn",
                        f"withdrawn in favour of {sensor.channel}'s tracked offset, which "
                        f"explains it: the proposed re-reference by "
                        f"{float(replaced.get('offset_s', 0.0)):+.4g} "
                        f"({replaced.get('source', 'residuals')})")
                ep.proposal = proposal
                self.svc._episode_action(
                    ep, at, "needs_operator",
                    f"waiting for an operator: {reason}; proposed: apply {sensor.channel}'s "
                    f"tracked offset {estimate:+.4g} now ({offset_s:+.4g} of the signal, "
                    f"{offset_x:+.3g} {mapping.unit})")
                self.svc._watch_from_now(session, mapping=mapping, episode=ep)
                self.svc._event(session, at=at, actor=actor, kind="drift.needs_operator",
                                mapping_id=mapping.id, subject="drift", subject_id=ep.id,
                                offset_s=offset_s, offset_x=offset_x, x_shift=None,
                                reason=reason, cell=sensor.cell, channel=sensor.channel)
                repo.bump_revision(session, mapping=mapping, at=at)
            elif ours:
                assert ep is not None
                self._end_wait(session, mapping=mapping, episode=ep, at=at, actor=actor,
                               status="resolved",
                               message=f"{sensor.channel}'s tracked offset came back within "
                                       f"what ChangeCal applies by itself and was followed "
                                       f"(applied {sensor.offset:+.4g})")

    def _end_wait(self, session: Session, *, mapping: m.Mapping, episode: m.DriftEpisode,
                  at: datetime, actor: str, status: str, message: str) -> None:
        """A sensor proposal is done with: the episode the sensor opened closes (``status``),
        one that was open already goes on without the proposal."""
        episode.proposal = None
        if episode.source == "sensor":
            episode.status, episode.resolved_at, episode.resolution = status, at, message
            self.svc._episode_action(episode, at, "resolved" if status == "resolved"
                                     else "dismissed", message)
            self.svc._event(session, at=at, actor=actor, kind=f"drift.{status}",
                            mapping_id=mapping.id, subject="drift", subject_id=episode.id,
                            retired=0, message=message)
        else:
            self.svc._episode_action(episode, at, "withdrawn", message)
            self.svc._watch_from_now(session, mapping=mapping, episode=episode)
        repo.bump_revision(session, mapping=mapping, at=at)

    def _end_waits(self, session: Session, *, sensor: m.Sensor,
                   readers: list[tuple[m.Mapping, float]], at: datetime, actor: str,
                   status: str, message: str, skip: int | None = None) -> None:
        for mapping, _ in readers:
            ep = repo.open_drift_episode(session, mapping_id=mapping.id)
            if ep is None or ep.id == skip or not _proposes(ep, sensor):
                continue
            self._end_wait(session, mapping=mapping, episode=ep, at=at, actor=actor,
                           status=status, message=message)

    @staticmethod
    def _update_row(sensor: m.Sensor, *, kind: str, at: datetime, actor: str, before: float,
                    capped: bool = False, note: str = "", res: mo.StepResult | None = None,
                    reading: float | None = None, used: int = 0, mapping_id: int | None = None,
                    state_before: dict[str, Any] | None = None) -> m.SensorUpdate:
        tracker = mo.OffsetTracker.from_dict(sensor.tracker)
        return m.SensorUpdate(
            sensor_id=sensor.id, at=at, kind=kind, mapping_id=mapping_id, reading=reading,
            readings_used=used, observation=None if res is None else res.y,
            variance=None if res is None else res.r, z=None if res is None else res.z,
            weight=None if res is None else res.weight,
            outlier=bool(res is not None and res.outlier),
            step=bool(res is not None and res.step), estimate=tracker.offset,
            estimate_sigma=tracker.sigma, applied_before=before, applied=sensor.offset,
            capped=capped, state_before=state_before, note=note, actor=actor)

    # ------------------------------------------------------------------ operations

    def reference_readings(self, cell: str, body: sc.ReferenceReadingsIn, *, actor: str,
                           idem: IdempotencyKey | None = None) -> sc.ReferenceReadingsPublic:
        """Readings of the cell's sensors with the part at a known pose: each channel's
        tracker is updated, its applied offset follows (bounded), and every mapping of the
        cell that reads it uses the new offset from now on."""
        if body.mapping is not None:
            self.svc._warm(mapping_id=body.mapping)   # the pose term may use its fit

        def work(session: Session, now: datetime) -> sc.ReferenceReadingsPublic:
            for ch in body.readings:
                if not re.fullmatch(sc.CHANNEL_PATTERN, ch):
                    raise Invalid("a channel is a name like sensor1: a letter or _, then "
                                  "letters, digits or _ (at most 64)", field=f"readings.{ch}")
            for ch in body.pose_sigma:
                if ch not in body.readings:
                    raise Invalid(f"no readings of '{ch}' were sent", field=f"pose_sigma.{ch}")
            try:
                combined = mr.combine_readings(body.readings)
            except ValueError as exc:
                raise Invalid(str(exc), field="readings") from None
            pose_mapping = None
            if body.mapping is not None:
                try:
                    pose_mapping = repo.get_mapping(session, mapping_id=body.mapping)
                except NotFound:
                    raise Invalid(f"mapping {body.mapping} does not exist",
                                  field="mapping") from None
                if pose_mapping.cell != cell:
                    raise Invalid(f"mapping '{pose_mapping.name}' is in cell "
                                  f"'{pose_mapping.cell}', not '{cell}'", field="mapping")
            elif body.x_uncertainty > 0:
                raise Invalid("x_uncertainty is in the task units of a mapping: name the "
                              "mapping whose reference pose the part was at",
                              field="x_uncertainty")
            # everything that can be refused is checked before anything is written
            plans = []
            for ch in sorted(body.readings):
                pose = (self._pose_value(session, pose_mapping, ch)
                        if pose_mapping is not None else None)
                plans.append((ch, pose, self._pose_var(session, body, pose_mapping, ch)))
            t = self._measured_at(body, now)
            out = []
            for ch, pose, pose_var in plans:
                pose_value = pose[0] if pose is not None else None
                value = combined.values[ch]
                readers = self._readers(session, cell, ch)
                measured = combined.channel_sigma.get(ch)
                band = _min_band(readers)
                if measured is not None and band is not None:
                    # quantised readings can show no spread at all (as for a mapping's noise)
                    measured = mr.floored_sigma(measured, band)
                sensor = repo.get_sensor(session, cell=cell, channel=ch, for_update=True)
                sigma = self._scale(sensor, readers, measured)
                cfg = self._config(sigma, readers)
                read_sigma = measured if measured is not None else sigma
                first = sensor is None and pose is None
                if sensor is None:
                    # the offset is 0 at the baseline, known as well as the baseline: the
                    # reference's readings (and the random walk since it was recorded), or
                    # this first reading itself
                    if pose is not None:
                        ref = pose[1]
                        var0 = float(mo.predict(
                            0.0, read_sigma ** 2 / max(1, ref.readings_used),
                            t - ref.recorded_at.timestamp(), cfg.process_var, cfg.max_var)[1])
                    else:
                        var0 = mo.observation(body.readings[ch], value, read_sigma, pose_var)[1]
                    sensor = m.Sensor(cell=cell, channel=ch,
                                      baseline=pose_value if pose_value is not None else value,
                                      offset=0.0,
                                      tracker=mo.OffsetTracker(variance=var0, t=t).to_dict(),
                                      noise_sigma=measured, created_at=now, updated_at=now,
                                      actor=actor)
                    session.add(sensor)
                    session.flush()
                    self.svc._event(session, at=now, actor=actor, kind="sensor.created",
                                    mapping_id=None, subject="sensor", subject_id=sensor.id,
                                    cell=cell, channel=ch, baseline=sensor.baseline,
                                    from_mapping=body.mapping)
                baseline = pose_value if pose_value is not None else sensor.baseline
                tracker = mo.OffsetTracker.from_dict(sensor.tracker)
                res: mo.StepResult | None = None
                if not first:   # a first reading without a pose is the baseline, not news
                    y, r = mo.observation(body.readings[ch], baseline, read_sigma, pose_var)
                    tracker, res = tracker.step(y, r, cfg, t=t)
                before = sensor.offset
                cap = self._cap(readers)
                if cap is None:
                    applied, held = tracker.offset, False
                else:
                    applied, held = mo.bounded(before, tracker.offset,
                                               decided=sensor.decided_offset, limit=cap)
                sensor.tracker = tracker.to_dict()
                sensor.offset = applied
                sensor.updated_at = sensor.last_reading_at = now
                if measured is not None:
                    sensor.noise_sigma = mr.blended_sigma(sensor.noise_sigma, measured)
                row = self._update_row(sensor, kind="reading", at=now, actor=actor,
                                       before=before, capped=held, note=body.note, res=res,
                                       reading=value, used=combined.counts[ch],
                                       mapping_id=body.mapping)
                session.add(row)
                session.flush()
                self._applied_change(session, sensor=sensor, before=before, readers=readers,
                                     update=row, at=now, actor=actor)
                if res is not None and res.step:
                    self._relearn_step(session, sensor=sensor, readers=readers, update=row,
                                       at=now, actor=actor)
                self._sensor_proposals(session, sensor=sensor, readers=readers, held=held,
                                       wanted=tracker.offset - before, cap=cap,
                                       z=res.z if res is not None else 0.0, at=now, actor=actor)
                out.append(self._public(session, sensor, history=5, readers=readers))
            return sc.ReferenceReadingsPublic(cell=cell, sensors=out)

        return self.svc._write(actor=actor, idem=idem, out=sc.ReferenceReadingsPublic, work=work)

    def list_sensors(self, cell: str, *, history: int = HISTORY) -> list[sc.SensorPublic]:
        def work(session: Session) -> list[sc.SensorPublic]:
            self._cell_exists(session, cell)
            return [self._public(session, s, history=history)
                    for s in repo.list_sensors(session, cell=cell)]

        return self.svc._read(work)

    def reset(self, cell: str, channel: str, body: sc.SensorResetIn, *, actor: str,
              idem: IdempotencyKey | None = None) -> sc.SensorPublic:
        """An operator sets the sensor's offset (0: its baseline again); undoable."""
        def work(session: Session, now: datetime) -> sc.SensorPublic:
            sensor = self._sensor(session, cell, channel)
            readers = self._readers(session, cell, channel)
            state = {"offset": sensor.offset, "tracker": dict(sensor.tracker),
                     "decided_offset": sensor.decided_offset}
            before = sensor.offset
            cfg = self._config(self._scale(sensor, readers, None), readers)
            sensor.tracker = mo.OffsetTracker.from_dict(sensor.tracker).reset(
                cfg, offset=body.offset, t=now.timestamp()).to_dict()
            sensor.offset = sensor.decided_offset = float(body.offset)
            sensor.updated_at = now
            row = self._update_row(sensor, kind="reset", at=now, actor=actor, before=before,
                                   note=body.reason or "reset by an operator", state_before=state)
            session.add(row)
            session.flush()
            self._applied_change(session, sensor=sensor, before=before, readers=readers,
                                 update=row, at=now, actor=actor, kind="sensor.reset")
            self._end_waits(session, sensor=sensor, readers=readers, at=now, actor=actor,
                            status="dismissed",
                            message=f"{channel} was reset to {body.offset:+.4g} by {actor}")
            return self._public(session, sensor, readers=readers)

        return self.svc._write(actor=actor, idem=idem, out=sc.SensorPublic, work=work)

    def undo_reset(self, cell: str, channel: str, body: sc.ReasonIn, *, actor: str,
                   idem: IdempotencyKey | None = None) -> sc.SensorPublic:
        """Put the sensor back as it stood before its newest reset that was not undone yet
        (the readings since the reset stay in the history, not in the estimate)."""
        def work(session: Session, now: datetime) -> sc.SensorPublic:
            sensor = self._sensor(session, cell, channel)
            rows = repo.sensor_updates_of_kind(session, sensor_id=sensor.id,
                                               kinds=("reset", "undo"))
            undone = {int((r.state_before or {}).get("undoes", 0)) for r in rows
                      if r.kind == "undo"}
            target = next((r for r in rows if r.kind == "reset" and r.id not in undone), None)
            if target is None or not target.state_before:
                raise Conflict(f"{channel} of cell '{cell}' has no reset to undo")
            readers = self._readers(session, cell, channel)
            before = sensor.offset
            state = {"undoes": target.id, "offset": sensor.offset,
                     "tracker": dict(sensor.tracker), "decided_offset": sensor.decided_offset}
            sensor.offset = float(target.state_before["offset"])
            sensor.tracker = dict(target.state_before["tracker"])
            sensor.decided_offset = float(target.state_before.get("decided_offset", 0.0))
            sensor.updated_at = now
            row = self._update_row(sensor, kind="undo", at=now, actor=actor, before=before,
                                   note=body.reason or f"undoes the reset of update {target.id}",
                                   state_before=state)
            session.add(row)
            session.flush()
            self._applied_change(session, sensor=sensor, before=before, readers=readers,
                                 update=row, at=now, actor=actor, kind="sensor.reset_undone")
            return self._public(session, sensor, readers=readers)

        return self.svc._write(actor=actor, idem=idem, out=sc.SensorPublic, work=work)

    # ------------------------------------------------------------------ drift proposals

    def apply_proposal(self, session: Session, *, episode: m.DriftEpisode, mapping: m.Mapping,
                       reason: str, at: datetime, actor: str) -> None:
        """``POST /drift/{id}/apply`` of a sensor's proposal: the sensor's applied offset is
        set to its tracked estimate as it stands now, for every mapping of the cell."""
        prop = episode.proposal or {}
        sensor = repo.get_sensor(session, cell=str(prop.get("cell")),
                                 channel=str(prop.get("channel")), for_update=True)
        if sensor is None:
            raise Conflict(f"drift episode {episode.id} proposes the offset of a sensor that is "
                           "no longer tracked")
        readers = self._readers(session, sensor.cell, sensor.channel)
        before = sensor.offset
        sensor.offset = sensor.decided_offset = float(
            mo.OffsetTracker.from_dict(sensor.tracker).offset)
        sensor.updated_at = at
        row = self._update_row(sensor, kind="applied", at=at, actor=actor, before=before,
                               note=f"drift episode {episode.id}" + (f": {reason}" if reason
                                                                    else ""))
        session.add(row)
        session.flush()
        self._applied_change(session, sensor=sensor, before=before, readers=readers,
                             update=row, at=at, actor=actor)
        self._end_waits(session, sensor=sensor, readers=readers, at=at, actor=actor,
                        status="resolved",
                        message=f"applied by {actor}: {sensor.channel}'s offset is now "
                                f"{sensor.offset:+.4g}" + (f" ({reason})" if reason else ""))

    def dismissed(self, session: Session, *, proposal: dict[str, Any], episode_id: int,
                  reason: str, at: datetime, actor: str) -> None:
        """A sensor's proposal was dismissed: the readings that moved the estimate are not
        believed, the tracker starts afresh at the applied offset, and the other mappings'
        proposals of the same sensor are dismissed too."""
        sensor = repo.get_sensor(session, cell=str(proposal.get("cell")),
                                 channel=str(proposal.get("channel")), for_update=True)
        if sensor is None:
            return
        readers = self._readers(session, sensor.cell, sensor.channel)
        cfg = self._config(self._scale(sensor, readers, None), readers)
        state = {"offset": sensor.offset, "tracker": dict(sensor.tracker)}
        sensor.tracker = mo.OffsetTracker.from_dict(sensor.tracker).reset(
            cfg, offset=sensor.offset, t=at.timestamp()).to_dict()
        sensor.updated_at = at
        session.add(self._update_row(sensor, kind="dismissed", at=at, actor=actor,
                                     before=sensor.offset, state_before=state,
                                     note=f"drift episode {episode_id} dismissed"
                                          + (f": {reason}" if reason else "")))
        self._end_waits(session, sensor=sensor, readers=readers, at=at, actor=actor,
                        status="dismissed",
                        message=f"dismissed by {actor}" + (f": {reason}" if reason else ""),
                        skip=episode_id)

    # ------------------------------------------------------------------ public view

    def _public(self, session: Session, sensor: m.Sensor, history: int = HISTORY,
                readers: list[tuple[m.Mapping, float]] | None = None) -> sc.SensorPublic:
        """The sensor as the API shows it (``readers``: its cell's mappings that read it, when
        the caller has them already)."""
        tracker = mo.OffsetTracker.from_dict(sensor.tracker)
        if readers is None:
            readers = self._readers(session, sensor.cell, sensor.channel)
        waiting = False
        for mapping, _ in readers:
            ep = repo.open_drift_episode(session, mapping_id=mapping.id)
            if (ep is not None and ep.proposal is not None
                    and ep.proposal.get("source") == "sensor"
                    and ep.proposal.get("channel") == sensor.channel):
                waiting = True
        return sc.SensorPublic(
            id=sensor.id, cell=sensor.cell, channel=sensor.channel, baseline=sensor.baseline,
            offset=sensor.offset, decided_offset=sensor.decided_offset,
            estimate=tracker.offset, sigma=tracker.sigma,
            pending=tracker.offset - sensor.offset, max_step=self._cap(readers),
            noise_sigma=sensor.noise_sigma, readings=tracker.readings,
            outliers=tracker.outliers, steps=tracker.steps,
            mappings=[mm.id for mm, _ in readers], needs_operator=waiting,
            created_at=sensor.created_at, updated_at=sensor.updated_at,
            last_reading_at=sensor.last_reading_at,
            history=[sc.SensorUpdatePublic.model_validate(u, from_attributes=True)
                     for u in repo.sensor_history(session, sensor_id=sensor.id, limit=history)],
        )
