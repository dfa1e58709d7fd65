"""The closed loop through the serial link (processor-in-loop): the simulated board on one pty, the vehicle
runtime on the other, joined by a null-modem pair of real ptys, against the same loop in-process.

The link's only effect on the loop is input dead time: the board applies a command from its next tick, so a
command computed from sample k acts from tick k + 1 (the host's step falls in with the board's ticks so that it
arrives in time: server/vehicle/serial_plant.py), or later when a step runs late. The test logs, from the link
itself, which sample each command was computed from and which command was in force at each tick, then re-runs
the in-process loop (the same simulator seed, the same autopilot, the link's 0.001° / 1 µm quantisation, the
board's servo) with exactly that timing: it must reproduce the bridge's trajectory to 0.01° RMS. So the delay
accounts for the whole difference. Against the undelayed in-process loop, the step's overshoot and rise time
agree within 0.5° and 0.5 s. docs/bridge.md, "The closed loop through the link".
"""
from __future__ import annotations

import math
import threading
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from nullmodem import NullModem
from support import free_port, wait_for

from control.angles import wrap_pi
from control.autopilot import Autopilot
from server import schema
from server.bus import ZenohOptions, open_session
from server.vehicle import nmea
from server.vehicle.board import Board
from server.vehicle.plant import SimPlant
from server.vehicle.runtime import pilot_config, start_vehicle
from server.vehicle.serial_plant import SerialPlant

pytestmark = pytest.mark.timeout(180)

SEED, SPEED, SPAN_S, STEP_DEG = 3, 2.0, 30.0, 20.0
PILOT = "paper"  # the paper's p = 5 MPC: cheap per step, so the loop keeps its ticks on a busy machine
N = round(SPAN_S / 0.1)


class LoggingPlant(SerialPlant):
    """The real serial plant, also logging the board's status per tick and the sample of each command."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.status: dict[int, nmea.Status] = {}
        self.sample_of: dict[int, int] = {}  # command seq -> the board seq of the sample it was computed from
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def _on_message(self, msg: nmea.Message, arrival_s: float) -> None:
        if isinstance(msg, nmea.Status):
            self.status[msg.seq] = msg
        super()._on_message(msg, arrival_s)

    def apply(self, u_m: float) -> None:
        fresh, used = self._fresh, self._used_seq  # what this step's measure() took
        super().apply(u_m)
        if fresh and used is not None:
            self.sample_of[self._cmd_seq] = used


def _quantised(yaw_rad: float) -> float:
    return wrap_pi(math.radians(round(math.degrees(yaw_rad) * 1000.0) / 1000.0))


def in_process(timing: tuple[dict[int, int], dict[int, int]] | None = None) -> np.ndarray:
    """Yaw (rad) at ticks 0..N-1 of the simulator and the autopilot in one loop.

    ``timing=None``: the command computed from sample k acts over tick k (no link). Otherwise ``(sample_of,
    in_force)``: the link's timing — command c computed from sample ``sample_of[c]``, command ``in_force[k]``
    the board's target at tick k — with the link's quantisation and the board's servo."""
    plant = SimPlant("calm", rng=np.random.default_rng(SEED), dt_s=0.1)
    pilot = Autopilot(pilot_config(PILOT), ref_yaw_rad=math.radians(STEP_DEG))
    yaw: list[float] = []
    if timing is None:
        for _ in range(N):
            m = plant.measure()
            yaw.append(m.yaw_rad)
            plant.apply(pilot.step(m.yaw_rad).u_m)
        return np.asarray(yaw)
    sample_of, in_force = timing
    cmds_of: dict[int, list[int]] = {}
    for c, k in sorted(sample_of.items()):
        cmds_of.setdefault(k, []).append(c)
    u_of, y_g = {0: 0.0}, 0.0
    for k in range(N):
        m = plant.measure()
        yaw.append(m.yaw_rad)
        for c in cmds_of.get(k, []):  # the host's steps on this sample (two if it was used twice)
            u = pilot.step(_quantised(m.yaw_rad)).u_m
            u_of[c] = max(-0.005, min(0.005, round(u * 1e6) * 1e-6))
        y_g += max(-1e-4, min(1e-4, u_of[in_force[k]] - y_g))  # the board's servo, 1 mm/s
        plant.apply(y_g)
    return np.asarray(yaw)


def _rms_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean((a - b) ** 2))))


def _step_metrics(yaw: np.ndarray) -> tuple[float, float]:
    """Overshoot (°) and 90 % rise time (s) of a step to STEP_DEG from 0."""
    deg = np.degrees(yaw)
    return float(deg.max() - STEP_DEG), float(np.argmax(deg >= 0.9 * STEP_DEG) * 0.1)


def test_heading_step_through_the_serial_link_is_the_in_process_loop_with_the_links_dead_time(
        tmp_path: Path) -> None:
    modem = NullModem(tmp_path)
    records: dict[int, schema.Telemetry] = {}
    lock = threading.Lock()

    def on_record(sample) -> None:  # type: ignore[no-untyped-def]
        rec = schema.Telemetry.model_validate_json(sample.payload.to_bytes())
        with lock:
            records[round(rec.link.board_t_s * 10)] = rec

    board = Board(modem.board_path, seed=SEED, speed=SPEED)
    try:
        with open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",))) as session:
            sub = session.declare_subscriber(schema.telemetry_key("pil"), on_record)
            plant = LoggingPlant(modem.host_path, time_scale=SPEED, connect_timeout_s=5.0)
            fleet = start_vehicle(session, "pil", plant, pilot=PILOT, ref_yaw_rad=math.radians(STEP_DEG),
                                  speed=SPEED)
            board.start()  # after the vehicle: its steps hold (no measurement yet) until the board's tick 0
            try:
                wait_for(lambda: max(records, default=0) >= N and len(plant.status) >= N,
                         SPAN_S / SPEED + 60.0, "the step through the link")
            finally:
                fleet.stop()
                sub.undeclare()
    finally:
        board.stop()
        modem.close()

    ticks = [k for k in sorted(records) if k < N]
    assert {records[k].source for k in ticks} == {"bridge"}
    bridge = np.asarray([records[k].yaw_rad for k in ticks])
    assert set(range(N)) <= set(plant.status), "every tick's status reached the host"
    in_force = {k: plant.status[k].cmd_seq for k in range(N)}
    replay = in_process((plant.sample_of, in_force))[ticks]
    assert _rms_deg(bridge, replay) <= 0.01, "the in-process loop with the link's timing is the bridge's loop"
    # the link's dead time, in ticks, of each command that came into force: one when the host keeps in step
    first_tick = {c: k for k, c in sorted(in_force.items(), reverse=True)}
    dead = Counter(first_tick[c] - plant.sample_of[c] for c in first_tick if c in plant.sample_of)
    assert dead[1] >= 0.8 * sum(dead.values()), f"dead time (ticks: commands) {dict(dead)}"
    ref = in_process()[ticks]
    (over_b, rise_b), (over_0, rise_0) = _step_metrics(bridge), _step_metrics(ref)
    assert abs(over_b - over_0) <= 0.5 and abs(rise_b - rise_0) <= 0.5, (over_b, over_0, rise_b, rise_0)
    last = records[ticks[-1]]
    assert last.link.bad_checksums == last.link.garbage == last.link.timeouts == 0
    assert last.link.rtt_s is not None and last.link.age_s is not None and last.link.age_s < 0.5
