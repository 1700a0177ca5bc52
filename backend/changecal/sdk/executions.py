"""The client's calls for executions: estimates and attempts (Case 1), corrective loops
(Case 2)."""

from __future__ import annotations

from changecal.sdk.errors import ConflictError
from changecal.sdk.handles import Attempt, CorrectiveLoop
from changecal.sdk.http import HttpClient
from changecal.sdk.results import AttemptInfo, Estimate, GuidanceStep, LoopInfo, MappingRef, _build
from changecal.sdk.wire import Readings, _readings


class ExecutionsAPI(HttpClient):
    """The calls of :class:`changecal.sdk.ChangeCal` for executions: estimates and attempts
    (Case 1), corrective loops (Case 2)."""

    # ------------------------------------------------------------------ Case 1

    def get_correction(self, mapping: MappingRef, readings: Readings) -> Estimate:
        """The estimate for these readings, without recording an attempt (nothing is learned)."""
        body = {"readings": _readings(readings)}
        return _build(Estimate, self._on_mapping(
            mapping, lambda mid: self._request("POST", f"/mappings/{mid}/estimate", json=body)))

    estimate = get_correction

    def attempt(self, mapping: MappingRef, readings: Readings) -> Attempt:
        """Start an estimate attempt: move to ``att.p_est``, then ``att.right()`` /
        ``att.wrong()``. It becomes this client's most recent attempt on the mapping."""
        body = {"readings": _readings(readings)}
        info = AttemptInfo.from_json(self._on_mapping(
            mapping, lambda mid: self._request("POST", f"/mappings/{mid}/attempts", json=body)))
        att = Attempt(self, info)
        with self._lock:
            self._last_attempt[info.mapping_id] = att
        return att

    def get_attempt(self, attempt_id: int) -> Attempt:
        return Attempt(self, AttemptInfo.from_json(
            self._request("GET", f"/attempts/{attempt_id}")))

    def last_attempt(self, mapping: MappingRef) -> Attempt | None:
        """This client's most recent attempt on the mapping, or None."""
        mid = self._mapping_id(mapping)
        with self._lock:
            return self._last_attempt.get(mid)

    def update(self, mapping: MappingRef, position: float) -> Attempt:
        """The paper's ``update(mapping, position)``: the part was found at ``position`` for
        this client's most recent attempt on ``mapping``.

        If that attempt still awaits its check, it is first reported wrong (guidance by
        search), as the paper's program calls ``update`` only after a failed grasp.
        """
        att = self.last_attempt(mapping)
        if att is None:
            raise ConflictError(f"update({mapping!r}): this client has made no attempt on that "
                                "mapping; start one with attempt()")
        if att.state == "awaiting_check":
            att.wrong(guidance="search")
        return att.found(position)

    def attempts(self, mapping: MappingRef, *, state: str | None = None, limit: int = 100,
                 offset: int = 0) -> list[AttemptInfo]:
        params = {"state": state, "limit": limit, "offset": offset}
        data = self._on_mapping(mapping, lambda mid: self._request(
            "GET", f"/mappings/{mid}/attempts", params=params))
        return [AttemptInfo.from_json(d) for d in data]

    def pending_steps(self, mapping: MappingRef | None = None) -> list[GuidanceStep]:
        """Questions waiting for a person, oldest first."""
        params = {"mapping_id": self._mapping_id(mapping) if mapping is not None else None}
        return [_build(GuidanceStep, d)
                for d in self._request("GET", "/guidance", params=params)]

    # ------------------------------------------------------------------ Case 2

    def corrective_loop(self, mapping: MappingRef, readings: Readings) -> CorrectiveLoop:
        """Start a corrective loop with the first readings; iterate it for the moves."""
        body = {"readings": _readings(readings)}
        return CorrectiveLoop(self, LoopInfo.from_json(self._on_mapping(
            mapping, lambda mid: self._request("POST", f"/mappings/{mid}/loops", json=body))))

    def get_loop(self, loop_id: int) -> CorrectiveLoop:
        loop = CorrectiveLoop(self, LoopInfo.from_json(self._request("GET", f"/loops/{loop_id}")))
        return loop

    def loops(self, mapping: MappingRef, *, status: str | None = None, limit: int = 100,
              offset: int = 0) -> list[LoopInfo]:
        params = {"status": status, "limit": limit, "offset": offset}
        data = self._on_mapping(mapping, lambda mid: self._request(
            "GET", f"/mappings/{mid}/loops", params=params))
        return [LoopInfo.from_json(d) for d in data]
