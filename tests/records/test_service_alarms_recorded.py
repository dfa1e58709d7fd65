"""The service's own alarms (stale, lost: not on the bus) kept in the dive's events by the recorder beside it."""
from __future__ import annotations

import json
from pathlib import Path

import httpx2 as httpx
import pytest
from support import HoldableClock, ServiceThread, free_port, wait_for

from server.bus import ZenohOptions, open_session
from server.records.catalog import Catalog
from server.records.recorder import Recorder, RecorderOptions
from server.service.app import create_app
from server.service.settings import Settings

pytestmark = pytest.mark.timeout(120)
TOKEN = "recorded-alarm-token-0123456789"


def test_a_stale_alarm_of_the_service_is_in_the_dive_events(tmp_path: Path) -> None:
    from server.vehicle.runtime import start_fleet

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohOptions(listen=(endpoint,))) as service_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as vehicle_bus:
        recorder = Recorder(service_bus, tmp_path, Catalog(tmp_path / "catalog.sqlite"), None,
                            RecorderOptions(query_config=False)).start()
        clock = HoldableClock()
        fleet = start_fleet(vehicle_bus, ["ra-1"], clock=clock)
        app = create_app(Settings(token=TOKEN), service_bus, alarm_listeners=[recorder.note_alarm])
        try:
            with ServiceThread(app) as svc, httpx.Client(base_url=svc.url, timeout=10.0) as http:
                auth = {"Authorization": f"Bearer {TOKEN}"}
                wait_for(lambda: any(g["glider"] == "ra-1" for g in http.get("/api/gliders").json()), 20.0)
                assert http.put("/api/gliders/ra-1/alarms", json={"stale_s": 0.5}, headers=auth).status_code == 200
                # listed (liveliness) before its first record may have arrived: wait for the record's dive
                tel = lambda: http.get("/api/gliders/ra-1").json()["telemetry"] or {}  # noqa: E731
                dive = wait_for(lambda: tel().get("dive"), 10.0)
                clock.held.set()  # the vehicle goes silent: the service raises "stale"
                wait_for(lambda: any(a["alarm"] == "stale" for a in http.get("/api/alarms").json()), 20.0)
                events = tmp_path / "dives" / dive / "events.jsonl"
                line = wait_for(lambda: next((json.loads(x) for x in events.read_text().splitlines()
                                              if '"alarm"' in x and '"stale"' in x), None), 10.0)
                clock.held.clear()
                wait_for(lambda: not any(a["alarm"] == "stale" for a in http.get("/api/alarms").json()), 20.0)
                cleared = wait_for(lambda: [json.loads(x) for x in events.read_text().splitlines()
                                            if '"stale"' in x and '"active":false' in x], 10.0)
        finally:
            clock.held.clear()
            fleet.stop()
            recorder.stop()
    assert line["type"] == "alarm" and line["active"] is True and line["level"] == "warning"
    assert line["glider"] == "ra-1" and line["t_s"] > 0.0, "placed at the glider's last step"
    assert cleared and cleared[0]["wall_time"] > line["wall_time"]
