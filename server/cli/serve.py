"""``glider serve``: the operator service alone (REST, WebSocket, the panel), joining an existing bus."""
from __future__ import annotations

import argparse
import asyncio
import signal
from typing import Any

HELP = "run the operator service (REST, WebSocket, control panel) on an existing Zenoh bus"


def add_service_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``glider serve`` and ``glider up``; unset ones fall back to GLIDER_* env vars."""
    parser.add_argument("--host", default=None, help="bind address (default 127.0.0.1, env GLIDER_HOST)")
    parser.add_argument("--port", type=int, default=None, help="HTTP port (default 8000, env GLIDER_PORT)")
    parser.add_argument("--token", default=None,
                        help="bearer token for writes (env GLIDER_TOKEN; generated and printed when unset)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from server.bus import add_zenoh_arguments

    add_service_arguments(parser)
    add_zenoh_arguments(parser)


def settings_from_args(args: argparse.Namespace) -> Any:
    """``Settings`` from the environment, overridden by the options given, with a token (generated if need be)."""
    from server.service.settings import Settings

    overrides = {k: getattr(args, k) for k in ("host", "port", "token") if getattr(args, k, None) is not None}
    return Settings(**overrides).with_token()


def serve_app(app: Any, settings: Any) -> int:
    """Run uvicorn in this (the main) thread until Ctrl-C/SIGTERM; print the dashboard link once it listens."""
    import uvicorn

    server = uvicorn.Server(uvicorn.Config(app, host=settings.host, port=settings.port, log_level="info",
                                           lifespan="on"))

    async def announce() -> None:
        while not server.started:
            if server.should_exit:
                return
            await asyncio.sleep(0.05)
        port = server.servers[0].sockets[0].getsockname()[1] if server.servers else settings.port
        print(f"glider service on http://{settings.host}:{port}  (OpenAPI: /docs)", flush=True)
        print(f"dashboard: {settings.dashboard_url(port)}", flush=True)

    async def main() -> None:
        task = asyncio.create_task(announce())
        try:
            await server.serve()
        finally:
            task.cancel()

    # uvicorn shuts down gracefully on SIGINT/SIGTERM, then re-raises the signal to the handler that was there
    # before it. Absorbing that second delivery lets the caller's cleanup run (vehicles end their dives, the
    # Zenoh session closes) and the process exit 0.
    previous = signal.signal(signal.SIGTERM, lambda *_: None)
    try:
        asyncio.run(main())
    except KeyboardInterrupt:  # Ctrl-C, re-raised after the graceful shutdown
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0


def run(args: argparse.Namespace) -> int:
    from server.bus import open_session, zenoh_options_from_args
    from server.service.app import create_app

    settings = settings_from_args(args)
    try:
        zopts = zenoh_options_from_args(args)
    except ValueError as exc:
        print(f"glider serve: {exc}")
        return 2
    with open_session(zopts) as session:
        return serve_app(create_app(settings, session), settings)
