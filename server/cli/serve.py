"""``glider serve``: the operator service alone (REST, WebSocket, the panel), joining an existing bus."""
from __future__ import annotations

import argparse
import asyncio
import logging
import signal
from typing import Any

HELP = "run the operator service (REST, WebSocket, control panel) on an existing Zenoh bus"


def add_service_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``glider serve`` and ``glider up``; unset ones fall back to GLIDER_* env vars."""
    parser.add_argument("--host", default=None, help="bind address (default 127.0.0.1, env GLIDER_HOST)")
    parser.add_argument("--port", type=int, default=None, help="HTTP port (default 8000, env GLIDER_PORT)")
    parser.add_argument("--token-file", default=None, metavar="FILE",
                        help="read the bearer token for writes from FILE (its first line; >= 16 characters). "
                        "Or set GLIDER_TOKEN; with neither, a token is generated and printed")
    parser.add_argument("--token", default=None,
                        help="bearer token on the command line: visible to every user in `ps`; prefer "
                        "--token-file or GLIDER_TOKEN")
    parser.add_argument("--auth", default=None, metavar="FILE", dest="auth_file",
                        help="users, roles and token hashes (made by `glider user add`; env GLIDER_AUTH_FILE); "
                        "replaces the single token")
    parser.add_argument("--tls-cert", default=None, metavar="FILE", help="serve HTTPS with this certificate (PEM)")
    parser.add_argument("--tls-key", default=None, metavar="FILE", help="the certificate's private key (PEM)")
    parser.add_argument("--allowed-host", action="append", default=None, metavar="NAME",
                        help="a name the service answers to in Host and in a stream's Origin (repeatable; "
                        "default 127.0.0.1, localhost, ::1 and the --host address; env GLIDER_ALLOWED_HOSTS)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from server.bus import add_zenoh_arguments
    from server.cli.record import add_record_arguments

    add_service_arguments(parser)
    add_record_arguments(parser, default_rerun="off")
    add_zenoh_arguments(parser)


def settings_from_args(args: argparse.Namespace) -> Any:
    """``Settings`` from the environment, overridden by the options given, with a token (generated if need be).

    Raises
    ------
    SystemExit
        With a message naming the problem (never the token) for a short token or an unreadable token file.
    """
    from pydantic import ValidationError

    from server.cli.record import record_overrides
    from server.service.settings import Settings

    overrides = {k: getattr(args, k) for k in ("host", "port", "auth_file") if getattr(args, k, None) is not None}
    if (getattr(args, "tls_cert", None) is None) != (getattr(args, "tls_key", None) is None):
        raise SystemExit("glider: --tls-cert and --tls-key go together")
    if getattr(args, "allowed_host", None):
        overrides["allowed_hosts"] = list(args.allowed_host)
    if getattr(args, "token_file", None):
        overrides["token"] = _read_token_file(args.token_file)
    elif getattr(args, "token", None) is not None:
        logging.getLogger("server.cli").warning(
            "--token puts the token on the command line, where every user of this machine sees it (ps, "
            "/proc/<pid>/cmdline): use --token-file FILE or GLIDER_TOKEN instead")
        overrides["token"] = args.token
    overrides |= record_overrides(args)
    try:
        return Settings(**overrides).with_token()
    except ValidationError as exc:
        errors = exc.errors(include_input=False)
        if {e["loc"][0] for e in errors} == {"token"}:
            # A weak token is never used; the service still starts, with a strong token of its own, printed
            # once in the dashboard link as when none was given (the refused one is not repeated).
            logging.getLogger("server.cli").error(
                "the given token is refused (%s); a new token is generated and printed in the dashboard link",
                errors[0]["msg"])
            try:
                return Settings(**{**overrides, "token": None}).with_token()
            except ValidationError as again:
                exc = again
        reasons = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors(include_input=False))
        raise SystemExit(f"glider {getattr(args, 'command', 'serve')}: {reasons}") from None


def _read_token_file(path: str) -> str:
    try:
        with open(path, encoding="utf-8") as f:
            return f.readline().strip()
    except OSError as exc:
        raise SystemExit(f"glider: cannot read the token file {path}: {exc.strerror}") from None
    except UnicodeDecodeError:  # its message would quote the file's bytes
        raise SystemExit(f"glider: the token file {path} is not UTF-8 text") from None


def recorded_app(session: Any, settings: Any, rec: Any) -> Any:
    """The service on ``session`` with the recording ``rec``: its history, its dive routes, and CORS for the
    Rerun web viewer (so that it can open a dive's .rrd from here)."""
    from server.service.app import create_app

    origin = rec.viewer_origin()
    if origin and origin not in settings.cors_origins:
        settings = settings.model_copy(update={"cors_origins": [*settings.cors_origins, origin]})
    listeners = [rec.recorder.note_alarm] if rec.recorder is not None else []
    return create_app(settings, session, rec.history, routers=rec.routers(), alarm_listeners=listeners,
                      ingest=rec.ingest)


def is_loopback(host: str) -> bool:
    import ipaddress

    name = host.strip("[]")
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def warn_if_clear_text(host: str, tls: bool) -> bool:
    """Warn (and say so) when the service would listen beyond loopback without TLS."""
    if tls or is_loopback(host):
        return False
    logging.getLogger("server.cli").warning(
        "serving on %s without TLS: bearer tokens would travel in clear; use --tls-cert/--tls-key or a reverse "
        "proxy with TLS (docs/operations.md)", host)
    return True


def serve_app(app: Any, settings: Any, tls_cert: str | None = None, tls_key: str | None = None) -> int:
    """Run uvicorn in this (the main) thread until Ctrl-C/SIGTERM; print the dashboard link once it listens.

    The link carries the token only when it was generated here; a token from ``--token-file``/``GLIDER_TOKEN``
    is never printed.
    """
    import uvicorn

    from server.cli import tune_garbage_collector
    from server.service.app import UVICORN_OPTIONS

    log = logging.getLogger("server.cli")

    tls = {"ssl_certfile": tls_cert, "ssl_keyfile": tls_key} if tls_cert else {}
    warn_if_clear_text(settings.host, bool(tls))
    server = uvicorn.Server(uvicorn.Config(app, host=settings.host, port=settings.port, log_level="info",
                                           lifespan="on", **UVICORN_OPTIONS, **tls))

    async def announce() -> None:
        while not server.started:
            if server.should_exit:
                return
            await asyncio.sleep(0.05)
        port = server.servers[0].sockets[0].getsockname()[1] if server.servers else settings.port
        log.debug("froze %d start-up objects", tune_garbage_collector())  # listening: start-up is over
        scheme = "https" if tls else "http"
        print(f"glider service on {scheme}://{settings.host}:{port}  (OpenAPI: /docs)", flush=True)
        if settings.token_generated:  # the only way the operator learns it; stdout, never a log record
            print(f"dashboard: {settings.dashboard_url(port, scheme=scheme)}", flush=True)
        else:  # a token given by file or environment is not repeated where a journal would keep it
            print(f"dashboard: {settings.dashboard_url(port, with_token=False, scheme=scheme)}  "
                  "(append #token=<your token> to sign in)", flush=True)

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
    from server.cli.record import recording

    settings = settings_from_args(args)
    try:
        zopts = zenoh_options_from_args(args)
    except ValueError as exc:
        print(f"glider serve: {exc}")
        return 2
    with open_session(zopts) as session, recording(session, settings, args.default_rerun) as rec:
        return serve_app(recorded_app(session, settings, rec), settings, args.tls_cert, args.tls_key)
