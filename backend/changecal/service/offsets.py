"""A cell's sensor offsets as the other domains see them: what is taken out of a mapping's
readings (``Applied``), how a signal converts between references recorded at other offsets,
and the pieces of offset tracking the sensors' operations and their effects share (the
mappings that read a channel, the bound of one update, the filter of a channel, the history
row of an update). Reads only; the writes are in ``sensors`` and ``sensor_effects``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy.orm import Session

from changecal import models as m
from changecal import repository as repo
from changecal.method import offset as mo
from changecal.service.common import expression

#: The random walk of an offset's level: about one σ of a reading per this many seconds
#: (``q = σ² / DRIFT_SECONDS`` per second); a warm-up is the rate's, a knock a step's.
DRIFT_SECONDS = 120.0
#: The offset's rate (a warm-up): typically up to one σ of a reading per this many seconds,
#: lasting about RATE_TIME seconds (0: no rate, the level alone).
RATE_SECONDS = 60.0
RATE_TIME = 600.0


@dataclass(frozen=True)
class Applied:
    """The sensor offsets subtracted from one mapping's readings: per channel (the applied
    offset now minus the one when ``reference_id`` was recorded) and their effect on the
    signal, ``offset_s = Σ c · offset``."""

    reference_id: int | None
    offsets: dict[str, float]
    offset_s: float

    def public(self) -> dict[str, Any]:
        return {"reference_id": self.reference_id, "offsets": dict(self.offsets),
                "offset_s": self.offset_s}

    def to_json(self) -> dict[str, Any]:
        return {"offsets": dict(self.offsets), "offset_s": self.offset_s}

    @classmethod
    def from_json(cls, data: dict[str, Any] | None, reference_id: int | None) -> Applied:
        data = data or {}
        return cls(reference_id, {k: float(v) for k, v in (data.get("offsets") or {}).items()},
                   float(data.get("offset_s", 0.0)))


NONE = Applied(None, {}, 0.0)


def terms(mapping: m.Mapping) -> dict[str, float]:
    """The channels of the mapping's signal and their coefficients (none that is 0)."""
    return {ch: float(c) for ch, c in expression(mapping.signal).terms}


def reference_shift(mapping: m.Mapping, old: dict[str, Any] | None,
                    new: dict[str, Any] | None) -> float:
    """What converting a signal from a reference recorded at the sensor offsets ``old`` to one
    recorded at ``new`` adds: ``Σ c · (offset at new − offset at old)``."""
    a, b = old or {}, new or {}
    return sum(c * (float(b.get(ch, 0.0)) - float(a.get(ch, 0.0)))
               for ch, c in terms(mapping).items())


def _channel_band(mapping: m.Mapping, coefficient: float) -> float:
    """The mapping's noise band per unit of one channel of its signal."""
    return mapping.noise_band / abs(coefficient)


def min_band(readers: list[tuple[m.Mapping, float]]) -> float | None:
    """The smallest noise band per unit of the channel among the mappings that read it (None:
    no mapping reads it)."""
    return min((_channel_band(mm, c) for mm, c in readers), default=None)


def proposes(episode: m.DriftEpisode | None, sensor: m.Sensor) -> bool:
    """Whether ``episode`` waits for an operator on a proposal of this sensor's offset."""
    prop = episode.proposal if episode is not None else None
    return (prop is not None and prop.get("source") == "sensor"
            and prop.get("cell") == sensor.cell and prop.get("channel") == sensor.channel)


def applied_offsets(session: Session, mapping: m.Mapping,
                    sensors: dict[str, float] | None = None) -> Applied:
    """The offsets to subtract from ``mapping``'s readings now, relative to its current
    reference (none yet: nothing is subtracted). On every estimate: the reference is
    read only when a channel of the signal is tracked. ``sensors``: the cell's applied
    offsets when the caller read them with the mapping (``repo.mapping_with_offsets``)."""
    if mapping.reference_id is None:
        return NONE
    coeff = terms(mapping)
    if sensors is None:
        sensors = repo.sensor_offsets(session, cell=mapping.cell)
    current = {ch: v for ch, v in sensors.items() if ch in coeff}
    if not current:
        return Applied(mapping.reference_id, {}, 0.0)
    ref = repo.get_reference(session, reference_id=mapping.reference_id)
    if ref is None:
        return NONE
    base = ref.offsets or {}
    out = {ch: current[ch] - float(base.get(ch, 0.0)) for ch in coeff if ch in current}
    return Applied(ref.id, out, float(sum(coeff[ch] * v for ch, v in out.items())))


def tracks(session: Session, mapping: m.Mapping) -> bool:
    """Whether a channel of ``mapping``'s signal is a tracked sensor of its cell (its
    offset is measured from reference moments)."""
    return not terms(mapping).keys().isdisjoint(repo.sensor_offsets(session, cell=mapping.cell))


def snapshot(session: Session, cell: str) -> dict[str, float]:
    """The applied offsets of the cell's sensors now (stored with a new reference)."""
    return repo.sensor_offsets(session, cell=cell)


def channel_readers(session: Session, cell: str, channel: str) -> list[tuple[m.Mapping, float]]:
    """The cell's mappings that read ``channel``, with its coefficient in each."""
    out = []
    for mapping in repo.mappings_in_cell(session, cell=cell):
        c = terms(mapping).get(channel)
        if c:
            out.append((mapping, c))
    return out


def step_cap(readers: list[tuple[m.Mapping, float]], max_bands: float) -> float | None:
    """The most the applied offset changes in one update (None: no mapping reads it):
    ``max_bands`` (``drift_auto_max_bands``) noise bands per unit of the channel, the smallest
    among the mappings that read it."""
    band = min_band(readers)
    return None if band is None else max_bands * band


def filter_config(sigma: float, readers: list[tuple[m.Mapping, float]]) -> mo.OffsetConfig:
    """The filter for a channel whose readings have noise ``sigma``: the offset's level
    wanders by about one σ in two minutes, its rate (a warm-up) is up to about one σ a
    minute for about ten minutes; it starts known to within the smallest noise band per
    unit of the channel among the mappings that read it (3 σ without any)."""
    var = max(sigma, 1e-9) ** 2
    band = min_band(readers)
    if band is None:
        band = 3.0 * sigma
    return mo.OffsetConfig(process_var=var / DRIFT_SECONDS, per="second",
                           initial_var=max(var, band ** 2),
                           rate_sigma=(math.sqrt(var) / RATE_SECONDS if RATE_SECONDS else 0.0),
                           rate_time=RATE_TIME)


def reading_scale(sensor: m.Sensor | None, readers: list[tuple[m.Mapping, float]],
                  measured: float | None) -> float:
    """σ of one reading of the channel: measured before, measured now, else a third of the
    smallest noise band per unit of it among the mappings that read it, else 1."""
    if sensor is not None and sensor.noise_sigma:
        return sensor.noise_sigma
    if measured:
        return measured
    band = min_band(readers)
    return band / 3.0 if band is not None else 1.0


def update_row(sensor: m.Sensor, *, kind: str, at: datetime, actor: str, before: float,
               capped: bool = False, note: str = "", res: mo.StepResult | None = None,
               reading: float | None = None, used: int = 0, mapping_id: int | None = None,
               state_before: dict[str, Any] | None = None) -> m.SensorUpdate:
    """The history row of one update of ``sensor`` (as it stands after the update)."""
    tracker = mo.OffsetTracker.from_dict(sensor.tracker)
    return m.SensorUpdate(
        sensor_id=sensor.id, at=at, kind=kind, mapping_id=mapping_id, reading=reading,
        readings_used=used, observation=None if res is None else res.y,
        variance=None if res is None else res.r, z=None if res is None else res.z,
        weight=None if res is None else res.weight,
        outlier=bool(res is not None and res.outlier),
        step=bool(res is not None and res.step), estimate=tracker.offset,
        estimate_sigma=tracker.sigma, applied_before=before, applied=sensor.offset,
        capped=capped, state_before=state_before, note=note, actor=actor)
