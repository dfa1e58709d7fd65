"""``GET /api/whoami``, ``POST /api/gliders/{id}/helm`` and ``.../helm/release``: who is asking, and who is in
command (the holder of each glider's helm is also in ``GET /api/gliders`` and ``GET /api/gliders/{id}``).

The rules are :mod:`server.service.helm`'s: one holder at a time, explicit take and release, a takeover is an
event every panel sees, the helm is released when its holder's session expires.
"""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request
from pydantic import BaseModel, ConfigDict, Field

from server.service.helm import Helm, HelmHeld
from server.service.routes.deps import AuthFirst, OperatorUser, require_token
from server.service.routes.gliders import CommandableGlider

router = APIRouter(tags=["helm"])
writes = APIRouter(tags=["helm"], route_class=AuthFirst)

_HELD = {401: {"description": "missing or wrong bearer token"},
         403: {"description": "the user's role does not allow it (observers cannot take the helm)"},
         404: {"description": "unknown glider"},
         409: {"description": "another operator holds the helm (`detail.holder` names them), or the glider is a "
                             "replay"}}


class TakeBody(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    takeover: bool = Field(False, description="take the helm from its current holder (they are told at once)")


def _helm(request: Request) -> Helm:
    return request.app.state.helm  # type: ignore[no-any-return]


@router.get("/api/whoami", responses={401: {"description": "missing or wrong bearer token"}},
            summary="the user of the bearer token and their role")
def whoami(request: Request) -> dict[str, Any]:
    user = require_token(request, None)
    return {"name": user.name, "role": user.role}


@writes.post("/api/gliders/{glider}/helm", responses=_HELD,
             summary="take the helm (again: refresh it); a takeover needs {\"takeover\": true}")
def take_helm(glider: CommandableGlider, request: Request, user: OperatorUser,
              body: TakeBody | None = None) -> dict[str, Any]:
    try:
        return _helm(request).take(glider, user, takeover=body is not None and body.takeover)
    except HelmHeld as exc:
        raise HTTPException(409, {"error": str(exc), "holder": exc.holder}) from None


@writes.post("/api/gliders/{glider}/helm/release", responses=_HELD,
               summary="release the helm (its holder, or an admin)")
def release_helm(glider: CommandableGlider, request: Request, user: OperatorUser) -> dict[str, Any]:
    try:
        return _helm(request).release(glider, user)
    except HelmHeld as exc:
        raise HTTPException(409, {"error": str(exc), "holder": exc.holder}) from None
