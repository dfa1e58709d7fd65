"""Dependencies shared by the routers: the fleet view, the change history and the write token check."""
from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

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
    expected: bytes = request.app.state.token_bytes
    given = cred.credentials.encode() if cred is not None else b""
    if cred is None or not secrets.compare_digest(given, expected):
        raise HTTPException(401, "missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"})


def client_label(request: Request) -> str:
    """Who is asking, for the change history: address:port plus the optional ``X-Client`` label."""
    addr = f"{request.client.host}:{request.client.port}" if request.client else "unknown"
    label = request.headers.get("x-client", "")[:64]
    return f"{addr} ({label})" if label else addr


FleetDep = Annotated[FleetView, Depends(fleet)]
HistoryDep = Annotated[ChangeHistory, Depends(history)]
AlarmsDep = Annotated[AlarmBoard, Depends(alarms)]
Authorized = Depends(require_token)
