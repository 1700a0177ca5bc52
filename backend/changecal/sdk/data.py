"""The client's calls for what is learned: a cell's sensors and their offsets, tuples, the
change function, statistics, events, and the service's health."""

from __future__ import annotations

from collections.abc import Iterable
from collections.abc import Mapping as _MappingABC
from datetime import datetime
from typing import Any

from changecal.sdk.http import HttpClient
from changecal.sdk.results import (
    CalibrationTuple,
    ChangeFunction,
    Event,
    ImportResult,
    MappingRef,
    Sensor,
    Stats,
    _build,
)
from changecal.sdk.wire import Readings, _num, _readings, _tuple_body, _tuple_item


class DataAPI(HttpClient):
    """The calls of :class:`changecal.sdk.ChangeCal` for what a cell and a mapping have
    learned: a cell's sensors, tuples, the change function, statistics, events, and the
    service itself."""

    # ------------------------------------------------------------------ sensors of a cell

    def reference_readings(self, cell: str, readings: Readings, *,
                           mapping: MappingRef | None = None, x_uncertainty: float = 0.0,
                           pose_sigma: _MappingABC[str, float] | None = None,
                           note: str = "", measured_at: datetime | None = None) -> list[Sensor]:
        """Raw readings of ``cell``'s sensors taken while the part stood at a known pose (a
        reference moment): ``mapping``'s reference pose (its reference readings are each
        channel's baseline there), within ``± x_uncertainty`` in its task units, or with the
        pose's own σ per channel (``pose_sigma``, sensor units). Each channel's tracked offset
        is updated and applied to every mapping of the cell that reads it; returns the
        sensors as they stand now. ``measured_at`` (with a time zone): when the readings were
        taken by the controller's clock, if not when the request arrives."""
        body: dict[str, Any] = {"readings": _readings(readings), "note": note}
        if measured_at is not None:
            if measured_at.tzinfo is None:
                raise ValueError("measured_at needs a time zone (e.g. datetime.now(UTC))")
            body["measured_at"] = measured_at.isoformat()
        if mapping is not None:
            body["mapping"] = self._mapping_id(mapping)
        if x_uncertainty:
            body["x_uncertainty"] = _num(x_uncertainty)
        if pose_sigma:
            body["pose_sigma"] = {k: _num(v) for k, v in pose_sigma.items()}
        data = self._request("POST", f"/cells/{cell}/reference-readings", json=body)
        return [Sensor.from_json(d) for d in data["sensors"]]

    def sensors(self, cell: str, *, history: int = 50) -> list[Sensor]:
        """The cell's tracked sensors, with their last ``history`` updates."""
        data = self._request("GET", f"/cells/{cell}/sensors", params={"history": history})
        return [Sensor.from_json(d) for d in data]

    def reset_sensor(self, cell: str, channel: str, offset: float = 0.0,
                     reason: str = "") -> Sensor:
        """Set a sensor's offset (an operator's token; 0: its baseline again); undoable."""
        return Sensor.from_json(self._request(
            "POST", f"/cells/{cell}/sensors/{channel}/reset",
            json={"offset": _num(offset), "reason": reason}))

    def undo_sensor_reset(self, cell: str, channel: str, reason: str = "") -> Sensor:
        return Sensor.from_json(self._request(
            "POST", f"/cells/{cell}/sensors/{channel}/reset/undo", json={"reason": reason}))

    # ------------------------------------------------------------------ tuples, function, stats

    def tuples(self, mapping: MappingRef, *, source: str | None = None,
               active: bool | None = None, since: datetime | None = None,
               until: datetime | None = None, limit: int = 10_000,
               offset: int = 0) -> list[CalibrationTuple]:
        """The mapping's tuples in the order they were learned."""
        params = {"source": source, "active": active, "since": since, "until": until,
                  "limit": limit, "offset": offset}
        data = self._on_mapping(mapping, lambda mid: self._request(
            "GET", f"/mappings/{mid}/tuples", params=params))
        return [_build(CalibrationTuple, d) for d in data]

    def add_tuple(self, mapping: MappingRef, x: float, s: float | None = None, *,
                  readings: Readings | None = None, note: str = "",
                  x_uncertainty: float = 0.0) -> CalibrationTuple:
        """Add one tuple by hand (source ``seed``): ``x`` and either ``s`` or raw readings;
        ``x_uncertainty`` > 0 when x is known only to within ``± x_uncertainty``."""
        body = _tuple_body(x, s, readings, note)
        if x_uncertainty:
            body["x_uncertainty"] = _num(x_uncertainty)
        return _build(CalibrationTuple, self._on_mapping(mapping, lambda mid: self._request(
            "POST", f"/mappings/{mid}/tuples", json=body)))

    def import_tuples(self, mapping: MappingRef, tuples: Iterable[Any], *,
                      dry_run: bool = False, chunk_size: int = 10_000) -> ImportResult:
        """Seed tuples: ``(x, s)`` pairs or dicts ``{"x", "s" | "readings", "x_uncertainty",
        "note"}``.

        Sent in chunks of at most ``chunk_size`` (the service's limit is 10,000); each chunk
        is all or nothing, and a failed chunk stops the import with the earlier ones kept.
        """
        if not 1 <= chunk_size <= 10_000:
            raise ValueError("chunk_size must be between 1 and 10000")
        mid = self._mapping_id(mapping)
        items = [_tuple_item(t) for t in tuples]
        imported, out = 0, []
        for start in range(0, len(items), chunk_size):
            body = {"tuples": items[start:start + chunk_size], "dry_run": dry_run}
            res = self._request("POST", f"/mappings/{mid}/tuples/import", json=body)
            imported += res["imported"]
            out.extend(_build(CalibrationTuple, d) for d in res["tuples"])
        return ImportResult(imported=imported, dry_run=dry_run, tuples=tuple(out))

    def discard_tuple(self, tuple_id: int, reason: str = "") -> CalibrationTuple:
        return _build(CalibrationTuple, self._request(
            "POST", f"/tuples/{tuple_id}/discard", json={"reason": reason}))

    def restore_tuple(self, tuple_id: int, reason: str = "") -> CalibrationTuple:
        return _build(CalibrationTuple, self._request(
            "POST", f"/tuples/{tuple_id}/restore", json={"reason": reason}))

    def change_function(self, mapping: MappingRef, at: datetime | None = None,
                        points: int = 200) -> ChangeFunction:
        """``f_est`` sampled over the range, as it stands now or as it stood ``at``."""
        params = {"at": at, "points": points}
        return ChangeFunction.from_json(self._on_mapping(mapping, lambda mid: self._request(
            "GET", f"/mappings/{mid}/function", params=params)))

    def stats(self, mapping: MappingRef) -> Stats:
        return Stats.from_json(self._on_mapping(
            mapping, lambda mid: self._request("GET", f"/mappings/{mid}/stats")))

    def events(self, mapping: MappingRef | None = None, *, after: int = 0,
               kind: str | None = None, limit: int = 1000) -> list[Event]:
        params = {"after": after, "kind": kind, "limit": limit}
        if mapping is None:
            data = self._request("GET", "/events", params=params)
        else:
            data = self._on_mapping(mapping, lambda mid: self._request(
                "GET", f"/mappings/{mid}/events", params=params))
        return [_build(Event, d) for d in data]

    # ------------------------------------------------------------------ system

    def health(self) -> dict[str, Any]:
        return self._request("GET", "/health")

    def whoami(self) -> dict[str, Any]:
        return self._request("GET", "/whoami")
