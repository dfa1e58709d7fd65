"""The write-token check (server.service.routes.deps.require_token, server.service.auth.Users) on a small real
FastAPI app: fast enough to
run for every mutant of the auth path (docs/testing.md), where test_api.py needs a whole system.
"""
from __future__ import annotations

import secrets
import sys
from typing import Any

import pytest
from fastapi import FastAPI, HTTPException
from fastapi.security import HTTPAuthorizationCredentials
from fastapi.testclient import TestClient
from starlette.requests import Request

from server.service.auth import User, Users
from server.service.helm import Helm
from server.service.routes.deps import Authorized, client_label, require_token

TOKEN = "s3cret-token-0123456789"


@pytest.fixture(scope="module")
def client() -> TestClient:
    app = FastAPI()
    app.state.users, app.state.helm = Users.single(TOKEN), Helm(60.0)

    @app.put("/write", dependencies=[Authorized])
    def write() -> dict[str, bool]:
        return {"written": True}

    return TestClient(app)


@pytest.mark.parametrize(("header", "status"), [
    (f"Bearer {TOKEN}", 200),
    (None, 401),
    ("Bearer wrong", 401),
    (f"Bearer {TOKEN}x", 401),          # a longer token that starts with the right one
    (f"Bearer {TOKEN[:-1]}", 401),      # a prefix of the right one
    ("Bearer ", 401),
    (f"Basic {TOKEN}", 401),
    (f"bearer {TOKEN}", 200),           # the scheme is case-insensitive (RFC 7235)
    (f"Bearer  {TOKEN}", 200),          # 1*SP between scheme and credentials (RFC 7235)
    (f"Bearer {TOKEN} ", 200),
    (f"Bearer x {TOKEN}", 401),
])
def test_only_the_exact_bearer_token_writes(client: TestClient, header: str | None, status: int) -> None:
    r = client.put("/write", headers={} if header is None else {"Authorization": header})
    assert r.status_code == status, r.text
    if status == 401:
        assert r.headers["www-authenticate"] == "Bearer"
        assert r.json() == {"detail": "missing or wrong bearer token"}
        assert TOKEN not in r.text  # the secret is never echoed


def _request(token: bytes, authorization: bytes) -> Request:
    """A request as uvicorn hands it over: the header as raw bytes."""
    app = FastAPI()
    app.state.users, app.state.helm = Users.single(token.decode()), Helm(60.0)
    return Request({"type": "http", "app": app, "headers": [(b"authorization", authorization)], "method": "PUT",
                    "path": "/"})


def _cred(request: Request) -> HTTPAuthorizationCredentials:
    scheme, _, given = request.headers["authorization"].partition(" ")
    return HTTPAuthorizationCredentials(scheme=scheme, credentials=given)


def test_a_non_ascii_token_is_refused_not_a_server_error() -> None:
    """Header bytes outside ASCII (a token typed with an accent, sent as UTF-8) are refused like any other wrong
    token, not a 500 (compare_digest on str would raise TypeError for them)."""
    for header in ("Bearer tökén".encode(), "Bearer tökén".encode("latin-1"), b"Bearer \xff\xfe"):
        request = _request(TOKEN.encode(), header)
        with pytest.raises(HTTPException) as info:
            require_token(request, _cred(request))
        assert info.value.status_code == 401


def test_the_comparison_is_constant_time() -> None:
    """``given != expected`` gives the same answers as ``hmac.compare_digest`` (``secrets.compare_digest``),
    only faster for an early mismatch, which leaks the token's prefix through timing. Timing is not asserted in
    unit tests, so the code path is: the check must reach the constant-time comparison (a C function, seen by a
    profile hook), for a right and a wrong token alike."""
    calls: list[Any] = []

    def profile(frame: Any, event: str, arg: Any) -> None:
        if event == "c_call" and arg is secrets.compare_digest:
            calls.append(arg)

    for given in (TOKEN, "wrong"):
        request = _request(TOKEN.encode(), f"Bearer {given}".encode())
        cred = _cred(request)
        old = sys.getprofile()
        sys.setprofile(profile)
        try:
            require_token(request, cred)
        except HTTPException:
            pass
        finally:
            sys.setprofile(old)
    assert len(calls) >= 2, "the token check does not use a constant-time comparison"


def test_a_write_keeps_its_users_helm_alive() -> None:
    """Every authenticated request renews the helm sessions of its user (``Helm.seen``): with a 60 s session,
    a write at t = 50 s keeps a helm taken at t = 0 past t = 60 s; without it the helm lapses."""
    now = [0.0]
    app = FastAPI()
    app.state.users, app.state.helm = Users.single(TOKEN), Helm(60.0, clock=lambda: now[0])

    @app.put("/write", dependencies=[Authorized])
    def write() -> dict[str, bool]:
        return {"written": True}

    operator = Users.single(TOKEN).authenticate(TOKEN)
    assert operator is not None
    app.state.helm.take("g1", operator)
    now[0] = 50.0
    with TestClient(app) as client:
        assert client.put("/write", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
        now[0] = 100.0
        assert app.state.helm.holder("g1") == operator.name          # renewed at 50 s: expires at 110 s
        assert client.put("/write", headers={"Authorization": "Bearer wrong"}).status_code == 401
        now[0] = 111.0
        assert app.state.helm.holder("g1") is None                   # a refused request renews nothing


def test_who_asked_without_a_client_address_is_unknown() -> None:
    """A server that gives no client address (an ASGI scope without one, as over a Unix socket)."""
    request = Request({"type": "http", "headers": [(b"x-client", b"panel")], "method": "PUT", "path": "/"})
    request.state.user = User("ada", "admin")
    assert client_label(request) == "ada@unknown (panel)"
    request = Request({"type": "http", "headers": [], "method": "PUT", "path": "/", "client": ("10.1.2.3", 4567)})
    request.state.user = User("ada", "admin")
    assert client_label(request) == "ada@10.1.2.3:4567"
