"""``GET /api/gliders`` and ``GET /api/gliders/{id}``: the fleet and one glider's latest state."""
from __future__ import annotations

import time
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request

from server.service.fleet import FleetView, GliderState
from server.service.routes.deps import AlarmsDep, FleetDep

router = APIRouter(tags=["gliders"])


def known_glider(fleet: FleetView, glider: str) -> GliderState:
    """The glider's state, or 404 if the bus has never shown it (no telemetry, no liveliness)."""
    st = fleet.get(glider)
    if st is None:
        raise HTTPException(404, f"unknown glider {glider!r}")
    return st


async def _known(glider: str, fleet: FleetDep) -> str:   # a coroutine: no thread-pool hop (routes/deps.py)
    known_glider(fleet, glider)
    return glider


# A path ``{glider}`` the bus has shown; 404 before anything else (a malformed id can never reach a key).
KnownGlider = Annotated[str, Depends(_known)]

REPLAY_REFUSAL = "is a replay of a recorded dive: a replay takes no commands"


def _commandable(glider: str, fleet: FleetDep) -> str:
    known_glider(fleet, glider)
    if fleet.is_replay(glider):  # nothing goes on the bus: the replay would only refuse it
        raise HTTPException(409, {"error": f"glider {glider!r} {REPLAY_REFUSAL}", "cmd_id": None})
    return glider


# A known glider that takes commands: 404 if unknown, 409 if it is a replay (source "replay").
CommandableGlider = Annotated[str, Depends(_commandable)]


@router.get("/api/gliders", summary="the fleet: one row per glider seen on the bus, with its alarms in force")
def list_gliders(request: Request, fleet: FleetDep, board: AlarmsDep) -> list[dict[str, Any]]:
    rows = fleet.summaries()
    helm = request.app.state.helm
    for row in rows:
        row["alarms"] = board.active(row["glider"])
        row["helm"] = helm.holder(row["glider"])
    return rows


@router.get("/api/gliders/{glider}", summary="one glider's latest telemetry, its configuration and recent events",
            responses={404: {"description": "unknown glider"}})
async def get_glider(glider: str, request: Request, fleet: FleetDep) -> dict[str, Any]:
    st = known_glider(fleet, glider)
    config = await fleet.fetch_config(glider)
    return {
        **st.summary(time.monotonic(), fleet.stale_after_s),
        "helm": request.app.state.helm.state(glider),
        "telemetry": st.telemetry.model_dump() if st.telemetry else None,
        "config": config.model_dump() if config else None,
        "events": list(st.events),
        "notices": list(st.notices),
    }
