"""Roles and the helm at the operator service: users from a real auth file made by ``glider user add``, a real
uvicorn server, a real vehicle on Zenoh, and a WebSocket client that sees a takeover as it happens."""
from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx2 as httpx
import pytest
import websockets.sync.client as ws_client
from support import ServiceThread, free_port, wait_for

from server.bus import ZenohOptions, open_session
from server.service.app import create_app
from server.service.auth import AuthFileError, Users, token_digest
from server.service.settings import Settings
from server.vehicle.runtime import start_fleet

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[2]
HELM_TIMEOUT_S = 3.0
GLIDER = "rh-1"


def glider_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "server", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)


def add_user(auth: Path, name: str, role: str) -> str:
    out = glider_cli("user", "add", name, "--role", role, "--auth", str(auth))
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    auth = tmp_path_factory.mktemp("auth") / "users.json"
    tokens = {name: add_user(auth, name, role) for name, role in
              (("olga", "observer"), ("alice", "operator"), ("bob", "operator"), ("ada", "admin"))}
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    with open_session(ZenohOptions(listen=(endpoint,))) as service_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as vehicle_bus:
        fleet = start_fleet(vehicle_bus, [GLIDER], speed=1.0)
        app = create_app(Settings(auth_file=auth, helm_timeout_s=HELM_TIMEOUT_S), service_bus)
        try:
            with ServiceThread(app, port) as svc:
                with httpx.Client(base_url=svc.url, timeout=10.0) as http:
                    wait_for(lambda: any(g["glider"] == GLIDER for g in http.get("/api/gliders").json()), 20.0)
                    yield {"http": http, "tokens": tokens, "auth": auth, "port": port}
        finally:
            fleet.stop()


def as_(system: dict[str, Any], name: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {system['tokens'][name]}", "X-Client": "test"}


def weights(system: dict[str, Any], name: str, w2: float = 0.2) -> httpx.Response:
    return system["http"].put(f"/api/gliders/{GLIDER}/weights", json={"w1": 1.0, "w2": w2},
                              headers=as_(system, name))


def helm(system: dict[str, Any], name: str, action: str = "", **body: Any) -> httpx.Response:
    path = f"/api/gliders/{GLIDER}/helm" + (f"/{action}" if action else "")
    return system["http"].post(path, json=body, headers=as_(system, name))


# --- the auth file ---------------------------------------------------------------------------------------------
def test_the_auth_file_keeps_hashes_only_mode_600_and_lists_its_users(system: dict[str, Any]) -> None:
    auth: Path = system["auth"]
    text = auth.read_text()
    assert all(tok not in text for tok in system["tokens"].values()), "no token is stored"
    assert all(token_digest(tok) in text for tok in system["tokens"].values())
    assert stat.S_IMODE(os.stat(auth).st_mode) == 0o600
    listed = glider_cli("user", "list", "--auth", str(auth)).stdout.split()
    assert listed == ["olga", "observer", "alice", "operator", "bob", "operator", "ada", "admin"]
    assert len(system["tokens"]["alice"]) >= 32


@pytest.mark.parametrize(("doc", "reason"), [
    ("not json", "not JSON"), ('{"people": []}', "must be"), ('{"users": []}', "no user"),
    ('{"users": [{"name": "a", "role": "pilot", "token_sha256": "' + "0" * 64 + '"}]}', "role must be"),
    ('{"users": [{"name": "a", "role": "admin", "token_sha256": "abc"}]}', "64 lowercase hex"),
    ('{"users": [{"name": "a b", "role": "admin", "token_sha256": "' + "0" * 64 + '"}]}', "name must"),
    ('{"users": [{"name": "a", "role": "admin"}]}', "exactly name, role and token_sha256"),
])
def test_a_bad_auth_file_is_refused_with_its_reason(tmp_path: Path, doc: str, reason: str) -> None:
    path = tmp_path / "users.json"
    path.write_text(doc)
    with pytest.raises(AuthFileError, match=reason):
        Users.from_file(path)


def test_removing_a_user_revokes_their_token(tmp_path: Path) -> None:
    auth = tmp_path / "users.json"
    token = add_user(auth, "eve", "operator")
    keep = add_user(auth, "kim", "operator")
    assert Users.from_file(auth).authenticate(token) is not None
    assert glider_cli("user", "remove", "eve", "--auth", str(auth)).returncode == 0
    users = Users.from_file(auth)
    assert users.authenticate(token) is None and users.authenticate(keep) is not None
    assert glider_cli("user", "remove", "eve", "--auth", str(auth)).returncode == 1


# --- roles -----------------------------------------------------------------------------------------------------
def test_each_role_may_do_what_it_allows_and_no_more(system: dict[str, Any]) -> None:
    http = system["http"]
    assert http.get("/api/whoami", headers=as_(system, "olga")).json() == {"name": "olga", "role": "observer"}
    assert http.get("/api/whoami").status_code == 401
    assert weights(system, "olga").status_code == 403
    bad_body = http.put(f"/api/gliders/{GLIDER}/weights", content=b"{not json", headers=as_(system, "olga"))
    assert bad_body.status_code == 403, "the role is checked before the body"
    assert helm(system, "olga").status_code == 403, "an observer cannot take the helm"
    r = weights(system, "alice", 0.3)
    assert r.status_code == 200
    rec = http.get("/api/history").json()[-1]
    assert rec["client"].startswith("alice@127.0.0.1") and rec["seq"] == r.json()["history_seq"]
    path, thresholds = f"/api/gliders/{GLIDER}/alarms", {"saturated_s": 20.0}
    assert http.put(path, json=thresholds, headers=as_(system, "alice")).status_code == 403
    assert http.put(path, json=thresholds, headers=as_(system, "ada")).status_code == 200
    wrong = {"Authorization": "Bearer " + "x" * 32}
    assert http.put(f"/api/gliders/{GLIDER}/weights", json={"w1": 1, "w2": 1}, headers=wrong).status_code == 401


# --- the helm --------------------------------------------------------------------------------------------------
def test_one_operator_at_the_helm_and_a_takeover_is_seen_at_once(system: dict[str, Any]) -> None:
    http = system["http"]
    url = f"ws://127.0.0.1:{system['port']}/api/gliders/{GLIDER}/stream"
    with ws_client.connect(url, origin=f"http://127.0.0.1:{system['port']}") as alice_panel:
        taken = helm(system, "alice")
        assert taken.status_code == 200 and taken.json()["holder"] == "alice"
        refused = weights(system, "bob")
        assert refused.status_code == 409 and refused.json()["detail"]["holder"] == "alice"
        assert "alice" in refused.json()["detail"]["error"]
        assert helm(system, "bob").status_code == 409, "taking a held helm needs an explicit takeover"
        assert weights(system, "alice").status_code == 200

        assert helm(system, "bob", takeover=True).json()["holder"] == "bob"
        seen = _next_helm_message(alice_panel, lambda m: m["action"] == "takeover")
        assert (seen["holder"], seen["previous"], seen["by"]) == ("bob", "alice", "bob")
        assert weights(system, "alice").json()["detail"]["holder"] == "bob"
        assert helm(system, "alice", "release").status_code == 409, "only the holder (or an admin) releases"
        row = next(g for g in http.get("/api/gliders").json() if g["glider"] == GLIDER)
        assert row["helm"] == "bob"

        assert helm(system, "ada", "release").json()["holder"] is None, "an admin may release anyone's helm"
        released = _next_helm_message(alice_panel, lambda m: m["action"] == "release")
        assert released["previous"] == "bob" and released["by"] == "ada"
        assert weights(system, "alice").status_code == 200, "a free helm: any operator commands"


def test_the_helm_is_released_when_its_holders_session_expires(system: dict[str, Any]) -> None:
    http = system["http"]
    assert helm(system, "bob").json()["holder"] == "bob"
    for _ in range(3):  # bob's requests keep his session alive past the timeout
        time.sleep(HELM_TIMEOUT_S / 2)
        assert http.get("/api/whoami", headers=as_(system, "bob")).status_code == 200
    assert http.get(f"/api/gliders/{GLIDER}").json()["helm"]["holder"] == "bob"
    wait_for(lambda: http.get(f"/api/gliders/{GLIDER}").json()["helm"]["holder"] is None, 3 * HELM_TIMEOUT_S,
             "the helm released after bob fell silent")
    assert weights(system, "alice").status_code == 200


def _next_helm_message(ws: Any, match: Any, timeout_s: float = 5.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        frame = json.loads(ws.recv(timeout=max(deadline - time.monotonic(), 0.01)))
        for msg in frame if isinstance(frame, list) else [frame]:
            if msg["kind"] == "helm" and match(msg["data"]):
                return msg["data"]  # type: ignore[no-any-return]
    raise AssertionError("no matching helm message on the stream")
