"""What goes over the wire: readings, numbers and tuples as JSON, query parameters, and
the Retry-After header."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from collections.abc import Mapping as _MappingABC
from datetime import UTC, datetime
from email.utils import parsedate_to_datetime
from typing import Any, Literal

from changecal.sdk.errors import FieldError, ValidationError

Readings = _MappingABC[str, Any]   # channel -> one number, or a list of readings
Guidance = Literal["search", "manual"]


def _readings(readings: Readings) -> dict[str, Any]:
    """Channel -> a number, or a list of numbers (any sequence or numpy array: several
    readings of the channel, combined by the service)."""
    if not isinstance(readings, _MappingABC):
        raise ValidationError("readings must be a mapping of channel name to number",
                              errors=[FieldError("readings", "must be a dict")])
    return {str(k): _reading(v) for k, v in readings.items()}


def _reading(value: Any) -> Any:
    if isinstance(value, str | bytes | _MappingABC):
        return value
    if hasattr(value, "tolist") and not isinstance(value, numbers.Real):   # numpy arrays
        value = value.tolist()
    if isinstance(value, Iterable):
        return [_num(v) for v in value]
    return _num(value)


def _num(value: Any) -> Any:
    """A plain float for any real number (numpy scalars included); anything else is sent as
    it is, so that the service names the offending field in its 422."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return float(value)
    return value


def non_finite(body: Any, path: str = "") -> tuple[str, float] | None:
    """The first number in a JSON body that JSON cannot carry (NaN, ±infinity), with its
    field as the service would name it (``readings.us1[2]``, ``position``); None if none."""
    if isinstance(body, float):
        return None if math.isfinite(body) else (path or "body", body)
    if isinstance(body, _MappingABC):
        for k, v in body.items():
            found = non_finite(v, f"{path}.{k}" if path else str(k))
            if found is not None:
                return found
    elif isinstance(body, list | tuple):
        for i, v in enumerate(body):
            found = non_finite(v, f"{path}[{i}]")
            if found is not None:
                return found
    return None


def _param(value: Any) -> Any:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, datetime):
        if value.tzinfo is None:
            value = value.replace(tzinfo=UTC)
        return value.isoformat()
    return value


def _retry_after(value: str | None) -> float | None:
    """Seconds from a Retry-After header (delta-seconds or an HTTP date)."""
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return max(0.0, (when - datetime.now(UTC)).total_seconds())


def _tuple_body(x: float, s: float | None, readings: Readings | None, note: str) -> dict:
    body: dict[str, Any] = {"x": _num(x), "note": note}
    if s is not None:
        body["s"] = _num(s)
    if readings is not None:
        body["readings"] = _readings(readings)
    return body


def _tuple_item(item: Any) -> dict[str, Any]:
    if isinstance(item, _MappingABC):
        return dict(item)
    x, s = item
    return {"x": _num(x), "s": _num(s)}
