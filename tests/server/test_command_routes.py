"""The command routes (server.service.routes.commands) in process, fast enough for every mutant of them
(docs/testing.md, Mutation testing).

The real app (``create_app``) on a real Zenoh session, through Starlette's in-process client, and one real
vehicle (``start_fleet``) whose autopilot allows 2 mm of travel, on a gated clock that never lets it step: the
vehicle acks on receipt and answers config queries from its pending settings, so every write is answered
without a control step (a step would run the MPC and the estimator inside these tests, and mutmut would then
run them for every mutant of control/). A second glider ``rforged`` is a session of the test's: a liveliness
token, the telemetry the test puts, and the acks and config replies it forges, for what a real vehicle does not
do on demand (a refusal without a reason, an ack nobody confirms, telemetry that already shows new weights when
the ack arrives). test_api.py runs the same routes against a whole system under uvicorn.
"""
from __future__ import annotations

import dataclasses
import json
import math
import re
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from fastapi.testclient import TestClient
from support import free_port, wait_for, wait_matched
from test_vehicle_commands import GateClock

from server.bus import ZenohOptions, open_session
from server.schema import (
    AckEvent,
    Change,
    SettingCost,
    Telemetry,
    alive_key,
    cmd_key,
    config_key,
    event_key,
    telemetry_key,
)
from server.service.app import create_app
from server.service.auth import User, Users, token_digest
from server.service.history import ChangeHistory
from server.service.settings import Settings

pytestmark = pytest.mark.timeout(90)

TOKEN = "routes-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
GLIDER, FORGED = "rc", "rforged"
ACK_TIMEOUT_S = 1.5
ALICE, OLGA = "alice-token-0123456789", "olga-token-0123456789"


@pytest.fixture(scope="module")
def system() -> Iterator[dict[str, Any]]:
    from server.vehicle.runtime import VehicleOptions, pilot_config, start_fleet

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohOptions(listen=(endpoint,))) as service_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as vehicle_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as forger:
        tight = dataclasses.replace(pilot_config("recommended"), u_max_m=0.002)
        fleet = start_fleet(vehicle_bus, [GLIDER], pilot=tight, clock=GateClock(),
                            options=VehicleOptions(cmd_queue=1000, cmds_per_step=1000))
        token = forger.liveliness().declare_token(alive_key(FORGED))
        history = ChangeHistory()
        settings = Settings(token=TOKEN, ack_timeout_s=ACK_TIMEOUT_S, config_timeout_s=0.3)  # type: ignore[arg-type]
        app = create_app(settings, service_bus, history)
        app.state.users = Users({token_digest(TOKEN): User("operator", "admin"),     # as --auth FILE would
                                 token_digest(ALICE): User("alice", "operator"),
                                 token_digest(OLGA): User("olga", "observer")})
        try:
            with TestClient(app, base_url="http://127.0.0.1") as http:
                for g in (GLIDER, FORGED):
                    wait_for(lambda g=g: http.get(f"/api/gliders/{g}").status_code == 200, 20.0, f"glider {g}")
                wait_matched(service_bus, cmd_key(GLIDER))
                wait_matched(forger, telemetry_key(FORGED), event_key(FORGED))
                _check_auth_first(http)
                yield {"http": http, "history": history, "app": app, "forger": forger, "service_bus": service_bus}
        finally:
            token.undeclare()
            fleet.stop()


def test_the_gliders_are_known_and_the_vehicle_has_not_stepped(system: dict[str, Any]) -> None:
    """Every test here leaves the vehicle as it found it or reads the state it starts from: mutmut runs a mutant's
    tests fastest first, not in this order."""
    for g in (GLIDER, FORGED):
        assert _detail(system["http"], g)["glider"] == g
    assert _detail(system["http"], GLIDER)["telemetry"] is None


def _check_auth_first(http: TestClient) -> None:
    """The routes' auth-first wrapper is built with the app, in this fixture, so mutmut counts it against
    whichever test happens to run first: it is checked here, where it is built (an observer: 403 before the body
    is read)."""
    olga = {"Authorization": f"Bearer {OLGA}"}
    r = http.put(f"/api/gliders/{GLIDER}/weights", content=b"{not json", headers=olga)
    assert r.status_code == 403 and r.json() == {"detail": "olga is observer: this needs the operator role"}


def _detail(http: TestClient, glider: str) -> dict[str, Any]:
    return http.get(f"/api/gliders/{glider}").json()  # type: ignore[no-any-return]


def _is_cmd_id(value: str) -> bool:
    return re.fullmatch(r"[0-9a-f]{16}", value) is not None  # the service's ids (fleet.new_cmd_id)


def _records(system: dict[str, Any], glider: str = GLIDER) -> list[Any]:
    return [r for r in system["history"].records() if r.glider == glider]


def _accepted(system: dict[str, Any], method: str, path: str, body: dict[str, Any],
              headers: dict[str, str] | None = None) -> tuple[dict[str, Any], Any]:
    """A write the vehicle accepts: its 200 body and the history record it made (the last one)."""
    r = system["http"].request(method, f"/api/gliders/{GLIDER}/{path}", json=body,
                               headers={**AUTH, **(headers or {})})
    assert r.status_code == 200, r.text
    out = r.json()
    rec = system["history"].records()[-1]
    assert out["ok"] is True and out["glider"] == GLIDER and out["cmd_id"] == rec.cmd_id
    assert out["history_seq"] == rec.seq and out["ack_ms"] == rec.ack_ms and 0.0 < rec.ack_ms < 60_000.0
    assert out["changes"] == {k: c.model_dump() for k, c in rec.changes.items()}
    assert rec.glider == GLIDER and abs(rec.wall_time - time.time()) < 60.0
    return out, rec


# --- accepted writes -----------------------------------------------------------------------------------------
def test_a_weights_change_is_the_vehicles_ack_recorded_with_who_asked(system: dict[str, Any]) -> None:
    old = _detail(system["http"], GLIDER)["config"]
    out, rec = _accepted(system, "PUT", "weights", {"w1": 2.0, "w2": 0.55}, {"X-Client": "routes-test"})
    assert out["changes"] == {"w1": {"old": old["w1"], "new": 2.0}, "w2": {"old": old["w2"], "new": 0.55}}
    assert rec.type == "weights" and rec.request == {"glider": GLIDER, "w1": 2.0, "w2": 0.55}
    assert rec.client == "operator@testclient:50000 (routes-test)"
    assert rec.dive is None and rec.setting_cost is None      # no telemetry yet: no dive, no measured setting
    _, same = _accepted(system, "PUT", "weights", {"w1": 2.0, "w2": 0.55})
    assert same.client == "operator@testclient:50000"
    assert same.changes == {"w1": Change(old=2.0, new=2.0), "w2": Change(old=0.55, new=0.55)}
    _accepted(system, "PUT", "weights", {"w1": old["w1"], "w2": old["w2"]})


def test_who_asked_is_the_user_the_address_and_at_most_64_characters_of_label(system: dict[str, Any]) -> None:
    _, rec = _accepted(system, "PUT", "controller", {"enabled": True}, {"X-Client": "p" * 63 + "qrs"})
    assert rec.client == "operator@testclient:50000 (" + "p" * 63 + "q)"


def test_a_reference_in_degrees_goes_to_the_vehicle_in_radians(system: dict[str, Any]) -> None:
    out, rec = _accepted(system, "PUT", "reference", {"heading_deg": 270.0})
    assert rec.type == "reference" and rec.request == {"glider": GLIDER, "yaw_rad": pytest.approx(-math.pi / 2)}
    assert out["changes"]["ref_yaw_rad"]["new"] == pytest.approx(-math.pi / 2) and rec.setting_cost is None
    out, rec = _accepted(system, "PUT", "reference", {"yaw_rad": 0.25})
    assert rec.request == {"glider": GLIDER, "yaw_rad": 0.25}
    assert out["changes"]["ref_yaw_rad"] == {"old": pytest.approx(-math.pi / 2), "new": 0.25}


def test_the_controller_switch_and_manual_travel(system: dict[str, Any]) -> None:
    mode = _detail(system["http"], GLIDER)["config"]["mode"]
    out, rec = _accepted(system, "PUT", "controller", {"enabled": False})
    assert rec.type == "controller" and rec.request == {"glider": GLIDER, "enabled": False}
    assert out["changes"] == {"mode": {"old": mode, "new": "off"}}
    out, rec = _accepted(system, "PUT", "manual", {"u_m": -0.0015})
    assert rec.type == "manual" and rec.request == {"glider": GLIDER, "u_m": -0.0015}
    assert out["changes"]["mode"] == {"old": "off", "new": "manual"}
    assert out["changes"]["manual_u_m"]["new"] == -0.0015
    out, _ = _accepted(system, "PUT", "controller", {"enabled": True})
    assert out["changes"] == {"mode": {"old": "manual", "new": "auto"}}
    if mode != "auto":
        _accepted(system, "PUT", "controller", {"enabled": False})


def test_the_estimator_reset_and_reconfigured(system: dict[str, Any]) -> None:
    old = _detail(system["http"], GLIDER)["config"]["estimator"]
    assert (old["order"], old["forgetting"]) == (5, 1.0)              # as configured; this test restores it
    out, rec = _accepted(system, "POST", "estimator", {"reset": True, "order": 2, "forgetting": 0.98})
    assert rec.type == "estimator"
    assert rec.request == {"glider": GLIDER, "reset": True, "order": 2, "forgetting": 0.98}
    assert out["changes"] == {"estimator.reset": {"old": False, "new": True},
                              "estimator.order": {"old": 5, "new": 2},
                              "estimator.forgetting": {"old": 1.0, "new": 0.98}}
    out, rec = _accepted(system, "POST", "estimator", {"order": 5})
    assert rec.request == {"glider": GLIDER, "reset": False, "order": 5, "forgetting": None}
    assert out["changes"] == {"estimator.order": {"old": 2, "new": 5}}
    _accepted(system, "POST", "estimator", {"forgetting": 1.0})


def test_alarm_thresholds_reach_the_vehicle_and_the_services_own_config(system: dict[str, Any]) -> None:
    before = _detail(system["http"], GLIDER)["config"]["alarms"]
    out, rec = _accepted(system, "PUT", "alarms", {"stale_s": before["stale_s"] + 2.5})
    assert rec.type == "alarms" and rec.request == {
        "glider": GLIDER, "stale_s": before["stale_s"] + 2.5, "solver_hold_steps": None, "saturated_s": None,
        "heading_error_deg": None, "heading_error_s": None, "estimator_reset_s": None}
    assert out["changes"] == {"alarms.stale_s": {"old": before["stale_s"], "new": before["stale_s"] + 2.5}}
    # when the write answers, the service's view of the config already has it (its stale alarm reads it there)
    assert system["app"].state.fleet.get(GLIDER).config.alarms.stale_s == before["stale_s"] + 2.5


# --- refused writes: nothing enters the history --------------------------------------------------------------
def test_a_role_that_does_not_allow_the_write_is_403_before_the_body_is_read(system: dict[str, Any]) -> None:
    http, n = system["http"], len(system["history"].records())
    olga, alice = {"Authorization": f"Bearer {OLGA}"}, {"Authorization": f"Bearer {ALICE}"}
    nobody = {"Authorization": "Bearer nobody-0123456789"}
    for path in ("weights", "reference", "controller", "manual"):
        r = http.put(f"/api/gliders/{GLIDER}/{path}", content=b"{not json", headers=olga)
        assert r.status_code == 403, r.text
        assert r.json() == {"detail": "olga is observer: this needs the operator role"}
    r = http.post(f"/api/gliders/{GLIDER}/estimator", content=b"{not json", headers=olga)
    assert r.status_code == 403 and r.json() == {"detail": "olga is observer: this needs the operator role"}
    r = http.put(f"/api/gliders/{GLIDER}/alarms", json={"stale_s": 9.0}, headers=alice)
    assert r.status_code == 403 and r.json() == {"detail": "alice is operator: this needs the admin role"}
    r = http.put(f"/api/gliders/{GLIDER}/weights", content=b"{not json", headers=nobody)
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert len(system["history"].records()) == n
    r = http.put(f"/api/gliders/{GLIDER}/weights", content=b"{not json", headers=alice)
    assert r.status_code == 422                          # an operator gets as far as the body
    _, rec = _accepted(system, "PUT", "reference", {"yaw_rad": 0.5}, alice)
    assert rec.client == "alice@testclient:50000"


def test_a_vehicle_refusal_is_409_with_its_reason(system: dict[str, Any]) -> None:
    n = len(system["history"].records())
    r = system["http"].put(f"/api/gliders/{GLIDER}/manual", json={"u_m": 0.003}, headers=AUTH)
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert set(detail) == {"error", "cmd_id"} and _is_cmd_id(detail["cmd_id"])
    assert detail["error"] == "manual command must satisfy |u| <= 0.002 m, got 0.003"
    assert len(system["history"].records()) == n


def test_another_operators_helm_is_409_naming_them_and_nothing_is_sent(system: dict[str, Any]) -> None:
    helm = system["app"].state.helm
    bob = User("bob", "operator")
    helm.take(GLIDER, bob)
    n = len(system["history"].records())
    try:
        r = system["http"].put(f"/api/gliders/{GLIDER}/weights", json={"w1": 1.0, "w2": 0.3}, headers=AUTH)
        assert r.status_code == 409, r.text
        detail = r.json()["detail"]
        assert detail["holder"] == "bob" and _is_cmd_id(detail["cmd_id"])
        assert detail["error"] == f"the helm of {GLIDER!r} is held by 'bob'"
        assert len(system["history"].records()) == n
    finally:
        helm.release(GLIDER, bob)
    out, _ = _accepted(system, "PUT", "weights", {"w1": 1.0, "w2": 0.3})   # released: the write goes through
    assert out["changes"]["w2"]["new"] == 0.3


def _forging(system: dict[str, Any], make: Callable[[str], AckEvent | None]) -> Any:
    """A subscriber on the forged glider's cmd key that puts the ack ``make(cmd_id)`` (if any)."""
    forger: zenoh.Session = system["forger"]

    def answer(sample: zenoh.Sample) -> None:
        ack = make(json.loads(sample.payload.to_bytes())["id"])
        if ack is not None:
            forger.put(event_key(FORGED), ack.model_dump_json())

    sub = forger.declare_subscriber(cmd_key(FORGED), answer)
    wait_matched(system["service_bus"], cmd_key(FORGED))
    wait_matched(forger, event_key(FORGED))
    return sub


def _ack(cmd_id: str, ok: bool, **fields: Any) -> AckEvent:
    return AckEvent(glider=FORGED, t_s=0.0, wall_time=time.time(), cmd_id=cmd_id, ok=ok, **fields)


def test_no_ack_is_504_after_the_ack_timeout(system: dict[str, Any]) -> None:
    n = len(_records(system, FORGED))
    r = system["http"].put(f"/api/gliders/{FORGED}/weights", json={"w1": 1.0, "w2": 0.3}, headers=AUTH)
    assert r.status_code == 504, r.text
    assert r.json() == {"detail": f"no ack from glider '{FORGED}' within {ACK_TIMEOUT_S:g} s"}
    assert len(_records(system, FORGED)) == n


def test_a_refusal_without_a_reason_is_409_saying_so(system: dict[str, Any]) -> None:
    n = len(_records(system, FORGED))
    sub = _forging(system, lambda cmd_id: _ack(cmd_id, False))
    try:
        r = system["http"].put(f"/api/gliders/{FORGED}/controller", json={"enabled": False}, headers=AUTH)
    finally:
        sub.undeclare()
    assert r.status_code == 409, r.text
    assert r.json()["detail"] == {"error": "refused without a reason", "cmd_id": r.json()["detail"]["cmd_id"]}
    assert len(_records(system, FORGED)) == n


def test_an_ack_no_config_confirms_is_502(system: dict[str, Any]) -> None:
    n = len(_records(system, FORGED))
    sub = _forging(system, lambda cmd_id: _ack(cmd_id, True, changes={"mode": Change(old="auto", new="off")}))
    try:
        r = system["http"].put(f"/api/gliders/{FORGED}/controller", json={"enabled": False}, headers=AUTH)
    finally:
        sub.undeclare()
    assert r.status_code == 502, r.text
    detail = r.json()["detail"]
    cmd_id = detail["cmd_id"]
    assert detail == {"error": f"the ack of command {cmd_id} is not confirmed: no config reply confirms it",
                      "cmd_id": cmd_id}
    assert _is_cmd_id(detail["cmd_id"])
    assert len(_records(system, FORGED)) == n


def test_an_accepted_ack_without_changes_needs_no_config_and_is_recorded(system: dict[str, Any]) -> None:
    """An ack that reports no change has nothing a config could confirm: 200 as acked (the forged glider has no
    config queryable, so a confirmation would have been a 502)."""
    sub = _forging(system, lambda cmd_id: _ack(cmd_id, True))
    try:
        r = system["http"].post(f"/api/gliders/{FORGED}/estimator", json={}, headers=AUTH)
    finally:
        sub.undeclare()
    assert r.status_code == 200, r.text
    rec = _records(system, FORGED)[-1]
    assert r.json() == {"ok": True, "glider": FORGED, "cmd_id": rec.cmd_id, "changes": {}, "ack_ms": rec.ack_ms,
                        "history_seq": rec.seq}
    assert rec.type == "estimator" and rec.setting_cost is None


def test_the_config_key_is_not_answered_for_the_forged_glider(system: dict[str, Any]) -> None:
    """The premise of the two tests above: nobody answers the forged glider's config."""
    replies = list(system["forger"].get(config_key(FORGED), timeout=0.3))
    assert replies == []


# --- the setting a weights change ends (forged telemetry) ----------------------------------------------------
FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


def _telemetry(seq: int, w1: float, w2: float, energy_j: float) -> Telemetry:
    doc = json.loads((FIXTURES / "telemetry.json").read_text(encoding="utf-8"))
    doc.update(glider=FORGED, seq=seq, t_s=float(seq), w1=w1, w2=w2, dive="rforged-20261215T100000Z-001",
               cost={**doc["cost"], "energy_j": energy_j})
    return Telemetry.model_validate(doc)


class ForgedVehicle:
    """Accepts weights commands for ``rforged``: acks old -> new and answers config queries with the new weights;
    when ``telemetry_first``, it puts a record under the new weights before its ack and waits until the service
    has it (as a real vehicle's next step may reach the service before the route reads its telemetry)."""

    def __init__(self, system: dict[str, Any], seq: int, w: tuple[float, float], energy_j: float) -> None:
        self.system, self.seq, self.w, self.energy_j = system, seq, w, energy_j
        self.telemetry_first = False
        self.delay_s = 0.0  # before it acks
        self.claims = w  # the weights it says any other command set
        forger: zenoh.Session = system["forger"]
        self._config = {**json.loads((FIXTURES / "config.json").read_text(encoding="utf-8")), "glider": FORGED}
        self._entities = [forger.declare_subscriber(cmd_key(FORGED), self._on_cmd),
                          forger.declare_queryable(config_key(FORGED), self._on_query)]
        wait_matched(system["service_bus"], cmd_key(FORGED))
        self.put_telemetry()

    def put_telemetry(self) -> None:
        tel = _telemetry(self.seq, *self.w, self.energy_j)
        self.system["forger"].put(telemetry_key(FORGED), tel.model_dump_json())
        fleet, seq = self.system["app"].state.fleet, self.seq
        wait_for(lambda: (st := fleet.get(FORGED)) is not None and st.telemetry is not None
                 and st.telemetry.seq == seq, 10.0, f"forged telemetry {seq}")

    def _on_query(self, query: zenoh.Query) -> None:
        query.reply(config_key(FORGED), json.dumps({**self._config, "w1": self.w[0], "w2": self.w[1]}))

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        cmd = json.loads(sample.payload.to_bytes())
        threading.Thread(target=self._answer, args=(cmd,), daemon=True).start()  # not on Zenoh's own thread

    def _answer(self, cmd: dict[str, Any]) -> None:
        time.sleep(self.delay_s)
        old, self.w = self.w, ((cmd["w1"], cmd["w2"]) if cmd["type"] == "weights" else self.claims)
        if self.telemetry_first:
            self.seq += 1
            self.energy_j += 1.0
            self.put_telemetry()
        ack = _ack(cmd["id"], True, changes={"w1": Change(old=old[0], new=self.w[0]),
                                             "w2": Change(old=old[1], new=self.w[1])})
        self.system["forger"].put(event_key(FORGED), ack.model_dump_json())

    def close(self) -> None:
        for e in self._entities:
            e.undeclare()


def _cost(system: dict[str, Any]) -> SettingCost | None:
    return system["app"].state.fleet.get(FORGED).telemetry.cost  # type: ignore[no-any-return]


def _put_weights(system: dict[str, Any], w1: float, w2: float) -> Any:
    r = system["http"].put(f"/api/gliders/{FORGED}/weights", json={"w1": w1, "w2": w2}, headers=AUTH)
    assert r.status_code == 200, r.text
    return _records(system, FORGED)[-1]


def test_a_weights_change_ends_the_setting_measured_by_its_latest_record(system: dict[str, Any]) -> None:
    """The telemetry still shows the old weights when the ack comes: the setting that ended is measured by the
    latest record. A command that moves neither weight ends nothing."""
    vehicle = ForgedVehicle(system, seq=10, w=(1.0, 0.1), energy_j=0.5)
    try:
        first = _cost(system)
        assert first is not None and first.energy_j == 0.5
        rec = _put_weights(system, 1.0, 0.35)                       # w2 alone moves
        assert rec.setting_cost == first and rec.dive == "rforged-20261215T100000Z-001"
        assert _put_weights(system, 1.0, 0.35).setting_cost is None  # nothing moves
        assert _put_weights(system, 3.0, 0.35).setting_cost == first  # w1 alone moves
    finally:
        vehicle.close()


def test_a_weights_change_already_in_telemetry_ends_the_setting_kept_before_it(system: dict[str, Any]) -> None:
    """The vehicle's next record, under the new weights, reaches the service before the ack: the setting that
    ended is the one the fleet view kept from the last record before the new weights, not the new record's."""
    vehicle = ForgedVehicle(system, seq=20, w=(1.0, 0.1), energy_j=2.0)
    try:
        before = _cost(system)
        vehicle.telemetry_first = True
        rec = _put_weights(system, 2.0, 0.5)
        after = _cost(system)
        assert before is not None and after is not None and (before.energy_j, after.energy_j) == (2.0, 3.0)
        assert rec.setting_cost == before
    finally:
        vehicle.close()


def test_an_ack_of_another_command_that_reports_new_weights_ends_no_setting(system: dict[str, Any]) -> None:
    """Only a weights command ends a setting: an ack of a controller command that (wrongly, but confirmed by the
    config) reports new weights is recorded as acked, without a setting cost."""
    vehicle = ForgedVehicle(system, seq=40, w=(1.0, 0.1), energy_j=5.0)
    try:
        vehicle.claims = (2.5, 0.2)
        r = system["http"].put(f"/api/gliders/{FORGED}/controller", json={"enabled": True}, headers=AUTH)
        assert r.status_code == 200, r.text
        rec = _records(system, FORGED)[-1]
        assert rec.type == "controller" and rec.changes["w1"] == Change(old=1.0, new=2.5)
        assert rec.setting_cost is None
    finally:
        vehicle.close()


def test_the_ack_time_is_from_the_request_to_the_ack_in_ms(system: dict[str, Any]) -> None:
    """A vehicle that takes 0.25 s to ack: the reported ack time cannot be shorter (a causal bound: load only
    makes it longer), and not longer than the whole request as the test saw it."""
    vehicle = ForgedVehicle(system, seq=50, w=(1.0, 0.1), energy_j=6.0)
    try:
        vehicle.delay_s = 0.25
        t0 = time.perf_counter()
        rec = _put_weights(system, 1.5, 0.1)
        elapsed_ms = (time.perf_counter() - t0) * 1e3
        assert 250.0 <= rec.ack_ms <= elapsed_ms
    finally:
        vehicle.close()


def test_an_interval_is_converted_to_milliseconds_exactly() -> None:
    """``ack_ms`` is the clock's interval in ms: 1.5 s to 1.75 s is 250 ms (binary-exact values, no clock)."""
    from server.service.routes.commands import _ms

    assert (_ms(1.5, 1.75), _ms(0.0, 0.0), _ms(2.0, 1.0)) == (250.0, 0.0, -1000.0)


def test_a_glider_the_fleet_view_no_longer_knows_ends_no_setting_cost(system: dict[str, Any]) -> None:
    """The state a route meets only in a race (the glider pruned before the send, re-admitted by its ack and
    pruned again while the ack was confirmed): a weights change of a glider the fleet view does not know ends
    no measured setting, None, not an error; nor does one of a glider without telemetry."""
    from server.schema import WeightsCmd
    from server.service.routes.commands import _ended_cost

    fleet = system["app"].state.fleet
    for glider in ("rnobody", GLIDER):
        cmd = WeightsCmd(type="weights", id=fleet.new_cmd_id(), glider=glider, w1=1.0, w2=0.2)
        assert (fleet.get(glider) is None) == (glider == "rnobody")
        assert _ended_cost(fleet, glider, cmd) is None
