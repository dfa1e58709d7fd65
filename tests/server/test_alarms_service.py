"""Alarms at the operator service: thresholds by REST (audited), the vehicle's alarms in force with acknowledge,
and the service's own presence alarms (stale, lost) — a real uvicorn server and real vehicles on Zenoh."""
from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx2 as httpx
import pytest
from support import HoldableClock, ServiceThread, free_port, wait_for

from server import schema
from server.bus import ZenohOptions, open_session
from server.service.app import create_app
from server.service.settings import Settings
from server.vehicle.runtime import start_fleet

pytestmark = pytest.mark.timeout(120)

TOKEN = "alarm-test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def system() -> Iterator[dict[str, Any]]:
    """The service, glider ``al-1`` at real time, and ``al-2`` on a clock the test holds (alive, but silent
    once the test stops releasing it)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    with open_session(ZenohOptions(listen=(endpoint,))) as service_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as vehicle_bus:
        live = start_fleet(vehicle_bus, ["al-1"], speed=1.0)
        clock = HoldableClock()
        held = start_fleet(vehicle_bus, ["al-2"], clock=clock)
        app = create_app(Settings(token=TOKEN), service_bus)  # type: ignore[arg-type]
        try:
            with ServiceThread(app, port) as svc, httpx.Client(base_url=svc.url, timeout=10.0) as http:
                wait_for(lambda: {g["glider"] for g in http.get("/api/gliders").json()} >= {"al-1", "al-2"}, 20.0)
                yield {"http": http, "held": held, "clock": clock}
        finally:
            clock.held.clear()
            live.stop()
            held.stop()


def alarms(http: httpx.Client, glider: str) -> dict[str, dict[str, Any]]:
    return {a["alarm"]: a for a in http.get("/api/alarms", params={"glider": glider}).json()}


def test_thresholds_are_set_by_rest_audited_and_bounded(system: dict[str, Any]) -> None:
    http = system["http"]
    r = http.put("/api/gliders/al-1/alarms", json={"heading_error_deg": 25.0, "heading_error_s": 90}, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["changes"] == {"alarms.heading_error_deg": {"old": 10.0, "new": 25.0},
                                   "alarms.heading_error_s": {"old": 60.0, "new": 90.0}}
    rec = http.get("/api/history").json()[-1]
    assert rec["type"] == "alarms" and rec["glider"] == "al-1" and rec["cmd_id"] == r.json()["cmd_id"]
    assert http.get("/api/gliders/al-1").json()["config"]["alarms"]["heading_error_deg"] == 25.0
    assert http.put("/api/gliders/al-1/alarms", json={"heading_error_deg": 25.0}).status_code == 401
    bad = http.put("/api/gliders/al-1/alarms", json={"saturated_s": 0}, headers=AUTH)
    assert bad.status_code == 422 and "saturated_s" in bad.text
    assert http.put("/api/gliders/al-1/alarms", json={}, headers=AUTH).status_code == 422
    assert http.put("/api/gliders/nobody/alarms", json={"stale_s": 3}, headers=AUTH).status_code == 404


def test_a_vehicle_alarm_is_listed_acknowledged_and_cleared(system: dict[str, Any]) -> None:
    http = system["http"]
    assert http.put("/api/gliders/al-1/alarms", json={"saturated_s": 0.5}, headers=AUTH).status_code == 200
    assert http.post("/api/gliders/al-1/alarms/input_saturated/ack", headers=AUTH).status_code == 404, \
        "not in force yet"
    assert http.put("/api/gliders/al-1/manual", json={"u_m": -schema.U_MAX_M}, headers=AUTH).status_code == 200
    alarm = wait_for(lambda: alarms(http, "al-1").get("input_saturated"), 20.0, "the saturation alarm")
    assert alarm["level"] == "warning" and "at its limit" in alarm["detail"] and alarm["acked_by"] is None
    row = next(g for g in http.get("/api/gliders").json() if g["glider"] == "al-1")
    assert [a["alarm"] for a in row["alarms"]] == ["input_saturated"]

    assert http.post("/api/gliders/al-1/alarms/input_saturated/ack").status_code == 401
    acked = http.post("/api/gliders/al-1/alarms/input_saturated/ack", headers={**AUTH, "X-Client": "pilot-a"})
    assert acked.status_code == 200 and "pilot-a" in acked.json()["acked_by"]
    assert "pilot-a" in alarms(http, "al-1")["input_saturated"]["acked_by"], "acknowledged, still in force"
    assert http.post("/api/gliders/al-1/alarms/no_such/ack", headers=AUTH).status_code == 422

    assert http.put("/api/gliders/al-1/controller", json={"enabled": True}, headers=AUTH).status_code == 200
    wait_for(lambda: "input_saturated" not in alarms(http, "al-1"), 20.0, "the alarm to clear")


def test_the_service_raises_stale_then_lost(system: dict[str, Any]) -> None:
    http, held, clock = system["http"], system["held"], system["clock"]
    assert http.put("/api/gliders/al-2/alarms", json={"stale_s": 0.5}, headers=AUTH).status_code == 200
    assert "stale" not in alarms(http, "al-2")
    clock.held.set()  # no more ticks: al-2 stays on the bus (alive) but publishes nothing
    stale = wait_for(lambda: alarms(http, "al-2").get("stale"), 20.0, "stale")
    assert stale["level"] == "warning" and "0.5 s" in stale["detail"]
    held.stop()  # the vehicle withdraws its liveliness token
    lost = wait_for(lambda: alarms(http, "al-2").get("lost"), 20.0, "lost")
    assert lost["level"] == "critical"
    assert "stale" not in alarms(http, "al-2"), "lost supersedes stale"
    assert http.get("/api/alarms").json()[0]["alarm"] == "lost", "most severe first"
