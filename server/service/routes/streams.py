"""``WS /api/gliders/{id}/stream`` and ``WS /api/stream``: live telemetry, events, liveliness and changes.

Read-only (browsers cannot put headers on a WebSocket). Every message is one JSON object
``{"kind": "telemetry"|"event"|"alive"|"change"|"tick", "glider": <id or null>, "data": {...}}``; ``data`` of a
telemetry or event message is the bus payload unchanged. A frame carries one message, or a JSON array of the
messages that were already queued when it was sent (bursts: a fleet publishing on the same tick). A ``tick``
every ``ws_tick_s`` carries the server time and this client's drop count, so a panel can tell "no data" from
"disconnected".

What a client may send: nothing but short text (ignored). The server caps a client message at
``MAX_CLIENT_MESSAGE_BYTES`` and offers no compression (``server.service.app.UVICORN_OPTIONS``: uvicorn's
defaults, 16 MiB and permessage-deflate, let 40 clients take hundreds of MB); past the cap the stream closes
with 1009. A binary message closes it with 1003, invalid UTF-8 with 1007 (uvicorn's own close), each with a
rate-limited warning instead of a traceback per connection. A browser page of a foreign ``Origin`` never gets
here (``server.service.guards``).
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.bus import RateLimitedLog
from server.schema import is_glider_id
from server.service.fleet import FleetView, StreamClient

log = logging.getLogger(__name__)
_misbehaving = RateLimitedLog(log)
router = APIRouter(tags=["streams"])

# Messages already queued go out in one frame (a JSON array): a burst of 100 gliders costs one send, not 100.
MAX_BATCH = 256
MAX_CLIENT_MESSAGE_BYTES = 4096  # the streams are read-only: a client has nothing long to say


async def _drain(ws: WebSocket) -> None:
    """Read (and ignore) what the client sends, so that a disconnect is noticed even when no data flows; close
    with a proper code on a binary or an oversized message."""
    with contextlib.suppress(WebSocketDisconnect, RuntimeError):
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            if message.get("bytes") is not None:
                code, reason = 1003, "binary messages are not accepted"
            elif len(message.get("text") or "") > MAX_CLIENT_MESSAGE_BYTES:
                code, reason = 1009, "message too big"
            else:
                continue
            peer = f"{ws.client.host}:{ws.client.port}" if ws.client else "?"
            _misbehaving.warning(reason, "closed a stream from %s: %s (%d)", peer, reason, code)
            await ws.close(code, reason)
            return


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
