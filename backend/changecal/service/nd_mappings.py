"""Mappings of several coordinates (issue 15): create, read, change and delete one, record its
reference (the pose and the signal vector there), and its tuples (added from a search or a
person's guidance, listed). A change of the signals or the reference ends the mapping's
running loops, as a 1-D mapping's change of signal does. One transaction each.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from changecal import method
from changecal import models_nd as nd
from changecal import repository as repo
from changecal import schemas as sc
from changecal.errors import Conflict, Invalid
from changecal.method import broyden as mb
from changecal.service.nd_common import (
    check_config,
    default_jacobian,
    finite_list,
    mapping_public,
    require_reference,
    signal_vector,
    tuple_public,
)
from changecal.service.uow import IdempotencyKey, UnitOfWork

#: What ends the running loops of a mapping when it changes (they read their signals by it).
LOOP_PINNED = ("signals", "reference", "coordinates")


def reference_of(signals: list[dict[str, Any]], n: int, body: sc.NdReferenceIn, *,
                 at: datetime, actor: str, field: str = "reference") -> dict[str, Any]:
    """The stored reference: the pose, s_ref from the readings (or as given), who and when."""
    if len(body.pose) != n:
        raise Invalid(f"the pose needs one number per coordinate ({n}), got {len(body.pose)}",
                      field=f"{field}.pose")
    if body.s_ref is not None:
        if len(body.s_ref) != len(signals):
            raise Invalid(f"s_ref needs one number per signal ({len(signals)}), got "
                          f"{len(body.s_ref)}", field=f"{field}.s_ref")
        s_ref, values, used = list(body.s_ref), {}, 1
    else:
        assert body.readings is not None
        combined, s, _ = signal_vector(signals, body.readings, f"{field}.readings")
        s_ref, values, used = finite_list(s, f"{field}.readings"), combined.values, combined.used
    return {"pose": list(body.pose), "s_ref": s_ref, "readings": dict(values),
            "readings_used": used, "note": body.note, "actor": actor,
            "recorded_at": at.isoformat()}


def end_running_loops(uow: UnitOfWork, session: Session, *, mapping: nd.NdMapping,
                      reason: str, message: str, at: datetime, actor: str) -> list[int]:
    """Abort the mapping's running loops (what they read their signals by has changed)."""
    ended = []
    for lp in repo.running_nd_loops(session, mapping_id=mapping.id):
        state = mb.abort(method.NdLoopState.from_dict(lp.state), reason=reason)
        lp.state = state.to_dict()
        lp.status, lp.reason, lp.message = str(state.status), state.reason, message
        lp.next_move = None
        lp.updated_at = lp.finished_at = at
        uow.event(session, at=at, actor=actor, kind="nd_loop.aborted", mapping_id=None,
                  subject="nd_loop", subject_id=lp.id, nd_mapping_id=mapping.id, reason=reason)
        ended.append(lp.id)
    return ended


class NdMappings:
    """Mappings of several coordinates, their references and tuples."""

    def __init__(self, uow: UnitOfWork) -> None:
        self.uow = uow

    def _public(self, session: Session, rows: list[nd.NdMapping]) -> list[sc.NdMappingPublic]:
        counts = repo.count_active_nd_tuples(session, mapping_ids=[r.id for r in rows])
        return [mapping_public(r, counts.get(r.id, 0)) for r in rows]

    def create_nd_mapping(self, body: sc.NdMappingCreate, *, actor: str,
                          idem: IdempotencyKey | None = None) -> sc.NdMappingPublic:
        data = body.model_dump(exclude={"reference"})
        n, m = len(body.coordinates), len(body.signals)
        jac = data["initial_jacobian"] or default_jacobian(n, m)
        coords = check_config(data["coordinates"], data["signals"], jac)

        def work(session: Session, now: datetime) -> sc.NdMappingPublic:
            if repo.any_mapping_name_taken(session, name=body.name):
                raise Conflict(f"a mapping named '{body.name}' exists already", field="name")
            ref = (reference_of(data["signals"], n, body.reference, at=now, actor=actor)
                   if body.reference is not None else None)
            row = nd.NdMapping(
                name=body.name, description=body.description, task_frame=body.task_frame,
                cell=body.cell, coordinates=coords, signals=data["signals"],
                initial_jacobian=jac, motion_alters_signal=body.motion_alters_signal,
                max_loop_steps=body.max_loop_steps, reference=ref, revision=1,
                loops_started=0, created_at=now, updated_at=now)
            session.add(row)
            session.flush()
            self.uow.event(session, at=now, actor=actor, kind="nd_mapping.created",
                           mapping_id=None, subject="nd_mapping", subject_id=row.id,
                           name=row.name, n=n, m=m)
            return mapping_public(row, 0)

        return self.uow.write(actor=actor, idem=idem, out=sc.NdMappingPublic, work=work)

    def list_nd_mappings(self, *, include_deleted: bool = False, limit: int = 100,
                         offset: int = 0) -> list[sc.NdMappingPublic]:
        return self.uow.read(lambda s: self._public(s, list(repo.list_nd_mappings(
            s, include_deleted=include_deleted, limit=limit, offset=offset))))

    def get_nd_mapping(self, mapping_id: int) -> sc.NdMappingPublic:
        return self.uow.read(lambda s: self._public(
            s, [repo.get_nd_mapping(s, mapping_id=mapping_id)])[0])

    def update_nd_mapping(self, mapping_id: int, body: sc.NdMappingUpdate, *, actor: str,
                          idem: IdempotencyKey | None = None) -> sc.NdMappingPublic:
        changes = body.model_dump(exclude_unset=True)
        for key in ("coordinates", "signals"):   # whole lists, their items' defaults included
            if key in changes:
                changes[key] = [item.model_dump() for item in getattr(body, key)]

        def work(session: Session, now: datetime) -> sc.NdMappingPublic:
            row = repo.get_nd_mapping(session, mapping_id=mapping_id, for_update=True)
            if "name" in changes and repo.any_mapping_name_taken(
                    session, name=changes["name"], except_nd_id=row.id):
                raise Conflict(f"a mapping named '{changes['name']}' exists already",
                               field="name")
            coords = changes.get("coordinates", row.coordinates)
            signals = changes.get("signals", row.signals)
            n, m = len(coords), len(signals)
            reshaped = (n, m) != (len(row.coordinates), len(row.signals))
            if reshaped and repo.active_nd_tuples(session, mapping_id=row.id):
                raise Conflict("the number of coordinates or signals cannot change while the "
                               "mapping has tuples (they have the old shape): create a new "
                               "mapping", field="coordinates" if n != len(row.coordinates)
                               else "signals")
            jac = changes.get("initial_jacobian") or (
                default_jacobian(n, m) if reshaped else row.initial_jacobian)
            coords = check_config(coords, signals, jac)
            ref = row.reference
            expressions_changed = [s["expression"] for s in signals] != \
                [s["expression"] for s in row.signals]
            if "reference" in changes:
                ref = reference_of(signals, n, body.reference, at=now, actor=actor)
            elif ref and reshaped:
                raise Conflict("the number of coordinates or signals changed: give the new "
                               "reference in the same request", field="reference")
            elif ref and expressions_changed:
                if not ref["readings"]:
                    raise Conflict("the signals changed and the reference was given as s_ref: "
                                   "give the new reference in the same request",
                                   field="reference")
                readings = ref["readings"]
                try:
                    _, s_ref, _ = signal_vector(signals, readings, "reference.readings")
                except Invalid:
                    raise Conflict("the new signals read channels the reference has no "
                                   "readings for: give the new reference in the same request",
                                   field="signals") from None
                ref = dict(ref, s_ref=finite_list(s_ref, "reference"))
            before = mapping_public(row, 0).model_dump(mode="json")
            for key in ("name", "description", "task_frame", "cell", "motion_alters_signal",
                        "max_loop_steps"):
                if key in changes:
                    setattr(row, key, changes[key])
            row.coordinates, row.signals, row.initial_jacobian = coords, signals, jac
            row.reference = ref
            after = mapping_public(row, 0).model_dump(mode="json")
            diff = {k: {"from": before[k], "to": after[k]} for k in after
                    if before[k] != after[k] and k not in ("updated_at",)}
            ended: list[int] = []
            pinned = [k for k in LOOP_PINNED if k in diff]
            if pinned:
                ended = end_running_loops(
                    self.uow, session, mapping=row, reason=f"{pinned[0]}_changed", at=now,
                    actor=actor, message=f"the mapping's {' and '.join(pinned)} changed while "
                                         "this loop ran; start again")
            if diff:
                repo.bump_nd_revision(session, mapping=row, at=now)
                self.uow.event(session, at=now, actor=actor, kind="nd_mapping.updated",
                               mapping_id=None, subject="nd_mapping", subject_id=row.id,
                               changes=sorted(diff), loops_ended=ended)
            session.flush()
            return self._public(session, [row])[0]

        return self.uow.write(actor=actor, idem=idem, out=sc.NdMappingPublic, work=work)

    def delete_nd_mapping(self, mapping_id: int, *, actor: str,
                          idem: IdempotencyKey | None = None) -> sc.NdMappingPublic:
        def work(session: Session, now: datetime) -> sc.NdMappingPublic:
            row = repo.get_nd_mapping(session, mapping_id=mapping_id, for_update=True)
            ended = end_running_loops(self.uow, session, mapping=row, reason="mapping_deleted",
                                      message="the mapping was deleted while this loop ran",
                                      at=now, actor=actor)
            row.deleted_at = now
            repo.bump_nd_revision(session, mapping=row, at=now)
            self.uow.event(session, at=now, actor=actor, kind="nd_mapping.deleted",
                           mapping_id=None, subject="nd_mapping", subject_id=row.id,
                           loops_ended=ended)
            session.flush()
            return self._public(session, [row])[0]

        return self.uow.write(actor=actor, idem=idem, out=sc.NdMappingPublic, work=work)

    def record_nd_reference(self, mapping_id: int, body: sc.NdReferenceIn, *, actor: str,
                            idem: IdempotencyKey | None = None) -> sc.NdMappingPublic:
        try:
            return self.update_nd_mapping(mapping_id, sc.NdMappingUpdate(reference=body),
                                          actor=actor, idem=idem)
        except (Invalid, Conflict) as exc:
            # the route's body is the reference itself: name its fields as sent
            exc.field = _unprefixed(exc.field)
            exc.errors = [(_unprefixed(f), msg) for f, msg in exc.errors]
            raise

    # ------------------------------------------------------------------ tuples

    def add_nd_tuples(self, mapping_id: int, body: sc.NdTuplesIn, *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.NdTuplesAdded:
        """Tuples found by a search or a person's guidance (or seeds): each x inside the box,
        s given or from raw readings relative to the reference."""
        def work(session: Session, now: datetime) -> sc.NdTuplesAdded:
            row = repo.get_nd_mapping(session, mapping_id=mapping_id, for_update=True)
            n, m = len(row.coordinates), len(row.signals)
            rows = []
            for i, item in enumerate(body.tuples):
                where = f"tuples.{i}"
                if len(item.x) != n:
                    raise Invalid(f"x needs one number per coordinate ({n}), got "
                                  f"{len(item.x)}", field=f"{where}.x")
                for j, (xj, c) in enumerate(zip(item.x, row.coordinates, strict=True)):
                    if not c["range_lo"] <= xj <= c["range_hi"]:
                        raise Invalid(f"x[{j}] = {xj:g} lies outside the range of "
                                      f"{c['name']} [{c['range_lo']:g}, {c['range_hi']:g}]",
                                      field=f"{where}.x.{j}")
                if item.s is not None:
                    if len(item.s) != m:
                        raise Invalid(f"s needs one number per signal ({m}), got "
                                      f"{len(item.s)}", field=f"{where}.s")
                    s = list(item.s)
                else:
                    assert item.readings is not None
                    _, s_ref = require_reference(row)
                    _, s_raw, _ = signal_vector(row.signals, item.readings, f"{where}.readings")
                    s = finite_list(np.asarray(s_raw) - s_ref, f"{where}.readings")
                rows.append(nd.NdTuple(mapping_id=row.id, x=list(item.x), s=s,
                                       source=item.source, note=item.note, active=True,
                                       created_at=now, actor=actor))
            session.add_all(rows)
            repo.bump_nd_revision(session, mapping=row, at=now)
            session.flush()
            self.uow.event(session, at=now, actor=actor, kind="nd_tuple.added", mapping_id=None,
                           subject="nd_mapping", subject_id=row.id, count=len(rows),
                           sources=sorted({r.source for r in rows}))
            return sc.NdTuplesAdded(mapping_id=row.id, revision=row.revision,
                                    tuples=[tuple_public(r) for r in rows])

        return self.uow.write(actor=actor, idem=idem, out=sc.NdTuplesAdded, work=work)

    def list_nd_tuples(self, mapping_id: int, *, source: str | None = None,
                       include_inactive: bool = False, limit: int = 100, offset: int = 0
                       ) -> list[sc.NdTuplePublic]:
        def work(session: Session) -> list[sc.NdTuplePublic]:
            repo.get_nd_mapping(session, mapping_id=mapping_id, include_deleted=True)
            return [tuple_public(t) for t in repo.list_nd_tuples(
                session, mapping_id=mapping_id, source=source,
                include_inactive=include_inactive, limit=limit, offset=offset)]

        return self.uow.read(work)


def _unprefixed(field: str | None) -> str | None:
    """``reference.pose`` → ``pose``: a field of the reference route's own body."""
    if field is not None and field.startswith("reference."):
        return field[len("reference."):]
    return field
