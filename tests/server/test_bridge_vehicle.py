"""The bridge as a vehicle on the bus: a vanished and returned port, and ``glider bridge`` / ``glider board`` as
real processes joined by a null-modem pair of ptys."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from nullmodem import NullModem
from support import free_port, wait_for

from server import bus, schema
from server.vehicle.board import Board
from server.vehicle.runtime import start_vehicle
from server.vehicle.serial_plant import SerialPlant

pytestmark = pytest.mark.timeout(120)


class Listener:
    def __init__(self, session, glider: str) -> None:  # type: ignore[no-untyped-def]
        self.records: list[schema.Telemetry] = []
        self.events: list = []
        self._lock = threading.Lock()
        self._subs = [session.declare_subscriber(schema.telemetry_key(glider), self._tel),
                      session.declare_subscriber(schema.event_key(glider), self._ev)]

    def _tel(self, sample) -> None:  # type: ignore[no-untyped-def]
        with self._lock:
            self.records.append(schema.Telemetry.model_validate_json(bus.payload_bytes(sample)))

    def _ev(self, sample) -> None:  # type: ignore[no-untyped-def]
        with self._lock:
            self.events.append(schema.EVENT.validate_json(bus.payload_bytes(sample)))

    def stale(self, word: str) -> list[schema.NoticeEvent]:
        with self._lock:
            return [e for e in self.events if e.type == "stale" and word in e.detail]

    def after(self, t_s: float) -> list[schema.Telemetry]:
        with self._lock:
            return [r for r in self.records if r.t_s > t_s]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def test_a_vanished_port_holds_the_autopilot_and_the_returned_port_resumes_it(tmp_path: Path) -> None:
    modem = NullModem(tmp_path)
    board = Board(modem.board_path, seed=1).start()
    with bus.open_session(bus.ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",))) as session:
        listen = Listener(session, "hw")
        plant = SerialPlant(modem.host_path, connect_timeout_s=5.0)
        fleet = start_vehicle(session, "hw", plant, pilot="paper")
        try:
            wait_for(lambda: len(listen.records) >= 5, 20.0, "records through the link")
            assert listen.records[-1].source == "bridge" and listen.records[-1].link.reconnects == 0
            # the first steps may have held, before the board's first tick
            holds, resumes = len(listen.stale("autopilot on hold")), len(listen.stale("resumes"))
            modem.unplug()  # both ports vanish: the cable (or the USB adapter) is gone
            hold = wait_for(lambda: listen.stale("autopilot on hold")[holds:], 10.0, "the stale event")[0]
            wait_for(lambda: board.neutralised >= 1, 10.0, "the board neutral at the ttl")  # 1 s, its clock
            modem.replug()
            resume = wait_for(lambda: listen.stale("resumes")[resumes:], 20.0, "control resumed")[0]
            back = wait_for(lambda: listen.after(resume.t_s - 0.05), 10.0, "records again")[0]
            cleared = wait_for(lambda: [e for e in listen.events if isinstance(e, schema.AlarmEvent)
                                        and e.alarm == "link_degraded" and not e.active and e.t_s > hold.t_s],
                               30.0, "the link alarm cleared (a window of link errors may outlast the replug)")
        finally:
            fleet.stop()
            listen.close()
            board.stop()
            modem.close()
    assert not [r for r in listen.records if hold.t_s <= r.t_s < resume.t_s], "no record, no step while on hold"
    assert back.link.reconnects >= 1 and back.link.connected and back.link.age_s < 0.5
    assert back.counters.samples_skipped >= round((resume.t_s - hold.t_s) / 0.1) - 1
    assert back.link.stale_holds == 1 + holds
    assert "measurement age" in resume.detail or "resumes after" in resume.detail
    link_alarms = [e for e in listen.events if isinstance(e, schema.AlarmEvent) and e.alarm == "link_degraded"]
    raised = [e for e in link_alarms if e.active and e.t_s >= hold.t_s]
    assert raised and raised[0].level == "critical" and raised[0].t_s <= resume.t_s, "a degraded link: an alarm"
    assert cleared[0].t_s >= resume.t_s, "cleared once the link was back"


def test_glider_board_and_glider_bridge_processes_steer_over_the_pty_pair(tmp_path: Path) -> None:
    modem = NullModem(tmp_path)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "server", "--log-level", "WARNING"]
    procs = [subprocess.Popen([*cmd, "board", "--serial", modem.board_path, "--seed", "2"], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, start_new_session=True),
             subprocess.Popen([*cmd, "bridge", "--serial", modem.host_path, "--id", "hw-1", "--zenoh-listen",
                               endpoint], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              start_new_session=True)]
    outs = []
    try:
        with bus.open_session(bus.ZenohOptions(connect=(endpoint,))) as session:
            listen = Listener(session, "hw-1")
            wait_for(lambda: len(listen.records) >= 20, 60.0, "20 bridge records from the processes")
            session.put(schema.cmd_key("hw-1"), '{"type": "reference", "id": "r1", "yaw_rad": 0.5}')
            wait_for(lambda: any(r.ref_yaw_rad == 0.5 for r in listen.records), 10.0, "the new reference")
            listen.close()
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            outs.append(p.communicate(timeout=20)[0])
        modem.close()
    assert [p.returncode for p in procs] == [0, 0], outs
    recs = listen.records
    assert {r.source for r in recs} == {"bridge"} and recs[-1].glider == "hw-1"
    assert all(r.link is not None and r.link.connected for r in recs)
    assert recs[-1].link.sentences > 3 * len(recs) - 10 and recs[-1].link.garbage == 0
    assert all(r.depth_m is not None and r.x_m is None for r in recs)  # a board knows its depth, not its position
    assert "glider board:" in outs[0] and "commands" in outs[0]
