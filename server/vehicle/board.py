"""The stand-in glider board: the six-DOF simulator behind a serial port, speaking the board's side of the bridge.

``glider board --serial PORT`` runs it, for hardware-in-the-loop and for the paper's processor-in-loop test
(Sec. 5): the plant on one side, the controller (``glider bridge``) on the other, joined only by the serial
protocol of docs/bridge.md. Every tick (0.1 s of its clock) the board

1. checks the live command's time-to-live: once it has run out the target becomes neutral (y_G = 0, state NEU);
2. moves the mass toward the target at most ``servo_rate_m_s`` (a real servo's speed; the MPC's own rate bound,
   Eq. 34, is 1 mm/s, so a command the MPC sends is followed exactly);
3. samples the simulator at the tick and sends ``DPT``, ``STS`` and ``ATT`` (last: it completes the sample) with
   the tick's ``seq`` and ``t_ms``;
4. integrates the simulator over the tick with the mass where it is.

A command that arrives during a tick is clamped to the mass's limits (Eq. 33), acknowledged at once with the
clamped target, and acted on from the next tick. A heartbeat goes out every second. The board's clock is the
simulated time, which advances by 100 ms per tick (``t_ms = 100 k`` from tick k until tick k + 1: an ack and a
time-to-live are counted on it too); ``speed`` runs it faster than real time. A dive ends at
``max_depth_m``: the simulated glider starts the next one at the surface on its own (as hardware would climb).
"""
from __future__ import annotations

import logging
import math
import threading

import numpy as np

from server.vehicle import nmea
from server.vehicle.plant import SimPlant
from server.vehicle.scheduler import Scheduler
from server.vehicle.serial_link import SerialLink

log = logging.getLogger(__name__)


def _mdeg(angle_rad: float) -> int:
    return round(math.degrees(math.remainder(angle_rad, 2.0 * math.pi)) * 1000.0)


def _wire(name: str, value: float) -> int:
    """``value`` rounded and clipped into the wire range of field ``name`` (a reading beyond it saturates)."""
    lo, hi = nmea.RANGES[name]
    return max(lo, min(hi, round(value)))


class Board:
    """The simulated board on ``url`` (see the module docstring).

    Parameters
    ----------
    url
        The port (``serial.serial_for_url``).
    baud
        Line rate, bit/s.
    scenario, seed, yaw0_rad
        The simulator's environment (``sim.environment.SCENARIOS``), sensor-noise seed and initial heading, rad.
    speed
        Board seconds per wall second (1: real time).
    u_max_m, servo_rate_m_s
        The mass's limit (Eq. 33), m, and its servo's speed, m/s.
    max_depth_m
        The simulated glider starts the next dive at the surface when it reaches this depth, m.
    """

    def __init__(self, url: str, *, baud: int = 115200, scenario: str = "calm", seed: int = 0, speed: float = 1.0,
                 dt_s: float = 0.1, yaw0_rad: float = 0.0, u_max_m: float = 0.005, servo_rate_m_s: float = 0.001,
                 max_depth_m: float = 200.0, heartbeat_s: float = 1.0) -> None:
        if not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(f"speed must be finite and > 0, got {speed!r}")
        self.plant = SimPlant(scenario, rng=np.random.default_rng(seed), dt_s=dt_s, yaw0_rad=yaw0_rad)
        # The first integration loads (or compiles) the simulator's numba kernel, up to seconds: do it on a
        # scratch glider now, not in the first tick, which would reach the host late (stale).
        SimPlant(scenario, rng=np.random.default_rng(0), dt_s=dt_s).apply(0.0)
        self.dt_s = float(dt_s)
        self.speed = float(speed)
        self.u_max_m = float(u_max_m)
        self.step_m = float(servo_rate_m_s) * self.dt_s
        self.max_depth_m = float(max_depth_m)
        self._hb_every = max(1, round(heartbeat_s / self.dt_s))
        self._lock = threading.Lock()
        self.y_g_m = 0.0          # where the mass is
        self.target_m = 0.0       # where it is going
        self.cmd_seq = 0          # the last command accepted (0: none yet)
        self.deadline_ms = -1.0   # the live command's ttl runs out at this board time; < 0: no live command
        self.state = "NEU"
        self.acks = self.naks = self.neutralised = self.commands = 0
        self.host_heartbeats = 0
        self.t_ms = 0             # the board's clock
        self.link = SerialLink(url, baud=baud, on_message=self._on_message, name="board")
        self.scheduler = Scheduler(self._tick, period_s=self.dt_s / self.speed)

    def now_ms(self) -> int:
        """The board's clock, ms: the simulated time of its last tick (it advances 100 ms per tick)."""
        with self._lock:
            return self.t_ms

    def start(self, connect_timeout_s: float = 5.0) -> Board:
        """Open the port (waiting up to ``connect_timeout_s`` for it, so the first ticks are not sent into a
        closed port; the link keeps trying after that) and start ticking."""
        self.link.start()
        self.link.wait_connected(connect_timeout_s)
        self.scheduler.start(name="board")
        return self

    def stop(self) -> None:
        self.scheduler.stop()
        self.link.close()
        self.plant.close()

    # --- commands (reader thread) ---------------------------------------------------------------------------
    def _on_message(self, msg: nmea.Message, arrival_s: float) -> None:
        if isinstance(msg, nmea.Heartbeat):
            self.host_heartbeats += 1
            return
        if not isinstance(msg, nmea.Command):
            return  # a board ignores board sentences echoed back to it
        if msg.ttl_ms == 0:
            self.naks += 1
            self.link.send(nmea.Nak(cmd_seq=msg.seq, reason="TTL"))
            return
        target = max(-self.u_max_m, min(self.u_max_m, msg.y_g_um * 1e-6))  # clamp to the limit, Eq. (33)
        with self._lock:
            self.target_m, self.cmd_seq, self.state = target, msg.seq, "CMD"
            now = self.t_ms
            self.deadline_ms = now + msg.ttl_ms
            self.commands += 1
        self.acks += 1
        self.link.send(nmea.Ack(cmd_seq=msg.seq, t_ms=now, y_g_um=round(target * 1e6)))

    # --- the board's tick (scheduler thread) ----------------------------------------------------------------
    def _tick(self, k: int, missed: bool) -> None:
        try:
            self._step(k)
        except Exception:  # the board keeps ticking: one bad step must not stop the glider's servo loop
            log.exception("board: tick %d failed", k)

    def _step(self, k: int) -> None:
        t_ms = round(k * self.dt_s * 1000.0) & nmea.U32
        with self._lock:
            self.t_ms = t_ms
            if self.state == "CMD" and t_ms >= self.deadline_ms:
                self.state, self.target_m = "NEU", 0.0  # the host went silent: safe neutral
                self.neutralised += 1
                log.warning("board: command %d outlived its ttl: mass to neutral", self.cmd_seq)
            self.y_g_m += max(-self.step_m, min(self.step_m, self.target_m - self.y_g_m))
            y_g, cmd_seq, state = self.y_g_m, self.cmd_seq, self.state
        m = self.plant.measure()
        buoyancy = None if m.buoyancy_n is None else _wire("buoyancy_mn", m.buoyancy_n * 1000.0)
        link = self.link
        link.send(nmea.Depth(seq=k & nmea.U32, t_ms=t_ms, depth_mm=_wire("depth_mm", (m.depth_m or 0.0) * 1000.0),
                             buoyancy_mn=buoyancy))
        link.send(nmea.Status(seq=k & nmea.U32, t_ms=t_ms, y_g_um=round(y_g * 1e6), cmd_seq=cmd_seq & nmea.U32,
                              state=state))
        link.send(nmea.Attitude(seq=k & nmea.U32, t_ms=t_ms, yaw_mdeg=_mdeg(m.yaw_rad),
                                pitch_mdeg=_wire("pitch_mdeg", _mdeg(m.pitch_rad or 0.0)),
                                roll_mdeg=_mdeg(m.roll_rad or 0.0)))
        if k % self._hb_every == 0:
            link.send(nmea.Heartbeat(seq=(k // self._hb_every) & nmea.U32, t_ms=t_ms))
        self.plant.apply(y_g)
        if (m.depth_m or 0.0) >= self.max_depth_m:
            self.plant.restart_dive()
