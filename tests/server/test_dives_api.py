"""``/api/dives*``, ``/api/rerun`` and the durable ``/api/history`` over a data folder a real recorder wrote."""
from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from support import free_port, wait_for

from server.bus import ZenohOptions, open_session, put_json
from server.records.archive import DiveArchive
from server.records.catalog import Catalog
from server.records.recorder import Recorder, RecorderOptions
from server.records.rerun_live import RerunLive, RerunOptions
from server.records.telemetry_csv import read_telemetry_csv
from server.schema import DiveEvent, Telemetry, event_key, telemetry_key
from server.service.app import create_app
from server.service.history import ChangeHistory
from server.service.routes.dives import router_for
from server.service.settings import Settings

pytestmark = pytest.mark.timeout(90)
FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "telemetry.json"
TOKEN = "dives-test-token"


def _publish_dive(session: Any, glider: str, dive: str, n: int, end: bool) -> None:
    doc = json.loads(FIXTURE.read_text())
    put_json(session, event_key(glider), DiveEvent(glider=glider, t_s=0.0, wall_time=time.time(), phase="start",
                                                   dive=dive, source="sim"))
    for seq in range(n):
        put_json(session, telemetry_key(glider), Telemetry.model_validate(
            {**doc, "glider": glider, "dive": dive, "seq": seq, "t_s": 0.1 * seq, "wall_time": time.time(),
             "yaw_rad": math.sin(0.1 * seq)}))
    if end:
        put_json(session, event_key(glider), DiveEvent(glider=glider, t_s=0.1 * n, wall_time=time.time(),
                                                       phase="end", dive=dive, source="sim"))


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """A data folder with three dives (two of glider da, one of db) recorded by a real recorder."""
    data = tmp_path_factory.mktemp("data")
    with open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",))) as session:
        catalog = Catalog(data / "catalog.sqlite")
        recorder = Recorder(session, data, catalog, RerunLive(RerunOptions(mode="off")),
                            RecorderOptions(query_config=False, end_grace_s=0.0)).start()
        history = ChangeHistory(catalog)
        history.add_listener(lambda r: recorder.note_change(r.model_dump(mode="json")))
        _publish_dive(session, "da", "da-1", 50, end=True)
        wait_for(lambda: (catalog.dive("da-1") or {}).get("state") == "ended", 20.0, "da-1 to end")
        _publish_dive(session, "db", "db-1", 20, end=True)
        _publish_dive(session, "da", "da-2", 30, end=False)
        wait_for(lambda: recorder.counts["written"] == 100, 20.0, "every row")
        history.append(wall_time=time.time(), glider="da", dive="da-2", cmd_id="c-1", type="weights",
                       request={"w1": 1.0, "w2": 0.4}, changes={"w2": {"old": 0.1, "new": 0.4}},
                       client="127.0.0.1:1 (test)", ack_ms=4.0)
        wait_for(lambda: recorder.counts["changes"] == 1)
        recorder.stop()  # da-2 stays open: interrupted
        app = create_app(Settings(token=TOKEN), session, history,  # type: ignore[arg-type]
                         routers=[router_for(DiveArchive(data, catalog), history)])
        with TestClient(app, base_url="http://127.0.0.1") as client:
            yield {"client": client, "data": data, "catalog": catalog, "session": session}


def test_dives_are_listed_newest_first_and_by_glider(folder: dict[str, Any]) -> None:
    c = folder["client"]
    dives = c.get("/api/dives").json()
    assert [d["dive"] for d in dives] == ["da-2", "db-1", "da-1"]
    assert [(d["state"], d["rows"]) for d in dives] == [("interrupted", 30), ("ended", 20), ("ended", 50)]
    assert [d["dive"] for d in c.get("/api/dives", params={"glider": "da"}).json()] == ["da-2", "da-1"]
    assert [d["dive"] for d in c.get("/api/dives", params={"state": "ended", "limit": 1}).json()] == ["db-1"]
    assert c.get("/api/dives", params={"state": "lost"}).status_code == 422


def test_one_dive_has_its_meta_changes_and_events(folder: dict[str, Any]) -> None:
    body = folder["client"].get("/api/dives/da-2").json()
    assert body["dive"]["glider"] == "da" and body["meta_error"] is None
    assert body["meta"]["rows"] == 30 and body["meta"]["state"] == "interrupted"
    assert [ch["cmd_id"] for ch in body["changes"]] == ["c-1"]
    assert body["events"]["by_type"] == {"dive": 1, "change": 1}
    assert set(body["files"]) == {"telemetry.csv", "events.jsonl", "recording.rrd", "meta.json"}


def test_downloads_whole_and_as_a_time_window(folder: dict[str, Any]) -> None:
    c, data = folder["client"], folder["data"]
    r = c.get("/api/dives/da-1/telemetry.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert r.text == (data / "dives" / "da-1" / "telemetry.csv").read_text()
    window = c.get("/api/dives/da-1/telemetry.csv", params={"from_s": 1.0, "to_s": 2.05})
    recs = list(read_telemetry_csv(__import__("io").StringIO(window.text)))
    assert [r.seq for r in recs] == list(range(10, 21))
    assert c.get("/api/dives/da-1/telemetry.csv", params={"from_s": 3, "to_s": 1}).status_code == 422
    rrd = c.get("/api/dives/da-1/recording.rrd")
    assert rrd.status_code == 200 and rrd.content == (data / "dives" / "da-1" / "recording.rrd").read_bytes()
    events = [json.loads(x) for x in c.get("/api/dives/da-1/events.jsonl").text.splitlines()]
    assert [(e["type"], e["phase"]) for e in events] == [("dive", "start"), ("dive", "end")]


@pytest.mark.parametrize(("path", "codes"), [
    ("/api/dives/nope-1", {404}),
    ("/api/dives/nope-1/telemetry.csv", {404}),
    ("/api/dives/da-1/meta.json", {404}),                         # not a download of the API
    ("/api/dives/a..b/telemetry.csv", {404}),
    ("/api/dives/%2E%2E/telemetry.csv", {404, 422}),
    ("/api/dives/..%2F..%2Fcatalog.sqlite", {404, 422}),
    ("/api/dives/%2E%2E%2F%2E%2E%2Fcatalog.sqlite/telemetry.csv", {404, 422}),
    ("/api/dives/.hidden/events.jsonl", {422}),
    ("/api/dives/da-1%00/telemetry.csv", {404, 422}),
])
def test_unknown_dives_and_names_that_leave_the_folder_are_refused(folder: dict[str, Any], path: str,
                                                                   codes: set[int]) -> None:
    r = folder["client"].get(path)
    assert r.status_code in codes, (path, r.status_code, r.text[:200])
    assert "sqlite" not in r.headers.get("content-type", "")


def test_a_corrupt_meta_json_is_reported_not_fatal(folder: dict[str, Any]) -> None:
    meta = folder["data"] / "dives" / "db-1" / "meta.json"
    good = meta.read_text()
    meta.write_text('{"dive": "db-1", "rows": 2')  # as a disk error or a hand edit could leave it
    try:
        r = folder["client"].get("/api/dives/db-1")
        assert r.status_code == 200
        assert r.json()["meta"] is None and "unreadable" in r.json()["meta_error"]
        assert folder["client"].get("/api/dives/db-1/telemetry.csv").status_code == 200
        assert len(folder["client"].get("/api/dives").json()) == 3
    finally:
        meta.write_text(good)


def test_rerun_info_without_a_live_viewer(folder: dict[str, Any]) -> None:
    assert folder["client"].get("/api/rerun").json()["viewer_url"] is None


def test_the_history_api_survives_a_restart_of_the_service(folder: dict[str, Any], tmp_path: Path) -> None:
    path = tmp_path / "catalog.sqlite"
    body = {"wall_time": 1.0, "glider": "da", "dive": None, "cmd_id": "x", "type": "reference",
            "request": {"yaw_rad": 1.0}, "changes": {"ref_yaw_rad": {"old": 0.0, "new": 1.0}}, "client": "t",
            "ack_ms": 1.0}
    for _ in range(2):  # two service lifetimes on one catalog file
        history = ChangeHistory(Catalog(path))
        history.append(**body)
        app = create_app(Settings(token=TOKEN), folder["session"], history)  # type: ignore[arg-type]
        with TestClient(app, base_url="http://127.0.0.1") as client:
            seqs = [h["seq"] for h in client.get("/api/history").json()]
            glider = [h["seq"] for h in client.get("/api/gliders/da/history").json()]
        history.catalog.close()
    assert seqs == [1, 2] and glider == [1, 2]
