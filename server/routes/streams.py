"""``WS /api/gliders/{id}/stream`` and ``WS /api/stream``: live telemetry, events, liveliness and changes.

Read-only (browsers cannot put headers on a WebSocket). Every message is one JSON object
``{"kind": "telemetry"|"event"|"alive"|"change"|"tick", "glider": <id or null>, "data": {...}}``; ``data`` of a
telemetry or event message is the bus payload unchanged. A ``tick`` every ``ws_tick_s`` carries the server time
and this client's drop count, so a panel can tell "no data" from "disconnected".
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.fleet import FleetView
from server.schema import is_glider_id

router = APIRouter(tags=["streams"])


async def _drain(ws: WebSocket) -> None:
    """Read (and ignore) what the client sends, so that a disconnect is noticed even when no data flows."""
    with contextlib.suppress(WebSocketDisconnect, RuntimeError):
        while True:
            await ws.receive_text()


async def _serve(ws: WebSocket, glider: str | None) -> None:
    fleet: FleetView = ws.app.state.fleet
    tick_s: float = ws.app.state.settings.ws_tick_s
    await ws.accept()
    client = fleet.subscribe(glider)
    reader = asyncio.create_task(_drain(ws))
    next_tick = time.monotonic() + tick_s
    try:
        while not reader.done():
            try:
                text = await asyncio.wait_for(client.queue.get(), max(0.0, next_tick - time.monotonic()))
            except TimeoutError:
                text = None
            if text is None or time.monotonic() >= next_tick:  # the heartbeat, whether data flows or not
                next_tick = time.monotonic() + tick_s
                tick = {"server_time": time.time(), "dropped": client.dropped, "sent": client.sent}
                await ws.send_text(json.dumps({"kind": "tick", "glider": glider, "data": tick}))
            if text is not None:
                await ws.send_text(text)
                client.sent += 1
    except (WebSocketDisconnect, RuntimeError):
        pass  # the browser went away mid-send
    finally:
        fleet.unsubscribe(client)
        reader.cancel()


@router.websocket("/api/stream")
async def stream_all(websocket: WebSocket) -> None:
    await _serve(websocket, None)


@router.websocket("/api/gliders/{glider}/stream")
async def stream_one(websocket: WebSocket, glider: str) -> None:
    if not is_glider_id(glider):  # refused at the handshake (HTTP 403)
        await websocket.close(code=1008, reason="invalid glider id")
        return
    await _serve(websocket, glider)
