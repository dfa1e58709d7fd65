"""One end of the bridge's serial line: a pyserial port by URL, a reader thread, reconnection with backoff.

Both ends use it: the host (:mod:`server.vehicle.serial_plant`) and the stand-in board
(:mod:`server.vehicle.board`). The port is anything ``serial.serial_for_url`` opens: a device (``/dev/ttyUSB0``),
a pty, ``socket://host:port``, ``rfc2217://host:port``. The reader thread frames and decodes the incoming bytes
(:mod:`server.vehicle.nmea`) and hands every valid sentence to ``on_message`` with its arrival time; what is not
a valid sentence is counted in :class:`LinkCounts`, never raised. A port that fails (unplugged adapter, a pty
whose other side went away) is closed and reopened, retrying with a doubling backoff capped at ``backoff_max_s``;
every successful reopen after a loss counts one ``reconnect``.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from server.vehicle import nmea

log = logging.getLogger(__name__)


@dataclass
class LinkCounts:
    """What the reader saw since the link started (docs/bridge.md, "Counters")."""

    sentences: int = 0       # valid sentences of ours, handed on
    bad_checksums: int = 0   # framed lines whose checksum did not match
    garbage: int = 0         # noise, truncated, over-long or malformed lines
    unknown: int = 0         # well-formed sentences of another type ($HCHDG, ...), ignored
    unsent: int = 0          # sentences not written: no port, or the write timed out
    reconnects: int = 0      # reopened after a loss
    connected: bool = False


class SerialLink:
    """Reader thread + locked writer on one serial port, reopened with backoff whenever it fails.

    Parameters
    ----------
    url
        What ``serial.serial_for_url`` opens.
    baud
        Line rate, bit/s.
    on_message
        Called on the reader thread with each valid sentence and its arrival time (``clock()``, s); it must be
        quick and must not raise (an exception is logged and counted as garbage).
    clock
        Arrival timestamps, s (monotonic).
    backoff_s, backoff_max_s
        The first retry delay after a failure, s, doubled per failed attempt up to the cap.
    write_timeout_s
        A write that cannot complete within this is abandoned (counted in ``unsent``): the control thread never
        blocks on a stuck line for longer.
    """

    def __init__(self, url: str, *, baud: int = 115200, on_message: Callable[[nmea.Message, float], None],
                 name: str = "serial", clock: Callable[[], float] = time.monotonic, backoff_s: float = 0.05,
                 backoff_max_s: float = 2.0, read_timeout_s: float = 0.05, write_timeout_s: float = 0.05) -> None:
        if baud <= 0:
            raise ValueError(f"baud must be > 0, got {baud}")
        self.url = url
        self.baud = int(baud)
        self.counts = LinkCounts()
        self._on_message = on_message
        self._name = name
        self._clock = clock
        self._backoff = (backoff_s, backoff_max_s)
        self._timeouts = (read_timeout_s, write_timeout_s)
        self._framer = nmea.Framer()
        self._port: serial.SerialBase | None = None
        self._wlock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._opened_once = False

    def start(self) -> SerialLink:
        self._thread = threading.Thread(target=self._run, name=f"{self._name}-reader", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        self._drop_port()

    def reader_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wait_connected(self, timeout_s: float) -> bool:
        """True once the port is open (for a caller that wants to know before it starts)."""
        deadline = time.monotonic() + timeout_s
        while not self.counts.connected and time.monotonic() < deadline and not self._stop.is_set():
            time.sleep(0.01)
        return self.counts.connected

    # --- writing (any thread) -------------------------------------------------------------------------------
    def send(self, msg: nmea.Message) -> bool:
        """Write one sentence; False (and counted in ``unsent``) if there is no port or the write timed out."""
        line = nmea.encode(msg)
        with self._wlock:
            port = self._port
            if port is None:
                self.counts.unsent += 1
                return False
            try:
                port.write(line)
            except serial.SerialTimeoutException:
                self.counts.unsent += 1
                return False
            except (serial.SerialException, OSError) as exc:  # the reader will notice too and reconnect
                self.counts.unsent += 1
                log.debug("%s: write failed: %s", self._name, exc)
                return False
        return True

    # --- the reader thread ----------------------------------------------------------------------------------
    def _run(self) -> None:
        delay, cap = self._backoff
        while not self._stop.is_set():
            port = self._open()
            if port is None:
                self._stop.wait(delay)
                delay = min(2.0 * delay, cap)
                continue
            delay = self._backoff[0]
            try:
                self._read(port)
            except (serial.SerialException, OSError) as exc:
                if not self._stop.is_set():
                    log.warning("%s: %s lost: %s (reconnecting)", self._name, self.url, exc)
            finally:
                self._drop_port()
                self._framer = nmea.Framer()  # a partial line of the old connection is not continued

    def _open(self) -> serial.SerialBase | None:
        read_t, write_t = self._timeouts
        try:
            port = serial.serial_for_url(self.url, baudrate=self.baud, timeout=read_t, write_timeout=write_t)
        except (serial.SerialException, OSError, ValueError) as exc:
            log.debug("%s: cannot open %s: %s", self._name, self.url, exc)
            return None
        with self._wlock:
            self._port = port
        if self._opened_once:
            self.counts.reconnects += 1
            log.info("%s: %s reopened (reconnect %d)", self._name, self.url, self.counts.reconnects)
        self._opened_once = True
        self.counts.connected = True
        return port

    def _drop_port(self) -> None:
        with self._wlock:
            port, self._port = self._port, None
            self.counts.connected = False
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def _read(self, port: serial.SerialBase) -> None:
        while not self._stop.is_set():
            data = port.read(max(1, port.in_waiting))
            if not data:
                continue
            now = self._clock()
            framer = self._framer
            before = framer.garbage
            for line in framer.feed(data):
                self._handle(line, now)
            self.counts.garbage += framer.garbage - before

    def _handle(self, line: bytes, now: float) -> None:
        c = self.counts
        try:
            msg = nmea.decode(line)
        except nmea.NmeaError as exc:
            if exc.kind == "checksum":
                c.bad_checksums += 1
            else:
                c.garbage += 1
            return
        if isinstance(msg, nmea.Unknown):
            c.unknown += 1
            return
        c.sentences += 1
        try:
            self._on_message(msg, now)
        except Exception:  # a handler bug must not end the link
            c.garbage += 1
            log.exception("%s: handler failed on %s", self._name, msg)
