"""Mappings and references: create, read, change and delete a mapping (a change of its signal
or cell ends the loops and attempts that started under the old one), record its reference
(p_ref and the readings there, at the cell's sensor offsets now), and the newest readings a
controller sent for it. The mapping as the API shows it (``Mappings.public``) is here too.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime

from sqlalchemy.orm import Session

from changecal import method, names
from changecal import models as m
from changecal import repository as repo
from changecal import schemas as sc
from changecal.errors import Conflict, Invalid, NotFound
from changecal.method import drift as md
from changecal.method import readings as mr
from changecal.service.attempts import Attempts
from changecal.service.common import (
    CONFIG_FIELDS,
    Seen,
    combine,
    config_of,
    expression,
    learn_noise,
    noise_sigma,
    signal_of,
)
from changecal.service.episodes import episode_public
from changecal.service.offsets import snapshot
from changecal.service.uow import IdempotencyKey, UnitOfWork


class Mappings:
    """Mappings and their references."""

    def __init__(self, uow: UnitOfWork, attempts: Attempts, seen: Seen) -> None:
        self.uow = uow
        self.attempts = attempts
        self.seen = seen

    def public(self, session: Session, rows: Sequence[m.Mapping]) -> list[sc.MappingPublic]:
        """The mappings as the API shows them (their tuple and step counts and open drift
        episodes read once for all of them)."""
        ids = [r.id for r in rows]
        tuples = repo.count_active_tuples(session, mapping_ids=ids)
        pending = repo.count_pending_steps(session, mapping_ids=ids)
        drifts = repo.open_drift_episodes(session, mapping_ids=ids)
        # their references in one SELECT for a list (one mapping: from the session if there)
        refs = ({ref.id: ref for ref in repo.references_by_id(
                    session, reference_ids=[r.reference_id for r in rows if r.reference_id])}
                if len(rows) > 1 else {})
        out = []
        for r in rows:
            ref = (refs.get(r.reference_id) or repo.get_reference(
                session, reference_id=r.reference_id)) if r.reference_id else None
            out.append(view_of(r, ref, drifts.get(r.id), tuples.get(r.id, 0),
                               pending.get(r.id, 0)))
        return out

    def create_mapping(self, body: sc.MappingCreate, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.MappingPublic:
        check_range(body.range_lo, body.range_hi)
        if body.tolerance is not None:
            check_tolerance(body.tolerance, body.range_lo, body.range_hi)

        def work(session: Session, now: datetime) -> sc.MappingPublic:
            if repo.mapping_name_taken(session, name=body.name):
                raise Conflict(f"a mapping named '{body.name}' exists already", field="name")
            refuse_lookalikes(session, name=body.name, cell=body.cell,
                              task_frame=body.task_frame)
            data = body.model_dump()
            data["unit"] = data["unit"] or body.coordinate.default_unit
            if body.tolerance is None:
                data["tolerance"], data["tolerance_source"] = derived_tolerance(body), "derived"
            else:
                data["tolerance_source"] = "set"
            row = m.Mapping(**data, revision=1, created_at=now, updated_at=now)
            session.add(row)
            session.flush()
            session.add(m.MappingVersion(mapping_id=row.id, at=now, config=config_of(row)))
            self.uow.event(session, at=now, actor=actor, kind="mapping.created", mapping_id=row.id,
                           subject="mapping", subject_id=row.id, config=config_of(row))
            return self.public(session, [row])[0]

        return self.uow.write(actor=actor, idem=idem, out=sc.MappingPublic, work=work)

    def list_mappings(self, *, include_deleted: bool = False, name: str | None = None,
                      cell: str | None = None, limit: int | None = None,
                      offset: int = 0) -> list[sc.MappingPublic]:
        return self.uow.read(lambda s: self.public(
            s, repo.list_mappings(s, include_deleted=include_deleted, name=name, cell=cell,
                                  limit=limit, offset=offset)))

    def require_mapping(self, mapping_id: int) -> None:
        """A NotFound unless the mapping exists (deleted ones included: history)."""
        self.uow.read(lambda s: repo.get_mapping(s, mapping_id=mapping_id, include_deleted=True))

    def get_mapping(self, mapping_id: int) -> sc.MappingPublic:
        # one SELECT (repo.mapping_view), not one per relation
        return self.uow.read(lambda s: view_of(*repo.mapping_view(s, mapping_id=mapping_id)))

    def update_mapping(self, mapping_id: int, body: sc.MappingUpdate, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.MappingPublic:
        changes = body.model_dump(exclude_unset=True)

        def work(session: Session, now: datetime) -> sc.MappingPublic:
            row = repo.get_mapping(session, mapping_id=mapping_id, for_update=True)
            if "name" in changes and repo.mapping_name_taken(session, name=changes["name"],
                                                             except_id=row.id):
                raise Conflict(f"a mapping named '{changes['name']}' exists already", field="name")
            refuse_lookalikes(session, except_id=row.id, name=changes.get("name"),
                              cell=changes.get("cell"), task_frame=changes.get("task_frame"))
            check_range(changes.get("range_lo", row.range_lo),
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
                row.tolerance = derived_tolerance(row)
            check_tolerance(row.tolerance, row.range_lo, row.range_hi)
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
            return self.public(session, [row])[0]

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
            self.attempts.cancel_open(session, mapping=mapping, row=att, message=message, at=at,
                                      actor=actor)
        return {"loops_ended": [lp.id for lp in loops],
                "attempts_cancelled": [att.id for att in attempts]}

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
            return self.public(session, [row])[0]

        return self.uow.write(actor=actor, idem=idem, out=sc.MappingPublic, work=work)

    # ------------------------------------------------------------------ references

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
            return self.public(session, [row])[0]

        return self.uow.write(actor=actor, idem=idem, out=sc.MappingPublic, work=work)

    def list_references(self, mapping_id: int, *, limit: int | None = None,
                        offset: int = 0) -> list[sc.ReferencePublic]:
        def work(session: Session) -> list[sc.ReferencePublic]:
            repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            return [sc.ReferencePublic.model_validate(r, from_attributes=True)
                    for r in repo.list_references(session, mapping_id=mapping_id, limit=limit,
                                                  offset=offset)]

        return self.uow.read(work)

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


def check_range(lo: float, hi: float) -> None:
    if not lo < hi:
        raise Invalid(f"range_hi ({hi}) must be greater than range_lo ({lo})",
                      field="range_hi")
    if not lo <= 0 <= hi:
        raise Invalid(f"the range [{lo}, {hi}] must contain 0 (no change)", field="range_lo")


def check_tolerance(tolerance: float, lo: float, hi: float) -> None:
    if not 0 < tolerance <= hi - lo:
        raise Invalid(f"the tolerance ±{tolerance:g} must be greater than 0 and at most the "
                      f"range span {hi - lo:g}", field="tolerance")


def derived_tolerance(row: m.Mapping | sc.MappingBase) -> float:
    return mr.derived_tolerance(row.noise_band, row.initial_slope, row.range_lo,
                                row.range_hi)


def refuse_lookalikes(session: Session, *, except_id: int | None = None,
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


def view_of(r: m.Mapping, ref: m.Reference | None, episode: m.DriftEpisode | None,
            active_tuples: int, pending_steps: int) -> sc.MappingPublic:
    """A mapping as the API shows it, from its row and what its view reads with it."""
    sigma, sigma_source = noise_sigma(r)
    return sc.MappingPublic(
        **{f: getattr(r, f) for f in CONFIG_FIELDS},
        id=r.id,
        channels=list(expression(r.signal).channels),
        case="corrective_loop" if r.motion_alters_signal else "estimate",
        reference=sc.ReferencePublic.model_validate(ref, from_attributes=True) if ref else None,
        revision=r.revision, active_tuples=active_tuples,
        pending_steps=pending_steps, created_at=r.created_at,
        updated_at=r.updated_at, deleted_at=r.deleted_at,
        drift=episode_public(episode, r.unit) if episode is not None else None,
        drift_statistic=round(md.Monitor.from_dict(r.drift_monitor).statistic, 3),
        tolerance_source=r.tolerance_source,
        noise_sigma=sigma, noise_sigma_source=sigma_source,
    )
