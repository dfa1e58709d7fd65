"""Dependencies shared by the routers: the fleet view, the change history and the write token check.

A write router uses ``route_class=AuthFirst`` beside ``dependencies=[Authorized]``: FastAPI reads and parses a
JSON body before it runs any dependency, so without it an unparseable body would get 422 before the token is
looked at. ``AuthFirst`` checks the token before the route's handler reads anything; ``Authorized`` stays for
the OpenAPI security scheme (and checks again, cheaply).
"""
from __future__ import annotations

import secrets
from collections.abc import Callable, Coroutine
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.responses import Response

from server.service.alarms import AlarmBoard
from server.service.fleet import FleetView
from server.service.history import ChangeHistory

_bearer = HTTPBearer(auto_error=False, description="the service's write token (GLIDER_TOKEN or printed at start)")


def fleet(request: Request) -> FleetView:
    return request.app.state.fleet  # type: ignore[no-any-return]


def alarms(request: Request) -> AlarmBoard:
    return request.app.state.alarms  # type: ignore[no-any-return]


def history(request: Request) -> ChangeHistory:
    return request.app.state.history  # type: ignore[no-any-return]


def require_token(
    request: Request, cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    """401 unless ``Authorization: Bearer <token>`` matches (constant-time comparison)."""
    check_token(request)


def check_token(request: Request) -> None:
    """401 unless the request's ``Authorization`` header is ``Bearer <the token>`` (never logged, never echoed)."""
    expected: bytes = request.app.state.token_bytes
    scheme, _, given = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer" or not secrets.compare_digest(given.strip().encode(), expected):
        raise HTTPException(401, "missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"})


class AuthFirst(APIRoute):
    """A route whose token check runs before its body is read or validated (401 before 422)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def checked(request: Request) -> Response:
            check_token(request)
            return await handler(request)

        return checked


def client_label(request: Request) -> str:
    """Who is asking, for the change history: address:port plus the optional ``X-Client`` label."""
    addr = f"{request.client.host}:{request.client.port}" if request.client else "unknown"
    label = request.headers.get("x-client", "")[:64]
    return f"{addr} ({label})" if label else addr


FleetDep = Annotated[FleetView, Depends(fleet)]
HistoryDep = Annotated[ChangeHistory, Depends(history)]
AlarmsDep = Annotated[AlarmBoard, Depends(alarms)]
Authorized = Depends(require_token)
