"""``WS /api/gliders/{id}/stream`` and ``WS /api/stream``: live telemetry, events, liveliness and changes.

Read-only (browsers cannot put headers on a WebSocket). Every message is one JSON object
``{"kind": "telemetry"|"event"|"alive"|"change"|"tick", "glider": <id or null>, "data": {...}}``; ``data`` of a
telemetry or event message is the bus payload unchanged. A frame carries one message, or a JSON array of the
messages that were already queued when it was sent (bursts: a fleet publishing on the same tick). A ``tick``
every ``ws_tick_s`` carries the server time and this client's drop count, so a panel can tell "no data" from
"disconnected".
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.schema import is_glider_id
from server.service.fleet import FleetView, StreamClient

router = APIRouter(tags=["streams"])

# Messages already queued go out in one frame (a JSON array): a burst of 100 gliders costs one send, not 100.
MAX_BATCH = 256


async def _drain(ws: WebSocket) -> None:
    """Read (and ignore) what the client sends, so that a disconnect is noticed even when no data flows."""
    with contextlib.suppress(WebSocketDisconnect, RuntimeError):
        while True:
            await ws.receive_text()


def _take(client: StreamClient) -> list[str]:
    """Everything already queued, up to ``MAX_BATCH`` messages, without waiting."""
    out: list[str] = []
    while len(out) < MAX_BATCH and not client.queue.empty():
        out.append(client.queue.get_nowait())
    return out


async def _serve(ws: WebSocket, glider: str | None) -> None:
    fleet: FleetView = ws.app.state.fleet
    tick_s: float = ws.app.state.settings.ws_tick_s
    await ws.accept()
    client = fleet.subscribe(glider)
    reader = asyncio.create_task(_drain(ws))
    next_tick = time.monotonic() + tick_s
    try:
        while not reader.done():
            batch = _take(client)
            if not batch:
                try:
                    batch = [await asyncio.wait_for(client.queue.get(), max(0.0, next_tick - time.monotonic()))]
                except TimeoutError:
                    pass
                batch += _take(client)
            if time.monotonic() >= next_tick:  # the heartbeat, whether data flows or not
                next_tick = time.monotonic() + tick_s
                tick = {"server_time": time.time(), "dropped": client.dropped, "sent": client.sent}
                batch.append(json.dumps({"kind": "tick", "glider": glider, "data": tick}))
            if batch:
                await ws.send_text(batch[0] if len(batch) == 1 else "[" + ",".join(batch) + "]")
                client.sent += len(batch)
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
