"""Admission checks in front of every route: the ``Host`` of each request and the ``Origin`` of each stream.

A page elsewhere in the operator's browser can open a WebSocket to ``ws://127.0.0.1:8000`` (browsers send its
``Origin`` but do not block it), and a DNS-rebound name (``evil.example`` resolving to 127.0.0.1) reaches the
service with ``Host: evil.example``. So every request's ``Host`` must be one of the allowed names (400 if not),
and a WebSocket whose ``Origin`` names another host is refused at the handshake (HTTP 403). A client that sends
no ``Origin`` is not a browser page and is let through (it could forge any header anyway). ``"*"`` in the names
turns the check off.
"""
from __future__ import annotations

import logging
from collections.abc import Iterable
from typing import Any
from urllib.parse import urlsplit

from fastapi.responses import JSONResponse

from server.bus import RateLimitedLog

log = logging.getLogger(__name__)
_refusals = RateLimitedLog(log)


def host_name(host_header: str) -> str:
    """The name of a ``Host`` header without its port: ``[::1]:8000`` -> ``::1``, ``Example:80`` -> ``example``."""
    h = host_header.strip().lower()
    if h.startswith("["):
        return h[1:].split("]", 1)[0]
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


def origin_name(origin: str) -> str | None:
    """The host of an ``Origin`` (``http://127.0.0.1:8000`` -> ``127.0.0.1``); ``None`` if it has none."""
    try:
        parts = urlsplit(origin.strip())
        return parts.hostname if parts.scheme in ("http", "https") else None
    except ValueError:
        return None


class HostCheck:
    """ASGI middleware: 400 for a ``Host`` not in ``names``; 403 at the handshake for a foreign stream ``Origin``.

    Parameters
    ----------
    names
        Allowed names, lower case, without port or brackets (``Settings.hosts()``).
    """

    def __init__(self, app: Any, names: Iterable[str]) -> None:
        self.app = app
        self.names = frozenset(names)
        self.any = "*" in self.names

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] not in ("http", "websocket") or self.any:
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        host = host_name(headers.get(b"host", b"").decode("latin-1"))
        if host not in self.names:
            _refusals.warning("host", "refused a request for Host %r (allowed: %s)", host[:64],
                              ", ".join(sorted(self.names)))
            await self._refuse(scope, receive, send, 400, "invalid Host header")
            return
        origin = headers.get(b"origin")
        if scope["type"] == "websocket" and origin is not None:
            name = origin_name(origin.decode("latin-1"))
            if name not in self.names:
                _refusals.warning("origin", "refused a stream from Origin %r", origin.decode("latin-1")[:80])
                await self._refuse(scope, receive, send, 403, "foreign Origin")
                return
        await self.app(scope, receive, send)

    @staticmethod
    async def _refuse(scope: Any, receive: Any, send: Any, status: int, detail: str) -> None:
        if scope["type"] == "websocket":
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": 1008, "reason": detail})  # before accept: HTTP 403
            return
        await JSONResponse({"detail": detail}, status_code=status)(scope, receive, send)
