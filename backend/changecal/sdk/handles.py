"""Live handles of one execution: :class:`Attempt` (Case 1: move to ``p_est``, report the
check) and :class:`CorrectiveLoop` (Case 2: iterate for the moves, observe after each)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any, Protocol

from changecal.sdk.errors import ChangeCalError, ConflictError, FieldError, ValidationError, WaitTimeout
from changecal.sdk.results import AttemptInfo, LoopInfo, LoopResult
from changecal.sdk.wire import Guidance, Readings, _num, _readings


class Client(Protocol):
    """What a handle needs of its client (:class:`changecal.sdk.ChangeCal`): its requests."""

    def _request(self, method: str, path: str, *, json: Any = None,
                 params: dict[str, Any] | None = None, text: bool = False) -> Any: ...

    def _url(self, path: str) -> str: ...


class Attempt:
    """A live estimate attempt (Case 1). Move to :attr:`p_est`, then report the check.

    Every method sends one request and updates :attr:`info`; they return ``self`` so that the
    current state is at hand (``att.right().state == "learned"``).
    """

    def __init__(self, client: Client, info: AttemptInfo) -> None:
        self._client = client
        self._info = info
        self._lock = threading.Lock()

    # the service's view
    @property
    def info(self) -> AttemptInfo:
        return self._info

    @property
    def id(self) -> int:
        return self._info.id

    @property
    def mapping_id(self) -> int:
        return self._info.mapping_id

    @property
    def state(self) -> str:
        return self._info.state

    @property
    def x_est(self) -> float:
        return self._info.x_est

    @property
    def p_est(self) -> float:
        return self._info.p_est

    @property
    def s_act(self) -> float:
        return self._info.s_act

    @property
    def clamped(self) -> bool:
        return self._info.clamped

    @property
    def expected_error(self) -> float:
        return self._info.expected_error

    @property
    def readings_advised(self) -> int:
        """Readings per channel the mapping's tolerance asks for at this estimate."""
        return self._info.readings_advised

    @property
    def advice(self) -> str | None:
        """What to send next time, when fewer readings were sent than advised."""
        return self._info.advice

    @property
    def offsets(self) -> dict[str, float]:
        """The tracked sensor offsets taken out of the readings (since the reference)."""
        return dict(self._info.offsets)

    @property
    def next_action(self) -> str:
        return self._info.next_action

    @property
    def waiting_for_person(self) -> bool:
        return self._info.waiting_for_person

    @property
    def done(self) -> bool:
        return self._info.done

    @property
    def learned(self) -> bool:
        return self._info.state == "learned"

    def __repr__(self) -> str:
        i = self._info
        return (f"<Attempt {i.id} mapping={i.mapping_id} state={i.state} "
                f"x_est={i.x_est:+.3f} p_est={i.p_est:+.3f}>")

    def _post(self, action: str, body: dict[str, Any] | None) -> Attempt:
        data = self._client._request("POST", f"/attempts/{self.id}/{action}", json=body)
        self._set(AttemptInfo.from_json(data))
        return self

    def _set(self, info: AttemptInfo) -> None:
        with self._lock:
            self._info = info

    # the controller's answers
    def right(self, measured_offset: float | None = None, *,
              offset_readings: Readings | None = None) -> Attempt:
        """The robot was right at ``p_est``: the part was within the tolerance of ``x_est``
        (learned as that interval). With ``measured_offset`` (``x_true - x_est`` in task
        units, at most the tolerance), when the controller can measure it, the exact point
        ``(x_est + measured_offset, s_act)`` is learned instead. With ``offset_readings``
        (the sensor's readings of the part held at the reference pose after the grasp) the
        service measures that offset itself, and learns it within its own spread where the
        readings are precise enough (the attempt's ``measured_offset`` says what it found)."""
        body: dict[str, Any] = {"right": True}
        if measured_offset is not None:
            body["measured_offset"] = _num(measured_offset)
        if offset_readings is not None:
            body["offset_readings"] = _readings(offset_readings)
        return self._post("check", body)

    def wrong(self, guidance: Guidance = "search") -> Attempt:
        """The robot was not at the part. ``"search"``: the controller searches and reports
        :meth:`found`; ``"manual"``: a person guides the robot (then :meth:`wait`)."""
        if guidance not in ("search", "manual"):
            raise ValidationError(f"guidance must be 'search' or 'manual', not {guidance!r}",
                                  errors=[FieldError("guidance", "must be search or manual")])
        return self._post("check", {"right": False, "guidance": guidance})

    def check(self, right: bool, guidance: Guidance | None = None,
              measured_offset: float | None = None) -> Attempt:
        """:meth:`right` or :meth:`wrong` from a boolean."""
        return self.right(measured_offset) if right else self.wrong(guidance or "search")

    def found(self, position: float) -> Attempt:
        """Report ``p_change``, the absolute position where the part was found (like ``p_ref``)."""
        return self._post("position", {"position": _num(position)})

    def confirm(self) -> Attempt:
        """A person's confirmation (needs the operator role); normally given in the browser."""
        return self._post("confirm", None)

    def reject(self, reason: str = "") -> Attempt:
        """A person's rejection: nothing is learned (operator role)."""
        return self._post("reject", {"reason": reason})

    def cancel(self, reason: str = "") -> Attempt:
        """Give the attempt up (the part left, the cell stopped): nothing is learned."""
        return self._post("cancel", {"reason": reason})

    def refresh(self) -> Attempt:
        self._set(AttemptInfo.from_json(self._client._request("GET", f"/attempts/{self.id}")))
        return self

    def wait(self, timeout: float | None = 60.0, poll: float = 0.5) -> str:
        """Poll until the attempt no longer waits for a person; return its state.

        Returns at once when nobody is being waited for. Raises :class:`WaitTimeout` (also a
        built-in ``TimeoutError``) when ``timeout`` seconds pass first; ``None`` waits forever.
        """
        if poll <= 0:
            raise ValueError("poll must be > 0 seconds")
        deadline = None if timeout is None else time.monotonic() + timeout
        self.refresh()
        while self._info.waiting_for_person:
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise WaitTimeout(
                        f"attempt {self.id} still waits for a person after {timeout:g} s "
                        f"(state {self.state}: {self.next_action})",
                        method="GET", url=self._client._url(f"/attempts/{self.id}"))
                time.sleep(min(poll, left))
            else:
                time.sleep(poll)
            self.refresh()
        return self.state


class CorrectiveLoop:
    """A live corrective loop (Case 2). Iterate for the moves; observe after each move::

        for move in loop:
            robot.move_by(move)
            loop.observe(read_sensors())

    Iteration ends when the loop is aligned or gave up; :attr:`result` says which. Used as a
    context manager, a loop left running by an exception is aborted.
    """

    #: where the service keeps such loops, and how their state is read (an n-D loop: its own)
    _path = "/loops"
    _info_type: Any = LoopInfo

    def __init__(self, client: Client, info: LoopInfo) -> None:
        self._client = client
        self._info = info
        self._observed = True  # the pending move has not been handed out yet

    @property
    def info(self) -> LoopInfo:
        return self._info

    @property
    def id(self) -> int:
        return self._info.id

    @property
    def status(self) -> str:
        return self._info.status

    @property
    def running(self) -> bool:
        return self._info.status == "running"

    @property
    def move(self) -> float | None:
        """The relative move to make now; None once the loop has ended."""
        return self._info.move

    @property
    def correction(self) -> float:
        return self._info.correction

    @property
    def result(self) -> LoopResult:
        i = self._info
        return LoopResult(loop_id=i.id, status=i.status, aligned=i.status == "aligned",
                          moves=i.moves, correction=i.correction,
                          tuples_learned=i.tuples_learned, reason=i.reason, message=i.message)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.id} status={self.status} moves={self._info.moves}>"

    def __iter__(self) -> Iterator[float]:
        while self.running:
            if not self._observed:
                raise ConflictError(
                    f"corrective loop {self.id}: call loop.observe(readings) after each move "
                    "before asking for the next one")
            move = self._info.move
            if move is None:  # the service always gives a move while running
                return
            self._observed = False
            yield move

    def observe(self, readings: Readings) -> LoopInfo:
        """The readings after the last move; the service answers the next move, or the end.

        The readings name the move they follow (``after_move``), so a second call for one move
        is a :class:`ConflictError` instead of a second step of the loop."""
        data = self._client._request("POST", f"{self._path}/{self.id}/readings",
                                     json={"readings": _readings(readings),
                                           "after_move": self._info.moves + 1})
        self._info = self._info_type.from_json(data)
        self._observed = True
        return self._info

    def abort(self, reason: str = "") -> LoopResult:
        """Stop the loop (nothing is learned); a no-op for a loop that has ended."""
        if self.running:
            try:
                data = self._client._request("POST", f"{self._path}/{self.id}/abort",
                                             json={"reason": reason})
                self._info = self._info_type.from_json(data)
            except ConflictError:
                self.refresh()
        return self.result

    def refresh(self) -> LoopInfo:
        self._info = self._info_type.from_json(
            self._client._request("GET", f"{self._path}/{self.id}"))
        return self._info

    def run(self, move: Any, read: Any) -> LoopResult:
        """Drive the whole loop with two callables: ``move(delta)`` and ``read() -> readings``."""
        for delta in self:
            move(delta)
            self.observe(read())
        return self.result

    def __enter__(self) -> CorrectiveLoop:
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if exc_type is not None and self.running:
            try:
                self.abort(f"controller error: {exc_type.__name__}")
            except ChangeCalError:
                pass
