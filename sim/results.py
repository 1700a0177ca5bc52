"""What the experiments share about their results: statistics over seeds, success rates
(running, rolling, over a window, the recovery after an event) and JSON without NaN.
Imported by :mod:`sim.experiment`, :mod:`sim.drift_experiment`, :mod:`sim.zoo_experiment` and
:mod:`sim.figures`; it imports none of them (pure functions of numbers)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["ROLL", "WINDOW", "clean", "executions_until_recovery", "json_default", "rolling_rate",
           "running_rates", "seed_stat", "window_rate"]

WINDOW = 20  # executions a rate after an event is taken over
ROLL = 10    # the rolling window of a recovery


def seed_stat(values: list[float | None], n: int) -> dict[str, Any]:
    """Median, min, max, mean over seeds; None (never) counts as n + 1 for the order
    statistics; NaN (not defined for that seed) is left out (all NaN: NaN)."""
    never = sum(v is None for v in values)
    arr = np.array([n + 1 if v is None else v for v in values], dtype=float)
    arr = arr[np.isfinite(arr)]
    if not len(arr):
        return {"median": math.nan, "min": math.nan, "max": math.nan, "mean": math.nan,
                "never": never, "values": list(values)}
    return {"median": float(np.median(arr)), "min": float(arr.min()), "max": float(arr.max()),
            "mean": float(arr.mean()), "never": never, "values": list(values)}


def window_rate(success: np.ndarray | list[bool], start: int | None, length: int = WINDOW
                ) -> float:
    """Mean of ``success[start:start + length]`` (fewer at the end); NaN if empty."""
    if start is None:
        return math.nan
    s = np.asarray(success, dtype=float)[start:start + length]
    return float(s.mean()) if len(s) else math.nan


def executions_until_recovery(success: np.ndarray | list[bool], start: int | None,
                              threshold: float, window: int = ROLL) -> int | None:
    """The smallest ``k >= 0`` such that the ``window`` executions ``start + k`` …
    ``start + k + window - 1`` succeed at a rate of at least ``threshold``: the executions lost
    after the drift began before the rate is back (0: it never dropped). None if no complete
    window after ``start`` reaches it."""
    if start is None:
        return None
    s = np.asarray(success, dtype=float)
    for k in range(0, max(0, len(s) - start - window + 1)):
        if s[start + k:start + k + window].mean() >= threshold - 1e-12:
            return k
    return None


def running_rates(success: np.ndarray, window: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Running overall rate and rate over the last ``window`` (fewer at the start)."""
    s = np.asarray(success, dtype=float)
    k = np.arange(1, len(s) + 1)
    c = np.cumsum(s)
    overall = c / k
    lagged = np.concatenate([np.zeros(window), c])[: len(s)]
    last = (c - lagged) / np.minimum(k, window)
    return overall, last


def rolling_rate(success: np.ndarray | list[bool], window: int = ROLL) -> np.ndarray:
    """The trailing rate over the last ``window`` executions (fewer at the start)."""
    s = np.asarray(success, dtype=float)
    c = np.concatenate([[0.0], np.cumsum(s)])
    k = np.arange(1, len(s) + 1)
    lo = np.maximum(k - window, 0)
    return (c[k] - c[lo]) / (k - lo)


def clean(o: Any) -> Any:
    """JSON has no NaN or infinity: they become null."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [clean(v) for v in o]
    if isinstance(o, np.generic):
        return clean(o.item())
    return o


def json_default(o: Any) -> Any:
    """``json.dumps``' fallback: numpy scalars as Python numbers, non-finite floats as null."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    raise TypeError(f"not JSON serialisable: {type(o)}")
