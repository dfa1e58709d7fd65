"""``/api/dives/{dive}/replays`` and ``/api/replays`` through the real service (uvicorn, Zenoh on loopback), and
the 409 every command route answers for a replayed glider."""
from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx2 as httpx
import pytest
from dive_maker import write_dive
from support import ServiceThread, free_port, wait_for

from server.bus import ZenohOptions, open_session
from server.records.replay_bus import MAX_REPLAYS
from server.service.app import create_app
from server.service.settings import Settings

pytestmark = pytest.mark.timeout(90)
TOKEN = "replay-test-token-0123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
DIVE = "sg-042-20261215T100000Z-001"


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    data = tmp_path_factory.mktemp("data")
    write_dive(data, DIVE, 600)  # 60 s, w2 0.1 -> 0.4 at 30 s
    with open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",))) as session:
        app = create_app(Settings(token=TOKEN, data=data), session)  # type: ignore[arg-type]
        with ServiceThread(app) as svc, httpx.Client(base_url=svc.url, timeout=10.0) as http:
            yield {"http": http, "app": app}


def _loc(r: httpx.Response) -> list[list[Any]]:
    return [e["loc"] for e in r.json()["detail"]]


def _post(http: httpx.Client, body: dict[str, Any], dive: str = DIVE) -> httpx.Response:
    return http.post(f"/api/dives/{dive}/replays", json=body, headers=AUTH)


def test_writes_need_the_token(service: dict[str, Any]) -> None:
    http = service["http"]
    assert http.post(f"/api/dives/{DIVE}/replays", json={}).status_code == 401
    assert http.post(f"/api/dives/{DIVE}/replays", json={}, headers={"Authorization": "Bearer wrong"}
                     ).status_code == 401
    assert http.patch("/api/replays/r-1", json={"paused": True}).status_code == 401
    assert http.delete("/api/replays/r-1").status_code == 401
    assert http.get("/api/replays").json() == []  # reads are open; nothing was started


@pytest.mark.parametrize(("body", "loc"), [
    ({"speed": 0.1}, ["body", "speed"]),
    ({"speed": 5000}, ["body", "speed"]),
    ({"speed": "fast"}, ["body", "speed"]),
    ({"from_s": 20.0, "to_s": 10.0}, ["body", "to_s"]),
    ({"from_s": 100.0}, ["body", "from_s"]),  # after the dive's last record
    ({"loop": "yes"}, ["body", "loop"]),
    ({"glider": "Not An Id"}, ["body", "glider"]),
    ({"rate": 2}, ["body", "rate"]),
])
def test_bad_bodies_are_422_naming_the_field(service: dict[str, Any], body: dict[str, Any],
                                              loc: list[str]) -> None:
    r = _post(service["http"], body)
    assert r.status_code == 422, r.text
    assert loc in _loc(r)
    assert service["http"].get("/api/replays").json() == []


def test_unknown_dives_and_replays_are_404(service: dict[str, Any]) -> None:
    http = service["http"]
    assert _post(http, {}, dive="nope-1").status_code == 404
    assert _post(http, {}, dive="a..b").status_code in (404, 422)
    assert http.patch("/api/replays/r-nope", json={"paused": True}, headers=AUTH).status_code == 404
    assert http.delete("/api/replays/r-nope", headers=AUTH).status_code == 404
    assert http.get("/api/replays/r-nope").status_code == 404


def test_a_replay_from_post_to_delete(service: dict[str, Any]) -> None:
    http = service["http"]
    r = _post(http, {"speed": 2.0, "from_s": 5.0, "to_s": 55.0})
    assert r.status_code == 201, r.text
    rep = r.json()
    rid, glider = rep["id"], rep["glider"]
    assert glider == "replay-sg-042" and rep["dive"] == DIVE and rep["speed"] == 2.0
    try:
        # its telemetry may arrive before its liveliness token, or after it and an event: wait for both
        row = wait_for(lambda: next((g for g in http.get("/api/gliders").json()
                                     if g["glider"] == glider and g["alive"] and g["source"]), None),
                       10.0, "the replay's glider in the fleet, alive, with a record")
        assert row["source"] == "replay"
        listed = http.get("/api/replays").json()
        assert [x["id"] for x in listed] == [rid] and listed[0]["state"] == "playing"
        wait_for(lambda: http.get(f"/api/replays/{rid}").json()["records"] >= 3, 10.0, "records published")

        r = http.patch(f"/api/replays/{rid}", json={"paused": True, "seek_s": 42.37}, headers=AUTH)
        assert r.status_code == 200 and r.json()["paused"] and r.json()["t_s"] == 42.37
        tel = wait_for(lambda: (t := http.get(f"/api/gliders/{glider}").json()["telemetry"]) and
                       t["t_s"] == 42.3 and t, 10.0, "the record at the seek time")
        assert tel["w2"] == 0.4 and tel["source"] == "replay" and tel["dive"] is None
        config = http.get(f"/api/gliders/{glider}").json()["config"]
        assert config["w2"] == 0.4 and config["glider"] == glider  # the configuration in force at 42.37 s

        r = http.patch(f"/api/replays/{rid}", json={"seek_s": 60.0}, headers=AUTH)
        assert r.status_code == 422 and ["body", "seek_s"] in _loc(r)
        assert http.patch(f"/api/replays/{rid}", json={}, headers=AUTH).status_code == 422

        r = http.patch(f"/api/replays/{rid}", json={"speed": 100.0, "paused": False}, headers=AUTH)
        assert r.status_code == 200 and r.json()["speed"] == 100.0 and not r.json()["paused"]
        done = wait_for(lambda: (x := http.get(f"/api/replays/{rid}").json())["state"] == "finished" and x,
                        15.0, "the replay to reach to_s")
        assert done["t_s"] == 55.0 and done["stopped_at"] is None
    finally:
        assert http.delete(f"/api/replays/{rid}", headers=AUTH).status_code == 204
    assert http.get("/api/replays").json() == []
    assert http.delete(f"/api/replays/{rid}", headers=AUTH).status_code == 404


COMMANDS = [("put", "weights", {"w1": 1.0, "w2": 0.5}), ("put", "reference", {"heading_deg": 90.0}),
            ("put", "controller", {"enabled": False}), ("put", "manual", {"u_m": 0.001}),
            ("post", "estimator", {"reset": True}), ("put", "alarms", {"stale_s": 10.0}),
            ("post", "helm", {}), ("post", "helm/release", {})]


def test_every_command_to_a_replayed_glider_is_409_and_nothing_goes_on_the_bus(service: dict[str, Any]) -> None:
    http, replays = service["http"], service["app"].state.replays
    r = _post(http, {"speed": 1.0, "loop": True, "glider": "replay-cmds"})
    assert r.status_code == 201
    rid = r.json()["id"]
    try:
        wait_for(lambda: any(g["glider"] == "replay-cmds" and g["source"] == "replay"
                             for g in http.get("/api/gliders").json()), 10.0, "the replay in the fleet")
        for method, path, body in COMMANDS:
            r = http.request(method.upper(), f"/api/gliders/replay-cmds/{path}", json=body, headers=AUTH)
            assert r.status_code == 409, (path, r.status_code, r.text)
            assert "a replay takes no commands" in r.json()["detail"]["error"]
        assert http.put("/api/gliders/replay-cmds/weights", json={"w1": 1.0}).status_code == 401  # auth first
        assert replays.get(rid).refused == 0  # refused by the service: not one command reached the bus
    finally:
        http.delete(f"/api/replays/{rid}", headers=AUTH)


def test_at_most_max_replays_run_at_once(service: dict[str, Any]) -> None:
    http = service["http"]
    ids = []
    try:
        for i in range(MAX_REPLAYS):
            r = _post(http, {"glider": f"replay-n{i}"})
            assert r.status_code == 201, r.text
            ids.append(r.json()["id"])
        r = _post(http, {"glider": "replay-over"})
        assert r.status_code == 409 and "maximum" in r.json()["detail"]
    finally:
        for rid in ids:
            http.delete(f"/api/replays/{rid}", headers=AUTH)
    assert http.get("/api/replays").json() == []


def test_a_second_replay_may_not_take_a_glider_id_in_use(service: dict[str, Any]) -> None:
    http = service["http"]
    first = _post(http, {})
    assert first.status_code == 201
    try:
        r = _post(http, {})
        assert r.status_code == 409 and "already on the bus" in r.json()["detail"]
    finally:
        http.delete(f"/api/replays/{first.json()['id']}", headers=AUTH)


def test_replays_stop_when_the_service_shuts_down(tmp_path: Any) -> None:
    write_dive(tmp_path, DIVE, 100)
    with open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",))) as session:
        app = create_app(Settings(token=TOKEN, data=tmp_path), session)  # type: ignore[arg-type]
        with ServiceThread(app) as svc, httpx.Client(base_url=svc.url, timeout=10.0) as http:
            assert _post(http, {"loop": True}).status_code == 201
            replays = app.state.replays
            (_, rep), = replays.items()
            assert rep.replay.state == "playing"
        assert replays.closed and replays.items() == [] and rep.replay.state == "stopped"


def test_a_method_the_path_does_not_take_is_405_naming_every_method_it_takes(service: dict[str, Any]) -> None:
    r = service["http"].request("OPTIONS", "/api/replays/r-1")
    assert r.status_code == 405 and r.headers["allow"] == "DELETE, GET, PATCH"
