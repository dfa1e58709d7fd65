"""Hostile input against the operator service (issue 11): spoofing on the bus, floods, hostile pages and clients.

One module-scoped system like tests/server/test_api.py: the service's Zenoh session listens on a free loopback
port, a vehicle session runs real simulated gliders, an *attacker* session joins the same bus, and the app is
served by real uvicorn with the options ``glider serve`` uses (``UVICORN_OPTIONS``).
"""
from __future__ import annotations

import asyncio
import json
import logging
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx2 as httpx
import pytest
import zenoh
from support import ServiceThread, free_port, wait_for
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.frames import Frame, Opcode
from websockets.sync.client import connect as ws_connect

from server.bus import ZenohOptions, open_session
from server.ingest import BusIngest, KeyedMailbox
from server.schema import AckEvent, Change, NoticeEvent, alive_key, cmd_key, config_key, event_key, telemetry_key
from server.service.app import create_app
from server.service.history import ChangeHistory
from server.service.ingest import LoopHandover
from server.service.settings import Settings

pytestmark = pytest.mark.timeout(90)

TOKEN = "hostile-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
GLIDERS = ["ha", "hb"]
FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


@pytest.fixture(scope="module")
def system() -> Iterator[dict[str, Any]]:
    from server.vehicle.runtime import start_fleet

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohOptions(listen=(endpoint,))) as service_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as vehicle_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as attacker:
        fleet = start_fleet(vehicle_bus, GLIDERS, scenario="calm", speed=1.0, seed=3)
        history = ChangeHistory()
        settings = Settings(token=TOKEN, ack_timeout_s=1.5, config_timeout_s=0.5)  # type: ignore[arg-type]
        app = create_app(settings, service_bus, history)
        with ServiceThread(app, free_port()) as svc, httpx.Client(base_url=svc.url, timeout=10.0) as http:
            try:
                seen = lambda: {g["glider"] for g in http.get("/api/gliders").json()} >= set(GLIDERS)  # noqa: E731
                wait_for(seen, 20.0, "the gliders in /api/gliders")
                yield {"http": http, "url": svc.url, "history": history, "attacker": attacker,
                       "vehicle_bus": vehicle_bus}
            finally:
                fleet.stop()


def _health(system: dict[str, Any]) -> dict[str, Any]:
    return system["http"].get("/api/health").json()  # type: ignore[no-any-return]


def _notices(system: dict[str, Any], kind: str) -> int:
    return int(_health(system)["notices"].get(kind, 0))


def _telemetry(system: dict[str, Any], glider: str) -> dict[str, Any]:
    return system["http"].get(f"/api/gliders/{glider}").json()["telemetry"]  # type: ignore[no-any-return]


def _fixture(name: str) -> dict[str, Any]:
    return json.loads((FIXTURES / name).read_text())  # type: ignore[no-any-return]


# --- 1. the embedded bus listens on loopback only ---------------------------------------------------------------
def _listening() -> set[tuple[str, int]]:
    """This process's listening TCP sockets as (hex address, port), from /proc."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = set()
    for table in ("/proc/self/net/tcp", "/proc/self/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            cols = line.split()
            if cols[3] == "0A" and cols[9] in inodes:  # 0A: LISTEN
                addr, port = cols[1].split(":")
                found.add((addr, int(port, 16)))
    return found


LOOPBACK_HEX = {"0100007F", "00000000000000000000000001000000"}  # 127.0.0.1 and ::1 as /proc spells them


def test_a_default_session_listens_on_loopback_only(caplog: pytest.LogCaptureFixture) -> None:
    """``glider up`` opens its embedded bus with the default options: nobody beyond this machine can join."""
    before = _listening()
    with open_session(ZenohOptions()):
        new = _listening() - before
        assert new, "the peer listens somewhere (for other local processes)"
        assert {addr for addr, _ in new} <= LOOPBACK_HEX, f"listening beyond loopback: {new}"
    with caplog.at_level(logging.WARNING, logger="server.bus"), \
            open_session(ZenohOptions(listen=(f"tcp/0.0.0.0:{free_port()}",))):
        pass
    assert any("beyond loopback" in r.getMessage() for r in caplog.records), "an open bus is said out loud"


# --- 2. forged acks do not settle writes ------------------------------------------------------------------------
def test_a_forged_ack_racing_the_vehicle_never_enters_the_history(system: dict[str, Any]) -> None:
    """An attacker sees every command and answers at once with invented changes; whichever ack comes first, the
    invented value never reaches the history, and the second, different ack is a spoofing notice."""
    attacker: zenoh.Session = system["attacker"]
    invented = 777.0

    def forge(sample: zenoh.Sample) -> None:
        cmd = json.loads(sample.payload.to_bytes())
        ack = AckEvent(glider="ha", t_s=0.0, wall_time=time.time(), cmd_id=cmd["id"], ok=True,
                       changes={"w2": Change(old=0.1, new=invented)})
        attacker.put(event_key("ha"), ack.model_dump_json())

    before = _notices(system, "ack_conflict")
    sub = attacker.declare_subscriber(cmd_key("ha"), forge)
    try:
        r = system["http"].put("/api/gliders/ha/weights", json={"w1": 1.0, "w2": 0.42}, headers=AUTH)
        assert r.status_code in (200, 502), r.text
        if r.status_code == 200:  # the vehicle's ack came first and its config confirmed it
            assert r.json()["changes"]["w2"]["new"] == 0.42
        wait_for(lambda: _notices(system, "ack_conflict") > before, 5.0, "the spoofing notice")
    finally:
        sub.undeclare()
    assert all(rec.changes.get("w2", Change()).new != invented for rec in system["history"].records())
    glider = system["http"].get("/api/gliders/ha").json()
    assert any(n["type"] == "ack_conflict" for n in glider["notices"])


def test_an_ack_the_config_does_not_confirm_is_502_and_no_change(system: dict[str, Any]) -> None:
    """A forged ack that arrives first (the responder below acks late, as a busy vehicle may) is not taken on its
    word: the config reply does not show it, so the write is 502, nothing is recorded, and the vehicle's own
    (late, different) ack is a second notice."""
    bus: zenoh.Session = system["vehicle_bus"]
    attacker: zenoh.Session = system["attacker"]
    glider = "hslow"
    config = {**_fixture("config.json"), "glider": glider, "w1": 1.0, "w2": 0.1}

    def vehicle_acks_late(sample: zenoh.Sample) -> None:
        cmd = json.loads(sample.payload.to_bytes())
        threading.Timer(0.3, lambda: bus.put(event_key(glider), AckEvent(
            glider=glider, t_s=0.0, wall_time=time.time(), cmd_id=cmd["id"], ok=True,
            changes={"w1": Change(old=1.0, new=1.0), "w2": Change(old=0.1, new=0.1)}).model_dump_json())).start()

    def forge(sample: zenoh.Sample) -> None:
        cmd = json.loads(sample.payload.to_bytes())
        attacker.put(event_key(glider), AckEvent(
            glider=glider, t_s=0.0, wall_time=time.time(), cmd_id=cmd["id"], ok=True,
            changes={"w1": Change(old=1.0, new=5.0), "w2": Change(old=0.1, new=0.5)}).model_dump_json())

    token = bus.liveliness().declare_token(alive_key(glider))
    entities = [bus.declare_subscriber(cmd_key(glider), vehicle_acks_late),
                bus.declare_queryable(config_key(glider),
                                      lambda q: q.reply(config_key(glider), json.dumps(config))),
                attacker.declare_subscriber(cmd_key(glider), forge)]
    try:
        wait_for(lambda: system["http"].get(f"/api/gliders/{glider}").status_code == 200, 5.0, "the responder")
        conflicts = _notices(system, "ack_conflict")
        r = system["http"].put(f"/api/gliders/{glider}/weights", json={"w1": 5.0, "w2": 0.5}, headers=AUTH)
        assert r.status_code == 502, r.text
        assert "w1 = 5.0" in r.json()["detail"]["error"] and r.json()["detail"]["cmd_id"]
        assert not system["http"].get(f"/api/gliders/{glider}/history").json()
        wait_for(lambda: _notices(system, "ack_conflict") > conflicts, 5.0, "the late, different ack's notice")
        assert _notices(system, "ack_unconfirmed") >= 1
    finally:
        for e in entities:
            e.undeclare()
        token.undeclare()


# --- 3. spoofed telemetry, events and config replies ------------------------------------------------------------
def test_an_event_whose_glider_is_not_its_key_is_dropped_and_counted(system: dict[str, Any]) -> None:
    attacker: zenoh.Session = system["attacker"]
    before = _health(system)["mismatched"]
    notice = NoticeEvent(type="error", glider="hb", t_s=0.0, wall_time=time.time(), detail="spoofed-by-test")
    attacker.put(event_key("ha"), notice.model_dump_json())
    tel = {**_fixture("telemetry.json"), "glider": "hb"}
    attacker.put(telemetry_key("ha"), json.dumps(tel))
    wait_for(lambda: _health(system)["mismatched"] >= before + 2, 5.0, "the mismatch count")
    events = system["http"].get("/api/gliders/ha").json()["events"]
    assert not [e for e in events if e.get("detail") == "spoofed-by-test"]


def test_conflicting_config_replies_are_a_notice_not_an_overwrite(system: dict[str, Any]) -> None:
    http, attacker = system["http"], system["attacker"]
    genuine = wait_for(lambda: http.get("/api/gliders/hb").json()["config"], 5.0, "hb's config")
    rogue = {**genuine, "w1": 999.0}
    before = _notices(system, "config_conflict")
    q = attacker.declare_queryable(config_key("hb"), lambda qr: qr.reply(config_key("hb"), json.dumps(rogue)))
    try:
        body = http.get("/api/gliders/hb").json()
        assert body["config"]["w1"] != 999.0, "the rogue's reply never becomes the glider's config"
        assert _notices(system, "config_conflict") > before
        assert any(n["type"] == "config_conflict" for n in body["notices"])
    finally:
        q.undeclare()


def _fleet_app(**settings: Any) -> tuple[Any, zenoh.Session]:
    session = open_session(ZenohOptions())
    return create_app(Settings(token=TOKEN, **settings), session), session  # type: ignore[arg-type]


def test_the_fleet_has_a_maximum_and_forgets_the_silent() -> None:
    """100 fake ids on a fleet of at most 5: 5 entries, the rest refused and counted; with neither liveliness nor
    messages for prune_after_s they are forgotten, while a glider with liveliness stays."""
    from fastapi.testclient import TestClient

    app, session = _fleet_app(max_gliders=5, prune_after_s=0.5)
    tel = _fixture("telemetry.json")
    try:
        with TestClient(app, base_url="http://127.0.0.1") as c:
            token = session.liveliness().declare_token(alive_key("keeper"))
            wait_for(lambda: c.get("/api/health").json()["gliders"] == 1, 5.0, "the keeper")
            for i in range(100):
                session.put(telemetry_key(f"fake-{i}"), json.dumps({**tel, "glider": f"fake-{i}"}))
            # Each of the 100 is admitted (4, beside the keeper), refused at the maximum, or dropped unparsed (an
            # unknown glider's key past the ingest's per-drain bound): counted either way.
            refused = lambda h: h["refused_gliders"] + h["bus_dropped"]  # noqa: E731
            counted = lambda: refused(h := c.get("/api/health").json()) >= 96 and h  # noqa: E731
            health = wait_for(counted, 5.0, "the refusals")
            assert refused(health) == 96 and health["refused_gliders"] > 0
            assert health["gliders"] == 5 and health["max_gliders"] == 5
            wait_for(lambda: c.get("/api/health").json()["pruned"] >= 4, 10.0, "the silent ones pruned")
            assert [g["glider"] for g in c.get("/api/gliders").json()] == ["keeper"]
            # Their "lost" alarms (telemetry without liveliness) go with them, or a flood of ids would pile up.
            wait_for(lambda: {a["glider"] for a in c.get("/api/alarms").json()} <= {"keeper"}, 5.0,
                     "the pruned gliders' alarms cleared")
            token.undeclare()
    finally:
        session.close()


# --- 4. a flood is bounded per key and parsed off the loop ------------------------------------------------------
def test_the_mailbox_drops_the_oldest_per_key_and_refuses_new_keys_past_its_bound() -> None:
    box = KeyedMailbox(per_key=3, max_keys=2)
    for i in range(5):
        box.offer("glider/a/telemetry", i)
    box.offer("glider/b/telemetry", "b0")
    box.offer("glider/c/telemetry", "c0")  # a third key: refused
    assert box.dropped == 3
    assert box.drain() == [("glider/a/telemetry", 2), ("glider/a/telemetry", 3), ("glider/a/telemetry", 4),
                           ("glider/b/telemetry", "b0")]


def test_a_stalled_loop_leaves_the_flood_in_bounded_queues_and_the_other_reader_goes_on() -> None:
    """While the loop has not applied a batch, no other is handed to it: what the ingest thread parses meanwhile
    waits for the loop bounded per key (the oldest dropped, counted), never in the loop's queue, and the ingest's
    other sink (the recorder's, in ``glider serve``) gets every batch without waiting for the loop. Parsing runs
    on the ingest thread, not on the loop."""
    loop = asyncio.new_event_loop()  # never run: the loop is "stalled"
    applied: list[tuple[str, int]] = []
    handover = LoopHandover(loop, lambda batch: applied.append((threading.current_thread().name, len(batch))),
                            per_key=8)
    other: list[Any] = []
    ingest = BusIngest([other.extend, handover], per_key=32).start()
    try:
        ingest.mailbox.offer("glider/x/telemetry", b"{junk")
        ingest.wake()
        wait_for(lambda: handover.busy, 5.0, "the first batch handed to the loop")
        for i in range(10_000):
            ingest.mailbox.offer("glider/x/telemetry", b"junk %d" % i)
        assert len(ingest.mailbox) == 32 and ingest.mailbox.dropped == 10_000 - 32
        ingest.wake()
        wait_for(lambda: len(other) == 33, 5.0, "the other sink to get every parsed message")
        assert len(handover.waiting) == 8 and handover.waiting.dropped == 33 - 8
        assert applied == []
        loop.call_soon(loop.stop)
        loop.run_forever()  # runs the one hand-over scheduled: it takes all that waits
        assert applied == [("MainThread", 8)] and not handover.busy
    finally:
        ingest.stop()
        loop.close()


def test_a_junk_flood_is_counted_and_the_real_gliders_stay_fresh(system: dict[str, Any]) -> None:
    http, attacker = system["http"], system["attacker"]
    before = _health(system)
    for i in range(20_000):
        attacker.put(telemetry_key("ha" if i % 2 else f"junk-{i % 500}"), b"\x00junk")
    attacker.put(telemetry_key("ha"), b"x" * 100_000)  # oversize: refused before any copy
    wait_for(lambda: _health(system)["bus_oversize"] > before["bus_oversize"], 10.0, "the oversize count")
    after = _health(system)
    assert after["malformed"] + after["bus_dropped"] > before["malformed"] + before["bus_dropped"]
    assert not [g for g in http.get("/api/gliders").json() if g["glider"].startswith("junk-")], "no glider"
    wait_for(lambda: not next(g for g in http.get("/api/gliders").json() if g["glider"] == "ha")["stale"], 15.0,
             "ha fresh after the flood")


# --- 5. streams: small messages, no compression, proper close codes ---------------------------------------------
def _ws(system: dict[str, Any], path: str = "/api/stream", **kw: Any) -> Any:
    return ws_connect(system["url"].replace("http://", "ws://") + path, **kw)


def _close_code(ws: Any) -> int | None:
    with pytest.raises(ConnectionClosed):
        while True:
            ws.recv(timeout=5.0)
    return ws.close_code  # type: ignore[no-any-return]


def test_streams_negotiate_no_compression_and_cap_client_messages(system: dict[str, Any]) -> None:
    with _ws(system) as ws:  # the client offers permessage-deflate by default
        assert ws.protocol.extensions == []
        ws.send("x" * 100_000)
        assert _close_code(ws) == 1009


def test_a_binary_message_closes_the_stream_with_1003(system: dict[str, Any]) -> None:
    with _ws(system) as ws:
        ws.send(b"\x00\x01\x02")
        assert _close_code(ws) == 1003


def test_invalid_utf8_closes_with_1007_and_a_warning_not_a_traceback(system: dict[str, Any],
                                                                      caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        for _ in range(3):
            with _ws(system) as ws:
                with ws.protocol_mutex:  # a raw frame: the client library itself never sends invalid UTF-8
                    ws.protocol.send_frame(Frame(Opcode.TEXT, b"\xff\xfe"))
                    ws.send_data()
                assert _close_code(ws) == 1007
    assert not [r for r in caplog.records if r.exc_info], "no traceback"
    assert len([r for r in caplog.records if "invalid UTF-8" in r.getMessage()]) == 1, "one, rate-limited"


# --- 6. strict types on every body ------------------------------------------------------------------------------
@pytest.mark.parametrize(("method", "path", "body", "field"), [
    ("PUT", "controller", {"enabled": "off"}, "enabled"),
    ("PUT", "controller", {"enabled": 0}, "enabled"),
    ("PUT", "reference", {"heading_deg": True}, "heading_deg"),
    ("PUT", "reference", {"yaw_rad": "0.5"}, "yaw_rad"),
    ("PUT", "weights", {"w1": True, "w2": 0.1}, "w1"),
    ("PUT", "weights", {"w1": 1.0, "w2": "0.1"}, "w2"),
    ("PUT", "manual", {"u_m": False}, "u_m"),
    ("POST", "estimator", {"reset": "yes"}, "reset"),
    ("POST", "estimator", {"forgetting": True}, "forgetting"),
    ("PUT", "alarms", {"stale_s": True}, "stale_s"),
    ("PUT", "alarms", {"solver_hold_steps": "5"}, "solver_hold_steps"),
])
def test_a_string_is_not_a_bool_and_a_bool_is_not_a_number(system: dict[str, Any], method: str, path: str,
                                                          body: dict[str, Any], field: str) -> None:
    r = system["http"].request(method, f"/api/gliders/hb/{path}", json=body, headers=AUTH)
    assert r.status_code == 422, r.text
    assert ["body", field] in [e["loc"] for e in r.json()["detail"]]


def test_a_string_never_switches_the_mpc_off(system: dict[str, Any]) -> None:
    before = len(system["history"].records(glider="hb"))
    system["http"].put("/api/gliders/hb/controller", json={"enabled": "off"}, headers=AUTH)
    assert _telemetry(system, "hb")["mode"] == "auto"
    assert len(system["history"].records(glider="hb")) == before


# --- 7. authentication comes first ------------------------------------------------------------------------------
@pytest.mark.parametrize("content", [b"{not json", b"", b"[1, 2", b'{"w1": true}'])
def test_without_the_token_any_body_is_401(system: dict[str, Any], content: bytes) -> None:
    r = system["http"].put("/api/gliders/ha/weights", content=content,
                           headers={"Content-Type": "application/json"})
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"


# --- 8. the OpenAPI document states every answer and rule -------------------------------------------------------
def test_openapi_documents_400_404_and_the_cross_field_rules(system: dict[str, Any]) -> None:
    spec = system["http"].get("/openapi.json").json()
    for path, ops in spec["paths"].items():
        for op in ops.values():
            assert "400" in op["responses"], f"{path}: the Host refusal"
    assert "404" in spec["paths"]["/api/gliders/{glider}"]["get"]["responses"]
    assert "502" in spec["paths"]["/api/gliders/{glider}/weights"]["put"]["responses"]
    schemas = spec["components"]["schemas"]
    assert schemas["WeightsBody"]["anyOf"] == [{"properties": {"w1": {"exclusiveMinimum": 0}}},
                                               {"properties": {"w2": {"exclusiveMinimum": 0}}}]
    assert [b["required"] for b in schemas["ReferenceBody"]["oneOf"]] == [["heading_deg"], ["yaw_rad"]]


# --- 9. Host and Origin -----------------------------------------------------------------------------------------
def test_a_foreign_host_is_refused_on_every_request(system: dict[str, Any]) -> None:
    http = system["http"]
    for path in ["/api/health", "/", "/openapi.json", "/api/gliders/ha"]:
        r = http.get(path, headers={"Host": "evil.example:8000"})
        assert r.status_code == 400, path
    assert http.get("/api/health", headers={"Host": "localhost"}).status_code == 200
    with pytest.raises(InvalidStatus) as err:
        _ws(system, additional_headers={"Host": "rebound.example"})
    assert err.value.response.status_code == 403


def test_a_stream_from_a_foreign_origin_is_refused(system: dict[str, Any]) -> None:
    with pytest.raises(InvalidStatus) as err:
        _ws(system, origin="http://evil.example")
    assert err.value.response.status_code == 403
    with pytest.raises(InvalidStatus):
        _ws(system, "/api/gliders/ha/stream", origin="null")
    port = system["url"].rsplit(":", 1)[1]
    with _ws(system, origin=f"http://127.0.0.1:{port}") as ws:  # the panel itself
        assert json.loads(ws.recv(timeout=5.0))


def test_the_allowed_names_are_configurable() -> None:
    from fastapi.testclient import TestClient

    app, session = _fleet_app(allowed_hosts=["glider.local"])
    try:
        with TestClient(app, base_url="http://glider.local:8000") as c:
            assert c.get("/api/health").status_code == 200
            assert c.get("/api/health", headers={"Host": "localhost"}).status_code == 400, "the list replaces"
            page = {"Origin": "http://glider.local:8000"}
            with c.websocket_connect("ws://glider.local:8000/api/stream", headers=page) as ws:
                assert json.loads(ws.receive_text())["kind"] == "tick"
    finally:
        session.close()


# --- the panel without `npm ci` ---------------------------------------------------------------------------------
def test_without_node_modules_the_panel_says_to_run_npm_ci(tmp_path: Path,
                                                           caplog: pytest.LogCaptureFixture) -> None:
    from fastapi.testclient import TestClient

    web = Path(__file__).resolve().parents[2] / "web"
    bare = tmp_path / "web"
    bare.mkdir()
    for f in web.iterdir():
        if f.is_file():
            (bare / f.name).write_bytes(f.read_bytes())
    with caplog.at_level(logging.WARNING):
        app, session = _fleet_app(web_dir=bare)
    assert any("npm ci" in r.getMessage() for r in caplog.records), "said at start"
    try:
        with TestClient(app, base_url="http://127.0.0.1") as c:
            for path in ["/", "/vendor/uplot/uPlot.esm.js"]:
                r = c.get(path)
                assert r.status_code == 503 and "npm ci" in r.text, path
            assert c.get("/api/health").status_code == 200
            assert c.get("/main.js").status_code == 200
    finally:
        session.close()
