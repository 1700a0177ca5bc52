"""Cells and their sensors: reference readings, the tracked offsets, an operator's reset."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query
from pydantic import AfterValidator

from changecal.api.deps import Controller, IdemKey, Operator, ServiceDep, Viewer
from changecal.api.routes import ERRORS, ReasonBody, SensorResetBody
from changecal.schemas import (
    CELL_PATTERN,
    CHANNEL_PATTERN,
    ReferenceReadingsIn,
    ReferenceReadingsPublic,
    SensorPublic,
    clean_cell,
)

router = APIRouter(prefix="/cells", tags=["sensors"], responses=ERRORS)
Cell = Annotated[str, Path(min_length=1, max_length=200, pattern=CELL_PATTERN,
                           description="The cell's name (a mapping's `cell`)."),
                 AfterValidator(clean_cell)]   # as a mapping's cell is stored
ChannelName = Annotated[str, Path(pattern=CHANNEL_PATTERN,
                                  description="The channel, as the signals name it.")]


@router.post("/{cell}/reference-readings", name="post_reference_readings")
def post_reference_readings(body: ReferenceReadingsIn, svc: ServiceDep, who: Controller,
                            idem: IdemKey, cell: Cell) -> ReferenceReadingsPublic:
    """Raw readings of the cell's sensors taken while the part stood at a known pose (a
    reference moment): each channel's tracked offset is updated, and the offset applied to
    every mapping of the cell that reads it follows it (by at most `max_step` per update; a
    larger change waits for an operator on those mappings' drift episodes)."""
    return svc.reference_readings(cell, body, actor=who.actor, idem=idem)


@router.get("/{cell}/sensors", name="list_sensors")
def list_sensors(svc: ServiceDep, _who: Viewer, cell: Cell,
                 history: Annotated[int, Query(ge=0, le=10_000, description="Updates listed "
                                               "per sensor, newest first.")] = 50
                 ) -> list[SensorPublic]:
    """The cell's tracked sensors: the applied offset, the tracker's estimate and its
    uncertainty, and their history. 404 for a cell with no mapping and no sensor."""
    return svc.list_sensors(cell, history=history)


@router.post("/{cell}/sensors/{channel}/reset", name="reset_sensor")
def reset_sensor(body: SensorResetBody, svc: ServiceDep, who: Operator, idem: IdemKey,
                 cell: Cell, channel: ChannelName) -> SensorPublic:
    """Set the sensor's offset (0: its baseline again) for every mapping of the cell; the
    tracker starts afresh there. Undo with `POST .../reset/undo`."""
    return svc.reset_sensor(cell, channel, body, actor=who.actor, idem=idem)


@router.post("/{cell}/sensors/{channel}/reset/undo", name="undo_sensor_reset")
def undo_sensor_reset(body: ReasonBody, svc: ServiceDep, who: Operator, idem: IdemKey,
                      cell: Cell, channel: ChannelName) -> SensorPublic:
    """Put the sensor back as it stood before its newest reset not undone yet. 409 if none."""
    return svc.undo_sensor_reset(cell, channel, body, actor=who.actor, idem=idem)
