"""The operator service's REST and WebSocket API against a real uvicorn server and real vehicles on Zenoh.

One module-scoped system: a service session listening on a free loopback port, a vehicle session connected to
it running simulated gliders (``server.vehicle.runtime.start_fleet``), and the app served by uvicorn on another
free port. Every route is exercised over HTTP/WebSocket, with the auth and validation cases.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import httpx2 as httpx
import pytest
import zenoh
from fastapi import APIRouter, Request
from fastapi.testclient import TestClient
from support import ServiceThread, free_port, wait_for
from websockets.sync.client import connect as ws_connect

from server.bus import ZenohOptions, open_session
from server.schema import U_MAX_M, WEIGHT_MAX, telemetry_key
from server.service.app import create_app
from server.service.fleet import StreamClient
from server.service.history import ChangeHistory
from server.service.settings import Settings

pytestmark = pytest.mark.timeout(90)

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
GLIDERS = ["ta", "tb"]
DEAD = "tdead"  # a glider whose vehicle is stopped: known to the service, never answers


@pytest.fixture(scope="module")
def system() -> Iterator[dict[str, Any]]:
    from server.vehicle.runtime import start_fleet  # the real vehicle: only the tests and `glider up` import it

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohOptions(listen=(endpoint,))) as service_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as vehicle_bus:
        fleet = start_fleet(vehicle_bus, GLIDERS, scenario="calm", speed=1.0, seed=1)
        dead = start_fleet(vehicle_bus, [DEAD], scenario="calm", speed=1.0, seed=2)
        history = ChangeHistory()
        app = create_app(Settings(token=TOKEN, ack_timeout_s=2.0), service_bus, history)  # type: ignore[arg-type]
        with ServiceThread(app, free_port()) as svc, httpx.Client(base_url=svc.url, timeout=10.0) as http:
            try:
                seen = lambda: {g["glider"] for g in http.get("/api/gliders").json()} >= {*GLIDERS, DEAD}  # noqa: E731
                wait_for(seen, 20.0, "the gliders to appear in /api/gliders")
                dead.stop()  # its liveliness goes; the service still knows the glider
                wait_for(lambda: not _row(http, DEAD)["alive"], 10.0, "the stopped glider to lose liveliness")
                yield {"http": http, "url": svc.url, "history": history, "vehicle_bus": vehicle_bus}
            finally:
                fleet.stop()


def _row(http: httpx.Client, glider: str) -> dict[str, Any]:
    return next(g for g in http.get("/api/gliders").json() if g["glider"] == glider)


def _telemetry(http: httpx.Client, glider: str) -> dict[str, Any]:
    return http.get(f"/api/gliders/{glider}").json()["telemetry"]


def _loc(resp: httpx.Response) -> list[list[Any]]:
    return [e["loc"] for e in resp.json()["detail"]]


# --- reads ----------------------------------------------------------------------------------------------------
def test_health_reports_the_bus_and_the_fleet(system: dict[str, Any]) -> None:
    r = system["http"].get("/api/health")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok" and body["bus"]["open"] is True
    assert body["bus"]["peers"], "the vehicle session is a peer of the service's"
    assert body["gliders"] >= 3 and body["alive"] >= 2
    assert body["handover_lag_ms_max_60s"] > 0.0, "telemetry flows through the hand-over"  # (its size: bench/)


def test_fleet_lists_live_gliders_and_the_stopped_one(system: dict[str, Any]) -> None:
    http = system["http"]
    fresh = lambda: all(_row(http, g)["alive"] and not _row(http, g)["stale"] for g in GLIDERS)  # noqa: E731
    wait_for(fresh, 5.0, "live, fresh gliders")  # (a loaded CI machine may pause a vehicle for a moment)
    rows = {g["glider"]: g for g in http.get("/api/gliders").json()}
    assert all(rows[g]["source"] == "sim" and rows[g]["age_s"] < 5.0 for g in GLIDERS)
    assert rows[DEAD]["alive"] is False


def test_glider_detail_has_latest_telemetry_and_config(system: dict[str, Any]) -> None:
    http = system["http"]
    first = http.get("/api/gliders/ta").json()
    assert first["telemetry"]["glider"] == "ta"
    assert first["config"]["glider"] == "ta" and first["config"]["dt_s"] > 0
    wait_for(lambda: _telemetry(http, "ta")["seq"] > first["telemetry"]["seq"], 5.0, "newer telemetry")


def test_unknown_glider_is_404_for_reads_and_writes(system: dict[str, Any]) -> None:
    http = system["http"]
    assert http.get("/api/gliders/nobody").status_code == 404
    r = http.put("/api/gliders/nobody/weights", json={"w1": 1.0, "w2": 0.1}, headers=AUTH)
    assert r.status_code == 404 and "nobody" in r.json()["detail"]
    for bad in ["Bad%20Id", "x" * 40, "a*"]:  # not even a valid id: never a key on the bus, never a 500
        assert http.put(f"/api/gliders/{bad}/manual", json={"u_m": 0.0}, headers=AUTH).status_code == 404
        assert http.get(f"/api/gliders/{bad}").status_code == 404


# --- auth -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}],
                         ids=["missing", "wrong", "not-bearer"])
def test_writes_need_the_token(system: dict[str, Any], headers: dict[str, str]) -> None:
    http = system["http"]
    writes = [("PUT", "weights", {"w1": 1.0, "w2": 0.1}), ("PUT", "reference", {"heading_deg": 10}),
              ("PUT", "controller", {"enabled": True}), ("PUT", "manual", {"u_m": 0.0}),
              ("POST", "estimator", {"reset": True})]
    for method, path, body in writes:
        r = http.request(method, f"/api/gliders/ta/{path}", json=body, headers=headers)
        assert r.status_code == 401, (path, r.text)
        assert r.headers["www-authenticate"] == "Bearer"


# --- validation -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("path", "body", "field"), [
    ("weights", {"w1": 1.0, "w2": WEIGHT_MAX * 2}, "w2"),
    ("weights", {"w1": -1.0, "w2": 0.1}, "w1"),
    ("weights", {"w1": 1.0}, "w2"),
    ("weights", {"w1": 1.0, "w2": 0.1, "w3": 1.0}, "w3"),
    ("reference", {"heading_deg": 360.0}, "heading_deg"),
    ("reference", {"heading_deg": -0.5}, "heading_deg"),
    ("manual", {"u_m": U_MAX_M * 1.01}, "u_m"),
    ("manual", {"u_m": -U_MAX_M * 1.01}, "u_m"),
    ("controller", {"enabled": "maybe"}, "enabled"),
])
def test_out_of_bounds_bodies_get_422_naming_the_field(system: dict[str, Any], path: str, body: dict[str, Any],
                                                      field: str) -> None:
    r = system["http"].put(f"/api/gliders/ta/{path}", json=body, headers=AUTH)
    assert r.status_code == 422
    assert ["body", field] in _loc(r)


def test_non_finite_and_contradictory_bodies_get_422(system: dict[str, Any]) -> None:
    http = system["http"]
    r = http.put("/api/gliders/ta/weights", content='{"w1": NaN, "w2": 0.1}',
                 headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422
    r = http.put("/api/gliders/ta/weights", json={"w1": 0.0, "w2": 0.0}, headers=AUTH)
    assert r.status_code == 422 and "cannot both be 0" in r.text
    r = http.put("/api/gliders/ta/reference", json={"heading_deg": 10.0, "yaw_rad": 0.1}, headers=AUTH)
    assert r.status_code == 422 and "exactly one" in r.text
    r = http.post("/api/gliders/ta/estimator", json={"order": 3}, headers=AUTH)
    assert r.status_code == 422 and ["body", "order"] in _loc(r)


def test_oversized_bodies_are_refused_before_parsing(system: dict[str, Any]) -> None:
    http = system["http"]
    big = '{"w1": 1.0, "w2": 0.1, "pad": "' + "x" * 100_000 + '"}'
    r = http.put("/api/gliders/ta/weights", content=big, headers={"Content-Type": "application/json"})
    assert r.status_code == 413, "even without a token"

    def chunks() -> Iterator[bytes]:  # no Content-Length: counted as it streams
        yield b'{"w1": 1.0, "w2": 0.1, "pad": "'
        for _ in range(20):
            yield b"x" * 4096
        yield b'"}'

    r = http.put("/api/gliders/ta/weights", content=chunks(), headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 413


def test_no_ack_within_2_s_is_504(system: dict[str, Any]) -> None:
    t0 = time.monotonic()
    r = system["http"].put(f"/api/gliders/{DEAD}/weights", json={"w1": 1.0, "w2": 0.3}, headers=AUTH)
    elapsed = time.monotonic() - t0
    assert r.status_code == 504 and "within 2 s" in r.json()["detail"]
    assert elapsed >= 1.9  # it waited out the ack timeout (a causal bound: load only makes it longer)
    assert not [h for h in system["history"].records() if h.glider == DEAD], "a timeout is not a change"


def test_a_vehicle_refusal_is_409_with_its_reason(system: dict[str, Any]) -> None:
    """A real vehicle whose autopilot allows less travel (2 mm) than the REST bounds (5 mm) refuses 3 mm with
    ``ok: false``: the service answers 409 with the vehicle's own reason, and records no change."""
    from server.vehicle.runtime import pilot_config, start_fleet

    glider = "trefuse"
    tight = dataclasses.replace(pilot_config("recommended"), u_max_m=0.002)
    fleet = start_fleet(system["vehicle_bus"], [glider], pilot=tight, seed=3)
    try:
        wait_for(lambda: _row(system["http"], glider)["alive"] if any(
            g["glider"] == glider for g in system["http"].get("/api/gliders").json()) else False,
            10.0, "the tight vehicle in the fleet")
        r = system["http"].put(f"/api/gliders/{glider}/manual", json={"u_m": 0.003}, headers=AUTH)
        assert r.status_code == 409, r.text
        detail = r.json()["detail"]
        assert "manual command must satisfy |u| <= 0.002 m" in detail["error"] and detail["cmd_id"]
        assert not system["http"].get(f"/api/gliders/{glider}/history").json()
        assert _telemetry(system["http"], glider)["mode"] == "auto"  # nothing changed on the vehicle
        r = system["http"].put(f"/api/gliders/{glider}/manual", json={"u_m": 0.0015}, headers=AUTH)
        assert r.status_code == 200, r.text  # within its limit: the same vehicle accepts
    finally:
        fleet.stop()


# --- accepted writes: the ack, the telemetry, the history -----------------------------------------------------
def test_weights_change_is_acked_applied_and_recorded(system: dict[str, Any]) -> None:
    http = system["http"]
    before = _telemetry(http, "ta")
    new_w2 = round(before["w2"] + 0.37, 3)
    r = http.put("/api/gliders/ta/weights", json={"w1": 2.0, "w2": new_w2}, headers={**AUTH, "X-Client": "pytest"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["ok"] is True and body["changes"]["w2"] == {"old": before["w2"], "new": new_w2}
    wait_for(lambda: _telemetry(http, "ta")["w2"] == new_w2, 5.0, "the new w2 in telemetry")
    rec = http.get("/api/history", params={"since_seq": body["history_seq"] - 1}).json()[0]
    assert rec["seq"] == body["history_seq"] and rec["glider"] == "ta" and rec["type"] == "weights"
    assert rec["changes"]["w2"]["new"] == new_w2
    assert "pytest" in rec["client"] and rec["client"].startswith("operator@127.0.0.1")
    assert abs(rec["wall_time"] - time.time()) < 10


def test_reference_in_degrees_and_radians(system: dict[str, Any]) -> None:
    http = system["http"]
    r = http.put("/api/gliders/tb/reference", json={"heading_deg": 270.0}, headers=AUTH)
    assert r.status_code == 200, r.text
    wait_for(lambda: math.isclose(_telemetry(http, "tb")["ref_yaw_rad"], -math.pi / 2, abs_tol=1e-9), 5.0,
             "heading 270° as yaw -pi/2")
    r = http.put("/api/gliders/tb/reference", json={"yaw_rad": 0.25}, headers=AUTH)
    assert r.status_code == 200
    wait_for(lambda: math.isclose(_telemetry(http, "tb")["ref_yaw_rad"], 0.25, abs_tol=1e-9), 5.0, "yaw 0.25")


def test_controller_off_manual_and_back_on(system: dict[str, Any]) -> None:
    http = system["http"]
    assert http.put("/api/gliders/tb/controller", json={"enabled": False}, headers=AUTH).status_code == 200
    wait_for(lambda: _telemetry(http, "tb")["mode"] == "off", 5.0, "mode off")
    r = http.put("/api/gliders/tb/manual", json={"u_m": 0.001}, headers=AUTH)
    assert r.status_code == 200, r.text
    wait_for(lambda: _telemetry(http, "tb")["mode"] == "manual", 5.0, "mode manual")
    assert http.put("/api/gliders/tb/controller", json={"enabled": True}, headers=AUTH).status_code == 200
    wait_for(lambda: _telemetry(http, "tb")["mode"] == "auto", 5.0, "mode auto")
    types = [h["type"] for h in http.get("/api/gliders/tb/history").json()]
    assert types[-3:] == ["controller", "manual", "controller"]


def test_estimator_reset_and_reconfigure(system: dict[str, Any]) -> None:
    http = system["http"]
    old_order = _telemetry(http, "tb")["estimate"]["order"]
    new_order = 2 if old_order == 5 else 5
    body = {"reset": True, "order": new_order, "forgetting": 0.98}
    r = http.post("/api/gliders/tb/estimator", json=body, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["changes"]["estimator.order"] == {"old": old_order, "new": new_order}
    wait_for(lambda: _telemetry(http, "tb")["estimate"]["order"] == new_order, 5.0, f"estimator order {new_order}")
    # The vehicle refreshes its config snapshot at the end of the step that acked: allow a step for it.
    estimator = lambda: http.get("/api/gliders/tb").json()["config"]["estimator"]  # noqa: E731
    wait_for(lambda: estimator()["order"] == new_order and estimator()["forgetting"] == 0.98, 5.0, "the config")


def test_history_is_append_only_and_filtered(system: dict[str, Any]) -> None:
    http = system["http"]
    everything = http.get("/api/history").json()
    seqs = [h["seq"] for h in everything]
    assert seqs == list(range(1, len(seqs) + 1))
    assert all(h["glider"] == "tb" for h in http.get("/api/gliders/tb/history").json())
    assert http.get("/api/history", params={"limit": 1}).json() == everything[-1:]
    assert http.get("/api/history", params={"since_seq": len(seqs)}).json() == []


# --- streams --------------------------------------------------------------------------------------------------
def _ws_url(system: dict[str, Any], path: str) -> str:
    return system["url"].replace("http://", "ws://") + path


class Frames:
    """The stream's messages one by one: a frame is one message object or an array of them."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.pending: list[dict[str, Any]] = []

    def next(self, timeout_s: float) -> dict[str, Any]:
        if not self.pending:
            frame = json.loads(self.ws.recv(timeout=timeout_s))
            self.pending = frame if isinstance(frame, list) else [frame]
        return self.pending.pop(0)

    def until(self, pred: Callable[[dict[str, Any]], bool], timeout_s: float = 5.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.next(max(0.01, deadline - time.monotonic()))
            if pred(msg):
                return msg
        raise AssertionError("no matching stream message")


def test_glider_stream_carries_only_its_telemetry_events_and_changes(system: dict[str, Any]) -> None:
    with ws_connect(_ws_url(system, "/api/gliders/ta/stream")) as ws:
        frames = Frames(ws)
        seqs = []
        for _ in range(5):
            msg = frames.until(lambda m: m["kind"] == "telemetry")
            assert msg["glider"] == "ta" and msg["data"]["glider"] == "ta"
            seqs.append(msg["data"]["seq"])
        assert seqs == sorted(seqs) and len(set(seqs)) == 5
        r = system["http"].put("/api/gliders/ta/weights", json={"w1": 1.0, "w2": 0.2}, headers=AUTH)
        cmd_id = r.json()["cmd_id"]
        ack = frames.until(lambda m: m["kind"] == "event" and m["data"].get("cmd_id") == cmd_id)
        assert ack["data"]["ok"] is True
        change = frames.until(lambda m: m["kind"] == "change")
        assert change["data"]["cmd_id"] == cmd_id
        tick = frames.until(lambda m: m["kind"] == "tick", 3.0)
        assert tick["data"]["dropped"] == 0


def test_fleet_stream_carries_every_glider(system: dict[str, Any]) -> None:
    with ws_connect(_ws_url(system, "/api/stream")) as ws:
        frames = Frames(ws)
        seen: set[str] = set()
        deadline = time.monotonic() + 5.0
        while not set(GLIDERS) <= seen and time.monotonic() < deadline:
            msg = frames.next(5.0)
            if msg["kind"] == "telemetry":
                seen.add(msg["glider"])
        assert set(GLIDERS) <= seen


def test_stream_of_an_invalid_id_is_refused(system: dict[str, Any]) -> None:
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus) as err:
        ws_connect(_ws_url(system, "/api/gliders/Bad%20Id/stream"))
    assert err.value.response.status_code == 403


def test_slow_client_queue_drops_the_oldest_and_counts() -> None:
    client = StreamClient(None, maxsize=3)
    for i in range(5):
        client.offer(str(i))
    assert client.dropped == 2
    assert [client.queue.get_nowait() for _ in range(3)] == ["2", "3", "4"]


def test_malformed_bus_messages_are_dropped_and_counted(system: dict[str, Any]) -> None:
    http = system["http"]
    before = http.get("/api/health").json()["malformed"]
    bus: zenoh.Session = system["vehicle_bus"]
    bus.put(telemetry_key("ta"), b"{not json")
    bus.put(telemetry_key("ta"), json.dumps({"glider": "ta", "seq": -1}))
    wait_for(lambda: http.get("/api/health").json()["malformed"] >= before + 2, 5.0, "the malformed count")
    assert _row(http, "ta")["alive"] is True


# --- docs and the panel ---------------------------------------------------------------------------------------
def test_openapi_documents_routes_bounds_and_bearer_auth(system: dict[str, Any]) -> None:
    http = system["http"]
    page = http.get("/docs")
    assert page.status_code == 200 and "/vendor/swagger-ui/swagger-ui-bundle.js" in page.text
    assert "cdn" not in page.text.lower(), "nothing is fetched from outside"
    assert http.get("/vendor/swagger-ui/swagger-ui-bundle.js").status_code == 200
    spec = http.get("/openapi.json").json()
    for path in ["/api/health", "/api/gliders", "/api/gliders/{glider}", "/api/gliders/{glider}/weights",
                 "/api/gliders/{glider}/reference", "/api/gliders/{glider}/controller",
                 "/api/gliders/{glider}/manual", "/api/gliders/{glider}/estimator", "/api/history",
                 "/api/gliders/{glider}/history"]:
        assert path in spec["paths"], path
    scheme = next(iter(spec["components"]["securitySchemes"].values()))
    assert scheme["type"] == "http" and scheme["scheme"] == "bearer"
    w2 = spec["components"]["schemas"]["WeightsBody"]["properties"]["w2"]
    assert w2["maximum"] == WEIGHT_MAX and w2["minimum"] == 0
    assert "504" in spec["paths"]["/api/gliders/{glider}/weights"]["put"]["responses"]


def test_panel_and_its_uplot_are_served_locally(system: dict[str, Any]) -> None:
    http = system["http"]
    page = http.get("/")
    assert page.status_code == 200 and '<script type="module" src="main.js">' in page.text
    assert http.get("/main.js").headers["content-type"].startswith("text/javascript")
    uplot = http.get("/vendor/uplot/uPlot.esm.js")
    assert uplot.status_code == 200 and "export" in uplot.text


# --- settings -------------------------------------------------------------------------------------------------
def test_settings_generate_a_secret_token_and_the_app_refuses_none(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GLIDER_TOKEN", raising=False)
    s = Settings()
    assert s.host == "127.0.0.1" and s.token is None
    with_token = s.with_token()
    secret = with_token.token.get_secret_value()  # type: ignore[union-attr]
    assert len(secret) >= 24 and secret not in repr(with_token)
    assert with_token.dashboard_url(8123) == f"http://127.0.0.1:8123/#token={secret}"
    monkeypatch.setenv("GLIDER_TOKEN", "from-the-environment")
    assert Settings().with_token().token.get_secret_value() == "from-the-environment"  # type: ignore[union-attr]
    with open_session(ZenohOptions()) as session, pytest.raises(ValueError, match="token"):
        create_app(s, session)


def test_more_routers_and_cors_for_the_rerun_viewer() -> None:
    """Room for the recorder: its routers plug in without touching the app; CORS only for the given origins."""
    dives = APIRouter()

    @dives.get("/api/dives")
    def list_dives(request: Request) -> dict[str, int]:
        return {"history": len(request.app.state.history)}

    viewer = "http://127.0.0.1:9090"
    settings = Settings(token=TOKEN, cors_origins=[viewer])  # type: ignore[arg-type]
    with open_session(ZenohOptions()) as session, TestClient(create_app(settings, session, routers=[dives]),
                                                                 base_url="http://127.0.0.1") as c:
        r = c.get("/api/dives", headers={"Origin": viewer})
        assert r.json() == {"history": 0} and r.headers["access-control-allow-origin"] == viewer
        assert "access-control-allow-origin" not in c.get("/api/dives", headers={"Origin": "http://evil"}).headers
        assert "/api/dives" in c.get("/openapi.json").json()["paths"]
