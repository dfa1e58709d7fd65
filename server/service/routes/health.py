"""``GET /api/health``: liveness of the service and its bus."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.service.routes.deps import FleetDep, HistoryDep

router = APIRouter(tags=["health"])


@router.get("/api/health", summary="liveness of the service and its bus")
async def health(fleet: FleetDep, history: HistoryDep) -> dict[str, Any]:
    session = fleet.session
    bus_open = not session.is_closed()
    bus: dict[str, Any] = {"open": bus_open}
    if bus_open:
        info = session.info
        bus |= {
            "zid": str(info.zid()),
            "peers": [str(z) for z in info.peers_zid()],
            "routers": [str(z) for z in info.routers_zid()],
        }
    return {"status": "ok" if bus_open else "degraded", "bus": bus, **fleet.stats(), "history": len(history)}
