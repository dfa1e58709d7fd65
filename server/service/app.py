"""The operator service: FastAPI app factory (REST, WebSocket, the control panel, OpenAPI at ``/docs``).

``create_app(settings, session)`` builds the app on a Zenoh session owned by the caller (``glider serve`` or
``glider up``, or a test fixture). The lifespan starts a ``FleetView`` on the serving loop and closes it at
shutdown; the session itself stays the caller's. Dive routes (``/api/dives*``) come with the recorder and are
added as their own routers; the replay routes are built in (``app.state.replays``, made and closed by the
lifespan, plays the dives of ``settings.data`` on the session).
"""
from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import asynccontextmanager
from html import escape
from typing import Any

import zenoh
from fastapi import APIRouter, FastAPI, HTTPException, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from server.bus import RateLimitedLog
from server.ingest import BusIngest
from server.records.replay_bus import ReplaySet
from server.schema import AlarmEvent
from server.service.alarms import AlarmBoard
from server.service.auth import Users
from server.service.fleet import FleetView
from server.service.guards import HostCheck
from server.service.helm import Helm
from server.service.history import ChangeHistory, ChangeRecord
from server.service.routes import (
    alarms,
    commands,
    dives,
    docs,
    gliders,
    health,
    helm,
    history,
    preview,
    replays,
    streams,
)
from server.service.settings import Settings

log = logging.getLogger(__name__)

VERSION = "0.1.0"

# uvicorn options the service needs wherever it is served (``glider serve``/``up`` and the tests): streams take
# only short client messages and no compression (uvicorn's defaults: 16 MiB, permessage-deflate).
UVICORN_OPTIONS: dict[str, Any] = {"ws_max_size": streams.MAX_CLIENT_MESSAGE_BYTES,
                                   "ws_per_message_deflate": False}


class _QuietUtf8(logging.Filter):
    """uvicorn logs a traceback for each client that sends invalid UTF-8 (then closes with 1007): one
    rate-limited warning instead."""

    def __init__(self) -> None:
        super().__init__()
        self._warn = RateLimitedLog(logging.getLogger("server.service.routes.streams"))

    def filter(self, record: logging.LogRecord) -> bool:
        if record.getMessage().startswith("Invalid UTF-8 sequence received from client"):
            self._warn.warning("utf-8", "closed a stream (1007): the client sent invalid UTF-8")
            return False
        return True


_QUIET_UTF8 = _QuietUtf8()


def create_app(
    settings: Settings,
    session: zenoh.Session,
    change_history: ChangeHistory | None = None,
    routers: Sequence[APIRouter] = (),
    alarm_listeners: Sequence[Callable[[AlarmEvent], None]] = (),
    ingest: BusIngest | None = None,
) -> FastAPI:
    """Build the service.

    Parameters
    ----------
    settings
        Must carry a token (``Settings.with_token()`` makes one) or an auth file of users
        (:mod:`server.service.auth`): the service refuses to run writable without.
    session
        An open Zenoh session on the fleet's bus; the caller closes it after the app has shut down.
    change_history
        The history to append to (a fresh one by default); pass one to share it with the recorder.
    routers
        More routers, included after the built-in ones and before the panel (e.g. the recorder's
        ``/api/dives*``); their handlers find the fleet view and the history on ``request.app.state``.
    alarm_listeners
        Called (on the loop thread) with each alarm the service itself raises or clears (stale, lost), e.g. the
        recorder's ``note_alarm``, which keeps them in the dive's events.
    ingest
        A running bus ingest to read telemetry and events from, shared with the recorder (each payload parsed
        once); by default the fleet view runs its own.
    """
    users = _users(settings)
    hist = change_history if change_history is not None else ChangeHistory()
    logging.getLogger("uvicorn.error").addFilter(_QUIET_UTF8)  # once: addFilter ignores a filter already there

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        loop = asyncio.get_running_loop()
        fleet = FleetView(session, loop, ack_timeout_s=settings.ack_timeout_s,
                          config_timeout_s=settings.config_timeout_s, stale_after_s=settings.stale_after_s,
                          queue_size=settings.ws_queue, max_gliders=settings.max_gliders,
                          prune_after_s=settings.prune_after_s, ingest=ingest)

        def on_change(record: ChangeRecord) -> None:  # may run on any thread: hand over to the loop
            loop.call_soon_threadsafe(fleet.publish_local, "change", record.glider, record.model_dump_json())

        fleet.start()
        board = AlarmBoard(fleet, alarm_listeners)
        board.start()
        hist.add_listener(on_change)
        app.state.fleet = fleet
        app.state.alarms = board
        app.state.helm.publish = lambda glider, data: fleet.publish_local("helm", glider, data)
        app.state.replays = ReplaySet(session, settings.data)  # dives of the data folder played back (routes)
        try:
            yield
        finally:
            await asyncio.to_thread(app.state.replays.close)
            hist.remove_listener(on_change)
            await board.close()
            fleet.close()

    app = FastAPI(
        title="Glider steering service",
        version=VERSION,
        description="Live telemetry and operator commands for autonomous underwater gliders. "
        "Reads are open; writes need `Authorization: Bearer <token>` of a user whose role allows them.",
        lifespan=lifespan,
        docs_url=None,  # served by server.service.routes.docs with local assets
        responses={400: {"description": "the Host header is not one of the service's names (allowed_hosts)"}},
    )
    app.state.settings = settings
    app.state.history = hist
    app.state.users = users
    app.state.helm = Helm(settings.helm_timeout_s)
    app.add_exception_handler(RequestValidationError, _validation_error)  # type: ignore[arg-type]
    for module in (health, gliders, commands, alarms, helm, history, streams, preview):
        app.include_router(module.router)
    app.include_router(helm.writes)
    app.include_router(replays.reads)
    app.include_router(replays.writes)
    for router in routers:
        app.include_router(router)
    app.include_router(dives.fallback_router)  # /api/rerun when no recorder router answered it first
    app.include_router(docs.swagger_router(app, settings.web_dir))
    app.add_middleware(BodyLimit)
    if settings.cors_origins:  # e.g. the Rerun web viewer's origin, to fetch recordings served here
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["GET"])
    app.add_middleware(HostCheck, names=settings.hosts())  # outermost: a foreign Host gets nothing else
    _mount_panel(app, settings)
    return app


MAX_BODY_BYTES = 16 * 1024  # every REST body of the contract is well under 1 KiB


class BodyLimit:
    """ASGI middleware: 413 for an HTTP request body over ``max_bytes`` (declared or streamed).

    FastAPI reads a JSON body before it runs the token dependency, so without this an unauthenticated client
    could make the service buffer and parse an arbitrarily large body.
    """

    def __init__(self, app: Any, max_bytes: int = MAX_BODY_BYTES) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > self.max_bytes):
            refusal = JSONResponse({"detail": f"body over {self.max_bytes} bytes"}, status_code=413)
            await refusal(scope, receive, send)
            return
        seen = 0

        async def limited() -> Any:
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.max_bytes:
                raise HTTPException(413, f"body over {self.max_bytes} bytes")
            return message

        await self.app(scope, limited, send)


def _json_safe(value: Any) -> Any:
    """``value`` if it is strict JSON, else its repr (a NaN or an exception in an error must not become a 500)."""
    try:
        encoded = jsonable_encoder(value)
        json.dumps(encoded, allow_nan=False)
        return encoded
    except (TypeError, ValueError):
        return repr(value)


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    """FastAPI's 422 (``detail`` lists ``loc`` naming the field), made safe for non-finite inputs like NaN."""
    detail = [{k: list(v) if k == "loc" else _json_safe(v) for k, v in err.items() if k != "url"}
              for err in exc.errors()]
    return JSONResponse(status_code=422, content={"detail": detail})


NPM_MISSING = ("The control panel's libraries are not installed: run `npm ci` in {web_dir} "
               "(they come from the npm registry, web/package.json and its lockfile). The API works without them.")


def _mount_panel(app: FastAPI, settings: Settings) -> None:
    """The panel at ``/`` and uPlot (installed from npm into web/node_modules) at ``/vendor/uplot``.

    Without ``npm ci`` the panel's page and its library answer 503 with what to do (the panel's modules import
    uPlot, so it cannot run without it), and a warning says so at start.
    """
    uplot_dir = settings.web_dir / "node_modules" / "uplot" / "dist"
    if not uplot_dir.is_dir():
        log.warning("%s", NPM_MISSING.format(web_dir=settings.web_dir))
        page = escape(NPM_MISSING.format(web_dir="web/"))  # the page does not tell the server's paths

        @app.get("/", include_in_schema=False)
        @app.get("/index.html", include_in_schema=False)
        @app.get("/vendor/uplot/{path:path}", include_in_schema=False)
        def npm_missing() -> HTMLResponse:
            return HTMLResponse("<!doctype html><title>Glider steering service</title><h1>Panel unavailable</h1>"
                                f"<p>{page}</p><p>API: <a href=\"/docs\">/docs</a></p>", status_code=503)
    else:
        app.mount("/vendor/uplot", StaticFiles(directory=uplot_dir), name="uplot")
    app.frontend("/", directory=settings.web_dir, fallback="auto", check_dir=False)


def _users(settings: Settings) -> Users:
    """The users of the auth file, or the one-operator shortcut of the single token."""
    if settings.auth_file is not None:
        return Users.from_file(settings.auth_file)
    if settings.token is None or not settings.token.get_secret_value():
        raise ValueError("the operator service needs a token or an auth file: set GLIDER_TOKEN, use "
                         "Settings.with_token(), or --auth FILE")
    return Users.single(settings.token.get_secret_value())
