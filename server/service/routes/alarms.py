"""``GET /api/alarms`` and ``POST /api/gliders/{id}/alarms/{alarm}/ack``: the alarms in force, acknowledged.

Thresholds are changed by ``PUT /api/gliders/{id}/alarms`` (a command to the vehicle, in ``commands.py``).
"""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request

from server.schema import AlarmId
from server.service.routes.deps import AlarmsDep, Authorized, client_label
from server.service.routes.gliders import KnownGlider

router = APIRouter(tags=["alarms"])


@router.get("/api/alarms", summary="the alarms in force, most severe first (of one glider with ?glider=)")
def list_alarms(board: AlarmsDep, glider: str | None = Query(None, max_length=32)) -> list[dict[str, Any]]:
    return board.active(glider)


@router.post("/api/gliders/{glider}/alarms/{alarm}/ack", dependencies=[Authorized],
             responses={401: {"description": "missing or wrong bearer token"},
                        404: {"description": "unknown glider, or the alarm is not in force"}},
             summary="acknowledge an alarm in force (it stays until its cause ends)")
def acknowledge(glider: KnownGlider, alarm: AlarmId, request: Request, board: AlarmsDep) -> dict[str, Any]:
    try:
        return board.acknowledge(glider, alarm, client_label(request))
    except KeyError:
        raise HTTPException(404, f"alarm {alarm!r} is not in force on {glider!r}") from None
