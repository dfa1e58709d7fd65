"""Dependencies shared by the routers: the fleet view, the change history, the alarms, and who is asking.

Every write needs a known user's bearer token (401 otherwise) whose role allows it (403 otherwise; roles in
:mod:`server.service.auth`). A write router uses ``route_class=AuthFirst`` beside ``dependencies=[Authorized]``:
FastAPI reads and parses a JSON body before it runs any dependency, so without it an unparseable body would get
422 before the token is looked at. ``AuthFirst`` checks the token and the operator role before the route's
handler reads anything; ``Authorized`` stays for the OpenAPI security scheme (and checks again, cheaply).
"""
from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.responses import Response

from server.service.alarms import AlarmBoard
from server.service.auth import Role, User, Users
from server.service.fleet import FleetView
from server.service.history import ChangeHistory

_bearer = HTTPBearer(auto_error=False, description="the service's write token (GLIDER_TOKEN or printed at start)")


# The dependencies are coroutines although nothing in them waits: FastAPI runs a plain function dependency in its
# thread pool, a hop there and back per dependency per request (0.1-0.3 ms each measured on the shared machine,
# docs/performance.md *Issue 17, third session*); these only read app state and hash a token.
async def fleet(request: Request) -> FleetView:
    return request.app.state.fleet  # type: ignore[no-any-return]


async def alarms(request: Request) -> AlarmBoard:
    return request.app.state.alarms  # type: ignore[no-any-return]


async def history(request: Request) -> ChangeHistory:
    return request.app.state.history  # type: ignore[no-any-return]


def require_token(
    request: Request, cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> User:
    """401 unless ``Authorization: Bearer <token>`` is a known user's token (constant-time comparison)."""
    return check_token(request)


def check_token(request: Request) -> User:
    """The user of the request's ``Authorization: Bearer <token>``, or 401 (the token never logged, never echoed).

    The user goes on ``request.state.user``, and the request keeps their helm session alive."""
    user = getattr(request.state, "user", None)
    if user is not None:
        return user  # type: ignore[no-any-return]
    users: Users = request.app.state.users
    scheme, _, given = request.headers.get("authorization", "").partition(" ")
    user = users.authenticate(given.strip()) if scheme.lower() == "bearer" else None
    if user is None:
        raise HTTPException(401, "missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"})
    request.state.user = user
    request.app.state.helm.seen(user)
    return user


def require_role(role: Role) -> Callable[..., User]:
    """A dependency: the request's user, or 401 without a known token, or 403 if their role is not ``role``'s."""

    async def dependency(request: Request,
                         cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> User:
        user = check_token(request)
        if not user.may(role):
            raise HTTPException(403, f"{user.name} is {user.role}: this needs the {role} role")
        return user

    return dependency


class AuthFirst(APIRoute):
    """A route whose token and operator-role check runs before its body is read or validated (401 and 403 before
    422)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def checked(request: Request) -> Response:
            user = check_token(request)
            if not user.may("operator"):
                raise HTTPException(403, f"{user.name} is {user.role}: this needs the operator role")
            return await handler(request)

        return checked


def client_label(request: Request) -> str:
    """Who is asking, for the change history: the user, address:port, and the optional ``X-Client`` label."""
    addr = f"{request.client.host}:{request.client.port}" if request.client else "unknown"
    user = getattr(request.state, "user", None)
    who = f"{user.name}@{addr}" if user is not None else addr
    label = request.headers.get("x-client", "")[:64]
    return f"{who} ({label})" if label else who


FleetDep = Annotated[FleetView, Depends(fleet)]
HistoryDep = Annotated[ChangeHistory, Depends(history)]
AlarmsDep = Annotated[AlarmBoard, Depends(alarms)]
Authorized = Depends(require_role("operator"))
AdminOnly = Depends(require_role("admin"))
OperatorUser = Annotated[User, Depends(require_role("operator"))]
