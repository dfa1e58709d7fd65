"""The hardware bridge's plant: the glider's board behind a serial line, as a :class:`~server.vehicle.plant.Plant`.

The vehicle runtime calls :meth:`SerialPlant.measure` then :meth:`SerialPlant.apply` once per control step, as
for the simulator. Between steps the link's reader thread keeps the latest sample (``$PGLDATT`` + ``DPT`` +
``STS`` of one board ``seq``) and matches acks to commands (docs/bridge.md).

**Aligned by the board's clock.** Each sample carries the board's ``t_ms``. The host keeps ``offset`` = the
smallest ``host_ms - t_ms`` over the last :data:`ALIGN_WINDOW` sentences (the least-delayed sentence of the
window bounds the clock offset; a window, not all time, so that a slow drift between the two clocks is
followed), and takes ``board_now = host_ms - offset``. A measurement's age is ``board_now - t_ms``: a sample
that arrives promptly but was taken long ago (a board replaying a buffer, a line stalled and then flushed) is
as stale as one that never came. A board clock that goes backwards (the board restarted) clears the window.

**Stale means hold, never a command.** :meth:`measure` returns ``None`` when the newest sample is older than
``stale_s`` (0.5 s) or there is none: the runtime then holds the autopilot (no step, a ``stale`` event) and
calls :meth:`apply`, which on a stale step sends only a heartbeat — so the board keeps the last command until
its time-to-live runs out and then moves the mass to neutral (its own duty, docs/bridge.md). Fresh data resumes
control. Commands go out only in the step that measured fresh data.

``time_scale`` runs the host's view of the board's clock faster than real time, for a board simulated faster
than real time (``glider board --speed``): ``host_ms`` is ``clock() * 1000 * time_scale``.
"""
from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable

from control.angles import wrap_pi
from server import schema
from server.schema import Source
from server.vehicle import nmea
from server.vehicle.plant import PlantSample
from server.vehicle.serial_link import SerialLink

ALIGN_WINDOW = 100      # sentences (10 s at 10 Hz)
_MAX_PENDING = 64       # commands awaiting an ack: older ones are timed out first
_CLOCK_RESTART_MS = 1000  # a board clock this far behind its last reading restarted


class SerialPlant:
    """The board on the other end of ``url`` as the vehicle's plant (source ``"bridge"``).

    Parameters
    ----------
    url
        The port (``serial.serial_for_url``): a device, a pty, ``socket://``, ``rfc2217://``.
    baud
        Line rate, bit/s (default 115200; docs/bridge.md gives the least that works).
    dt_s
        Control interval, s.
    ttl_s
        Time-to-live of each command on the board's clock, s: the board holds it that long, then goes neutral.
    stale_s
        A measurement older than this (board clock) holds the autopilot, s.
    ack_timeout_s
        A command neither acked nor refused within this counts one timeout, s (host clock).
    time_scale
        Board seconds per host second (1 for hardware).
    clock
        The host's monotonic clock, s.
    connect_timeout_s
        Wait up to this long for the port to open before returning (0: do not wait; the link keeps trying).

    One bridge per process (``runtime.start_vehicle``): :meth:`measure` may wait up to 0.8 ``dt_s`` for the
    board's next sample, which would delay other vehicles stepped by the same scheduler.
    """

    source: Source = "bridge"

    def __init__(self, url: str, *, baud: int = 115200, dt_s: float = 0.1, ttl_s: float = 1.0,
                 stale_s: float = 0.5, ack_timeout_s: float = 0.5, time_scale: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, connect_timeout_s: float = 0.0) -> None:
        if not (0.0 < ttl_s <= nmea.RANGES["ttl_ms"][1] / 1000.0):
            raise ValueError(f"ttl_s must be in (0, 60], got {ttl_s}")
        if not (stale_s > 0.0 and ack_timeout_s > 0.0 and time_scale > 0.0):
            raise ValueError("stale_s, ack_timeout_s and time_scale must be > 0")
        self.dt_s = float(dt_s)
        self.ttl_ms = max(1, round(ttl_s * 1000.0))
        self.stale_ms = stale_s * 1000.0
        self.ack_timeout_s = ack_timeout_s
        self._scale_ms = 1000.0 * time_scale
        self._clock = clock
        self._lock = threading.Lock()
        self._new_sample = threading.Condition(self._lock)
        self._wait_s = 0.8 * self.dt_s / time_scale       # host s
        self._use_within_ms = 0.5 * self.dt_s * 1000.0       # board ms
        self._used_seq: int | None = None  # the board seq of the sample the last step used
        self._att: nmea.Attitude | None = None
        self._dpt: nmea.Depth | None = None
        self._sts: nmea.Status | None = None
        self._window: deque[float] = deque(maxlen=ALIGN_WINDOW)
        self._last_t_ms = -1
        self._pending: OrderedDict[int, float] = OrderedDict()  # cmd seq -> host send time, s
        self._cmd_seq = 0
        self._hb_seq = 0
        self._fresh = True      # the last measure() returned fresh data (apply() may command); True at the
        # start, so that the first step without data counts as a hold, as the runtime reports it
        self._age_ms: float | None = None
        self._board_t_ms: int | None = None
        self._rtt_s: float | None = None
        self.timeouts = self.naks = self.stale_holds = 0
        self.link = SerialLink(url, baud=baud, on_message=self._on_message, name="bridge", clock=clock)
        self.link.start()
        if connect_timeout_s > 0.0:
            self.link.wait_connected(connect_timeout_s)

    # --- the reader thread ----------------------------------------------------------------------------------
    def _on_message(self, msg: nmea.Message, arrival_s: float) -> None:
        with self._lock:
            if isinstance(msg, nmea.Attitude | nmea.Depth | nmea.Status | nmea.Heartbeat):
                self._align(msg.t_ms, arrival_s)
            if isinstance(msg, nmea.Attitude):
                self._att = msg
                self._new_sample.notify_all()
            elif isinstance(msg, nmea.Depth):
                self._dpt = msg
            elif isinstance(msg, nmea.Status):
                self._sts = msg
            elif isinstance(msg, nmea.Ack):
                sent = self._pending.pop(msg.cmd_seq, None)
                if sent is not None:
                    self._rtt_s = arrival_s - sent
            elif isinstance(msg, nmea.Nak):
                if self._pending.pop(msg.cmd_seq, None) is not None:
                    self.naks += 1

    def _align(self, t_ms: int, arrival_s: float) -> None:
        if t_ms < self._last_t_ms - _CLOCK_RESTART_MS:
            self._window.clear()
            self._att = self._dpt = self._sts = None  # samples of the board's previous run
        self._last_t_ms = t_ms
        self._window.append(arrival_s * self._scale_ms - t_ms)

    # --- the control thread ---------------------------------------------------------------------------------
    def board_now_ms(self) -> float | None:
        """The board's clock now, ms, as the host estimates it (None before the first sentence)."""
        with self._lock:
            return self._board_now_ms()

    def _board_now_ms(self) -> float | None:
        return self._clock() * self._scale_ms - min(self._window) if self._window else None

    def measure(self) -> PlantSample | None:
        """The newest sample if it is at most ``stale_s`` old by the board's clock, else ``None`` (hold).

        The step falls in with the board's ticks: it takes the newest sample only if no step used it yet and it
        is at most half a tick old; otherwise it waits (up to 0.8 ``dt_s``) for the next one. So the command
        reaches the board half a tick before its next tick (which applies it: one tick of dead time, always),
        and each sample is used once (a repeated or skipped sample would feed the estimator a false rate). If
        no sample comes in time, the newest is used while it is fresh.
        """
        with self._lock:
            if not self._usable():
                self._new_sample.wait_for(self._usable, timeout=self._wait_s)
            att, now_ms = self._att, self._board_now_ms()
            self._used_seq = att.seq if att is not None else None
            self._board_t_ms = att.t_ms if att is not None else None
            self._age_ms = now_ms - att.t_ms if att is not None and now_ms is not None else None
            fresh = self._age_ms is not None and self._age_ms <= self.stale_ms and self.link.counts.connected
            if not fresh and self._fresh:
                self.stale_holds += 1
            self._fresh = fresh
            if not fresh or att is None:
                return None
            dpt = self._dpt if self._dpt is not None and self._dpt.seq == att.seq else None
        return PlantSample(yaw_rad=wrap_pi(math.radians(att.yaw_mdeg / 1000.0)),
                           roll_rad=math.radians(att.roll_mdeg / 1000.0),
                           pitch_rad=math.radians(att.pitch_mdeg / 1000.0),
                           depth_m=dpt.depth_mm / 1000.0 if dpt is not None else None,
                           buoyancy_n=(dpt.buoyancy_mn / 1000.0 if dpt is not None and dpt.buoyancy_mn is not None
                                       else None))

    def _usable(self) -> bool:
        att, now_ms = self._att, self._board_now_ms()
        return (att is not None and att.seq != self._used_seq and now_ms is not None
                and now_ms - att.t_ms <= self._use_within_ms)

    def apply(self, u_m: float) -> None:
        """Command y_G = ``u_m`` if this step measured fresh data; otherwise only a heartbeat (never a command
        on stale data)."""
        now = self._clock()
        with self._lock:
            self._expire(now)
            fresh = self._fresh
            if fresh:
                self._cmd_seq += 1
                seq = self._cmd_seq
                self._pending[seq] = now
            else:
                self._hb_seq += 1
                hb = nmea.Heartbeat(seq=self._hb_seq, t_ms=int(now * 1000.0) & nmea.U32)
        if fresh:
            y_um = max(nmea.RANGES["y_g_um"][0], min(nmea.RANGES["y_g_um"][1], round(u_m * 1e6)))
            self.link.send(nmea.Command(seq=seq, y_g_um=y_um, ttl_ms=self.ttl_ms))
        else:
            self.link.send(hb)

    def _expire(self, now: float) -> None:
        """Count commands whose ack is overdue (or that overflow the pending table) as timeouts."""
        pending = self._pending
        while pending and (len(pending) >= _MAX_PENDING
                           or now - next(iter(pending.values())) > self.ack_timeout_s):
            pending.popitem(last=False)
            self.timeouts += 1

    def link_status(self) -> schema.Link:
        """The link's counters and this step's timings, for the telemetry record."""
        c = self.link.counts
        with self._lock:
            self._expire(self._clock())
            return schema.Link(
                connected=c.connected, sentences=c.sentences, bad_checksums=c.bad_checksums, garbage=c.garbage,
                unknown=c.unknown, timeouts=self.timeouts, naks=self.naks, unsent=c.unsent,
                reconnects=c.reconnects, stale_holds=self.stale_holds,
                board_t_s=self._board_t_ms / 1000.0 if self._board_t_ms is not None else None,
                age_s=self._age_ms / 1000.0 if self._age_ms is not None else None, rtt_s=self._rtt_s)

    def restart_dive(self) -> None:
        """Hardware climbs on its own: nothing to do."""

    def close(self) -> None:
        self.link.close()
