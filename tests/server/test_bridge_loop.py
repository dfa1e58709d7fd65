"""The closed loop through the serial link (processor-in-loop): the simulated board on one pty, the vehicle
runtime on the other, joined by a null-modem pair of real ptys, against the same loop in-process.

The link adds exactly one tick of input dead time: the board applies a command from its next tick, and the
host's step falls in with the board's ticks so that it always arrives in time for that tick
(server/vehicle/serial_plant.py). So the bridge's trajectory, aligned by the board's clock, must be the
in-process loop's with one step of dead time, to within the link's quantisation (yaw in 0.001°, y_G in 1 µm):
RMS 0.05° (ten times the 0.005° measured), while the undelayed in-process loop differs from it by the
delay's own effect (0.1° RMS measured). docs/bridge.md, "The closed loop through the link".
"""
from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np
import pytest
from nullmodem import NullModem
from support import free_port, wait_for

from control.autopilot import Autopilot
from server import schema
from server.bus import ZenohOptions, open_session
from server.vehicle.board import Board
from server.vehicle.plant import SimPlant
from server.vehicle.runtime import pilot_config, start_vehicle
from server.vehicle.serial_plant import SerialPlant

pytestmark = pytest.mark.timeout(180)

SEED, SPEED, SPAN_S, STEP_DEG = 3, 2.0, 30.0, 20.0
PILOT = "paper"  # the paper's p = 5 MPC: cheap per step, so the loop keeps its 0.05 s ticks on a busy machine


def in_process(dead_steps: int) -> np.ndarray:
    """Yaw (rad) at ticks 0..N-1 of the simulator and the autopilot in one loop; the command computed from
    sample k acts from tick k + ``dead_steps``."""
    plant = SimPlant("calm", rng=np.random.default_rng(SEED), dt_s=0.1)
    pilot = Autopilot(pilot_config(PILOT), ref_yaw_rad=math.radians(STEP_DEG))
    queue, yaw = [0.0] * dead_steps, []
    for _ in range(round(SPAN_S / 0.1)):
        m = plant.measure()
        yaw.append(m.yaw_rad)
        queue.append(pilot.step(m.yaw_rad).u_m)
        plant.apply(queue.pop(0))
    return np.asarray(yaw)


def _rms_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean((a - b) ** 2))))


def _step_metrics(yaw: np.ndarray) -> tuple[float, float]:
    """Overshoot (°) and 90 % rise time (s) of a step to STEP_DEG from 0."""
    deg = np.degrees(yaw)
    return float(deg.max() - STEP_DEG), float(np.argmax(deg >= 0.9 * STEP_DEG) * 0.1)


def test_heading_step_through_the_serial_link_is_the_in_process_loop_with_one_tick_of_delay(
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
            plant = SerialPlant(modem.host_path, time_scale=SPEED, connect_timeout_s=5.0)
            fleet = start_vehicle(session, "pil", plant, pilot=PILOT, ref_yaw_rad=math.radians(STEP_DEG),
                                  speed=SPEED)
            board.start()  # after the vehicle: its steps hold (no measurement yet) until the board's tick 0
            try:
                n = round(SPAN_S / 0.1)
                wait_for(lambda: max(records, default=0) >= n, SPAN_S / SPEED + 60.0, "the step through the link")
            finally:
                fleet.stop()
                sub.undeclare()
    finally:
        board.stop()
        modem.close()

    ticks = [k for k in sorted(records) if k < n]
    # A sample goes unused only when a host step starts more than half a tick late (25 ms at 2x on a busy
    # machine: it happens); the trajectory bound below holds with them.
    assert len(ticks) >= 0.95 * n, f"each board sample is used once: {n - len(ticks)} of {n} missing"
    bridge = np.asarray([records[k].yaw_rad for k in ticks])
    assert {records[k].source for k in ticks} == {"bridge"}
    ref0, ref1 = in_process(0)[ticks], in_process(1)[ticks]
    delay_effect = _rms_deg(ref0, ref1)
    assert _rms_deg(bridge, ref1) <= 0.05, "the bridge is the in-process loop with one tick of dead time"
    assert _rms_deg(bridge, ref1) < delay_effect / 2
    assert _rms_deg(bridge, ref0) == pytest.approx(delay_effect, rel=0.5)
    (over_b, rise_b), (over_0, rise_0) = _step_metrics(bridge), _step_metrics(ref0)
    assert abs(over_b - over_0) <= 0.5 and abs(rise_b - rise_0) <= 0.5
    last = records[ticks[-1]]
    assert last.link.bad_checksums == last.link.garbage == last.link.timeouts == 0
    assert last.link.rtt_s is not None and last.link.age_s is not None and last.link.age_s < 0.5
