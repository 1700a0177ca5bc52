"""n-D corrective loops (Case 2 with n coordinates, issue 15): Broyden's method
(``method.broyden``) told one move vector at a time until every signal is inside its noise
band; then the loop unwinds into one tuple per move (``method.nd_unwinding``), none outside
the box (what was dropped, and why, is in the loop's ``unwinding``).

As ``bench/nd_offline.py`` drives the method: J_0 is the Jacobian of the learned estimate at
s_0 (``jacobian_nd``; before n + 2 tuples that is the mapping's initial guess), the first move
goes to ``f_est⁻¹(s_0)``, and an aligned loop's root is corrected by the residual through the
fit's Jacobian at the final reading unless the fit is still the initial guess. A loop pins what
it started with (the box, the bands, the reference's signal vector) in its ``config``; a
change of the mapping's signals, coordinates or reference ends it. Each reading one
transaction; the state between requests is ``NdLoopState.to_dict``.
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
from changecal.method.loop import LoopStatus
from changecal.service.nd_common import (
    NdFits,
    bands,
    box,
    finite_list,
    guarded,
    require_reference,
    signal_vector,
)
from changecal.service.uow import IdempotencyKey, UnitOfWork


def loop_config(loop: nd.NdLoop) -> mb.NdLoopConfig:
    c = loop.config
    return mb.NdLoopConfig(lo=tuple(c["lo"]), hi=tuple(c["hi"]), bands=tuple(c["bands"]),
                           max_steps=int(c["max_steps"]))


def loop_public(loop: nd.NdLoop, coordinates: list[str], learned: int,
                ignored: list[str] | None = None) -> sc.NdLoopPublic:
    state = loop.state
    unwinding = loop.unwinding
    return sc.NdLoopPublic(
        id=loop.id, number=loop.number, mapping_id=loop.mapping_id, status=loop.status,
        reason=loop.reason, message=loop.message, move=loop.next_move,
        move_number=loop.moves + 1 if loop.next_move is not None else None,
        correction=list(state["corrections"][-1]), moves=loop.moves, coordinates=coordinates,
        steps=[sc.NdLoopStepPublic(k=st.k, correction=st.correction, signal=st.signal,
                                   readings=st.readings, readings_used=st.readings_used,
                                   move=st.move, method=st.method) for st in loop.steps],
        jacobian=state["jacobian"], initial_jacobian=loop.config["jacobian0"],
        jacobian_source=loop.config["jacobian_source"], unseen=state.get("unseen"),
        tuples_learned=learned, tuples_dropped=len((unwinding or {}).get("dropped") or ()),
        unwinding=sc.NdLoopUnwinding.model_validate(unwinding) if unwinding else None,
        actor=loop.actor, created_at=loop.created_at, updated_at=loop.updated_at,
        finished_at=loop.finished_at, ignored_channels=ignored or [])


class NdLoops:
    """Broyden corrective loops of the n-D mappings whose motion alters the signals."""

    def __init__(self, uow: UnitOfWork, fits: NdFits) -> None:
        self.uow = uow
        self.fits = fits

    def _apply(self, session: Session, *, mapping: nd.NdMapping, loop: nd.NdLoop,
               step: mb.NdLoopStep, s: np.ndarray, readings: dict[str, float], used: int,
               correction: list[float], at: datetime, actor: str) -> int:
        """Record the step; an aligned loop is unwound into tuples. Returns those learned."""
        state = step.state
        loop.state = state.to_dict()
        loop.status, loop.reason, loop.message = str(state.status), state.reason, state.message
        loop.next_move = None if step.move is None else finite_list(step.move, "move")
        loop.updated_at = at
        loop.steps.append(nd.NdLoopStep(
            k=len(loop.steps), correction=correction, signal=[float(v) for v in s],
            readings=readings, readings_used=used, move=loop.next_move, method=step.method,
            at=at))
        if state.status is LoopStatus.RUNNING:
            return 0
        loop.finished_at = at
        self.uow.event(session, at=at, actor=actor, kind=f"nd_loop.{state.status}",
                       mapping_id=None, subject="nd_loop", subject_id=loop,
                       nd_mapping_id=mapping.id, moves=loop.moves, reason=state.reason)
        if state.status is not LoopStatus.ALIGNED:
            return 0
        fit, _ = self.fits.fitted(session, mapping)
        jac = None if fit.method == "initial" else method.jacobian_nd(fit, state.readings[-1])
        if jac is not None and not np.all(np.isfinite(jac)):
            jac = None
        unwound = method.unwind_nd(state, loop_config(loop), jac)
        loop.unwinding = unwound.to_dict()
        lo, hi = box(mapping)
        kept = [(x, s_j) for x, s_j in unwound.tuples   # inside the loop's box (the mapping's)
                if np.all(np.isfinite(x)) and np.all(np.isfinite(s_j))
                and np.all(np.asarray(x) >= lo) and np.all(np.asarray(x) <= hi)]
        added = []
        if kept:
            session.flush()   # the loop's id, for its tuples
            added = [nd.NdTuple(mapping_id=mapping.id, x=list(x), s=list(s_j),
                                source="corrective_loop", loop_id=loop.id, active=True,
                                created_at=at, actor=actor, note="") for x, s_j in kept]
            session.add_all(added)
            repo.bump_nd_revision(session, mapping=mapping, at=at)
        self.uow.event(session, at=at, actor=actor, kind="nd_loop.unwound", mapping_id=None,
                       subject="nd_loop", subject_id=loop, nd_mapping_id=mapping.id,
                       root=unwound.root, root_method=unwound.root_method,
                       tuples=len(added), dropped=[d.reason for d in unwound.dropped])
        return len(added)

    def start_nd_loop(self, mapping_id: int, raw_readings: dict[str, Any], *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.NdLoopPublic:
        def work(session: Session, now: datetime) -> sc.NdLoopPublic:
            mapping = repo.get_nd_mapping(session, mapping_id=mapping_id, for_update=True)
            if not mapping.motion_alters_signal:
                raise Conflict(f"n-D mapping '{mapping.name}' is one where the robot's motion "
                               "does not alter the signals: use estimates, not corrective loops")
            combined, s_raw, ignored = signal_vector(mapping.signals, raw_readings)
            pose, s_ref = require_reference(mapping)
            s0 = np.asarray(finite_list(s_raw - s_ref, "readings"))
            fit, _ = self.fits.fitted(session, mapping)
            lo, hi = box(mapping)
            config = mb.NdLoopConfig(lo=tuple(lo), hi=tuple(hi), bands=tuple(bands(mapping)),
                                     max_steps=mapping.max_loop_steps)
            j0 = method.jacobian_nd(fit, s0)
            source = "initial" if fit.method == "initial" else "estimate"
            if not np.all(np.isfinite(j0)):
                j0, source = np.array(mapping.initial_jacobian, dtype=float), "initial"
            guess = fit.inverse(s0)
            step = mb.start(config, s0, j0, guess if np.all(np.isfinite(guess)) else None)
            number = repo.next_nd_loop_number(session, mapping_id=mapping.id)
            loop = nd.NdLoop(
                mapping_id=mapping.id, number=number, status=str(step.state.status), state={},
                config={"lo": list(config.lo), "hi": list(config.hi),
                        "bands": list(config.bands), "max_steps": config.max_steps,
                        "s_ref": s_ref.tolist(), "pose": pose.tolist(),
                        "jacobian0": [[float(v) for v in r] for r in j0],
                        "jacobian_source": source, "revision": mapping.revision},
                moves=0, actor=actor, created_at=now, updated_at=now, steps=[])
            session.add(loop)
            self.uow.event(session, at=now, actor=actor, kind="nd_loop.started", mapping_id=None,
                           subject="nd_loop", subject_id=loop, nd_mapping_id=mapping.id,
                           s=s0.tolist(), move=None if step.move is None else step.move.tolist())
            learned = self._apply(session, mapping=mapping, loop=loop, step=step, s=s0,
                                  readings=combined.values, used=combined.used,
                                  correction=[0.0] * config.n, at=now, actor=actor)
            session.flush()
            names = [c["name"] for c in mapping.coordinates]
            return loop_public(loop, names, learned, ignored)

        return self.uow.write(actor=actor, idem=idem, out=sc.NdLoopPublic, work=guarded(work))

    def observe_nd_loop(self, loop_id: int, raw_readings: dict[str, Any], *, after_move: int,
                        actor: str, idem: IdempotencyKey | None = None) -> sc.NdLoopPublic:
        def work(session: Session, now: datetime) -> sc.NdLoopPublic:
            loop = repo.get_nd_loop(session, loop_id=loop_id, for_update=True)
            if loop.status != "running":
                raise Conflict(f"n-D corrective loop {loop.id} has ended ({loop.status}: "
                               f"{loop.reason}); start a new loop")
            if after_move != loop.moves + 1:
                raise Conflict(
                    f"these readings follow move {after_move}, but n-D corrective loop "
                    f"{loop.id} waits for the readings after move {loop.moves + 1}",
                    field="after_move")
            mapping = repo.get_nd_mapping(session, mapping_id=loop.mapping_id, for_update=True,
                                          include_deleted=True)
            combined, s_raw, ignored = signal_vector(mapping.signals, raw_readings)
            s = np.asarray(finite_list(s_raw - np.array(loop.config["s_ref"]), "readings"))
            state = mb.NdLoopState.from_dict(loop.state)
            correction = list(state.corrections[-1])
            try:
                step = mb.step(state, s, loop_config(loop))
            except method.TransitionError as exc:
                raise Conflict(str(exc)) from None
            except ValueError as exc:
                raise Invalid(str(exc), field="readings") from None
            loop.moves += 1
            learned = self._apply(session, mapping=mapping, loop=loop, step=step, s=s,
                                  readings=combined.values, used=combined.used,
                                  correction=correction, at=now, actor=actor)
            session.flush()
            return loop_public(loop, [c["name"] for c in mapping.coordinates], learned, ignored)

        return self.uow.write(actor=actor, idem=idem, out=sc.NdLoopPublic, work=guarded(work))

    def abort_nd_loop(self, loop_id: int, reason: str, *, actor: str,
                      idem: IdempotencyKey | None = None) -> sc.NdLoopPublic:
        def work(session: Session, now: datetime) -> sc.NdLoopPublic:
            loop = repo.get_nd_loop(session, loop_id=loop_id, for_update=True)
            if loop.status != "running":
                raise Conflict(f"n-D corrective loop {loop.id} has ended already "
                               f"({loop.status})")
            state = mb.abort(mb.NdLoopState.from_dict(loop.state))
            loop.state = state.to_dict()
            loop.status, loop.reason = str(state.status), state.reason
            loop.message = reason or state.message
            loop.next_move = None
            loop.updated_at = loop.finished_at = now
            self.uow.event(session, at=now, actor=actor, kind="nd_loop.aborted",
                           mapping_id=None, subject="nd_loop", subject_id=loop.id,
                           nd_mapping_id=loop.mapping_id, reason=reason)
            session.flush()
            mapping = repo.get_nd_mapping(session, mapping_id=loop.mapping_id,
                                          include_deleted=True)
            return loop_public(loop, [c["name"] for c in mapping.coordinates], 0)

        return self.uow.write(actor=actor, idem=idem, out=sc.NdLoopPublic, work=work)

    def get_nd_loop(self, loop_id: int) -> sc.NdLoopPublic:
        def work(session: Session) -> sc.NdLoopPublic:
            loop = repo.get_nd_loop(session, loop_id=loop_id)
            mapping = repo.get_nd_mapping(session, mapping_id=loop.mapping_id,
                                          include_deleted=True)
            learned = repo.nd_loop_tuple_counts(session, loop_ids=[loop.id]).get(loop.id, 0)
            return loop_public(loop, [c["name"] for c in mapping.coordinates], learned)

        return self.uow.read(work)

    def list_nd_loops(self, mapping_id: int, *, status: str | None = None, limit: int = 100,
                      offset: int = 0) -> list[sc.NdLoopPublic]:
        def work(session: Session) -> list[sc.NdLoopPublic]:
            mapping = repo.get_nd_mapping(session, mapping_id=mapping_id, include_deleted=True)
            rows = repo.list_nd_loops(session, mapping_id=mapping_id, status=status,
                                      limit=limit, offset=offset)
            counts = repo.nd_loop_tuple_counts(session, loop_ids=[r.id for r in rows])
            names = [c["name"] for c in mapping.coordinates]
            return [loop_public(r, names, counts.get(r.id, 0)) for r in rows]

        return self.uow.read(work)
