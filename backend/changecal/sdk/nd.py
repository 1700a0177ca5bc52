"""The client's calls for mappings of several coordinates (issue 15): estimates that return
vectors, and the Broyden corrective loop whose helper yields move vectors::

    with cc.nd_corrective_loop("Peg", read_ft()) as loop:
        for move in loop:                       # (Δx, Δy), relative, until aligned
            robot.move_tool_by(move)
            loop.observe(read_ft())
    print(loop.result)                          # aligned, moves, tuples learned, dropped

    est = cc.get_nd_correction("Peg", read_ft())
    est.x_est, est.expected_error               # one number per coordinate

n-D mappings are named by name, id or an :class:`NdMapping`; names are resolved once (apart
from the 1-D ones: an n-D mapping is a resource of its own, ``/nd-mappings``).
"""

from __future__ import annotations

from collections.abc import Mapping as _MappingABC
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from changecal.sdk.errors import (
    FieldError,
    NotFoundError,
    ValidationError,
)
from changecal.sdk.handles import CorrectiveLoop
from changecal.sdk.http import HttpClient
from changecal.sdk.results import _build
from changecal.sdk.wire import Readings, _num, _readings

Vector = tuple[float, ...]


@dataclass(frozen=True)
class NdMapping:
    """A mapping of n coordinates from m >= n signals, as the service reported it."""

    id: int
    name: str
    n: int
    m: int
    coordinates: tuple[dict[str, Any], ...]
    signals: tuple[dict[str, Any], ...]
    channels: tuple[str, ...] = ()
    motion_alters_signal: bool = True
    reference: dict[str, Any] | None = None
    revision: int = 0
    active_tuples: int = 0
    cell: str = "default"


@dataclass(frozen=True)
class NdEstimate:
    """The correction for one set of readings: one number per coordinate."""

    mapping_id: int
    x_est: Vector
    p_est: Vector
    expected_error: Vector
    clamped: tuple[bool, ...]
    change_detected: bool
    s: Vector
    s_raw: Vector
    coordinates: tuple[str, ...] = ()
    units: tuple[str, ...] = ()
    within_tolerance: tuple[bool, ...] = ()
    fit: dict[str, Any] = field(default_factory=dict)
    message: str | None = None
    revision: int = 0
    readings_used: int = 1


@dataclass(frozen=True)
class NdLoopInfo:
    """An n-D corrective loop as the service last reported it; ``steps`` are its path."""

    id: int
    mapping_id: int
    status: str
    move: Vector | None
    correction: Vector
    moves: int
    tuples_learned: int
    number: int = 0
    move_number: int | None = None
    reason: str | None = None
    message: str | None = None
    tuples_dropped: int = 0
    coordinates: tuple[str, ...] = ()
    jacobian_source: str = ""
    steps: tuple[dict[str, Any], ...] = ()
    unwinding: dict[str, Any] | None = None

    @classmethod
    def from_json(cls, data: _MappingABC[str, Any]) -> NdLoopInfo:
        return _build(cls, data, move=tuple, correction=tuple)


@dataclass(frozen=True)
class NdLoopResult:
    """How an n-D corrective loop ended (or stands)."""

    loop_id: int
    status: str
    aligned: bool
    moves: int
    correction: Vector
    tuples_learned: int
    tuples_dropped: int
    reason: str | None
    message: str | None

    @property
    def finished(self) -> bool:
        return self.status != "running"


class NdCorrectiveLoop(CorrectiveLoop):
    """A live n-D corrective loop: the 1-D loop's handle (iterate for the moves, observe after
    each, abort; a context manager aborts a loop left running by an exception), on
    ``/nd-loops``, whose moves and correction are vectors."""

    _path = "/nd-loops"
    _info_type = NdLoopInfo

    @property
    def result(self) -> NdLoopResult:
        i = self._info
        return NdLoopResult(loop_id=i.id, status=i.status, aligned=i.status == "aligned",
                            moves=i.moves, correction=i.correction,
                            tuples_learned=i.tuples_learned, tuples_dropped=i.tuples_dropped,
                            reason=i.reason, message=i.message)


NdMappingRef = int | str | NdMapping


class NdAPI(HttpClient):
    """The calls of :class:`changecal.sdk.ChangeCal` for mappings of several coordinates."""

    def _nd_id(self, mapping: NdMappingRef) -> int:
        if isinstance(mapping, NdMapping):
            return mapping.id
        if isinstance(mapping, bool) or not isinstance(mapping, int | str):
            raise TypeError("an n-D mapping is named by id, name or NdMapping")
        if isinstance(mapping, int):
            return mapping
        nd_ids: dict[str, int] = self.__dict__.setdefault("_nd_ids", {})
        with self._lock:
            cached = nd_ids.get(mapping)
        if cached is not None:
            return cached
        for m in self.nd_mappings():
            if m.name == mapping.strip():
                return m.id
        raise NotFoundError(f"no n-D mapping named '{mapping}'", status=None,
                            errors=[FieldError("name", "unknown n-D mapping")])

    def nd_mappings(self, *, include_deleted: bool = False) -> list[NdMapping]:
        data = self._request("GET", "/nd-mappings", params={"include_deleted": include_deleted,
                                                            "limit": 1000})
        out = [_build(NdMapping, d) for d in data]
        nd_ids: dict[str, int] = self.__dict__.setdefault("_nd_ids", {})
        with self._lock:
            nd_ids.update({m.name: m.id for m in out})
        return out

    def create_nd_mapping(self, name: str, coordinates: Sequence[_MappingABC[str, Any]],
                          signals: Sequence[_MappingABC[str, Any]], **settings: Any
                          ) -> NdMapping:
        """A new n-D mapping (the settings as the API takes them: ``reference``,
        ``initial_jacobian``, ``max_loop_steps``, …)."""
        body = {"name": name, "coordinates": [dict(c) for c in coordinates],
                "signals": [dict(s) for s in signals], **settings}
        return _build(NdMapping, self._request("POST", "/nd-mappings", json=body))

    def record_nd_reference(self, mapping: NdMappingRef, pose: Sequence[float], *,
                            readings: Readings | None = None,
                            s_ref: Sequence[float] | None = None, note: str = "") -> NdMapping:
        """Record the reference of an n-D mapping: the ``pose`` (one number per coordinate)
        and either the raw ``readings`` there (per channel, one number or a list) or the
        signal vector ``s_ref`` itself."""
        if (readings is None) == (s_ref is None):
            raise ValidationError("give readings or s_ref (one of them)")
        body: dict[str, Any] = {"pose": [_num(p) for p in pose], "note": note}
        if readings is not None:
            body["readings"] = _readings(readings)
        else:
            body["s_ref"] = [_num(v) for v in s_ref or ()]
        return _build(NdMapping, self._request(
            "POST", f"/nd-mappings/{self._nd_id(mapping)}/reference", json=body))

    def nd_mapping(self, mapping: NdMappingRef) -> NdMapping:
        return _build(NdMapping, self._request("GET", f"/nd-mappings/{self._nd_id(mapping)}"))

    def get_nd_correction(self, mapping: NdMappingRef, readings: Readings) -> NdEstimate:
        """The estimate vector for these readings (nothing is learned)."""
        data = self._request("POST", f"/nd-mappings/{self._nd_id(mapping)}/estimate",
                             json={"readings": _readings(readings)})
        return _build(NdEstimate, data)

    estimate_nd = get_nd_correction

    def nd_corrective_loop(self, mapping: NdMappingRef, readings: Readings
                           ) -> NdCorrectiveLoop:
        """Start an n-D corrective loop with the first readings; iterate it for the moves."""
        data = self._request("POST", f"/nd-mappings/{self._nd_id(mapping)}/loops",
                             json={"readings": _readings(readings)})
        return NdCorrectiveLoop(self, NdLoopInfo.from_json(data))

    def get_nd_loop(self, loop_id: int) -> NdCorrectiveLoop:
        return NdCorrectiveLoop(self, NdLoopInfo.from_json(
            self._request("GET", f"/nd-loops/{loop_id}")))

    def add_nd_tuples(self, mapping: NdMappingRef,
                      tuples: Sequence[_MappingABC[str, Any]]) -> int:
        """Found positions (``{"x": [...], "readings": {...}}`` or ``"s": [...]``, and a
        ``source``: search, manual_guidance, seed); returns how many were stored."""
        body = {"tuples": [_nd_tuple(t) for t in tuples]}
        data = self._request("POST", f"/nd-mappings/{self._nd_id(mapping)}/tuples", json=body)
        return len(data["tuples"])

    def nd_tuples(self, mapping: NdMappingRef, *, limit: int = 1000, offset: int = 0
                  ) -> list[dict[str, Any]]:
        return self._request("GET", f"/nd-mappings/{self._nd_id(mapping)}/tuples",
                             params={"limit": limit, "offset": offset})

    def nd_function(self, mapping: NdMappingRef, *, points: int = 41, grid: int = 21
                    ) -> dict[str, Any]:
        """The estimate sampled for plots (slices per coordinate, the plane's grid)."""
        return self._request("GET", f"/nd-mappings/{self._nd_id(mapping)}/function",
                             params={"points": points, "grid": grid})


def _nd_tuple(t: _MappingABC[str, Any]) -> dict[str, Any]:
    out = {k: v for k, v in t.items() if k not in ("x", "s", "readings")}
    out["x"] = [_num(v) for v in t["x"]]
    if "s" in t:
        out["s"] = [_num(v) for v in t["s"]]
    if "readings" in t:
        out["readings"] = _readings(t["readings"])
    return out
