"""The corrective loop (paper §4.1, Case 2) as a pure, serialisable state machine.

The part is displaced by an unknown ``x*``. After ``k`` moves the robot has applied the
cumulative correction ``c_k`` (``c_0 = 0``) and reads ``s_k = f_real(x* - c_k) + noise``. The
loop looks for a root of ``g(c) = s`` and ends aligned when ``|s_k| <= noise_band``; then
``x* ≈ C = c_k`` and :func:`~changecal.method.unwinding.unwind` yields one tuple
``(C - c_j, s_j)`` per move (at a residual-corrected root when that is within the noise band's
reach), none with ``x`` outside the range (those are dropped, and the
:class:`~changecal.method.unwinding.Unwinding` says which and why).

Steps:

- first move: ``c_1 = clamp(f_est⁻¹(s_0))`` (method "estimate");
- then the Secant method ``c_{k+1} = c_k - s_k (c_k - c_{k-1}) / (s_k - s_{k-1})`` ("secant"),
  and the controller moves by ``Δ_{k+1} = c_{k+1} - c_k``.

Safeguards (the paper's bare Secant divides by zero, leaves the range and may not end):

- Direction: g is monotone with ``sign(dg/dc) = -sign(f')``. It is first taken from f_est
  (the signs of ``s_0`` and ``f_est⁻¹(s_0)``) and replaced by the data as soon as two readings
  differ by more than twice the noise band (a difference noise alone cannot produce), or when
  |s| has grown over two consecutive moves (the steps went the wrong way).
- Slope fallback ("slope_fallback"): when two readings are (nearly) equal or the secant slope
  contradicts the direction, step by ``f_est⁻¹(s_k)`` instead (mirrored when f_est's direction
  contradicts the data's).
- Bracket: once two readings of opposite sign have been seen, the tightest such pair of
  corrections is kept; a step that would not land strictly inside it is replaced by bisection
  ("bisection").
- Range: every correction is clamped to [lo, hi] ("clamped" when that changed it). A step that
  makes no progress is retried with the slope fallback. When clamping stops it at a bound and
  the last move made |s| grow, the assumed direction is wrong (a wrong-sign f_est whose readings
  differ by less than the direction test needs): the direction is flipped and the fallback steps
  the other way ("reversed", clamped or not). If no step makes progress, the loop gives up:
  "out_of_range" when clamping stopped it at a bound, else "stalled".
- Divergence: |s| growing over 3 consecutive moves without a bracket -> gave up "diverging"
  (the direction update above gets the moves before to recover).
- Step cap: at most ``max_steps`` moves; not aligned after them -> gave up "step_cap".

Representation: ``corrections[j]`` is the correction at which ``readings[j]`` was (or will be)
read. While running, ``corrections`` holds one more entry than ``readings``: the pending
correction the controller was told to move to and whose reading is awaited. A finished loop
holds equal lengths, except an aborted one, which keeps the pending correction.
``methods[j]`` says how ``corrections[j + 1]`` was computed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

from .errors import TransitionError

Inverse = Callable[[float], float]

#: Readings are "nearly equal" when they differ by at most this fraction of their magnitude.
EQUAL_READINGS_RTOL = 1e-12
#: Consecutive moves with growing |s| (and no bracket) after which the loop gives up.
DIVERGING_MOVES = 3


@dataclass(frozen=True)
class LoopConfig:
    """Noise band (signal units), correction range [lo, hi] (must contain 0), step cap."""

    noise_band: float
    lo: float
    hi: float
    max_steps: int = 20

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise_band) and self.noise_band >= 0):
            raise ValueError(f"noise_band must be finite and >= 0, got {self.noise_band}")
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.lo <= 0 <= self.hi):
            raise ValueError(f"need finite lo <= 0 <= hi, got lo={self.lo}, hi={self.hi}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")


class LoopStatus(StrEnum):
    RUNNING = "running"
    ALIGNED = "aligned"
    GAVE_UP = "gave_up"
    ABORTED = "aborted"


@dataclass(frozen=True)
class LoopState:
    """The whole state of one corrective loop (see the module docstring for the layout).

    ``bracket`` (a, b), a < b, are corrections whose readings ``bracket_readings`` have
    opposite signs. ``direction`` is the assumed sign of dg/dc (±1), ``estimate_direction``
    the sign f_est implies; they differ when the data contradicted f_est. Both are -1 (f
    increasing) in a loop that ended before its first move.
    """

    corrections: tuple[float, ...]
    readings: tuple[float, ...]
    methods: tuple[str, ...]
    status: LoopStatus
    direction: int
    estimate_direction: int
    reason: str | None = None
    message: str | None = None
    bracket: tuple[float, float] | None = None
    bracket_readings: tuple[float, float] | None = None

    @property
    def correction(self) -> float | None:
        """The final correction C (= x*) of an aligned loop, else None."""
        if self.status is not LoopStatus.ALIGNED:
            return None
        return self.corrections[len(self.readings) - 1]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict; :meth:`from_dict` restores an identical state."""
        return {
            "corrections": list(self.corrections),
            "readings": list(self.readings),
            "methods": list(self.methods),
            "status": str(self.status),
            "direction": self.direction,
            "estimate_direction": self.estimate_direction,
            "reason": self.reason,
            "message": self.message,
            "bracket": None if self.bracket is None else list(self.bracket),
            "bracket_readings": (
                None if self.bracket_readings is None else list(self.bracket_readings)
            ),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LoopState:
        """Inverse of :meth:`to_dict`; raises ValueError for malformed or inconsistent data."""

        def pair(value: Any) -> tuple[float, float] | None:
            if value is None:
                return None
            a, b = value
            return float(a), float(b)

        try:
            state = cls(
                corrections=tuple(float(c) for c in data["corrections"]),
                readings=tuple(float(r) for r in data["readings"]),
                methods=tuple(str(m) for m in data["methods"]),
                status=LoopStatus(data["status"]),
                direction=int(data["direction"]),
                estimate_direction=int(data["estimate_direction"]),
                reason=data.get("reason"),
                message=data.get("message"),
                bracket=pair(data.get("bracket")),
                bracket_readings=pair(data.get("bracket_readings")),
            )
        except (KeyError, TypeError) as error:
            raise ValueError(f"malformed loop state: {error!r}") from error
        pending = 1 if state.status in (LoopStatus.RUNNING, LoopStatus.ABORTED) else 0
        if not (
            len(state.readings) >= 1
            and len(state.corrections) - len(state.readings) == pending
            and len(state.methods) == len(state.corrections) - 1
            and state.corrections[0] == 0.0
            and state.direction in (-1, 1)
            and state.estimate_direction in (-1, 1)
        ):
            raise ValueError("inconsistent loop state")
        return state


@dataclass(frozen=True)
class LoopStep:
    """The result of a transition: the new state and, while running, the move to make now.

    ``move`` is the relative move Δ = c_{k+1} - c_k, ``correction`` the cumulative c_{k+1}.
    All three are None once the loop has ended.
    """

    state: LoopState
    move: float | None
    correction: float | None
    method: str | None


def _sign(value: float) -> int:
    return (value > 0) - (value < 0)


def _reading(s: float) -> float:
    value = float(s)
    if not math.isfinite(value):
        raise ValueError(f"the reading must be a finite number, got {s!r}")
    return value


def _invert(inverse: Inverse, s: float) -> float | None:
    """f_est⁻¹(s), or None when it is not a number (±inf is fine: it gets clamped)."""
    x = float(inverse(s))
    return None if math.isnan(x) else x


def _end(
    state: LoopState, status: LoopStatus, reason: str, message: str, **changes: Any
) -> LoopStep:
    ended = replace(state, status=status, reason=reason, message=message, **changes)
    return LoopStep(ended, None, None, None)


def _proceed(state: LoopState, correction: float, method: str) -> LoopStep:
    current = state.corrections[-1]
    running = replace(
        state,
        corrections=state.corrections + (correction,),
        methods=state.methods + (method,),
    )
    return LoopStep(running, correction - current, correction, method)


def start_loop(s0: float, inverse: Inverse, config: LoopConfig) -> LoopStep:
    """Start a loop from the first reading s_0 at c_0 = 0.

    Within the noise band: aligned at once, no move. Otherwise the first move goes to
    ``c_1 = clamp(inverse(s_0))``.
    """
    s0 = _reading(s0)
    state = LoopState(
        corrections=(0.0,), readings=(s0,), methods=(), status=LoopStatus.RUNNING,
        direction=-1, estimate_direction=-1,
    )
    if abs(s0) <= config.noise_band:
        return _end(
            state, LoopStatus.ALIGNED, "within_noise_band",
            "the signal is within the noise band: already aligned, no move needed",
        )
    x = _invert(inverse, s0)
    if x is None:
        return _end(state, LoopStatus.GAVE_UP, "invalid_estimate",
                    "the estimate of the first correction is not a number")
    if x == 0.0:
        return _end(state, LoopStatus.GAVE_UP, "stalled",
                    "the estimate asks for no correction although the signal shows a change")
    direction = -_sign(s0) * _sign(x)
    state = replace(state, direction=direction, estimate_direction=direction)
    c1 = min(max(x, config.lo), config.hi)
    if c1 == 0.0:
        return _out_of_range(state, config, x)
    return _proceed(state, c1, "estimate" if c1 == x else "clamped")


def _out_of_range(state: LoopState, config: LoopConfig, wanted: float) -> LoopStep:
    bound = config.hi if wanted > config.hi else config.lo
    return _end(
        state, LoopStatus.GAVE_UP, "out_of_range",
        f"the correction would have to go beyond the allowed range (bound {bound:g})",
    )


def _update_bracket(
    state: LoopState, c: float, s: float
) -> tuple[tuple[float, float] | None, tuple[float, float] | None]:
    """The tightest known pair of corrections with opposite-sign readings, after (c, s)."""
    if state.bracket is not None and state.bracket_readings is not None:
        (a, b), (sa, sb) = state.bracket, state.bracket_readings
        if not a < c < b:
            return state.bracket, state.bracket_readings
        return ((c, b), (s, sb)) if _sign(s) == _sign(sa) else ((a, c), (sa, s))
    opposite = [
        (abs(cj - c), cj, sj)
        for cj, sj in zip(state.corrections, state.readings, strict=False)
        if _sign(sj) == -_sign(s)
    ]
    if not opposite:
        return None, None
    _, cj, sj = min(opposite)
    return ((cj, c), (sj, s)) if cj < c else ((c, cj), (s, sj))


def _direction(
    state: LoopState, readings: tuple[float, ...], noise_band: float
) -> int:
    """sign(dg/dc) after the latest reading.

    From the latest reading and the one differing most from it when they differ by more than
    noise can explain (2 noise bands); else, when |s| grew (same sign, no bracket) over the last
    two moves, from the last move (the previous steps went the wrong way); else unchanged.
    """
    corrections = state.corrections
    c, s = corrections[len(readings) - 1], readings[-1]
    cj, sj = max(zip(corrections, readings[:-1], strict=False), key=lambda cs: abs(cs[1] - s))
    if abs(s - sj) > 2.0 * noise_band and cj != c:
        return _sign(s - sj) * _sign(c - cj)
    if state.bracket is None and _growing(readings, 2):
        return _sign(s - readings[-2]) * _sign(c - corrections[len(readings) - 2])
    return state.direction


def _growing(readings: tuple[float, ...], moves: int) -> bool:
    """|s| grew, keeping its sign, over each of the last ``moves`` moves."""
    recent = readings[-(moves + 1):]
    return len(recent) == moves + 1 and all(
        abs(later) > abs(earlier) and _sign(later) == _sign(earlier)
        for earlier, later in zip(recent, recent[1:], strict=False)
    )


def observe(state: LoopState, s: float, inverse: Inverse, config: LoopConfig) -> LoopStep:
    """Record the reading s_k taken at the pending correction c_k and decide the next move."""
    if state.status is not LoopStatus.RUNNING:
        raise TransitionError(state.status, "observe")
    s = _reading(s)
    readings = state.readings + (s,)
    k = len(readings) - 1
    c, c_prev, s_prev = state.corrections[k], state.corrections[k - 1], readings[k - 1]
    if abs(s) <= config.noise_band:
        return _end(
            replace(state, readings=readings), LoopStatus.ALIGNED, "within_noise_band",
            f"aligned after {k} move{'s' if k != 1 else ''}: correction {c:g}",
        )
    bracket, bracket_readings = _update_bracket(state, c, s)
    state = replace(state, bracket=bracket, bracket_readings=bracket_readings)
    state = replace(
        state, readings=readings, direction=_direction(state, readings, config.noise_band)
    )
    if k >= config.max_steps:
        return _end(state, LoopStatus.GAVE_UP, "step_cap",
                    f"not aligned after the maximum of {config.max_steps} moves")
    if bracket is None and _growing(readings, DIVERGING_MOVES):
        return _end(state, LoopStatus.GAVE_UP, "diverging",
                    f"the signal grew over {DIVERGING_MOVES} consecutive moves")

    ds, dc = s - s_prev, c - c_prev
    nearly_equal = abs(ds) <= EQUAL_READINGS_RTOL * max(abs(s), abs(s_prev))
    if not nearly_equal and _sign(ds) * _sign(dc) == state.direction:
        candidate, method = c - s * (dc / ds), "secant"
    else:
        candidate, method = _fallback(state, c, s, inverse)
    candidate, method = _inside(state, candidate, method)
    target = min(max(candidate, config.lo), config.hi)
    if target == c and method != "slope_fallback":
        candidate, method = _inside(state, *_fallback(state, c, s, inverse))
        target = min(max(candidate, config.lo), config.hi)
    if math.isnan(candidate):
        return _end(state, LoopStatus.GAVE_UP, "invalid_estimate",
                    "the estimate of the next correction is not a number")
    if target == c and target != candidate and _grew(s_prev, s):
        # stopped at a bound after a step that made |s| grow: the assumed direction is wrong
        # (a wrong-sign f_est; the readings may differ too little for the direction test),
        # so step the other way instead of giving up
        state = replace(state, direction=-state.direction)
        candidate, method = _inside(state, *_fallback(state, c, s, inverse))
        target = min(max(candidate, config.lo), config.hi)
        if math.isnan(candidate):
            return _end(state, LoopStatus.GAVE_UP, "invalid_estimate",
                        "the estimate of the next correction is not a number")
        if method == "slope_fallback" and target != c:
            return _proceed(state, target, "reversed")
    if target == c:
        if target != candidate:
            return _out_of_range(state, config, candidate)
        return _end(state, LoopStatus.GAVE_UP, "stalled",
                    "no step makes progress although the signal shows a change")
    return _proceed(state, target, method if target == candidate else "clamped")


def _grew(s_prev: float, s: float) -> bool:
    """|s| grew over the last move, keeping its sign."""
    return abs(s) > abs(s_prev) and _sign(s) == _sign(s_prev)


def _fallback(state: LoopState, c: float, s: float, inverse: Inverse) -> tuple[float, str]:
    """The f_est step c + f_est⁻¹(s), mirrored when the data contradict f_est's direction."""
    x = _invert(inverse, s)
    step = math.nan if x is None else x * state.direction * state.estimate_direction
    return c + step, "slope_fallback"


def _inside(state: LoopState, candidate: float, method: str) -> tuple[float, str]:
    """Bisection when a bracket is known and the candidate is not strictly inside it."""
    if state.bracket is None:
        return candidate, method
    a, b = state.bracket
    if a < candidate < b:
        return candidate, method
    return 0.5 * (a + b), "bisection"


def abort(state: LoopState, reason: str = "aborted_by_controller") -> LoopState:
    """End a running loop on the controller's request (the pending correction is kept)."""
    if state.status is not LoopStatus.RUNNING:
        raise TransitionError(state.status, "abort")
    return replace(
        state, status=LoopStatus.ABORTED, reason=reason,
        message="the loop was aborted before it was aligned",
    )


def moves_used(state: LoopState) -> int:
    """Moves the controller was told to make (the pending one included)."""
    return len(state.corrections) - 1
