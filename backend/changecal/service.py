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
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from functools import lru_cache
from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session
from sqlalchemy.orm.exc import StaleDataError

from changecal import method
from changecal import models as m
from changecal import repository as repo
from changecal import schemas as sc
from changecal.config import Settings
from changecal.db import Database, WriterQueueTimeout
from changecal.errors import Conflict, Invalid, NotFound, Unavailable
from changecal.events import Notifier
from changecal.method.stats import success_rates
from changecal.models import utcnow

T = TypeVar("T", bound=BaseModel)

CONFIG_FIELDS = tuple(sc.MappingBase.model_fields)
FIT_FIELDS = ("estimator", "initial_slope")


@dataclass(frozen=True)
class IdempotencyKey:
    """The ``Idempotency-Key`` of a POST and a fingerprint of the request it came with."""

    key: str
    fingerprint: str

    @classmethod
    def of(cls, key: str, method_: str, path: str, body: bytes) -> IdempotencyKey:
        digest = hashlib.sha256(b"\0".join([method_.encode(), path.encode(), body])).hexdigest()
        return cls(key=key, fingerprint=digest)


class FunctionCache:
    """The newest fitted change function of each mapping; thread-safe, least recently used
    mapping out.

    Keys are (mapping id, revision). The revision lives in the database and is bumped in the
    same transaction as every change to a mapping or its tuples, so an entry can never be
    stale, in this process or another. Only the newest revision of a mapping is kept: an older
    one is never asked for again once a newer one was (a fit holds every knot, so keeping 256
    revisions of a mapping with thousands of tuples was hundreds of MB). Requests that miss at
    the same moment wait for one fit instead of each fitting.
    """

    def __init__(self, size: int) -> None:
        self._size = size
        self._items: OrderedDict[int, tuple[int, method.FittedFunction]] = OrderedDict()
        self._lock = threading.Lock()
        self._building: dict[tuple[int, int], threading.Lock] = {}
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._items)

    def _lookup(self, key: tuple[int, int]) -> method.FittedFunction | None:
        entry = self._items.get(key[0])
        if entry is not None and entry[0] == key[1]:
            self._items.move_to_end(key[0])
            self.hits += 1
            return entry[1]
        return None

    def get(
        self, key: tuple[int, int], build: Callable[[], method.FittedFunction]
    ) -> method.FittedFunction:
        with self._lock:
            fn = self._lookup(key)
            if fn is not None:
                return fn
            building = self._building.setdefault(key, threading.Lock())
        with building:
            with self._lock:
                fn = self._lookup(key)
                if fn is not None:
                    return fn
            try:
                fn = build()
            finally:
                with self._lock:
                    self._building.pop(key, None)
            with self._lock:
                self.misses += 1
                mapping_id, revision = key
                current = self._items.get(mapping_id)
                if current is None or current[0] <= revision:
                    self._items[mapping_id] = (revision, fn)
                    self._items.move_to_end(mapping_id)
                while len(self._items) > self._size:
                    self._items.popitem(last=False)
        return fn


@lru_cache(maxsize=1024)
def _expression(text: str) -> method.SignalExpression:
    """Parsed signal expressions (validated when stored, parsed once per process)."""
    return method.parse_expression(text)


def _finite(value: float, field: str) -> float:
    if not math.isfinite(value):
        raise Invalid(f"{field}: the result is not a finite number", field=field)
    return float(value)


def _fit(xs: list[float], ss: list[float], sources: list[str], *, kind: str,
         initial_slope: float, domain: tuple[float, float]) -> method.FittedFunction:
    """f_est of stored tuples, each weighted by its source (``method.SOURCE_WEIGHTS``)."""
    weights = np.array([method.source_weight(src) for src in sources], dtype=float)
    return method.fit(np.asarray(xs, float), np.asarray(ss, float), kind=kind,  # type: ignore[arg-type]
                      initial_slope=initial_slope, weights=weights, domain=domain)


def _fmt(value: float, unit: str) -> str:
    return f"{value:+.2f} {unit}"


class CalibrationService:
    def __init__(self, db: Database, settings: Settings, notifier: Notifier) -> None:
        self.db = db
        self.settings = settings
        self.notifier = notifier
        self.cache = FunctionCache(settings.fit_cache_size)
        self._last_purge = datetime.min.replace(tzinfo=UTC)
        # the newest raw readings a controller sent per mapping (for "record the reference")
        self._latest: dict[int, sc.LatestReadings] = {}

    # ------------------------------------------------------------------ transactions

    def _write(
        self,
        *,
        actor: str,
        idem: IdempotencyKey | None,
        out: type[T],
        work: Callable[[Session, datetime], T],
    ) -> T:
        """Run ``work`` in one write transaction; replay the stored answer for a retried key."""
        try:
            result = self._write_once(actor=actor, idem=idem, out=out, work=work)
        except OperationalError as exc:
            # also the reads of a stored answer: an unreachable database is a 503, not a 500
            raise Unavailable(f"the database is unavailable ({type(exc.orig).__name__}); retry "
                              "in a moment") from None
        except WriterQueueTimeout:
            raise Unavailable("the database is busy: too many writers are queued; retry in a "
                              "moment") from None
        self.notifier.notify()
        return result

    def _write_once(
        self,
        *,
        actor: str,
        idem: IdempotencyKey | None,
        out: type[T],
        work: Callable[[Session, datetime], T],
    ) -> T:
        if idem is not None:
            with self.db.read() as session:
                replay = self._replay(session, actor=actor, idem=idem, out=out)
            if replay is not None:
                return replay
        try:
            with self.db.write() as session:
                if idem is not None:
                    replay = self._replay(session, actor=actor, idem=idem, out=out)
                    if replay is not None:
                        return replay
                result = work(session, utcnow())
                if idem is not None:
                    self._purge_idempotency(session, now=utcnow())
                    session.add(
                        m.IdempotencyRecord(
                            actor=actor, key=idem.key, method="POST", path="",
                            request_hash=idem.fingerprint, status_code=200,
                            response=result.model_dump(mode="json"),
                        )
                    )
        except StaleDataError:
            raise Conflict("another controller changed this at the same moment; read it and "
                           "retry") from None
        except IntegrityError:
            if idem is not None:
                with self.db.read() as session:
                    replay = self._replay(session, actor=actor, idem=idem, out=out)
                if replay is not None:
                    return replay
            raise Conflict("the change conflicts with one made at the same moment; retry") from None
        return result

    def _purge_idempotency(self, session: Session, *, now: datetime) -> None:
        """Forget stored answers older than the retention (at most once a minute per process)."""
        if (now - self._last_purge).total_seconds() < 60:
            return
        self._last_purge = now
        repo.delete_idempotency_before(
            session, before=now - timedelta(hours=self.settings.idempotency_ttl_hours))

    def _read(self, work: Callable[[Session], T]) -> T:
        try:
            with self.db.read() as session:
                return work(session)
        except OperationalError as exc:
            raise Unavailable(f"the database is unavailable ({type(exc.orig).__name__}); retry "
                              "in a moment") from None

    @staticmethod
    def _replay(session: Session, *, actor: str, idem: IdempotencyKey, out: type[T]) -> T | None:
        rec = repo.get_idempotency(session, actor=actor, key=idem.key)
        if rec is None:
            return None
        if rec.request_hash != idem.fingerprint:
            raise Invalid("Idempotency-Key was already used for a different request",
                          field="Idempotency-Key")
        return out.model_validate(rec.response)

    # ------------------------------------------------------------------ helpers

    @staticmethod
    def _event(session: Session, *, at: datetime, actor: str, kind: str, mapping_id: int | None,
               subject: str, subject_id: int | None, **data: Any) -> None:
        repo.add_event(session, at=at, actor=actor, kind=kind, mapping_id=mapping_id,
                       subject=subject, subject_id=subject_id, data=data)

    def _fitted(self, session: Session, mapping: m.Mapping) -> method.FittedFunction:
        def build() -> method.FittedFunction:
            xs, ss, sources = repo.active_tuple_arrays(session, mapping_id=mapping.id)
            return _fit(xs, ss, sources, kind=mapping.estimator,
                        initial_slope=mapping.initial_slope,
                        domain=(mapping.range_lo, mapping.range_hi))

        return self.cache.get((mapping.id, mapping.revision), build)

    def _warm(self, *, mapping_id: int | None = None, loop_id: int | None = None) -> None:
        """Fit the mapping's function, if it is not cached, in a read transaction *before* a
        write that needs it, so that a refit never runs while holding the write lock (on
        SQLite that lock is the whole database's). Errors are left to the write itself."""
        try:
            with self.db.read() as session:
                if loop_id is not None:
                    mapping_id = repo.get_loop(session, loop_id=loop_id).mapping_id
                if mapping_id is None:
                    return
                mapping = repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
                self._fitted(session, mapping)
        except (NotFound, OperationalError):
            return

    def _saw(self, mapping: m.Mapping, readings: dict[str, float], source: str) -> None:
        self._latest[mapping.id] = sc.LatestReadings(mapping_id=mapping.id, readings=readings,
                                                     at=utcnow(), source=source)

    def latest_readings(self, mapping_id: int) -> sc.LatestReadings:
        """The newest readings a controller sent for this mapping (this process, else stored)."""
        def work(session: Session) -> sc.LatestReadings:
            mapping = repo.get_mapping(session, mapping_id=mapping_id)
            seen = self._latest.get(mapping.id)
            stored = repo.latest_stored_readings(session, mapping_id=mapping.id)
            if stored is not None and (seen is None or stored[1] > seen.at):
                seen = sc.LatestReadings(mapping_id=mapping.id, readings=stored[0],
                                         at=stored[1], source=stored[2])
            if seen is None:
                raise NotFound(f"no controller has sent readings for '{mapping.name}' yet: "
                               "let the cell run one estimate first", field="mapping_id")
            return seen

        return self._read(work)

    @staticmethod
    def _signal(mapping: m.Mapping, readings: dict[str, float], field: str = "readings") -> float:
        expr = _expression(mapping.signal)
        try:
            return expr.evaluate(readings)
        except method.ReadingsError as exc:
            name = f"{field}.{exc.channel}" if exc.channel else field
            raise Invalid(exc.message, field=name) from None

    @staticmethod
    def _require_reference(mapping: m.Mapping) -> tuple[float, float]:
        if mapping.p_ref is None or mapping.s_ref is None:
            raise Conflict(f"mapping '{mapping.name}' has no reference yet: record it first "
                           f"(POST /api/v1/mappings/{mapping.id}/reference)")
        return mapping.p_ref, mapping.s_ref

    @staticmethod
    def _require_case(mapping: m.Mapping, *, loop: bool) -> None:
        if loop and not mapping.motion_alters_signal:
            raise Conflict(f"mapping '{mapping.name}' is one where the robot's motion does not "
                           "alter the signal: use estimate attempts, not corrective loops")
        if not loop and mapping.motion_alters_signal:
            raise Conflict(f"mapping '{mapping.name}' is one where the robot's motion alters the "
                           "signal: use corrective loops, not estimate attempts")

    def _add_tuple(self, session: Session, *, mapping: m.Mapping, x: float, s: float,
                   source: str, at: datetime, actor: str, attempt_id: int | None = None,
                   loop_id: int | None = None, note: str = "") -> m.CalibrationTuple:
        row = m.CalibrationTuple(
            mapping_id=mapping.id, x=_finite(x, "x"), s=_finite(s, "s"), source=source,
            attempt_id=attempt_id, loop_id=loop_id, reference_id=mapping.reference_id,
            note=note, active=True, created_at=at, actor=actor,
        )
        session.add(row)
        return row

    # ------------------------------------------------------------------ mappings

    def _mapping_public(self, session: Session, rows: Sequence[m.Mapping]) -> list[sc.MappingPublic]:
        ids = [r.id for r in rows]
        tuples = repo.count_active_tuples(session, mapping_ids=ids)
        pending = repo.count_pending_steps(session, mapping_ids=ids)
        out = []
        for r in rows:
            ref = repo.get_reference(session, reference_id=r.reference_id) if r.reference_id else None
            out.append(sc.MappingPublic(
                **{f: getattr(r, f) for f in CONFIG_FIELDS},
                id=r.id,
                channels=list(_expression(r.signal).channels),
                case="corrective_loop" if r.motion_alters_signal else "estimate",
                reference=sc.ReferencePublic.model_validate(ref, from_attributes=True) if ref else None,
                revision=r.revision, active_tuples=tuples.get(r.id, 0),
                pending_steps=pending.get(r.id, 0), created_at=r.created_at,
                updated_at=r.updated_at, deleted_at=r.deleted_at,
            ))
        return out

    @staticmethod
    def _config(row: m.Mapping) -> dict[str, Any]:
        return {f: getattr(row, f) for f in CONFIG_FIELDS}

    @staticmethod
    def _check_range(lo: float, hi: float) -> None:
        if not lo < hi:
            raise Invalid(f"range_hi ({hi}) must be greater than range_lo ({lo})",
                          field="range_hi")
        if not lo <= 0 <= hi:
            raise Invalid(f"the range [{lo}, {hi}] must contain 0 (no change)", field="range_lo")

    def create_mapping(self, body: sc.MappingCreate, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.MappingPublic:
        self._check_range(body.range_lo, body.range_hi)

        def work(session: Session, now: datetime) -> sc.MappingPublic:
            if repo.mapping_name_taken(session, name=body.name):
                raise Conflict(f"a mapping named '{body.name}' exists already", field="name")
            data = body.model_dump()
            data["unit"] = data["unit"] or body.coordinate.default_unit
            row = m.Mapping(**data, revision=1, created_at=now, updated_at=now)
            session.add(row)
            session.flush()
            session.add(m.MappingVersion(mapping_id=row.id, at=now, config=self._config_json(row)))
            self._event(session, at=now, actor=actor, kind="mapping.created", mapping_id=row.id,
                        subject="mapping", subject_id=row.id, config=self._config_json(row))
            return self._mapping_public(session, [row])[0]

        return self._write(actor=actor, idem=idem, out=sc.MappingPublic, work=work)

    def _config_json(self, row: m.Mapping) -> dict[str, Any]:
        return self._config(row)  # every field is a JSON primitive already

    def list_mappings(self, *, include_deleted: bool = False) -> list[sc.MappingPublic]:
        return self._read(lambda s: self._mapping_public(
            s, repo.list_mappings(s, include_deleted=include_deleted)))

    def get_mapping(self, mapping_id: int) -> sc.MappingPublic:
        return self._read(lambda s: self._mapping_public(
            s, [repo.get_mapping(s, mapping_id=mapping_id)])[0])

    def update_mapping(self, mapping_id: int, body: sc.MappingUpdate, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.MappingPublic:
        changes = body.model_dump(exclude_unset=True)

        def work(session: Session, now: datetime) -> sc.MappingPublic:
            row = repo.get_mapping(session, mapping_id=mapping_id, for_update=True)
            if "name" in changes and repo.mapping_name_taken(session, name=changes["name"],
                                                             except_id=row.id):
                raise Conflict(f"a mapping named '{changes['name']}' exists already", field="name")
            self._check_range(changes.get("range_lo", row.range_lo),
                              changes.get("range_hi", row.range_hi))
            if "signal" in changes and changes["signal"] != row.signal and row.reference_id:
                new_channels = _expression(changes["signal"]).channels
                ref = repo.get_reference(session, reference_id=row.reference_id)
                assert ref is not None
                if set(new_channels) - set(ref.readings):
                    raise Conflict("the new signal reads channels the reference has no readings "
                                   "for: record the reference again after the change",
                                   field="signal")
            before = self._config_json(row)
            if "coordinate" in changes and "unit" not in changes:
                changes["unit"] = sc.Coordinate(changes["coordinate"]).default_unit
            for key, value in changes.items():
                setattr(row, key, value)
            if "signal" in changes and row.reference_id:
                ref = repo.get_reference(session, reference_id=row.reference_id)
                assert ref is not None
                row.s_ref = self._signal(row, {c: ref.readings[c] for c in
                                               _expression(row.signal).channels})
            after = self._config_json(row)
            diff = {k: {"from": before[k], "to": after[k]} for k in after if before[k] != after[k]}
            if diff:
                repo.bump_revision(session, mapping=row, at=now)
                session.add(m.MappingVersion(mapping_id=row.id, at=now, config=after))
                self._event(session, at=now, actor=actor, kind="mapping.updated",
                            mapping_id=row.id, subject="mapping", subject_id=row.id, changes=diff)
            return self._mapping_public(session, [row])[0]

        return self._write(actor=actor, idem=idem, out=sc.MappingPublic, work=work)

    def delete_mapping(self, mapping_id: int, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.MappingPublic:
        def work(session: Session, now: datetime) -> sc.MappingPublic:
            row = repo.get_mapping(session, mapping_id=mapping_id, for_update=True)
            row.deleted_at = now
            repo.bump_revision(session, mapping=row, at=now)
            self._event(session, at=now, actor=actor, kind="mapping.deleted", mapping_id=row.id,
                        subject="mapping", subject_id=row.id, name=row.name)
            return self._mapping_public(session, [row])[0]

        return self._write(actor=actor, idem=idem, out=sc.MappingPublic, work=work)

    def record_reference(self, mapping_id: int, body: sc.ReferenceCreate, *, actor: str,
                         idem: IdempotencyKey | None = None) -> sc.MappingPublic:
        def work(session: Session, now: datetime) -> sc.MappingPublic:
            row = repo.get_mapping(session, mapping_id=mapping_id, for_update=True)
            lo, hi = row.range_lo, row.range_hi
            s_ref = self._signal(row, body.readings)
            ref = m.Reference(mapping_id=row.id, position=body.position, readings=body.readings,
                              s_ref=s_ref, note=body.note, actor=actor, recorded_at=now)
            session.add(ref)
            session.flush()
            previous = {"position": row.p_ref, "s_ref": row.s_ref}
            row.p_ref, row.s_ref, row.reference_id = body.position, s_ref, ref.id
            repo.bump_revision(session, mapping=row, at=now)
            self._event(session, at=now, actor=actor, kind="reference.recorded",
                        mapping_id=row.id, subject="reference", subject_id=ref.id,
                        position=body.position, s_ref=s_ref, readings=body.readings,
                        previous=previous, range=[lo, hi])
            return self._mapping_public(session, [row])[0]

        return self._write(actor=actor, idem=idem, out=sc.MappingPublic, work=work)

    def list_references(self, mapping_id: int) -> list[sc.ReferencePublic]:
        def work(session: Session) -> list[sc.ReferencePublic]:
            repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            return [sc.ReferencePublic.model_validate(r, from_attributes=True)
                    for r in repo.list_references(session, mapping_id=mapping_id)]

        return self._read(work)

    # ------------------------------------------------------------------ estimates

    def _estimate(self, session: Session, mapping: m.Mapping,
                  readings: dict[str, float]) -> sc.EstimatePublic:
        s_raw = self._signal(mapping, readings)
        self._saw(mapping, readings, "estimate")  # also before the first reference exists
        p_ref, s_ref = self._require_reference(mapping)
        s = _finite(s_raw - s_ref, "readings")
        fn = self._fitted(session, mapping)
        est = method.estimate(fn, s, noise_band=mapping.noise_band, lo=mapping.range_lo,
                              hi=mapping.range_hi)
        return sc.EstimatePublic(
            mapping_id=mapping.id, s_raw=s_raw, s=s, change_detected=est.change_detected,
            x_est=est.x_est, p_est=p_ref + est.x_est, clamped=est.clamped,
            expected_error=est.expected_error, unit=mapping.unit, estimator=mapping.estimator,
            tuples_used=fn.n_tuples, revision=mapping.revision,
        )

    def estimate(self, mapping_id: int, readings: dict[str, float]) -> sc.EstimatePublic:
        return self._read(lambda s: self._estimate(
            s, repo.get_mapping(s, mapping_id=mapping_id), readings))

    # ------------------------------------------------------------------ attempts (Case 1)

    @staticmethod
    def _pure_attempt(row: m.Attempt) -> method.Attempt:
        return method.Attempt(
            state=method.AttemptState(row.state), x_est=row.x_est, s_act=row.s_act,
            guidance=method.Guidance(row.guidance) if row.guidance else None,
            found_x=row.found_x, right_first_time=row.right_first_time, reason=row.reason,
            check_by_person=row.check_by == "person",
        )

    def _attempt_public(self, session: Session, row: m.Attempt) -> sc.AttemptPublic:
        ref = repo.get_reference(session, reference_id=row.reference_id) if row.reference_id else None
        p_ref = ref.position if ref else 0.0
        tuple_id = repo.attempt_tuple_ids(session, attempt_ids=[row.id]).get(row.id)
        pure = self._pure_attempt(row)
        return sc.AttemptPublic(
            id=row.id, mapping_id=row.mapping_id, state=row.state,
            next_action=_next_action(pure), waiting_for_person=pure.pending_person,
            readings=row.readings, s_act=row.s_act, x_est=row.x_est, p_est=p_ref + row.x_est,
            clamped=row.clamped, expected_error=row.expected_error, check_by=row.check_by,
            guidance=row.guidance, found_position=row.found_position, found_x=row.found_x,
            right_first_time=row.right_first_time, reason=row.reason, tuple_id=tuple_id,
            steps=[sc.GuidanceStepPublic.model_validate(st, from_attributes=True)
                   for st in row.steps],
            actor=row.actor, created_at=row.created_at, updated_at=row.updated_at,
            finished_at=row.finished_at,
        )

    def start_attempt(self, mapping_id: int, readings: dict[str, float], *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        self._warm(mapping_id=mapping_id)

        def work(session: Session, now: datetime) -> sc.AttemptPublic:
            mapping = repo.get_mapping(session, mapping_id=mapping_id)
            self._require_case(mapping, loop=False)
            est = self._estimate(session, mapping, readings)
            pure = method.start_attempt(est.x_est, est.s,
                                        check_by_person=mapping.check_by == "person")
            row = m.Attempt(
                mapping_id=mapping.id, state=pure.state, readings=readings, s_act=est.s,
                x_est=est.x_est, clamped=est.clamped, expected_error=est.expected_error,
                check_by=mapping.check_by, reference_id=mapping.reference_id, actor=actor,
                created_at=now, updated_at=now,
            )
            session.add(row)
            session.flush()
            self._open_steps(session, mapping=mapping, row=row, pure=pure, at=now)
            self._event(session, at=now, actor=actor, kind="attempt.started",
                        mapping_id=mapping.id, subject="attempt", subject_id=row.id,
                        x_est=est.x_est, s=est.s, clamped=est.clamped,
                        change_detected=est.change_detected)
            session.flush()
            session.refresh(row)
            return self._attempt_public(session, row)

        return self._write(actor=actor, idem=idem, out=sc.AttemptPublic, work=work)

    def get_attempt(self, attempt_id: int) -> sc.AttemptPublic:
        return self._read(lambda s: self._attempt_public(
            s, repo.get_attempt(s, attempt_id=attempt_id)))

    def list_attempts(self, mapping_id: int, *, state: str | None, limit: int,
                      offset: int) -> list[sc.AttemptPublic]:
        def work(session: Session) -> list[sc.AttemptPublic]:
            repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            rows = repo.list_attempts(session, mapping_id=mapping_id, state=state, limit=limit,
                                      offset=offset)
            return [self._attempt_public(session, r) for r in rows]

        return self._read(work)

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
            row.right_first_time = after.right_first_time
            row.reason = after.reason
            row.updated_at = now
            if after.state in method.TERMINAL:
                row.finished_at = now
            self._open_steps(session, mapping=mapping, row=row, pure=after, at=now)
            self._event(session, at=now, actor=actor, kind=kind, mapping_id=mapping.id,
                        subject="attempt", subject_id=row.id, state_from=before.state,
                        state_to=after.state, **event_data)
            learned = after.learned_tuple
            if learned is not None and before.learned_tuple is None:
                x, s, source = learned
                if mapping.deleted_at is not None:
                    raise Conflict(f"mapping {mapping.id} was deleted; nothing can be learned")
                t = self._add_tuple(session, mapping=mapping, x=x, s=s, source=source, at=now,
                                    actor=actor, attempt_id=row.id)
                session.flush()
                repo.bump_revision(session, mapping=mapping, at=now)
                self._event(session, at=now, actor=actor, kind="tuple.added",
                            mapping_id=mapping.id, subject="tuple", subject_id=t.id, x=x, s=s,
                            source=source, attempt_id=row.id)
            session.flush()
            session.refresh(row)
            return self._attempt_public(session, row)

        return self._write(actor=actor, idem=idem, out=sc.AttemptPublic, work=work)

    def check_attempt(self, attempt_id: int, body: sc.AttemptCheck, *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        guidance = method.Guidance(body.guidance) if body.guidance else None
        if body.right and guidance is not None:
            raise Invalid("guidance only applies when the estimate was wrong", field="guidance")
        return self._attempt_transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.checked",
            action=lambda _m, _r, a, _p: method.check(a, right=body.right, guidance=guidance),
            answer="right" if body.right else "wrong", right=body.right,
            guidance=body.guidance,
        )

    def report_position(self, attempt_id: int, body: sc.AttemptPosition, *, actor: str,
                        idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        def action(mapping: m.Mapping, row: m.Attempt, a: method.Attempt,
                   p_ref: float) -> method.Attempt:
            found_x = _finite(body.position - p_ref, "position")
            if not mapping.range_lo <= found_x <= mapping.range_hi:
                raise Invalid(
                    f"position {body.position} is {_fmt(found_x, mapping.unit)} from the "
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
            action=lambda _m, _r, a, _p: method.reject(a, reason or "rejected by a person"),
            answer="rejected", reason=reason)

    def cancel_attempt(self, attempt_id: int, reason: str, *, actor: str,
                       idem: IdempotencyKey | None = None) -> sc.AttemptPublic:
        return self._attempt_transition(
            attempt_id, actor=actor, idem=idem, kind="attempt.cancelled",
            action=lambda _m, _r, a, _p: method.cancel(a, reason or "cancelled by the controller"),
            answer="cancelled", reason=reason)

    def pending_steps(self, mapping_id: int | None) -> list[sc.GuidanceStepPublic]:
        return self._read(lambda s: [
            sc.GuidanceStepPublic.model_validate(st, from_attributes=True)
            for st in repo.pending_steps(s, mapping_id=mapping_id)])

    # ------------------------------------------------------------------ corrective loops (Case 2)

    @staticmethod
    def _loop_config(mapping: m.Mapping) -> method.LoopConfig:
        return method.LoopConfig(noise_band=mapping.noise_band, lo=mapping.range_lo,
                                 hi=mapping.range_hi, max_steps=mapping.max_loop_steps)

    def _inverse(self, session: Session, mapping: m.Mapping) -> Callable[[float], float]:
        fn = self._fitted(session, mapping)
        lo, hi = mapping.range_lo, mapping.range_hi
        span = hi - lo
        return lambda s: float(fn.inverse(s, lo - span, hi + span))

    def _loop_public(self, session: Session, row: m.CorrectiveLoop) -> sc.LoopPublic:
        learned = repo.loop_tuple_counts(session, loop_ids=[row.id]).get(row.id, 0)
        applied = sum(st.move or 0.0 for st in row.steps)
        return sc.LoopPublic(
            id=row.id, mapping_id=row.mapping_id, status=row.status, reason=row.reason,
            message=row.message, move=row.next_move, correction=applied, moves=row.moves,
            steps=[sc.LoopStepPublic.model_validate(st, from_attributes=True) for st in row.steps],
            tuples_learned=learned, actor=row.actor, created_at=row.created_at,
            updated_at=row.updated_at, finished_at=row.finished_at,
        )

    def _apply_loop_step(self, session: Session, *, mapping: m.Mapping, row: m.CorrectiveLoop,
                         step: method.LoopStep, s: float, readings: dict[str, float],
                         correction: float, at: datetime, actor: str) -> None:
        state = step.state
        row.state = state.to_dict()
        row.status = state.status
        row.reason = state.reason
        row.message = state.message
        row.next_move = step.move
        row.updated_at = at
        k = len(row.steps)
        session.add(m.LoopStep(loop_id=row.id, k=k, correction=correction, reading=s,
                               readings=readings, move=step.move, method=step.method, at=at))
        if state.status != method.LoopStatus.RUNNING:
            row.finished_at = at
            self._event(session, at=at, actor=actor, kind=f"loop.{state.status}",
                        mapping_id=mapping.id, subject="loop", subject_id=row.id,
                        moves=row.moves, reason=state.reason, message=state.message)
        if state.status == method.LoopStatus.ALIGNED:
            # the residual f_est⁻¹(s_k) of the final reading corrects C (the f_est the loop
            # used); the initial line is a guess, not an estimate: no correction from it
            initial = self._fitted(session, mapping).initial
            unwound = method.unwind(state, None if initial else self._inverse(session, mapping))
            for x, s_j in unwound:
                self._add_tuple(session, mapping=mapping, x=x, s=s_j, source="corrective_loop",
                                at=at, actor=actor, loop_id=row.id)
            if unwound:
                session.flush()
                repo.bump_revision(session, mapping=mapping, at=at)
                self._event(session, at=at, actor=actor, kind="tuple.added",
                            mapping_id=mapping.id, subject="loop", subject_id=row.id,
                            source="corrective_loop", count=len(unwound),
                            tuples=[[x, s_j] for x, s_j in unwound])

    def start_loop(self, mapping_id: int, readings: dict[str, float], *, actor: str,
                   idem: IdempotencyKey | None = None) -> sc.LoopPublic:
        self._warm(mapping_id=mapping_id)

        def work(session: Session, now: datetime) -> sc.LoopPublic:
            mapping = repo.get_mapping(session, mapping_id=mapping_id)
            self._require_case(mapping, loop=True)
            s_raw = self._signal(mapping, readings)
            self._saw(mapping, readings, "corrective_loop")
            _, s_ref = self._require_reference(mapping)
            s0 = _finite(s_raw - s_ref, "readings")
            step = method.start_loop(s0, self._inverse(session, mapping),
                                     self._loop_config(mapping))
            row = m.CorrectiveLoop(mapping_id=mapping.id, status=step.state.status, state={},
                                   moves=0, reference_id=mapping.reference_id, actor=actor,
                                   created_at=now, updated_at=now)
            session.add(row)
            session.flush()
            self._event(session, at=now, actor=actor, kind="loop.started", mapping_id=mapping.id,
                        subject="loop", subject_id=row.id, s=s0, move=step.move)
            self._apply_loop_step(session, mapping=mapping, row=row, step=step, s=s0,
                                  readings=readings, correction=0.0, at=now, actor=actor)
            session.flush()
            session.refresh(row)
            return self._loop_public(session, row)

        return self._write(actor=actor, idem=idem, out=sc.LoopPublic, work=work)

    def observe_loop(self, loop_id: int, readings: dict[str, float], *, actor: str,
                     idem: IdempotencyKey | None = None) -> sc.LoopPublic:
        self._warm(loop_id=loop_id)

        def work(session: Session, now: datetime) -> sc.LoopPublic:
            row = repo.get_loop(session, loop_id=loop_id, for_update=True)
            mapping = repo.get_mapping(session, mapping_id=row.mapping_id, include_deleted=True)
            if row.status != method.LoopStatus.RUNNING:
                raise Conflict(f"corrective loop {row.id} has ended ({row.status}: {row.reason}); "
                               "start a new loop")
            ref = repo.get_reference(session, reference_id=row.reference_id) if row.reference_id else None
            s_ref = ref.s_ref if ref else 0.0
            s = _finite(self._signal(mapping, readings) - s_ref, "readings")
            self._saw(mapping, readings, "corrective_loop")
            correction = sum(st.move or 0.0 for st in row.steps)
            state = method.LoopState.from_dict(row.state)
            try:
                step = method.observe(state, s, self._inverse(session, mapping),
                                      self._loop_config(mapping))
            except method.TransitionError as exc:
                raise Conflict(str(exc)) from None
            row.moves += 1
            self._apply_loop_step(session, mapping=mapping, row=row, step=step, s=s,
                                  readings=readings, correction=correction, at=now, actor=actor)
            session.flush()
            session.refresh(row)
            return self._loop_public(session, row)

        return self._write(actor=actor, idem=idem, out=sc.LoopPublic, work=work)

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
            self._event(session, at=now, actor=actor, kind="loop.aborted",
                        mapping_id=row.mapping_id, subject="loop", subject_id=row.id,
                        reason=reason)
            session.flush()
            session.refresh(row)
            return self._loop_public(session, row)

        return self._write(actor=actor, idem=idem, out=sc.LoopPublic, work=work)

    def get_loop(self, loop_id: int) -> sc.LoopPublic:
        return self._read(lambda s: self._loop_public(s, repo.get_loop(s, loop_id=loop_id)))

    def list_loops(self, mapping_id: int, *, status: str | None, limit: int,
                   offset: int) -> list[sc.LoopPublic]:
        def work(session: Session) -> list[sc.LoopPublic]:
            repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            rows = repo.list_loops(session, mapping_id=mapping_id, status=status, limit=limit,
                                   offset=offset)
            return [self._loop_public(session, r) for r in rows]

        return self._read(work)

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

        return self._read(work)

    def import_tuples(self, mapping_id: int, body: sc.TupleImport, *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.TupleImportResult:
        def work(session: Session, now: datetime) -> sc.TupleImportResult:
            mapping = repo.get_mapping(session, mapping_id=mapping_id, for_update=True)
            values: list[tuple[float, float, str]] = []
            errors: list[tuple[str, str]] = []
            for i, item in enumerate(body.tuples):
                try:
                    values.append(self._seed_value(mapping, item, f"tuples.{i}"))
                except Invalid as exc:
                    errors.extend(exc.errors)
            if errors:
                raise Invalid(f"{len(errors)} of {len(body.tuples)} tuples are invalid; nothing "
                              "was imported", errors=errors)
            if body.dry_run:
                preview = [sc.TuplePreview(x=x, s=s, note=note) for x, s, note in values]
                return sc.TupleImportResult(imported=0, dry_run=True, tuples=[], preview=preview)
            rows = [self._add_tuple(session, mapping=mapping, x=x, s=s, source="seed", at=now,
                                    actor=actor, note=note) for x, s, note in values]
            session.flush()
            out = [sc.TuplePublic.model_validate(r, from_attributes=True) for r in rows]
            repo.bump_revision(session, mapping=mapping, at=now)
            self._event(session, at=now, actor=actor, kind="tuple.imported",
                        mapping_id=mapping.id, subject="mapping", subject_id=mapping.id,
                        count=len(rows), ids=[r.id for r in rows])
            return sc.TupleImportResult(imported=len(rows), dry_run=False, tuples=out)

        return self._write(actor=actor, idem=idem, out=sc.TupleImportResult, work=work)

    def _seed_value(self, mapping: m.Mapping, item: sc.TupleCreate,
                    where: str) -> tuple[float, float, str]:
        """(x, s, note) of one seed tuple, or Invalid naming the field."""
        if (item.s is None) == (item.readings is None):
            raise Invalid("give either s (relative signal) or readings, not both or neither",
                          field=f"{where}.s")
        if not mapping.range_lo <= item.x <= mapping.range_hi:
            raise Invalid(f"x = {item.x} lies outside the range [{mapping.range_lo}, "
                          f"{mapping.range_hi}]", field=f"{where}.x")
        if item.readings is not None:
            if mapping.s_ref is None:
                raise Invalid("raw readings need a recorded reference; give s instead",
                              field=f"{where}.readings")
            s = self._signal(mapping, item.readings, f"{where}.readings") - mapping.s_ref
        else:
            assert item.s is not None
            s = item.s
        return item.x, _finite(s, f"{where}.s"), item.note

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
            repo.bump_revision(session, mapping=mapping, at=now)
            self._event(session, at=now, actor=actor,
                        kind="tuple.restored" if active else "tuple.discarded",
                        mapping_id=mapping.id, subject="tuple", subject_id=row.id,
                        x=row.x, s=row.s, source=row.source, reason=reason)
            return sc.TuplePublic.model_validate(row, from_attributes=True)

        return self._write(actor=actor, idem=idem, out=sc.TuplePublic, work=work)

    # ------------------------------------------------------------------ the change function

    def change_function(self, mapping_id: int, *, at: datetime | None,
                        points: int) -> sc.ChangeFunctionPublic:
        def work(session: Session) -> sc.ChangeFunctionPublic:
            mapping = repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            if at is None:
                when = utcnow()
                cfg = self._config(mapping)
                fn = self._fitted(session, mapping)
            else:
                when = at
                cfg = repo.config_at(session, mapping_id=mapping.id, at=at)
                if cfg is None:
                    raise NotFound(f"mapping {mapping.id} did not exist at {at.isoformat()}",
                                   field="at")
                xs, ss, sources = repo.tuple_arrays_at(session, mapping_id=mapping.id, at=at)
                fn = _fit(xs, ss, sources, kind=cfg["estimator"],
                          initial_slope=cfg["initial_slope"],
                          domain=(cfg["range_lo"], cfg["range_hi"]))
            lo, hi = cfg["range_lo"], cfg["range_hi"]
            curve = method.sample(fn, lo, hi, points)
            err = fn.expected_error(curve["s_inv"], cfg["noise_band"])
            return sc.ChangeFunctionPublic(
                mapping_id=mapping.id, at=when, estimator=cfg["estimator"], initial=fn.initial,
                increasing=fn.increasing, tuples_used=fn.n_tuples, noise_band=cfg["noise_band"],
                range_lo=lo, range_hi=hi, unit=cfg.get("unit") or mapping.unit,
                knots=sc.Curve(x=fn.x_knots.tolist(), s=fn.s_knots.tolist()),
                curve=sc.Curve(x=curve["x"].tolist(), s=curve["s"].tolist()),
                inverse=sc.Curve(x=curve["x_inv"].tolist(), s=curve["s_inv"].tolist()),
                expected_error=sc.Curve(x=np.asarray(err, float).tolist(),
                                        s=curve["s_inv"].tolist()),
            )

        return self._read(work)

    # ------------------------------------------------------------------ history

    def events(self, *, mapping_id: int | None, after_id: int, kind: str | None, limit: int,
               newest_first: bool = False) -> list[sc.EventPublic]:
        def work(session: Session) -> list[sc.EventPublic]:
            if mapping_id is not None:
                repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            rows = repo.list_events(session, mapping_id=mapping_id, after_id=after_id,
                                    kind=kind, limit=limit, newest_first=newest_first)
            return [sc.EventPublic.model_validate(r, from_attributes=True) for r in rows]

        return self._read(work)

    def last_event_id(self) -> int:
        return self._read(lambda s: repo.last_event_id(s))  # type: ignore[arg-type,return-value]

    def stats(self, mapping_id: int) -> sc.StatsPublic:
        def work(session: Session) -> sc.StatsPublic:
            mapping = repo.get_mapping(session, mapping_id=mapping_id, include_deleted=True)
            if mapping.motion_alters_signal:
                kind: str = "loop"
                rows = repo.finished_loop_outcomes(session, mapping_id=mapping.id)
                means = "the corrective loop aligned with at most one motion"
            else:
                kind = "attempt"
                rows = repo.finished_attempt_outcomes(session, mapping_id=mapping.id)
                means = "the first estimate was right (no search or guidance needed)"
            success = np.array([r[2] for r in rows], dtype=float)
            overall, last20 = success_rates(success)
            outcomes = [
                sc.ExecutionOutcome(n=i + 1, kind=kind, id=r[0], at=r[1], success=r[2],
                                    overall_rate=float(overall[i]), last20_rate=float(last20[i]))
                for i, r in enumerate(rows)
            ]
            return sc.StatsPublic(
                mapping_id=mapping.id, kind=kind, success_means=means, executions=len(rows),
                successes=int(success.sum()),
                overall_rate=float(overall[-1]) if rows else None,
                last20_rate=float(last20[-1]) if rows else None, outcomes=outcomes,
            )

        return self._read(work)

    # ------------------------------------------------------------------ tokens

    def create_token(self, body: sc.TokenCreate, *, actor: str) -> sc.TokenCreated:
        plain = "cc_" + secrets.token_urlsafe(32)

        def work(session: Session, now: datetime) -> sc.TokenCreated:
            row = m.ApiToken(name=body.name, role=body.role, token_hash=hash_token(plain),
                             created_at=now)
            session.add(row)
            session.flush()
            self._event(session, at=now, actor=actor, kind="token.created", mapping_id=None,
                        subject="token", subject_id=row.id, name=row.name, role=row.role)
            return sc.TokenCreated(id=row.id, name=row.name, role=row.role,
                                   created_at=row.created_at, revoked_at=None, token=plain)

        return self._write(actor=actor, idem=None, out=sc.TokenCreated, work=work)

    def list_tokens(self) -> list[sc.TokenPublic]:
        return self._read(lambda s: [sc.TokenPublic.model_validate(t, from_attributes=True)
                                     for t in repo.list_tokens(s)])

    def revoke_token(self, token_id: int, *, actor: str) -> sc.TokenPublic:
        def work(session: Session, now: datetime) -> sc.TokenPublic:
            row = session.get(m.ApiToken, token_id)
            if row is None:
                raise NotFound(f"token {token_id} does not exist", field="token_id")
            if row.revoked_at is None:
                row.revoked_at = now
                self._event(session, at=now, actor=actor, kind="token.revoked", mapping_id=None,
                            subject="token", subject_id=row.id, name=row.name)
            return sc.TokenPublic.model_validate(row, from_attributes=True)

        return self._write(actor=actor, idem=None, out=sc.TokenPublic, work=work)

    def authenticate(self, token: str) -> m.ApiToken | None:
        def work(session: Session) -> m.ApiToken | None:
            row = repo.find_token(session, token_hash=hash_token(token))
            return row if row is not None and row.revoked_at is None else None

        return self._read(work)  # type: ignore[arg-type,return-value]

    def active_token_count(self) -> int:
        return self._read(lambda s: repo.count_active_tokens(s))  # type: ignore[arg-type,return-value]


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
                f"({_fmt(row.x_est, unit)} from the reference). Is the gripper over the part? "
                "Answer Yes, or No to guide it by hand.")
    if kind == "guide":
        return (f"{mapping.name}: the estimate was wrong. Jog the robot onto the part, then "
                "press Confirm.")
    if kind == "confirm":
        where = _fmt(a.found_x or 0.0, unit)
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
