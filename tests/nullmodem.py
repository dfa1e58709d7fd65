"""A null-modem cable between two real ptys, for the bridge's tests and bench (no socat needed).

Two pty pairs; each end's slave is a real tty path (reached through a symlink in ``folder``, as udev names a USB
adapter), and a relay thread per direction copies what one end writes to the other end. A pty ignores the baud
rate, so with ``baud`` set the relay delivers each line when its last byte would have arrived on a real 8N1 line
(10 bits per byte, lines queued back to back): the line's capacity and transmission delay, as a UART has them.
:meth:`unplug` makes both ports vanish (the programs' open ttys hang up, the paths are gone); :meth:`replug`
brings them back at the same paths. :meth:`inject` writes raw bytes toward one end.
"""
from __future__ import annotations

import os
import select
import threading
import time
import tty
from pathlib import Path


class NullModem:
    def __init__(self, folder: Path, *, baud: int | None = None) -> None:
        self.folder = Path(folder)
        self.baud = baud
        self.board_path = str(self.folder / "tty-board")
        self.host_path = str(self.folder / "tty-host")
        self.delivered = {"to_host": 0, "to_board": 0}  # bytes
        self.dropped = 0  # bytes a full tty buffer refused
        self._fds: list[int] = []
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._wlock = threading.Lock()
        self.replug()

    def _pair(self, link: str) -> tuple[int, int]:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing before the program opens it (pyserial sets raw again)
        os.set_blocking(master, False)
        Path(link).unlink(missing_ok=True)
        os.symlink(os.ttyname(slave), link)
        self._fds += [master, slave]  # the slave stays open here too: the pty lives until unplug()
        return master, slave

    def replug(self) -> None:
        """Create both ports (again) and start relaying."""
        self._stop = threading.Event()
        self._m_board, _ = self._pair(self.board_path)
        self._m_host, _ = self._pair(self.host_path)
        self._threads = [
            threading.Thread(target=self._relay, args=(self._m_board, self._m_host, "to_host"), daemon=True),
            threading.Thread(target=self._relay, args=(self._m_host, self._m_board, "to_board"), daemon=True),
        ]
        for t in self._threads:
            t.start()

    def unplug(self) -> None:
        """Both ports vanish: relays stop, every fd of ours closes (the programs' ttys hang up), paths removed."""
        self._stop.set()
        for t in self._threads:
            t.join(5.0)
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds = []
        for link in (self.board_path, self.host_path):
            Path(link).unlink(missing_ok=True)

    close = unplug

    def inject(self, to: str, data: bytes) -> None:
        """Write ``data`` toward ``to`` ("host" or "board") as if the other end had sent it (unpaced)."""
        self._write(self._m_host if to == "host" else self._m_board, data)

    def _write(self, fd: int, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + 2.0
        with self._wlock:
            while view and time.monotonic() < deadline:
                try:
                    n = os.write(fd, view)
                except BlockingIOError:  # the tty's buffer is full: the program is not reading; wait a little
                    time.sleep(0.001)
                    continue
                except OSError:
                    return
                view = view[n:]
            self.dropped += len(view)

    def _relay(self, src: int, dst: int, direction: str) -> None:
        free_at = 0.0  # when the emulated line finishes sending what is queued
        pending = b""
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([src], [], [], 0.05)
                if not ready:
                    continue
                data = os.read(src, 4096)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:  # the program closed its end for now (EIO): wait for it to reopen
                time.sleep(0.01)
                continue
            if self.baud is None:
                self._write(dst, data)
                self.delivered[direction] += len(data)
                continue
            pending += data
            *lines, pending = pending.split(b"\n")
            for line in lines:
                chunk = line + b"\n"
                free_at = max(time.monotonic(), free_at) + len(chunk) * 10.0 / self.baud
                delay = free_at - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                self._write(dst, chunk)
                self.delivered[direction] += len(chunk)
