"""ChangeCal for robot controllers: a small, synchronous client of the ChangeCal HTTP API.

It mirrors the robot program of Deiterding & Henrich (§3.3, §5): read the sensor, ask for the
correction, move, check, and tell the service what was found; the service learns the change
function from every answer. Only ``httpx`` and the standard library are needed.

Case 1, the robot's motion does not alter the signal (``pickupRod()`` of §5)::

    from changecal.sdk import ChangeCal

    with ChangeCal("http://127.0.0.1:8000", token=None) as cc:
        att = cc.attempt("Distance", {"sensor1": read_sensor1()})
        robot.move_x(att.p_est)                     # p_ref + x_est
        if gripper.grasped():
            att.right()                             # (x_est, s_act) is learned
        else:
            att.wrong(guidance="search")            # or "manual": a person guides the robot
            position = search_belt()
            att.found(position)                     # (p_change - p_ref, s_act) is learned
            # paper style, same effect: cc.update("Distance", position)

    # Manual guidance: a person jogs the robot onto the part and confirms in the browser.
    att.wrong(guidance="manual")
    att.wait(timeout=120)                           # polls; -> "awaiting_position"
    att.found(robot.position_x())                   # -> "learned"
    # (A position reported before the person confirmed waits for the confirmation:
    #  att.found(p); att.wait() -> "learned".)

Mappings of several coordinates (issue 15; ``sdk.nd``): ``cc.get_nd_correction("Peg",
readings)`` returns vectors, and ``cc.nd_corrective_loop("Peg", readings)`` yields move
vectors, used as the loop below.

Case 2, the robot's motion alters the signal (the corrective loop of §4.1)::

    with cc.corrective_loop("Rotation", read_sensors()) as loop:
        for move in loop:                           # relative moves, until aligned
            robot.rotate_z_by(move)                 # the tool turns to meet the part (a
            loop.observe(read_sensors())            # part the robot carries turns by -move)
    print(loop.result)                              # aligned, moves, tuples learned, reason

A read-only estimate, without recording an attempt: ``cc.get_correction("Distance", readings)``.

Several readings per channel: send a list per channel (``{"sensor1": [512, 509, 515]}``, 1 to
100 numbers); the service combines them robustly (a spike does not count) and measures the
noise from their spread. ``att.readings_advised`` / ``att.advice`` say when more readings
would make the estimate good enough for the mapping's ``tolerance``.

Sensor offsets: a mapping's channels are the physical sensors of its ``cell``. Whenever the
part stands at a known pose (a reference moment: e.g. the rod held at ``p_ref`` while the
Rotation loop runs), post the raw readings there; the service tracks each sensor's offset and
applies it to every mapping of the cell that reads it (each answer says which: ``offsets``)::

    cc.reference_readings("cell-3", {"sensor1": readings}, mapping="Distance",
                          x_uncertainty=10.0, note="rod held at p_ref")
    cc.sensors("cell-3")                            # offsets, uncertainty, history

A right guess where the controller can measure the remaining offset (a second sensor, the
gripper): ``att.right(measured_offset=-2.5)`` learns ``x_est - 2.5`` exactly; where the
sensor itself can see the part at the reference pose after the grasp,
``att.right(offset_readings={"sensor1": readings})`` lets the service measure that offset
(learned within its own spread, when that is narrower than the tolerance); a plain
``att.right()`` learns "within the tolerance of x_est".

Mappings are named by name (``"Distance"``), id (``3``) or a :class:`Mapping` returned by the
client; names are resolved once and cached. Every failure is a :class:`ChangeCalError`
(``NotFoundError``, ``ConflictError``, ``ValidationError``, ``AuthError``, ``UnavailableError``,
``ConnectionFailed``, ``WaitTimeout``) carrying ``status``, ``detail`` and the per-field
``errors`` of the service.

Retries: every request is retried on connection errors, timeouts and 502/503/504, with
exponential backoff that honours ``Retry-After``. Every POST, PATCH and DELETE carries an
``Idempotency-Key`` generated once per call and reused for each of its retries, so a retry
after a lost answer gets the first answer back and never learns a tuple twice.

The package: ``errors`` (the exceptions), ``results`` (the answers as dataclasses), ``handles``
(:class:`Attempt`, :class:`CorrectiveLoop`), ``wire`` (readings and parameters as sent), ``http``
(retries, idempotency, the name cache), ``executions`` and ``data`` (the client's calls by
domain); :class:`ChangeCal` is assembled here, with its calls for mappings, references and
drift. Every public name is imported from here: ``from changecal.sdk import ChangeCal``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from changecal.sdk.data import DataAPI
from changecal.sdk.errors import (
    AuthError,
    ChangeCalError,
    ConflictError,
    ConnectionFailed,
    FieldError,
    GoneError,
    NotFoundError,
    UnavailableError,
    ValidationError,
    WaitTimeout,
)
from changecal.sdk.executions import ExecutionsAPI
from changecal.sdk.handles import Attempt, CorrectiveLoop
from changecal.sdk.http import API_PREFIX as API_PREFIX
from changecal.sdk.http import RETRY_STATUSES as RETRY_STATUSES
from changecal.sdk.http import USER_AGENT as USER_AGENT
from changecal.sdk.nd import (
    NdAPI,
    NdCorrectiveLoop,
    NdEstimate,
    NdLoopInfo,
    NdLoopResult,
    NdMapping,
)
from changecal.sdk.results import (
    AttemptInfo,
    CalibrationTuple,
    ChangeFunction,
    Curve,
    DriftEpisode,
    Estimate,
    Event,
    GuidanceStep,
    ImportResult,
    LoopInfo,
    LoopResult,
    LoopStep,
    Mapping,
    MappingRef,
    Outcome,
    Reference,
    ReferenceCheck,
    Sensor,
    SensorUpdate,
    Stats,
    _build,
)
from changecal.sdk.wire import Guidance as Guidance
from changecal.sdk.wire import Readings, _num, _readings

__all__ = [
    "ChangeCal",
    "Attempt",
    "CorrectiveLoop",
    "NdCorrectiveLoop",
    # results
    "Mapping",
    "Reference",
    "DriftEpisode",
    "ReferenceCheck",
    "Estimate",
    "AttemptInfo",
    "GuidanceStep",
    "LoopInfo",
    "LoopStep",
    "LoopResult",
    "CalibrationTuple",
    "ImportResult",
    "Curve",
    "ChangeFunction",
    "Outcome",
    "Stats",
    "Event",
    "Sensor",
    "SensorUpdate",
    "NdMapping",
    "NdEstimate",
    "NdLoopInfo",
    "NdLoopResult",
    # errors
    "ChangeCalError",
    "FieldError",
    "NotFoundError",
    "GoneError",
    "ConflictError",
    "ValidationError",
    "AuthError",
    "UnavailableError",
    "ConnectionFailed",
    "WaitTimeout",
]

#: Mappings per request when the SDK lists them (the largest page the service answers).
MAPPINGS_PAGE = 1000


class ChangeCal(ExecutionsAPI, DataAPI, NdAPI):
    """Client of one ChangeCal service.

    ``base_url``: e.g. ``http://127.0.0.1:8000`` (``/api/v1`` is added). ``token``: an API
    token (``cc_…``), needed unless the service runs open on loopback. ``timeout``: seconds per
    request. ``retries``: further tries after a connection error, timeout or 502/503/504.
    ``backoff``: the first pause in seconds, doubled each retry (with jitter) up to
    ``max_backoff``. ``transport``: an ``httpx`` transport (tests, proxies, unix sockets).

    Thread-safe: one client may serve several threads.
    """

    # ------------------------------------------------------------------ mappings
    # (defined here, in the package, so that mappings() reads changecal.sdk.MAPPINGS_PAGE,
    # which a caller may set)

    def mappings(self, *, include_deleted: bool = False, cell: str | None = None
                 ) -> list[Mapping]:
        """Every mapping (of ``cell``, if given), by id: fetched a page at a time."""
        data: list[dict[str, Any]] = []
        seen: set[int] = set()
        while True:
            page = self._request("GET", "/mappings", params={
                "include_deleted": include_deleted, "cell": cell, "limit": MAPPINGS_PAGE,
                "offset": len(data)})
            fresh = [d for d in page if d["id"] not in seen]
            data.extend(fresh)
            seen.update(d["id"] for d in fresh)
            # a short page is the last; a service without paging answers all of them at once
            if len(page) != MAPPINGS_PAGE or len(fresh) < len(page):
                break
        out = [Mapping.from_json(d) for d in data]
        with self._lock:
            for m in out:
                if m.deleted_at is None:
                    self._ids[m.name] = m.id
        return out

    def mapping(self, mapping: MappingRef) -> Mapping:
        """The mapping by name, id or Mapping (fresh from the service); the id is cached."""
        if isinstance(mapping, str) and mapping not in self._ids:
            return self._resolve(mapping)
        return self._remember(self._on_mapping(
            mapping, lambda mid: Mapping.from_json(self._request("GET", f"/mappings/{mid}"))))

    def create_mapping(self, **params: Any) -> Mapping:
        """A new mapping (``POST /mappings``; the API reference has every field).

        Required: ``name``; ``coordinate`` (what changes, e.g. ``"translation_x"``);
        ``signal`` (channels, e.g. ``"sensor1 - sensor2"``); ``noise_band`` (the smallest
        change from the reference that counts as one, signal units); ``motion_alters_signal``
        (True: corrective loops, False: estimate attempts); ``range_lo``, ``range_hi``.

        Optional: ``tolerance`` (how close is close enough, task units; derived from the noise
        band and the range when left out, and said so); ``cell`` (whose physical sensors the
        channels are: mappings of one cell share the sensors' tracked offsets; ``"default"``);
        ``task_frame``, ``unit``, ``signal_unit``, ``description``; ``estimator`` (``"auto"``);
        ``initial_slope``; ``check_by`` (``"sensor"`` or ``"person"``);
        ``confirm_positions``; ``max_loop_steps``; ``drift_policy`` (``"auto"``, ``"window"``,
        ``"forgetting"`` or ``"none"``) with ``drift_window``, ``drift_window_age_s``,
        ``drift_half_life``."""
        return self._remember(Mapping.from_json(self._request("POST", "/mappings", json=params)))

    def ensure_mapping(self, **params: Any) -> Mapping:
        """The mapping named ``params["name"]``, created with ``params`` if it does not exist
        (an existing one is returned as it is, not changed)."""
        try:
            return self.mapping(str(params["name"]))
        except NotFoundError:
            pass
        try:
            return self.create_mapping(**params)
        except ConflictError as exc:
            if "name" not in exc.fields:
                raise
            return self.mapping(str(params["name"]))

    def update_mapping(self, mapping: MappingRef, **changes: Any) -> Mapping:
        """Change some parameters (versioned; the history keeps the old ones)."""
        old_name = mapping if isinstance(mapping, str) else None
        m = self._on_mapping(mapping, lambda mid: Mapping.from_json(
            self._request("PATCH", f"/mappings/{mid}", json=changes)))
        if old_name is not None and old_name != m.name:
            with self._lock:
                self._ids.pop(old_name, None)
        return self._remember(m)

    def delete_mapping(self, mapping: MappingRef) -> Mapping:
        """Soft delete: history stays readable, nothing new is learned."""
        m = self._on_mapping(mapping, lambda mid: Mapping.from_json(
            self._request("DELETE", f"/mappings/{mid}")))
        with self._lock:
            self._ids.pop(m.name, None)
        return m

    def export_mappings(self, *, cell: str | None = None,
                        names: Iterable[str] = ()) -> str:
        """The settings of every mapping that is not deleted (of ``cell``; of these ``names``)
        as the YAML file :meth:`apply_mappings` and ``changecal apply`` take."""
        return self._request("GET", "/mappings-file", text=True,
                             params={"cell": cell, "mapping": list(names) or None})

    def apply_mappings(self, file: str, *, dry_run: bool = True, prune: bool = False,
                       mapping: MappingRef | None = None, plan: str | None = None
                       ) -> dict[str, Any]:
        """Show the difference a file of mappings makes (``dry_run``, the default) or apply it,
        whole or not at all: ``{"dry_run", "applied", "plan", "steps", "summary"}``. ``plan``:
        the dry run's, so that a difference that changed meanwhile is refused (409).
        ``mapping``: apply the file's one mapping to this one (a rename, say). A file with
        problems is a :class:`ValidationError` naming each (``mappings[2].noise_band``)."""
        body: dict[str, Any] = {"file": file, "dry_run": dry_run, "prune": prune, "plan": plan}
        if mapping is not None:
            body["mapping_id"] = self._mapping_id(mapping)
        return self._request("POST", "/mappings-file", json=body)

    def record_reference(self, mapping: MappingRef, position: float, readings: Readings,
                         note: str = "") -> Mapping:
        """Record ``p_ref`` and the raw readings there, together (``s_ref`` follows)."""
        body = {"position": _num(position), "readings": _readings(readings), "note": note}
        return self._remember(self._on_mapping(mapping, lambda mid: Mapping.from_json(
            self._request("POST", f"/mappings/{mid}/reference", json=body))))

    def check_reference(self, mapping: MappingRef, readings: Readings) -> ReferenceCheck:
        """Readings taken with the part at the reference: is the sensor still at ``s_ref``?
        An offset beyond the noise band is drift (re-referenced under the ``auto`` policy)."""
        return ReferenceCheck.from_json(self._on_mapping(mapping, lambda mid: self._request(
            "POST", f"/mappings/{mid}/reference/check", json={"readings": _readings(readings)})))

    def drift_episodes(self, mapping: MappingRef) -> list[DriftEpisode]:
        """Every detected drift of the mapping, newest first."""
        data = self._on_mapping(mapping, lambda mid: self._request("GET", f"/mappings/{mid}/drift"))
        return [DriftEpisode.from_json(d) for d in data]

    def _drift_action(self, episode: DriftEpisode | int, action: str, reason: str
                      ) -> DriftEpisode:
        eid = episode.id if isinstance(episode, DriftEpisode) else int(episode)
        return DriftEpisode.from_json(
            self._request("POST", f"/drift/{eid}/{action}", json={"reason": reason}))

    def dismiss_drift(self, episode: DriftEpisode | int, reason: str = "") -> DriftEpisode:
        """Close an open drift episode (an operator's token); the monitor starts afresh."""
        return self._drift_action(episode, "dismiss", reason)

    def apply_drift(self, episode: DriftEpisode | int, reason: str = "") -> DriftEpisode:
        """Apply what an open drift episode proposes (an operator's token): a re-reference, or
        a sensor's tracked offset for the whole cell."""
        return self._drift_action(episode, "apply", reason)

    def references(self, mapping: MappingRef) -> list[Reference]:
        data = self._on_mapping(mapping,
                                lambda mid: self._request("GET", f"/mappings/{mid}/references"))
        return [_build(Reference, d) for d in data]
